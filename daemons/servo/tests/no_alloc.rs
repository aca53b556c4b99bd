//! What the servo's steady-state cycle allocates: a counting global allocator counts every
//! allocation made on this thread while `Servo::cycle` runs, over real iceoryx2 ports, with
//! the test playing the device.
//!
//! The servo's own code allocates nothing. iceoryx2 0.10 itself allocates one small `Rc`
//! (the sample's shared state, `ChunkMutSharedState::new`) for every loaned sample, i.e.
//! for every publish, and frees it on send; this test pins that down exactly (size and
//! count), so any other allocation fails it. Status reports are published by their own
//! thread, so the loop thread sends exactly two samples per cycle.

use ar3n_config::SystemConfig;
use ar3n_core::{Config, Shape};
use ar3n_msg::{
    Assistance, CommandMode, DeviceState, DeviceStatus, ErrorHistory, Instance, Phase, Trial,
    monotonic_ns, services,
};
use ar3n_rt::alloc::{Counter, CountingAllocator};
use ar3n_servo::{Cycle, Servo};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// iceoryx2 0.10's per-sample shared state.
const SAMPLE_STATE_BYTES: usize = 48;

#[test]
fn steady_state_cycle_allocates_only_iceoryx2s_per_sample_state() {
    let inst = Instance::isolated("noalloc").unwrap();
    let cfg = SystemConfig::default();
    let mut servo = Servo::new(&inst, &cfg).unwrap();

    let node = ar3n_msg::node(&inst, "fake-device").unwrap();
    let state_pub = services::DEVICE_STATE.publisher(&node).unwrap();
    let notifier = services::DEVICE_STATE_EVENT.notifier(&node).unwrap();
    let trial_pub = services::TRIAL.publisher(&node).unwrap();
    let hist_pub = services::ERROR_HISTORY.publisher(&node).unwrap();
    let cmd_sub = services::DEVICE_COMMAND.subscriber(&node).unwrap();

    let shape = Shape::builtin("circle", &Config::default()).unwrap();
    let pts: Vec<[f64; 2]> = shape.path.points().iter().map(|p| [p.x, p.y]).collect();
    let mut trial = Trial::idle(1);
    trial
        .set_path(&shape.name, &pts, shape.path.length())
        .unwrap();
    trial.trial_id = 1;
    trial.phase = Phase::Running as u32;
    trial.set_assistance(Assistance::ErrorReduction);
    (trial.law, trial.law_params) =
        ar3n_core::AssistLaw::error_reduction(&Config::default().assist).to_wire();
    trial_pub.send_copy(trial).unwrap();

    let mut forced = 0u64;
    let mut cycle = |servo: &mut Servo, seq: u64, counter: Option<&Counter>| {
        // Around the circle, alternately inside and outside ER's zone: the law switches.
        let a = seq as f64 * 1e-3;
        let r = 5.0
            + if (seq / 50).is_multiple_of(2) {
                0.5
            } else {
                0.1
            };
        let mut s = DeviceState::zeroed();
        s.seq = seq;
        s.t_ns = monotonic_ns();
        s.position = [r * a.cos(), r * a.sin()];
        s.trial_id = 1;
        s.trial_start_seq = 1;
        s.status = DeviceStatus::ENABLED.bits();
        state_pub.send_copy(s).unwrap();
        notifier.notify().unwrap();
        if seq.is_multiple_of(20) {
            // The task's sign of life, as at 50 Hz.
            hist_pub
                .send_copy(ErrorHistory {
                    seq,
                    t_ns: monotonic_ns(),
                    trial_id: 1,
                    block: seq / 20,
                    errors: [0.0; 25],
                    policy_trial: 1,
                    reward: 0.0,
                    layer_seed: 0,
                })
                .unwrap();
        }
        let outcome = match counter {
            Some(c) => c.run(|| servo.cycle()),
            None => servo.cycle(),
        };
        assert_eq!(outcome, Cycle::Answered);
        while let Ok(Some(c)) = cmd_sub.receive() {
            if c.mode() == Some(CommandMode::Force) && c.force != [0.0, 0.0] {
                forced += 1;
            }
        }
        std::thread::sleep(std::time::Duration::from_micros(900));
    };
    // Warm-up: connections, first trial, first status report.
    for seq in 1..=1200 {
        cycle(&mut servo, seq, None);
    }
    let status_before = servo.status_reports();
    // Steady state: over two seconds, so status reports fall inside the window.
    let cycles = 2200;
    let counter = Counter::start();
    for seq in 1201..=1200 + cycles {
        cycle(&mut servo, seq, Some(&counter));
    }
    let a = counter.finish();
    let status = servo.status_reports() - status_before;
    assert!(
        forced > 500,
        "the servo must have been assisting (forced {forced})"
    );
    assert!(status >= 1, "a status report must fall inside the window");
    assert_eq!(
        a.except(SAMPLE_STATE_BYTES),
        0,
        "allocations other than iceoryx2's per-sample state: {a:?}"
    );
    // One command and one telemetry sample per cycle; the status thread sends the reports.
    assert_eq!(
        a.of(SAMPLE_STATE_BYTES),
        2 * cycles,
        "allocations in {cycles} steady-state cycles"
    );
    assert_eq!(servo.core().fault(), None);
    drop(servo);
    drop((state_pub, notifier, trial_pub, hist_pub, cmd_sub, node));
    inst.remove_resources();
}
