//! The realtime system end to end: real daemon binaries over real iceoryx2, each test on
//! its own isolated instance so they run in parallel.

use ar3n_core::{Config, Shape};
use ar3n_msg::{
    Assistance, DeviceState, DeviceStatus, ErrorHistory, Fault, Phase, ServoFlags, ServoTelemetry,
    Trial, monotonic_ns, newest, services,
};
use ar3n_system_tests::{System, bin, is_stall_fault, wait_for};
use serde_json::Value;
use std::process::Command;

#[test]
fn up_runs_a_session_that_matches_the_offline_simulator() {
    // Whole, uninterrupted trials: no other test's daemons on the same cores.
    let _alone = ar3n_system_tests::machine_alone();
    let sys = System::new("up");
    let (out, lines) = sys.up_whole(
        "seed = 4\n\
         [[trial]]\nname = \"baseline\"\nshapes = \"wave\"\nassistance = \"none\"\n\
         [[trial]]\nname = \"er\"\nshapes = \"wave\"\nassistance = \"er\"\n\
         [[trial]]\nname = \"constant\"\nshapes = \"wave\"\nassistance = \"const:0.5\"\n",
        &[],
        8,
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "ar3n up failed:\n{stderr}\n{stdout}");
    assert!(
        stdout.contains("Trial summaries") && stdout.contains("state-to-command"),
        "{stdout}"
    );

    ar3n_system_tests::assert_matches_offline(&lines, "wave", &["none", "er", "const:0.5"], 4);
    // The servo reported its rate, overruns and latencies.
    let servo: Value = serde_json::from_str(
        &std::fs::read_to_string(sys.instance.run_dir().join("servo-stats.json")).unwrap(),
    )
    .unwrap();
    assert!(servo["cycles"].as_u64().unwrap() > 5_000);
    // Reported, and no faster than the device: how close to 1 kHz it stays is the bench's
    // measure (`ar3n bench`), not this test's — a host stall of this VM took one CI run's
    // last session to 765 Hz.
    let rate = servo["rate_hz"].as_f64().unwrap();
    assert!(rate > 0.0 && rate <= 1100.0, "servo rate {rate} Hz");
    assert!(servo["overruns"].is_u64());
    assert!(servo["latency"]["count"].as_u64().unwrap() > 5_000);
}

/// Emken's rule through the real daemons: each trial runs at the κ the rule makes of the
/// session's earlier trials, as the task recorded them (the task's fold, the servo's law).
#[test]
fn an_emken_session_adapts_its_gain_from_one_trial_to_the_next() {
    let sys = System::new("emken");
    let lines = session_ok(
        &sys,
        "seed = 5\n[[trial]]\nname = \"emken\"\nshapes = \"wave\"\nrepetitions = 4\n\
         assistance = \"emken\"\n",
    );
    assert_eq!(lines.len(), 4, "{lines:?}");
    assert!(
        lines.iter().all(|l| l["assistance"] == "emken"),
        "{lines:?}"
    );
    let rule = ar3n_core::EmkenParams::default();
    let kappas = assert_folded_kappas(&lines, rule.initial_kappa, |k, m| {
        rule.next(k, m["mean_error_cm"].as_f64().unwrap())
    });
    assert!(
        kappas.windows(2).any(|w| w[0] != w[1]),
        "κ never changed: {kappas:?}"
    );
}

/// `ar3n up` over `session` succeeded; its summaries.
fn session_ok(sys: &System, session: &str) -> Vec<serde_json::Value> {
    let out = sys.up(session, &[]).output().expect("ar3n up starts");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "ar3n up failed:\n{stderr}");
    sys.summaries()
}

