use super::*;
use ar3n_config::SystemConfig;
use ar3n_core::Config;
use ar3n_msg::{
    Assistance, CommandMode, DeviceCommand, DeviceState, DeviceStatus, Fault, Phase, PolicyGain,
    ServoFlags, ServoTelemetry, Trial,
};

/// One step's command and telemetry.
fn step(s: &mut ServoCore, st: &DeviceState, now: u64) -> (DeviceCommand, ServoTelemetry) {
    let o = s.step(st, now);
    (o.command, o.telemetry)
}

pub(crate) fn state(seq: u64, x: [f64; 2], trial_id: u64) -> DeviceState {
    DeviceState {
        seq,
        t_ns: seq * 1_000_000,
        position: x,
        velocity: [0.0; 2],
        force: [0.0; 2],
        trial_id,
        trial_start_seq: 1,
        command_seq: 0,
        command_t_ns: 0,
        depth_cm: 0.0,
        status: DeviceStatus::ENABLED.bits(),
        buttons: 0,
    }
}

fn trial(a: Assistance) -> Trial {
    let cfg = Config::default();
    let shape = ar3n_core::Shape::builtin("circle", &cfg).unwrap();
    let pts: Vec<[f64; 2]> = shape.path.points().iter().map(|p| [p.x, p.y]).collect();
    let mut t = Trial::idle(1);
    t.set_path(&shape.name, &pts, shape.path.length()).unwrap();
    t.trial_id = 7;
    t.phase = Phase::Running as u32;
    t.set_assistance(a);
    (t.law, t.law_params) = ar3n_core::AssistLaw::for_assistance(a, &cfg.assist).to_wire();
    t
}

fn servo() -> ServoCore {
    // A task that never goes stale, unless a test says otherwise.
    let mut cfg = SystemConfig::default();
    cfg.servo.task_stale_ms = 1e9;
    ServoCore::new(&cfg)
}

#[test]
fn a_silent_task_ends_the_assistance() {
    let mut s = ServoCore::new(&SystemConfig::default());
    s.on_trial(&trial(Assistance::Constant(1.0)), 0);
    let (cmd, _) = step(&mut s, &state(1, [5.4, 0.0], 7), 100_000_000);
    assert_ne!(cmd.force, [0.0, 0.0]);
    s.on_task_alive(150_000_000);
    let (cmd, _) = step(&mut s, &state(2, [5.4, 0.0], 7), 340_000_000);
    assert_ne!(cmd.force, [0.0, 0.0]);
    // 200 ms without a history: the task is gone.
    let (cmd, tel) = step(&mut s, &state(3, [5.4, 0.0], 7), 350_000_001);
    assert_eq!(cmd.force, [0.0, 0.0]);
    assert!(
        tel.flags().contains(ServoFlags::STALE_TASK) && tel.flags().contains(ServoFlags::NO_TRIAL)
    );
    assert_eq!(tel.fault().unwrap(), None);
}

#[test]
fn constant_gain_pulls_toward_the_path() {
    let mut s = servo();
    s.on_trial(&trial(Assistance::Constant(0.5)), 0);
    // Circle of radius 5 starting at (5, 0): 0.4 cm outside.
    let (cmd, tel) = step(&mut s, &state(1, [5.4, 0.0], 7), 1_000_000);
    assert_eq!(cmd.mode, CommandMode::Force as u32);
    assert!((tel.error_cm - 0.4).abs() < 1e-3);
    assert!((cmd.force[0] + 0.6).abs() < 1e-3, "{:?}", cmd.force);
    assert_eq!(tel.flags() & ServoFlags::FAULT, ServoFlags::empty());
}

