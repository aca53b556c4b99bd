//! What the servo's steady-state cycle allocates: a counting global allocator counts every
//! allocation made on this thread while `Servo::cycle` runs, over real iceoryx2 ports, with
//! the test playing the device.
//!
//! The servo's own code allocates nothing. iceoryx2 0.10 itself allocates one small `Rc`
//! (the sample's shared state, `ChunkMutSharedState::new`) for every loaned sample, i.e.
//! for every publish, and frees it on send; this test pins that down exactly (size and
//! count), so any other allocation fails it.

use ar3n_config::SystemConfig;
use ar3n_core::{Config, Shape};
use ar3n_msg::{
    DeviceState, ErrorHistory, Instance, Trial, assist_mode, command_mode, device_status,
    monotonic_ns, names, phase,
};
use ar3n_servo::{Cycle, Servo};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
/// Allocations of another size than iceoryx2's per-sample shared state.
static OTHER: AtomicU64 = AtomicU64::new(0);
const SAMPLE_STATE_BYTES: usize = 48;
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
            if layout.size() != SAMPLE_STATE_BYTES {
                OTHER.fetch_add(1, Ordering::Relaxed);
            }
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
            OTHER.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn steady_state_cycle_allocates_only_iceoryx2s_per_sample_state() {
    let inst = Instance::isolated("noalloc").unwrap();
    let cfg = SystemConfig::default();
    let mut servo = Servo::new(&inst, &cfg, ar3n_rt::RtGranted::default()).unwrap();

    let node = ar3n_msg::node(&inst, "fake-device").unwrap();
    let state_pub =
        ar3n_msg::publisher(&ar3n_msg::device_state(&node).unwrap(), names::DEVICE_STATE).unwrap();
    let notifier = ar3n_msg::notifier(
        &ar3n_msg::device_state_event(&node).unwrap(),
        names::DEVICE_STATE,
    )
    .unwrap();
    let trial_pub = ar3n_msg::publisher(&ar3n_msg::trial(&node).unwrap(), names::TRIAL).unwrap();
    let hist_pub = ar3n_msg::publisher(
        &ar3n_msg::error_history(&node).unwrap(),
        names::ERROR_HISTORY,
    )
    .unwrap();
    let cmd_sub = ar3n_msg::subscriber(
        &ar3n_msg::device_command(&node).unwrap(),
        names::DEVICE_COMMAND,
    )
    .unwrap();

    let shape = Shape::builtin("circle", &Config::default()).unwrap();
    let mut trial = Trial::idle(1);
    trial.set_shape(&shape).unwrap();
    trial.trial_id = 1;
    trial.phase = phase::RUNNING;
    trial.mode = assist_mode::ER;
    trial.er_zone_cm = 0.3;
    trial.er_gain_n_per_cm = 3.0;
    trial_pub.send_copy(trial).unwrap();

    let mut forced = 0u64;
    let mut cycle = |servo: &mut Servo, seq: u64, count: bool| {
        // Around the circle, alternately inside and outside ER's zone: the law switches.
        let a = seq as f64 * 1e-3;
        let r = 5.0 + if (seq / 50) % 2 == 0 { 0.5 } else { 0.1 };
        state_pub
            .send_copy(DeviceState {
                seq,
                t_ns: monotonic_ns(),
                position: [r * a.cos(), r * a.sin()],
                velocity: [0.0; 2],
                force: [0.0; 2],
                trial_id: 1,
                trial_start_seq: 1,
                command_seq: 0,
                command_t_ns: 0,
                status: device_status::ENABLED,
                _reserved: 0,
            })
            .unwrap();
        notifier.notify().unwrap();
        if seq % 20 == 0 {
            // The task's sign of life, as at 50 Hz.
            hist_pub
                .send_copy(ErrorHistory {
                    seq,
                    t_ns: monotonic_ns(),
                    trial_id: 1,
                    block: seq / 20,
                    errors: [0.0; 25],
                    _reserved: 0,
                })
                .unwrap();
        }
        COUNTING.with(|c| c.set(count));
        let outcome = servo.cycle();
        COUNTING.with(|c| c.set(false));
        assert_eq!(outcome, Cycle::Answered);
        while let Ok(Some(c)) = cmd_sub.receive() {
            if c.mode == command_mode::FORCE && c.force != [0.0, 0.0] {
                forced += 1;
            }
        }
        std::thread::sleep(std::time::Duration::from_micros(900));
    };
    // Warm-up: connections, first trial, first status report.
    for seq in 1..=1200 {
        cycle(&mut servo, seq, false);
    }
    ALLOCATIONS.store(0, Ordering::Relaxed);
    OTHER.store(0, Ordering::Relaxed);
    let status_before = servo.status_reports();
    // Steady state: over two seconds, so status reports are published inside the window.
    let cycles = 2200;
    for seq in 1201..=1200 + cycles {
        cycle(&mut servo, seq, true);
    }
    drop(cycle);
    let n = ALLOCATIONS.load(Ordering::Relaxed);
    let other = OTHER.load(Ordering::Relaxed);
    let status = servo.status_reports() - status_before;
    assert!(
        forced > 500,
        "the servo must have been assisting (forced {forced})"
    );
    assert!(status >= 1, "a status report must fall inside the window");
    assert_eq!(
        other, 0,
        "allocations other than iceoryx2's per-sample state: {other}"
    );
    // One command and one telemetry sample per cycle, plus the status reports.
    assert_eq!(
        n,
        2 * cycles + status,
        "allocations in {cycles} steady-state cycles"
    );
    assert_eq!(servo.core().fault(), ar3n_msg::fault::NONE);
    drop(servo);
    drop((state_pub, notifier, trial_pub, hist_pub, cmd_sub, node));
    inst.remove_resources();
}
