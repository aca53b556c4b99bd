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
use ar3n_msg::{CommandMode, DeviceCommand, DeviceStatus, Instance, monotonic_ns, services};
use ar3n_rt::alloc::{Counter, CountingAllocator};
use ar3n_system_tests::device::running_trial;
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
    let node = ar3n_msg::node(&inst, "fake-servo").unwrap();
    let trial_pub = services::TRIAL.publisher(&node).unwrap();
    let cmd_pub = services::DEVICE_COMMAND.publisher(&node).unwrap();
    let state_sub = services::DEVICE_STATE.subscriber(&node).unwrap();
    let second = running_trial(&cfg, 2, "lissajous");
    trial_pub
        .send_copy(running_trial(&cfg, 1, "circle"))
        .unwrap();
    let mut counter: Option<Counter> = None;
    let (mut counted, mut clamped, mut trials) = (0u64, 0u64, Vec::new());
    let start = monotonic_ns();
    let mut i = 0u64;
    // 4 s: the SDK's rate is read at ticks 1000, 2000, … inside the count.
    while monotonic_ns() - start < 4_000_000_000 {
        i += 1;
        // A command most milliseconds, sometimes far over the limit; none for a while.
        if !(1500..1530).contains(&i) {
            let force = if i.is_multiple_of(10) {
                [9.0, 0.0]
            } else {
                [0.5, -0.2]
            };
            let _ = cmd_pub.send_copy(DeviceCommand {
                seq: i,
                t_ns: monotonic_ns(),
                state_seq: i,
                force,
                expiry_ns: 5_000_000,
                mode: CommandMode::Force as u32,
                _reserved: 0,
            });
        }
        if i == 2500 {
            trial_pub.send_copy(second).unwrap();
        }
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
        while let Ok(Some(_)) = state_sub.receive() {}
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
    drop((trial_pub, cmd_pub, state_sub, node));
    inst.remove_resources();
}
