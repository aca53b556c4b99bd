//! What the Force Dimension driver's 1 kHz work allocates, counted on the loop's thread:
//! the real driver code (the generic device loop around `DhdDevice`) over real iceoryx2
//! ports, with the fake SDK loaded through the real loader, the test playing the task and
//! the servo. A trial starts, commands arrive, expire and are clamped, states are
//! published, and the SDK's rate is read. (The fake library has its own allocator: what it
//! allocates is not counted, only the driver's.)
//!
//! iceoryx2 0.10 allocates one small `Rc` for every loaned sample (see the servo's and the
//! simulated device's tests): one state per tick is all the loop may allocate.

use ar3n_config::SystemConfig;
use ar3n_device::{CommandLimits, DeviceLoop, FaultPlan};
use ar3n_device_dhd::device::{DhdDevice, Shared};
use ar3n_device_dhd::dhd::Dhd;
use ar3n_msg::{DeviceStatus, Instance, monotonic_ns};
use ar3n_rt::alloc::{Counter, CountingAllocator};
use ar3n_system_tests::device::FakeServo;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const SAMPLE_STATE_BYTES: usize = 48;
/// Ticks before counting: the ports connect to the test's (a one-off allocation).
const WARM_UP: u64 = 500;

#[test]
fn the_loop_allocates_only_iceoryx2s_per_sample_state() {
    let lib = ar3n_system_tests::bin("libar3n_fake_dhd.so");
    let inst = Instance::isolated("dhd-noalloc").unwrap();
    // SAFETY: the only test of this binary; set before the library reads them.
    unsafe {
        std::env::set_var("AR3N_FAKE_DHD", format!("instance={}", inst.name()));
        std::env::set_var("AR3N_DHD_LIB", &lib);
    }
    let cfg = SystemConfig::default();
    let dhd = Arc::new(Dhd::load(Some(lib.to_str().unwrap())).unwrap());
    let id = dhd.open(-1).unwrap();
    dhd.set_max_force(id, 3.3).unwrap();
    let shared = Arc::new(Shared::default());
    let scale = cfg
        .dhd
        .scale_for(dhd.system_type(id).unwrap(), 10.0)
        .unwrap();
    let mut device = DeviceLoop::new(
        &inst,
        DhdDevice::new(dhd.clone(), id, &cfg, scale, shared.clone()),
        CommandLimits::from_config(&cfg.device),
        Duration::from_millis(1),
        FaultPlan::default(),
    )
    .unwrap();
    let servo = FakeServo::start(&inst, &cfg);
    let mut counter: Option<Counter> = None;
    let (mut counted, mut clamped, mut trials) = (0u64, 0u64, Vec::new());
    let start = monotonic_ns();
    let mut i = 0u64;
    // 4 s: the SDK's rate is read at ticks 1000, 2000, … inside the count.
    while monotonic_ns() - start < 4_000_000_000 {
        i += 1;
        servo.send(i);
        let now = monotonic_ns();
        let s = if i < WARM_UP {
            device.tick(now, now - start)
        } else {
            let c = counter.get_or_insert_with(Counter::start);
            let s = c.run(|| device.tick(now, now - start));
            counted += 1;
            s
        };
        if s.status().contains(DeviceStatus::CLAMPED) {
            clamped += 1;
        }
        if trials.last() != Some(&s.trial_id) {
            trials.push(s.trial_id);
        }
        servo.drain();
        std::thread::sleep(Duration::from_micros(900));
    }
    let a = counter.expect("counted").finish();
    assert!(counted > 2000, "{counted} ticks counted");
    assert!(
        trials.contains(&1) && trials.contains(&2),
        "both trials ran: {trials:?}"
    );
    assert!(clamped > 100, "commands over the limit were clamped");
    assert!(
        shared.com_freq_readings.load(Ordering::Relaxed) >= 2,
        "the SDK's rate was read inside the count"
    );
    assert!(shared.enabled.load(Ordering::Relaxed) && shared.fault.load(Ordering::Relaxed) == 0);
    assert_eq!(a.except(SAMPLE_STATE_BYTES), 0, "{a:?}");
    assert_eq!(
        a.of(SAMPLE_STATE_BYTES),
        counted,
        "one state sample per tick"
    );
    drop(device);
    dhd.close(id);
    drop(servo);
    inst.remove_resources();
}