/// Each trial ran at the κ its rule folds from the earlier whole trials (`next` of the last
/// κ and a trial's metrics), from `first`; the κs checked. A trial a host stall hit
/// (zero-force ticks) applied less than its κ on average, so it is not checked; it still
/// counts for the next κ if it was not interrupted. At least two must be checked.
fn assert_folded_kappas(
    lines: &[serde_json::Value],
    first: f64,
    next: impl Fn(f64, &serde_json::Value) -> f64,
) -> Vec<f64> {
    let mut kappa = first;
    let mut kappas = Vec::new();
    for line in lines {
        let m = &line["metrics"];
        if line["unsafe_ticks"] == 0 {
            let applied = m["mean_kappa"].as_f64().unwrap();
            assert!(
                (applied - kappa).abs() < 1e-9,
                "{line}: κ {applied}, the rule's {kappa}"
            );
            kappas.push(applied);
        }
        if line["interrupted"] == false {
            kappa = next(kappa, m);
        }
    }
    assert!(
        kappas.len() >= 2,
        "only {} trials ran without a stall: {lines:?}",
        kappas.len()
    );
    kappas
}

#[test]
fn named_bands_a_tunnel_and_a_fading_schedule_run_live_as_named() {
    let sys = System::new("baselines");
    let lines = session_ok(
        &sys,
        "seed = 6\n\
         [[trial]]\nshapes = \"wave\"\nassistance = \"er:0.7\"\n\
         [[trial]]\nshapes = \"wave\"\nassistance = \"tunnel:0.5\"\n\
         [[trial]]\nshapes = \"wave\"\nrepetitions = 3\nassistance = \"fade:0.5:0.5\"\n",
    );
    let names: Vec<&str> = lines
        .iter()
        .map(|l| l["assistance"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "er:0.7",
            "tunnel:0.5",
            "fade:0.5:0.5",
            "fade:0.5:0.5",
            "fade:0.5:0.5"
        ]
    );
    assert_folded_kappas(&lines[2..], 0.5, |k, _| k * 0.5);
}

#[test]
fn a_bad_session_is_refused_before_anything_starts() {
    let sys = System::new("badsession");
    let session = sys.dir.path().join("bad.toml");
    std::fs::write(
        &session,
        "[[trial]]\nname = \"warm-up\"\nshapes = \"hexagon\"\nassistance = \"er\"\n",
    )
    .unwrap();
    let out = Command::new(bin("ar3n"))
        .args([
            "up",
            "--headless",
            "--web-listen",
            "127.0.0.1:0",
            "--instance",
            sys.instance.name(),
            "--session",
        ])
        .arg(&session)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("bad.toml") && stderr.contains("warm-up") && stderr.contains("hexagon"),
        "{stderr}"
    );
    assert!(!sys.instance.run_dir().join("device-stats.json").exists());
}

/// Watches the instance's topics from the test.
struct Probe {
    _node: ar3n_msg::iceoryx2::node::Node<ar3n_msg::Svc>,
    state: ar3n_msg::Sub<DeviceState>,
    tel: ar3n_msg::Sub<ServoTelemetry>,
}

impl Probe {
    fn new(sys: &System) -> Probe {
        let node = ar3n_msg::node(&sys.instance, "probe").unwrap();
        let state = services::DEVICE_STATE.subscriber(&node).unwrap();
        let tel = services::TELEMETRY.subscriber(&node).unwrap();
        Probe {
            _node: node,
            state,
            tel,
        }
    }
    fn states(&self) -> Vec<DeviceState> {
        let mut v = Vec::new();
        while let Ok(Some(s)) = self.state.receive() {
            v.push(*s.payload());
        }
        v
    }
    /// Every device state for `ms` milliseconds (the subscriber's buffer is small: drain often).
    fn collect_states(&self, ms: u64) -> Vec<DeviceState> {
        let end = monotonic_ns() + ms * 1_000_000;
        let mut v = Vec::new();
        while monotonic_ns() < end {
            v.extend(self.states());
            std::thread::sleep(std::time::Duration::from_micros(500));
        }
        v
    }
}

/// Waits until daemon `name` has logged `what`: daemons log off their realtime threads, a
/// moment (or a host stall) after the event.
fn logged(sys: &System, name: &str, what: &str) {
    let every = std::time::Duration::from_millis(100);
    let found = ar3n_system_tests::poll(10.0, every, || sys.log(name).contains(what).then_some(()));
    assert!(
        found.is_some(),
        "{name} did not log `{what}` in 10 s:\n{}",
        sys.log(name)
    );
}

fn force(f: [f64; 2]) -> f64 {
    (f[0] * f[0] + f[1] * f[1]).sqrt()
}