/// Every mode through the trial message gives, cycle for cycle, the force the core's
/// assistant computes for the same state and κ (the offline environment's force stage):
/// the one law, not a second mapping in the servo.
#[test]
fn the_servo_and_the_core_give_the_same_force_for_every_law() {
    let sys = SystemConfig::default();
    let model = sys.model();
    let shape = ar3n_core::Shape::builtin("circle", &model).unwrap();
    for (a, kappa) in [
        (Assistance::None, 0.0),
        (Assistance::ErrorReduction, 0.0),
        (Assistance::Constant(0.5), 0.5),
        (Assistance::Emken, 0.42),
        (Assistance::ErrorReductionZone(0.7), 0.0),
        (Assistance::Tunnel(0.5), 0.0),
        (
            Assistance::Fade {
                start: 0.5,
                ratio: 0.8,
            },
            0.32,
        ),
    ] {
        let mut s = servo();
        let mut t = trial(a);
        t.kappa = kappa;
        s.on_trial(&t, 0);
        let law = ar3n_core::AssistLaw::for_assistance(a, &model.assist);
        let limit = sys.servo.force_limit_n.min(sys.device.force_limit_n);
        let mut core =
            ar3n_core::Assistant::new(law, &model.assist, model.env.physics_hz as f64, limit);
        let mut tracker = ar3n_core::Tracker::new(&model.tracking);
        let mut forced = 0;
        for seq in 1..=400u64 {
            // Along the circle, in and out of ER's zone and past the force limit.
            let angle = seq as f64 * 2e-3;
            let r = 5.0 + 0.8 * (seq as f64 * 0.05).sin() + if seq > 300 { 2.0 } else { 0.0 };
            let x = [r * angle.cos(), r * angle.sin()];
            let (cmd, tel) = step(&mut s, &state(seq, x, 7), seq * 1_000_000);
            let p = tracker.update(&shape.path, ar3n_core::Vec2::new(x[0], x[1]));
            let want = core.command(kappa, ar3n_core::Vec2::new(x[0], x[1]), &p);
            assert_eq!(tel.kappa, kappa, "{a} cycle {seq}");
            assert!(
                (cmd.force[0] - want.force.x).abs() < 1e-12
                    && (cmd.force[1] - want.force.y).abs() < 1e-12,
                "{a} cycle {seq}: servo {:?}, core {:?}",
                cmd.force,
                want.force
            );
            forced += usize::from(cmd.force != [0.0, 0.0]);
        }
        assert_eq!(
            forced == 0,
            a == Assistance::None,
            "{a}: {forced} cycles with force"
        );
    }
    // An Emken trial whose κ is outside [0, 1] is not run.
    let mut s = servo();
    let mut t = trial(Assistance::Emken);
    t.kappa = 1.5;
    s.on_trial(&t, 0);
    let (cmd, tel) = step(&mut s, &state(1, [5.4, 0.0], 7), 1_000_000);
    assert_eq!(tel.fault().unwrap(), Some(Fault::BadTrial));
    assert_eq!(cmd.force, [0.0, 0.0]);
}

#[test]
fn nan_state_faults_to_zero_force_and_clears_after_valid_inputs() {
    let mut s = servo();
    s.on_trial(&trial(Assistance::Constant(1.0)), 0);
    let (cmd, tel) = step(&mut s, &state(1, [f64::NAN, 0.0], 7), 1_000_000);
    assert_eq!(cmd.force, [0.0, 0.0]);
    assert_eq!(cmd.mode, CommandMode::Zero as u32);
    assert_eq!(tel.fault().unwrap(), Some(Fault::NonFiniteState));
    // Valid states: still zero until fault_clear_ms (500 cycles) have passed.
    for seq in 2..=500 {
        let (cmd, _) = step(&mut s, &state(seq, [5.4, 0.0], 7), seq * 1_000_000);
        assert_eq!(cmd.force, [0.0, 0.0], "cycle {seq}");
    }
    let (cmd, tel) = step(&mut s, &state(501, [5.4, 0.0], 7), 501_000_000);
    assert_eq!(tel.fault().unwrap(), None);
    // The force comes back through the rate limit, not as a step.
    assert!(
        cmd.force[0] < 0.0 && cmd.force[0] >= -1.0 - 1e-12,
        "{:?}",
        cmd.force
    );
    assert_eq!(s.faults(), 1);
}

#[test]
fn bad_gain_and_bad_path_fault() {
    let mut s = servo();
    s.on_trial(&trial(Assistance::Policy), 0);
    s.on_gain(PolicyGain {
        seq: 1,
        t_ns: 1_000_000,
        history_seq: 1,
        history_t_ns: 0,
        kappa: f64::NAN,
        policy_id: 9,
        scale: 1.0,
    });
    let (_, tel) = step(&mut s, &state(1, [5.4, 0.0], 7), 1_000_000);
    assert_eq!(tel.fault().unwrap(), Some(Fault::NonFiniteGain));

    let mut s = servo();
    let mut t = trial(Assistance::Constant(0.5));
    t.samples[3] = [f64::NAN, 0.0];
    s.on_trial(&t, 0);
    let (cmd, tel) = step(&mut s, &state(1, [5.4, 0.0], 7), 1_000_000);
    assert_eq!(tel.fault().unwrap(), Some(Fault::BadTrial));
    assert_eq!(cmd.force, [0.0, 0.0]);
}

#[test]
fn stale_gain_ramps_kappa_to_zero() {
    let mut s = servo();
    s.on_trial(&trial(Assistance::Policy), 0);
    s.on_gain(PolicyGain {
        seq: 1,
        t_ns: 0,
        history_seq: 1,
        history_t_ns: 0,
        kappa: 0.8,
        policy_id: 9,
        scale: 1.0,
    });
    let (_, tel) = step(&mut s, &state(1, [5.4, 0.0], 7), 10_000_000);
    assert_eq!(tel.kappa, 0.8);
    assert_eq!(tel.policy_id, 9);
    // 60 ms later the gain is stale: κ falls by 2 per second, 0.002 per cycle.
    let mut k = 0.8;
    for seq in 2..=500u64 {
        let (_, tel) = step(
            &mut s,
            &state(seq, [5.4, 0.0], 7),
            60_000_001 + seq * 1_000_000,
        );
        assert!(tel.flags().contains(ServoFlags::STALE_GAIN));
        assert!(tel.kappa <= k && tel.kappa >= 0.0);
        k = tel.kappa;
    }
    assert_eq!(k, 0.0);
}

