//! What the Touch driver's 1 kHz work allocates, counted on the HD scheduler's own thread:
//! the real driver code (the generic device loop around `TouchDevice`, inside the frames
//! of the real callback) over real iceoryx2 ports, with the fake HDAPI library loaded
//! through the real loader calling it at 1 kHz, the test playing the task and the servo.
//! A trial starts, commands arrive, expire and are clamped, states are published.
//!
//! iceoryx2 0.10 allocates one small `Rc` for every loaned sample (see the servo's and the
//! simulated device's tests): one state per tick is all the callback may allocate.

use ar3n_config::SystemConfig;
use ar3n_device::{CommandLimits, DeviceLoop, FaultPlan};
use ar3n_device_touch::device::{DeviceInfo, TouchDevice};
use ar3n_device_touch::hd::Hd;
use ar3n_device_touch::sched::{Frame, Opened, Scheduler};
use ar3n_msg::{DeviceStatus, Instance, monotonic_ns};
use ar3n_rt::alloc::{Allocations, Counter, CountingAllocator};
use ar3n_system_tests::device::FakeServo;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const SAMPLE_STATE_BYTES: usize = 48;
/// Frames before counting: the ports connect to the test's (a one-off allocation).
const WARM_UP: u64 = 500;

struct Counted {
    device: DeviceLoop<TouchDevice>,
    frames: u64,
    counter: Option<Counter>,
    counted: Arc<AtomicU64>,
    clamped: Arc<AtomicU64>,
    trials: Arc<Mutex<Vec<u64>>>,
    finish: Arc<AtomicBool>,
    result: Arc<Mutex<Option<Allocations>>>,
}

// SAFETY: as the driver's own frame (ar3n_device_touch's LoopFrame): the node and all its
// ports move to the scheduler's thread together and only the callback uses them.
unsafe impl Send for Counted {}

impl Frame for Counted {
    fn device(&mut self) -> &mut TouchDevice {
        self.device.core_mut().device_mut()
    }

    fn tick(&mut self, now_ns: u64) {
        self.frames += 1;
        if self.frames < WARM_UP {
            self.device.tick_unclocked(now_ns, 0);
            return;
        }
        if self.finish.load(Ordering::Relaxed) {
            if let Some(c) = self.counter.take() {
                *self.result.lock().unwrap() = Some(c.finish());
            }
            self.device.tick_unclocked(now_ns, 0);
            return;
        }
        let c = self.counter.get_or_insert_with(Counter::start);
        let s = c.run(|| self.device.tick_unclocked(now_ns, 0));
        self.counted.fetch_add(1, Ordering::Relaxed);
        if s.status().contains(DeviceStatus::CLAMPED) {
            self.clamped.fetch_add(1, Ordering::Relaxed);
        }
        // Outside the count: the test's own bookkeeping.
        if let Ok(mut t) = self.trials.try_lock()
            && t.last() != Some(&s.trial_id)
        {
            t.push(s.trial_id);
        }
    }
}

#[test]
fn the_callback_allocates_only_iceoryx2s_per_sample_state() {
    let lib = ar3n_system_tests::bin("libar3n_fake_hd.so");
    let inst = Instance::isolated("touch-noalloc").unwrap();
    // SAFETY: the only test of this binary; set before the library reads it.
    unsafe { std::env::set_var("AR3N_FAKE_HD", format!("instance={}", inst.name())) };
    let cfg = SystemConfig::default();
    let hd = Arc::new(Hd::load(Some(lib.to_str().unwrap())).unwrap());
    let dev = Opened::open(hd.clone(), "").unwrap();
    let info = DeviceInfo::read(&hd);
    let device = DeviceLoop::new(
        &inst,
        TouchDevice::new(hd.clone(), dev.handle(), &cfg, &info),
        CommandLimits::from_config(&cfg.device),
        Duration::from_millis(1),
        FaultPlan::default(),
    )
    .unwrap();
    // Before the scheduler: the ports connect in the frames before the count.
    let servo = FakeServo::start(&inst, &cfg);
    let frame = Counted {
        device,
        frames: 0,
        counter: None,
        counted: Arc::default(),
        clamped: Arc::default(),
        trials: Arc::default(),
        finish: Arc::default(),
        result: Arc::default(),
    };
    let (counted, clamped, trials, finish, result) = (
        frame.counted.clone(),
        frame.clamped.clone(),
        frame.trials.clone(),
        frame.finish.clone(),
        frame.result.clone(),
    );
    let sched =
        Scheduler::start(hd.clone(), frame, 1000, info.calibration_style(), true, 0).unwrap();
    let start = monotonic_ns();
    let mut i = 0u64;
    while monotonic_ns() - start < 4_000_000_000 {
        i += 1;
        servo.send(i);
        servo.drain();
        std::thread::sleep(Duration::from_micros(900));
    }
    finish.store(true, Ordering::Relaxed);
    let a = ar3n_system_tests::wait_for(5.0, "the count", || result.lock().unwrap().take());
    let frame = sched.stop().expect("the frame comes back");
    let ticks = counted.load(Ordering::Relaxed);
    assert!(ticks > 2000, "{ticks} frames counted");
    let trials = trials.lock().unwrap().clone();
    assert!(
        trials.contains(&1) && trials.contains(&2),
        "both trials ran: {trials:?}"
    );
    assert!(
        clamped.load(Ordering::Relaxed) > 100,
        "commands over the limit were clamped"
    );
    assert_eq!(a.except(SAMPLE_STATE_BYTES), 0, "{a:?}");
    assert_eq!(a.of(SAMPLE_STATE_BYTES), ticks, "one state sample per tick");
    drop(frame);
    drop(dev);
    drop(servo);
    inst.remove_resources();
}