/// A running system tracing a long shape with full constant assistance.
fn assisted_system(tag: &str, device_args: &[&str]) -> (System, Probe) {
    let mut sys = System::new(tag);
    let session = sys.dir.path().join("session.toml");
    std::fs::write(
        &session,
        // Several repetitions: a fault interrupts one trial and the next starts when healthy;
        // each kill the servo test retries, and each trial a host stall cuts, takes one.
        "[[trial]]\nshapes = \"lissajous\"\nrepetitions = 10\nassistance = \"const:1\"\n",
    )
    .unwrap();
    let session = session.display().to_string();
    sys.start("device", "ar3n-device-sim", device_args);
    sys.start("servo", "ar3n-servo", &[]);
    sys.start("task", "ar3n-task", &["--session", &session]);
    let probe = Probe::new(&sys);
    wait_for_assistance(&probe, 20.0, "assistance to flow");
    (sys, probe)
}

/// Waits until the device applies an assistive force.
fn wait_for_assistance(probe: &Probe, secs: f64, what: &str) {
    wait_for(secs, what, || {
        probe
            .states()
            .iter()
            .any(|s| force(s.force) > 0.05)
            .then_some(())
    });
}

/// Kills the servo and collects the device's states for 300 ms after, from the first one
/// after the last state seen before the kill; `None` if any state up to the first expired
/// one was lost: the probe's subscriber holds 8 ms of states and this test thread is not
/// realtime (on two cores with the daemons at FIFO priority it can stall longer), and with
/// states missing the time of the last command cannot be read. The run starts before the
/// kill because the thread can also stall between the signal and reading the clock: CI
/// stalled past the 5 ms expiry there, every state it kept had an expired command (time 0),
/// and it read "zeroed 10194 s after the last command".
fn kill_servo_and_watch(sys: &mut System, probe: &Probe) -> Option<Vec<DeviceState>> {
    let last_seen = wait_for(2.0, "a device state", || {
        probe.states().last().map(|s| s.seq)
    });
    let all = {
        let _fifo = AboveTheDaemons::raise();
        sys.signal("servo", libc::SIGKILL);
        probe.collect_states(300)
    };
    let start = all.iter().position(|s| s.seq == last_seen + 1)?;
    let run = &all[start..];
    let expired = run
        .iter()
        .position(|s| s.status().contains(DeviceStatus::COMMAND_EXPIRED))?;
    // Every cycle up to the expiry, each within 2 ms of the one before: a host stall of the
    // device loop itself (CI saw 45 ms) would time the host, not the expiry.
    let whole = run[..=expired]
        .windows(2)
        .all(|w| w[1].seq == w[0].seq + 1 && w[1].t_ns - w[0].t_ns <= 2_000_000);
    whole.then(|| run.to_vec())
}

/// Runs the calling test thread at SCHED_FIFO 81, above the daemons' 80, until dropped: with
/// every test's device and servo at FIFO 80 on two cores, a normal-priority watcher can
/// starve for longer than its subscriber's 8 ms of states. It sleeps 0.5 ms between drains,
/// so it takes little from the loops it preempts. Where FIFO is refused it stays normal
/// (`make_realtime` says so) and the retries cover the losses.
struct AboveTheDaemons;

impl AboveTheDaemons {
    fn raise() -> AboveTheDaemons {
        let want = ar3n_rt::RtRequest {
            fifo_priority: 81,
            cpu: None,
            lock_memory: false,
        };
        ar3n_rt::make_realtime("kill watcher", &want);
        AboveTheDaemons
    }
}

impl Drop for AboveTheDaemons {
    fn drop(&mut self) {
        let normal = libc::sched_param { sched_priority: 0 };
        // SAFETY: pthread_self is always valid; the parameter outlives the call.
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &normal) };
    }
}