#[test]
fn consecutive_overruns_fault_and_stale_device_zeroes() {
    let mut s = servo();
    s.on_trial(&trial(Assistance::Constant(0.5)), 0);
    let mut seq = 1;
    step(&mut s, &state(seq, [5.4, 0.0], 7), 0);
    // Five cycles in a row each skip a state.
    for _ in 0..5 {
        seq += 2;
        step(&mut s, &state(seq, [5.4, 0.0], 7), seq * 1_000_000);
    }
    assert_eq!(s.fault(), Some(Fault::Overruns));
    assert_eq!(s.missed_states(), 5);
    let o = s.stale(100_000_000);
    let (cmd, tel) = (o.command, o.telemetry);
    assert_eq!(cmd.mode, CommandMode::Zero as u32);
    assert_eq!(tel.fault().unwrap(), Some(Fault::StaleDevice));
    assert!(tel.flags().contains(ServoFlags::STALE_DEVICE));
}

#[test]
fn no_trial_or_other_trial_means_no_force() {
    let mut s = servo();
    s.on_trial(&trial(Assistance::Constant(1.0)), 0);
    let (cmd, tel) = step(&mut s, &state(1, [5.4, 0.0], 8), 0);
    assert_eq!(cmd.force, [0.0, 0.0]);
    assert!(tel.flags().contains(ServoFlags::NO_TRIAL));
}

#[test]
fn fault_transitions_are_reported_once_each() {
    use crate::safety::Transition;
    let mut s = servo();
    s.on_trial(&trial(Assistance::Constant(1.0)), 0);
    let o = s.step(&state(1, [f64::NAN, 0.0], 7), 1_000_000);
    assert_eq!(
        o.transition,
        Some(Transition::Latched(Fault::NonFiniteState))
    );
    let o = s.step(&state(2, [f64::NAN, 0.0], 7), 2_000_000);
    assert_eq!(
        o.transition, None,
        "the same fault again is not a new transition"
    );
    let cleared: Vec<_> = (3..=600)
        .filter_map(|seq| {
            s.step(&state(seq, [5.4, 0.0], 7), seq * 1_000_000)
                .transition
        })
        .collect();
    assert_eq!(cleared, [Transition::Cleared]);
}

#[test]
fn a_trial_shown_before_it_runs_is_assisted_once_it_runs() {
    let mut s = servo();
    let mut ready = trial(Assistance::Constant(1.0));
    ready.phase = Phase::Ready as u32;
    s.on_trial(&ready, 0);
    let (cmd, tel) = step(&mut s, &state(1, [5.4, 0.0], 7), 1_000_000);
    assert_eq!(cmd.force, [0.0, 0.0], "not running yet: no force");
    assert!(tel.fault().unwrap().is_none());
    s.on_trial(&trial(Assistance::Constant(1.0)), 2_000_000);
    let (cmd, tel) = step(&mut s, &state(2, [5.4, 0.0], 7), 3_000_000);
    assert!(tel.fault().unwrap().is_none(), "{:?}", tel.fault());
    assert_ne!(cmd.force, [0.0, 0.0]);
}

#[test]
fn an_operator_stop_ramps_the_force_to_zero_from_its_cycle_and_holds_that_trial() {
    let mut s = servo();
    s.on_trial(&trial(Assistance::Constant(1.0)), 0);
    // 2 cm outside the circle: the force climbs to the limit within the rate limit.
    let mut last = [0.0; 2];
    for seq in 1..=10 {
        last = step(&mut s, &state(seq, [7.0, 0.0], 7), seq * 1_000_000)
            .0
            .force;
    }
    let norm = |f: [f64; 2]| f[0].hypot(f[1]);
    let full = norm(last);
    assert!(full > 2.0, "{full}");
    s.on_operator_stop();
    // From the next cycle: 1000 N/s at 1 kHz is 1 N a cycle down, as a force command, then
    // zero with the zero mode; the stop is flagged on every cycle of the stopped trial.
    let mut prev = full;
    for seq in 11..=20 {
        let (cmd, tel) = step(&mut s, &state(seq, [7.0, 0.0], 7), seq * 1_000_000);
        let n = norm(cmd.force);
        assert!(
            tel.flags()
                .contains(ServoFlags::OPERATOR_STOP | ServoFlags::NO_TRIAL)
        );
        assert!(
            (prev - n - 1.0).abs() < 1e-9 || (n == 0.0 && prev <= 1.0),
            "{prev} → {n}"
        );
        let mode = if n > 0.0 {
            CommandMode::Force
        } else {
            CommandMode::Zero
        };
        assert_eq!(cmd.mode, mode as u32, "{n}");
        prev = n;
    }
    assert_eq!(prev, 0.0);
    // The next trial is assisted again.
    let mut next = trial(Assistance::Constant(1.0));
    next.trial_id = 8;
    s.on_trial(&next, 20_000_000);
    let (cmd, tel) = step(&mut s, &state(21, [7.0, 0.0], 8), 21_000_000);
    assert!(norm(cmd.force) > 0.0);
    assert!(!tel.flags().contains(ServoFlags::OPERATOR_STOP));
}
