//! The hand on a fake device's stylus, shared by the fake vendor libraries: the core's
//! virtual patient (through the simulated device's physics) tracing the system's trials
//! in the writing plane, the pen's depth off the plane held by the hand's mass and damping,
//! and the feed that brings the system's trials into the library's process.
//!
//! Not a driver: it may lock, allocate and log as it likes.

use ar3n_config::SystemConfig;
use ar3n_device::Device;
use ar3n_device_sim::SimDevice;
use ar3n_msg::{Phase, Trial};

/// The hand's hold on the pen across the plane: mass (kg) and damping (N·s/cm).
const HAND_MASS_KG: f64 = 0.1;
const HAND_DAMPING: f64 = 0.05;

/// Where the hand has the pen after a tick, in the plane's terms (cm, cm/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pen {
    pub position: [f64; 2],
    pub velocity: [f64; 2],
    pub depth_cm: f64,
    pub depth_v: f64,
}

pub struct Hand {
    patient: SimDevice,
    trial_id: u64,
    depth_cm: f64,
    depth_v: f64,
    dt: f64,
}

impl Hand {
    pub fn new(cfg: &SystemConfig) -> Hand {
        Hand {
            patient: SimDevice::new(cfg.model()),
            trial_id: 0,
            depth_cm: 0.0,
            depth_v: 0.0,
            dt: cfg.env.physics_dt(),
        }
    }

    /// A new running trial starts the patient on its path; a trial shown before it runs
    /// brings the pen to its start (held there); anything else ends the trial.
    pub fn on_trial(&mut self, t: &Trial) {
        if t.phase() == Some(Phase::Ready) {
            if self.patient.start_trial(t).is_ok() {
                self.patient.end_trial();
                self.depth_cm = 0.0;
                self.depth_v = 0.0;
            }
            self.trial_id = 0;
        } else if t.phase() != Some(Phase::Running) {
            if self.trial_id != 0 {
                self.patient.end_trial();
            }
            self.trial_id = 0;
        } else if t.trial_id != self.trial_id && self.patient.start_trial(t).is_ok() {
            self.trial_id = t.trial_id;
        }
    }

    /// One tick under the device's force (in the plane, and along the depth axis) and the
    /// hand's own push off the plane (`drift_n`).
    pub fn step(&mut self, plane_n: [f64; 2], depth_n: f64, drift_n: f64) -> Pen {
        self.patient.write(Some(plane_n));
        let r = self.patient.read(0);
        let a = (depth_n + drift_n - HAND_DAMPING * self.depth_v) / HAND_MASS_KG;
        self.depth_v += a * 100.0 * self.dt;
        self.depth_cm += self.depth_v * self.dt;
        Pen {
            position: r.position,
            velocity: r.velocity,
            depth_cm: self.depth_cm,
            depth_v: self.depth_v,
        }
    }
}

/// The trials of the system the patient works in, read from the feed process
/// (`ar3n-fake-hd-feed`, found in `dir`: the directory of the fake library).
pub struct TrialFeed {
    newest: std::sync::Arc<std::sync::Mutex<Vec<Box<Trial>>>>,
    child: std::process::Child,
}

impl TrialFeed {
    /// The feed of `instance`'s trials; `log` is told why there is none.
    pub fn open(instance: &str, dir: &std::path::Path, log: impl Fn(&str)) -> Option<TrialFeed> {
        use std::io::Read;
        let mut child = std::process::Command::new(dir.join("ar3n-fake-hd-feed"))
            .arg(instance)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::piped())
            .spawn()
            .map_err(|e| log(&format!("cannot start the trial feed: {e}")))
            .ok()?;
        let mut pipe = child.stdout.take()?;
        let newest = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let sink = newest.clone();
        std::thread::spawn(move || {
            loop {
                let mut t = Box::new(Trial::idle(0));
                // SAFETY: the feed writes whole `Trial`s as their bytes.
                let bytes = unsafe {
                    std::slice::from_raw_parts_mut(
                        (&mut *t as *mut Trial).cast::<u8>(),
                        size_of::<Trial>(),
                    )
                };
                if pipe.read_exact(bytes).is_err() {
                    return;
                }
                sink.lock().unwrap_or_else(|e| e.into_inner()).push(t);
            }
        });
        log(&format!("the patient follows the trials of `{instance}`"));
        Some(TrialFeed { newest, child })
    }

    pub fn drain(&self, mut f: impl FnMut(&Trial)) {
        let mut q = self.newest.lock().unwrap_or_else(|e| e.into_inner());
        for t in q.drain(..) {
            f(&t);
        }
    }
}

impl Drop for TrialFeed {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Appends a line to the file the environment variable `var` names (what the tests read),
/// if set.
pub fn log_to(var: &str, line: &str) {
    use std::io::Write;
    if let Ok(path) = std::env::var(var)
        && let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
    {
        let _ = writeln!(f, "{line}");
    }
}