#[test]
fn killing_the_servo_zeroes_the_device_within_the_command_expiry_and_a_new_servo_reconnects() {
    let (mut sys, probe) = assisted_system("killservo", &[]);
    let expiry_ns = 5_000_000; // servo.command_expiry_ms, default
    let mut watched = None;
    for attempt in 1..=3 {
        watched = kill_servo_and_watch(&mut sys, &probe);
        if watched.is_some() {
            break;
        }
        eprintln!(
            "attempt {attempt}: device states lost or late around the kill (a host stall); again"
        );
        sys.start("servo", "ar3n-servo", &[]);
        wait_for_assistance(&probe, 10.0, "assistance from the restarted servo");
    }
    let after = watched.expect("three kills each lost device states: the host stalled throughout");
    assert!(
        after.len() > 100,
        "the device kept running: {} states",
        after.len()
    );
    // The device never applied a command older than its expiry...
    for s in &after {
        if force(s.force) > 0.0 {
            assert!(
                s.t_ns - s.command_t_ns <= expiry_ns,
                "force from a command {} ns old",
                s.t_ns - s.command_t_ns
            );
        }
    }
    // ...and within the expiry of the servo's last command, the force is zero for good.
    let last_cmd = after.iter().map(|s| s.command_t_ns).max().unwrap();
    let zeroed: Vec<_> = after
        .iter()
        .filter(|s| s.t_ns > last_cmd + expiry_ns)
        .collect();
    assert!(!zeroed.is_empty());
    assert!(
        zeroed
            .iter()
            .all(|s| s.force == [0.0, 0.0] && s.status().contains(DeviceStatus::COMMAND_EXPIRED))
    );
    let first_zero = after
        .iter()
        .find(|s| s.t_ns > last_cmd && s.force == [0.0, 0.0])
        .unwrap();
    assert!(
        first_zero.t_ns <= last_cmd + expiry_ns + 2_000_000,
        "zeroed {} ns after the last command",
        first_zero.t_ns - last_cmd
    );

    // A restarted servo takes its ports back and the device applies its commands again.
    sys.start("servo", "ar3n-servo", &[]);
    wait_for(10.0, "commands from the restarted servo", || {
        probe
            .states()
            .iter()
            .any(|s| force(s.force) > 0.05 && !s.status().contains(DeviceStatus::COMMAND_EXPIRED))
            .then_some(())
    });
    assert!(sys.alive("device") && sys.alive("task"));
    // The trial the servo died in is marked interrupted, not merged with the next.
    // (The task says so when its 50 Hz loop next sees the gap: waited for, not read once.)
    logged(&sys, "task", "trial 1 interrupted");
    logged(&sys, "task", "no telemetry from the servo");
}

#[test]
fn killing_the_task_leaves_the_servo_in_a_safe_state_and_a_new_task_takes_over() {
    let (mut sys, probe) = assisted_system("killtask", &[]);
    sys.signal("task", libc::SIGKILL);
    // Within the task timeout (200 ms) and a margin, the servo stops assisting.
    let t = wait_for(2.0, "the servo to notice the task is gone", || {
        newest(&probe.tel).filter(|t| t.flags().contains(ServoFlags::STALE_TASK))
    });
    assert_eq!(t.force, [0.0, 0.0]);
    // No fault of its own (a host stall's may be latched).
    assert!(
        t.fault().is_ok_and(|f| f.is_none_or(is_stall_fault)),
        "{t:?}"
    );
    std::thread::sleep(std::time::Duration::from_millis(500));
    let t = newest(&probe.tel).unwrap();
    assert_eq!(
        t.force,
        [0.0, 0.0],
        "the servo must hold zero force without a task"
    );
    assert!(sys.alive("servo") && sys.alive("device"));
    // A new task starts its session again; assistance resumes.
    let session = sys.dir.path().join("session.toml").display().to_string();
    sys.start("task", "ar3n-task", &["--session", &session]);
    wait_for(20.0, "assistance under the new task", || {
        newest(&probe.tel)
            .filter(|t| !t.flags().contains(ServoFlags::STALE_TASK) && force(t.force) > 0.05)
    });
}

