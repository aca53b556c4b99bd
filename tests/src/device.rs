//! What the hardware drivers' system tests share (tests/tests/touch.rs, dhd.rs): a servo
//! played by the test, the device's states read until a condition holds, and
//! `ar3n device check` run with the fake library's environment.

use crate::{System, bin, wait_for};
use ar3n_msg::{CommandMode, DeviceCommand, DeviceState, Phase, Trial, monotonic_ns, services};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Plays the servo: a fresh force command every millisecond until dropped.
pub struct Commands {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Commands {
    pub fn start(sys: &System, force: [f64; 2]) -> Commands {
        let stop = Arc::new(AtomicBool::new(false));
        let instance = sys.instance.clone();
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let node = ar3n_msg::node(&instance, "test-servo").unwrap();
            let publisher = services::DEVICE_COMMAND.publisher(&node).unwrap();
            let mut seq = 0;
            while !flag.load(Ordering::Relaxed) {
                seq += 1;
                let _ = publisher.send_copy(DeviceCommand {
                    seq,
                    t_ns: monotonic_ns(),
                    state_seq: 0,
                    force,
                    // The device's longest (device.max_command_expiry_ms): a late test
                    // thread on a loaded machine does not expire the command.
                    expiry_ns: 10_000_000,
                    mode: CommandMode::Force as u32,
                    _reserved: 0,
                });
                std::thread::sleep(Duration::from_millis(1));
            }
        });
        Commands {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Commands {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Every device state published until `until` holds of them; fails, saying what came, if
/// it does not within `secs` (the device's start included). It used to return what had come
/// by then: CI once read a free pen, which drifts 6 cm/s, at 0.54 cm after "2 s" of states —
/// about 90 ms of them, which only that timeout explains.
pub fn states_until(
    sys: &System,
    secs: f64,
    what: &str,
    mut until: impl FnMut(&[DeviceState]) -> bool,
) -> Vec<DeviceState> {
    let node = ar3n_msg::node(&sys.instance, "probe").unwrap();
    let sub = services::DEVICE_STATE.subscriber(&node).unwrap();
    let end = monotonic_ns() + (secs * 1e9) as u64;
    let span_ms = |v: &[DeviceState]| match (v.first(), v.last()) {
        (Some(a), Some(b)) => (b.t_ns - a.t_ns) as f64 * 1e-6,
        _ => 0.0,
    };
    let mut v = Vec::new();
    while !until(&v) {
        assert!(
            monotonic_ns() < end,
            "timed out after {secs} s waiting for {what}: {} states over {:.0} ms",
            v.len(),
            span_ms(&v)
        );
        while let Ok(Some(s)) = sub.receive() {
            v.push(*s.payload());
        }
        std::thread::sleep(Duration::from_micros(300));
    }
    v
}

pub fn norm(f: [f64; 2]) -> f64 {
    (f[0] * f[0] + f[1] * f[1]).sqrt()
}

/// `ar3n device check --device DEVICE --seconds 1` with `env` and without `library_env`
/// unless `env` sets it: (success, stdout, stderr).
pub fn check(device: &str, library_env: &str, env: &[(&str, &str)]) -> (bool, String, String) {
    let mut cmd = Command::new(bin("ar3n"));
    cmd.args(["device", "check", "--device", device, "--seconds", "1"])
        .env_remove(library_env);
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Waits (bounded, `secs`) until the system's device process has exited.
pub fn wait_exit(sys: &mut System, secs: f64) {
    wait_for(secs, "the driver to exit", || {
        (!sys.alive("device")).then_some(())
    });
}

/// A running trial `id` on the built-in `shape` (patient seed `id`), as the task sends it.
pub fn running_trial(cfg: &ar3n_config::SystemConfig, id: u64, shape: &str) -> Trial {
    let shape = ar3n_core::Shape::builtin(shape, &cfg.model()).unwrap();
    let pts: Vec<[f64; 2]> = shape.path.points().iter().map(|p| [p.x, p.y]).collect();
    let mut t = Trial::idle(id);
    t.set_path(&shape.name, &pts, shape.path.length()).unwrap();
    t.trial_id = id;
    t.patient_seed = id;
    t.phase = Phase::Running as u32;
    t
}

/// Plays the task and the servo for a driver's allocation test: a running trial on the
/// circle, then one on the lissajous at step 2500; a command most milliseconds, every
/// tenth far over the force limit, none in steps 1500–1529 (so that commands expire).
pub struct FakeServo {
    trial: ar3n_msg::Pub<Trial>,
    commands: ar3n_msg::Pub<DeviceCommand>,
    states: ar3n_msg::Sub<DeviceState>,
    second: Trial,
    _node: ar3n_msg::iceoryx2::prelude::Node<ar3n_msg::Svc>,
}

impl FakeServo {
    pub fn start(inst: &ar3n_msg::Instance, cfg: &ar3n_config::SystemConfig) -> FakeServo {
        let node = ar3n_msg::node(inst, "fake-servo").unwrap();
        let trial = services::TRIAL.publisher(&node).unwrap();
        let commands = services::DEVICE_COMMAND.publisher(&node).unwrap();
        let states = services::DEVICE_STATE.subscriber(&node).unwrap();
        trial.send_copy(running_trial(cfg, 1, "circle")).unwrap();
        FakeServo {
            trial,
            commands,
            states,
            second: running_trial(cfg, 2, "lissajous"),
            _node: node,
        }
    }

    /// Step `i`'s messages.
    pub fn send(&self, i: u64) {
        if !(1500..1530).contains(&i) {
            let force = if i.is_multiple_of(10) {
                [9.0, 0.0]
            } else {
                [0.5, -0.2]
            };
            let _ = self.commands.send_copy(DeviceCommand {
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
            self.trial.send_copy(self.second).unwrap();
        }
    }

    /// Reads the states published (the device's publisher never waits on a full queue).
    pub fn drain(&self) {
        while let Ok(Some(_)) = self.states.receive() {}
    }
}