#[test]
fn a_non_finite_device_state_faults_the_servo_to_zero_force_and_it_recovers() {
    let (mut sys, probe) = assisted_system("nanstate", &["--fault", "nan-state@3"]);
    let t = wait_for(10.0, "the servo's fault", || {
        newest(&probe.tel).filter(|t| t.fault == Fault::NonFiniteState as u32)
    });
    assert_eq!(t.force, [0.0, 0.0]);
    assert!(t.flags().contains(ServoFlags::FAULT));
    wait_for(5.0, "the fault to clear and assistance to resume", || {
        newest(&probe.tel).filter(|t| t.fault == 0 && force(t.force) > 0.05)
    });
    assert!(sys.alive("servo") && sys.alive("device") && sys.alive("task"));
    // Logged off the realtime thread, so perhaps a moment after the fault.
    logged(&sys, "servo", "non-finite");
    let st = sys.stop_all();
    assert!(st.iter().all(|(_, s)| s.success()), "{st:?}");
}

/// Plays the task towards a device and servo started without one: publishes trials and the
/// error histories that keep a trial alive for the servo.
struct Injector {
    _node: ar3n_msg::iceoryx2::node::Node<ar3n_msg::Svc>,
    trial: ar3n_msg::Pub<Trial>,
    hist: ar3n_msg::Pub<ErrorHistory>,
    hist_seq: std::cell::Cell<u64>,
}

impl Injector {
    /// Starts device and servo on `sys` and waits until the servo answers device states.
    fn start(sys: &mut System) -> (Injector, Probe) {
        sys.start("device", "ar3n-device-sim", &[]);
        sys.start("servo", "ar3n-servo", &[]);
        let probe = Probe::new(sys);
        let node = ar3n_msg::node(&sys.instance, "injector").unwrap();
        let trial = services::TRIAL.publisher(&node).unwrap();
        let hist = services::ERROR_HISTORY.publisher(&node).unwrap();
        wait_for(10.0, "the servo to answer", || {
            newest(&probe.tel).filter(|t| !t.flags().contains(ServoFlags::STALE_DEVICE))
        });
        (
            Injector {
                _node: node,
                trial,
                hist,
                hist_seq: std::cell::Cell::new(0),
            },
            probe,
        )
    }

    /// A running trial on the circle with a constant gain.
    fn constant_trial(id: u64, kappa: f64) -> Trial {
        let shape = Shape::builtin("circle", &Config::default()).unwrap();
        let mut t = Trial::idle(id);
        let pts: Vec<[f64; 2]> = shape.path.points().iter().map(|p| [p.x, p.y]).collect();
        t.set_path(&shape.name, &pts, shape.path.length()).unwrap();
        t.trial_id = id;
        t.phase = Phase::Running as u32;
        let a = Assistance::Constant(kappa);
        t.set_assistance(a);
        // The law the task would send for it, from the same configuration.
        (t.law, t.law_params) =
            ar3n_core::AssistLaw::for_assistance(a, &Config::default().assist).to_wire();
        t
    }

    fn publish(&self, t: Trial) {
        self.trial.send_copy(t).unwrap();
    }

    /// One error history, as the task sends every 20 ms.
    fn history(&self) {
        let seq = self.hist_seq.get() + 1;
        self.hist_seq.set(seq);
        self.hist
            .send_copy(ErrorHistory {
                seq,
                t_ns: monotonic_ns(),
                trial_id: 1,
                block: seq,
                errors: [0.0; 25],
                policy_trial: 1,
                reward: 0.0,
                layer_seed: 0,
            })
            .unwrap();
    }

    /// `n` histories at 50 Hz.
    fn keep_alive(&self, n: u64) {
        for _ in 0..n {
            self.history();
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }
}

#[test]
fn a_trial_whose_path_has_nan_is_refused_by_servo_and_device() {
    let mut sys = System::new("nanpath");
    let (inj, probe) = Injector::start(&mut sys);
    let mut t = Injector::constant_trial(1, 1.0);
    t.samples[10] = [f64::NAN, 0.0];
    inj.publish(t);
    inj.keep_alive(25);
    // The device refuses the path: no patient, no trial in its state; the servo faults
    // and applies no force.
    let states = probe.collect_states(50);
    assert!(
        states
            .iter()
            .all(|s| s.trial_id == 0 && s.force == [0.0, 0.0])
    );
    // The refusals are logged off the realtime threads: waited for.
    logged(&sys, "device", "not usable");
    let tel = wait_for(10.0, "the servo's fault", || {
        newest(&probe.tel).filter(|t| t.fault == Fault::BadTrial as u32)
    });
    assert_eq!(tel.force, [0.0, 0.0]);
    logged(&sys, "servo", "not usable");

    // A good trial afterwards runs normally. Read over a second, not from one sample: a host
    // stall can make the servo hold zero force for a stale device state for a moment (CI:
    // the newest sample was such a cycle, 7 states missed), which is its safe behaviour.
    inj.publish(Injector::constant_trial(2, 1.0));
    inj.keep_alive(25);
    let mut assisted = None;
    for _ in 0..50 {
        inj.keep_alive(1);
        let t = newest(&probe.tel).unwrap();
        assert!(t.trial_id == 2 || t.trial_id == 1, "{t:?}");
        if t.trial_id == 2 && force(t.force) > 0.0 && t.fault == 0 {
            assisted = Some(t);
            break;
        }
    }
    assert!(
        assisted.is_some(),
        "no assistance in the good trial within a second"
    );
    assert!(sys.alive("servo") && sys.alive("device"));
}

#[test]
fn the_servo_faults_on_a_trial_with_an_out_of_range_gain() {
    // An out-of-range constant gain makes the trial unusable for the servo alone.
    let mut sys = System::new("badgain");
    let (inj, probe) = Injector::start(&mut sys);
    inj.publish(Injector::constant_trial(1, 7.0));
    let tel = wait_for(5.0, "the servo's fault", || {
        inj.history();
        newest(&probe.tel).filter(|t| t.fault == Fault::BadTrial as u32)
    });
    assert_eq!(tel.force, [0.0, 0.0]);
    assert!(sys.alive("servo") && sys.alive("device"));
}

/// The pid of `binary` running on `instance` (from /proc), if any.
fn daemon_pid(binary: &str, instance: &str) -> Option<i32> {
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: i32 = e.file_name().to_str()?.parse().ok()?;
        let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
        let args: Vec<&[u8]> = cmd.split(|b| *b == 0).collect();
        let exe = std::path::Path::new(std::str::from_utf8(args.first()?).ok()?);
        let ours = exe.file_name()? == binary
            && args
                .windows(2)
                .any(|w| w[0] == b"--instance" && w[1] == instance.as_bytes());
        ours.then_some(pid)
    })
}

#[test]
fn up_restarts_a_killed_servo_marks_the_trial_interrupted_and_finishes_the_session() {
    let sys = System::new("upkill");
    let mut child = ar3n_system_tests::Drained::spawn(&mut sys.up(
        "[[trial]]\nshapes = \"triangle\"\nrepetitions = 3\nassistance = \"er\"\n",
        &["--no-policy"],
    ));
    // Into the first trial, once the task has begun it (a fixed wait from the servo's start
    // would kill before it on a slow start).
    child.wait_printed(30.0, "trial 1: `");
    let servo = wait_for(20.0, "the servo to run", || {
        daemon_pid("ar3n-servo", sys.instance.name())
    });
    std::thread::sleep(std::time::Duration::from_millis(500));
    // SAFETY: killing the servo process of this test's own instance.
    unsafe { libc::kill(servo, libc::SIGKILL) };
    let restarted = wait_for(10.0, "a new servo", || {
        daemon_pid("ar3n-servo", sys.instance.name()).filter(|p| *p != servo)
    });
    assert_ne!(restarted, servo);
    let out = child.wait();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "ar3n up failed:\n{stderr}\n{stdout}");
    assert!(stdout.contains("Restarts: servo 1"), "{stdout}");
    assert!(
        stderr.contains("servo died; restarting in 100 ms"),
        "{stderr}"
    );
    let lines = sys.summaries();
    assert_eq!(lines.len(), 3, "{lines:?}");
    assert_eq!(lines[0]["interrupted"], true, "{}", lines[0]);
    let why = ar3n_system_tests::interruption(&lines[0]).unwrap();
    assert!(
        matches!(
            why,
            ar3n_system_tests::Interruption::TelemetryGap { .. }
                | ar3n_system_tests::Interruption::ServoFault { .. }
        ),
        "{why:?}"
    );
    // The next trials ran whole on the restarted servo.
    assert!(lines[1..].iter().any(|l| l["metrics"]["completed"] == true));
}
