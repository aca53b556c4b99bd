//! The fake device's world: the stylus (moved by the core's virtual patient through the
//! simulated device's physics, in the plane the driver maps to), its depth held by the
//! patient's hand, the force the driver sets, the error stack, calibration, and the faults
//! the test asked for in `AR3N_FAKE_HD`.

use ar3n_config::SystemConfig;
use ar3n_device::Device;
use ar3n_device_sim::SimDevice;
use ar3n_device_touch::hd::{HDErrorInfo, consts};
use ar3n_device_touch::plane::PlaneMap;
use ar3n_msg::{Phase, Trial};
use std::io::Write;

/// Faults and scenarios, from `AR3N_FAKE_HD` (comma-separated).
#[derive(Debug, Clone, Default)]
pub struct Scenario {
    /// `inkwell=S`: calibration needs the stylus in the inkwell for S seconds.
    pub inkwell_s: Option<f64>,
    /// `comm-error@S`, `velocity@S`, `warm-motors@S`, `exceeded-force@S`.
    pub error_at: Option<(u32, f64)>,
    /// `init-fails`: hdInitDevice fails as with no device plugged in.
    pub init_fails: bool,
    /// `hold=X:Y:Z`: the stylus held at that device point, mm (no patient).
    pub hold_mm: Option<[f64; 3]>,
    /// `drift=N`: the hand pushes the pen off the plane with N newtons.
    pub drift_n: f64,
    /// `buttons=B`: buttons held.
    pub buttons: i32,
    /// `max-force=F`, `continuous=F`: the nominal forces reported, N.
    pub max_force_n: f64,
    pub continuous_n: f64,
    /// `instance=NAME`: the system whose trials the patient traces.
    pub instance: Option<String>,
}

impl Scenario {
    pub fn from_env() -> Scenario {
        let mut s = Scenario {
            max_force_n: 3.3,
            continuous_n: 0.88,
            ..Scenario::default()
        };
        let text = std::env::var("AR3N_FAKE_HD").unwrap_or_default();
        for item in text.split(',').map(str::trim).filter(|i| !i.is_empty()) {
            let (key, value) = item
                .split_once(['=', '@'])
                .map_or((item, ""), |(k, v)| (k, v));
            let num = || value.parse::<f64>().unwrap_or(0.0);
            match key {
                "inkwell" => s.inkwell_s = Some(num()),
                "comm-error" => s.error_at = Some((consts::HD_COMM_ERROR, num())),
                "velocity" => s.error_at = Some((consts::HD_EXCEEDED_MAX_VELOCITY, num())),
                "warm-motors" => s.error_at = Some((consts::HD_WARM_MOTORS, num())),
                "exceeded-force" => s.error_at = Some((consts::HD_EXCEEDED_MAX_FORCE, num())),
                "init-fails" => s.init_fails = true,
                "hold" => {
                    let v: Vec<f64> = value.split(':').filter_map(|x| x.parse().ok()).collect();
                    if v.len() == 3 {
                        s.hold_mm = Some([v[0], v[1], v[2]]);
                    }
                }
                "drift" => s.drift_n = num(),
                "buttons" => s.buttons = num() as i32,
                "max-force" => s.max_force_n = num(),
                "continuous" => s.continuous_n = num(),
                "instance" => s.instance = Some(value.to_owned()),
                other => log(&format!("unknown AR3N_FAKE_HD item `{other}`")),
            }
        }
        s
    }
}

/// Appends a line to `$AR3N_FAKE_HD_LOG` (what the tests read), if set.
pub fn log(line: &str) {
    if let Ok(path) = std::env::var("AR3N_FAKE_HD_LOG")
        && let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
    {
        let _ = writeln!(f, "{line}");
    }
}

/// The hand's hold on the pen across the plane: mass (kg) and damping (N·s/cm).
const HAND_MASS_KG: f64 = 0.1;
const HAND_DAMPING: f64 = 0.05;

pub struct World {
    pub scenario: Scenario,
    pub cfg: SystemConfig,
    map: PlaneMap,
    patient: SimDevice,
    trial_id: u64,
    depth_cm: f64,
    depth_v: f64,
    pub pos_mm: [f64; 3],
    pub vel_mm_s: [f64; 3],
    /// The force the driver set in the newest frame, N, and whether output was enabled.
    pub force: [f64; 3],
    pub force_enabled: bool,
    pub errors: Vec<HDErrorInfo>,
    pub frames: u64,
    calibration: u32,
    first_check_frame: Option<u64>,
    fault_frame: Option<u64>,
    zero_reported: bool,
}

impl World {
    pub fn new() -> World {
        let scenario = Scenario::from_env();
        let cfg = std::env::var("AR3N_FAKE_HD_CONFIG")
            .ok()
            .and_then(|p| SystemConfig::load(std::path::Path::new(&p)).ok())
            .unwrap_or_default();
        let map = PlaneMap::new(&cfg.touch);
        let pos_mm = scenario
            .hold_mm
            .unwrap_or_else(|| map.to_device([0.0; 2], 0.0));
        World {
            patient: SimDevice::new(cfg.model()),
            map,
            cfg,
            scenario,
            trial_id: 0,
            depth_cm: 0.0,
            depth_v: 0.0,
            pos_mm,
            vel_mm_s: [0.0; 3],
            force: [0.0; 3],
            force_enabled: false,
            errors: Vec::with_capacity(16),
            frames: 0,
            calibration: consts::HD_CALIBRATION_NEEDS_UPDATE,
            first_check_frame: None,
            fault_frame: None,
            zero_reported: false,
        }
    }

    /// `hdCheckCalibration`: the inkwell scenario wants manual input for a while first.
    pub fn check_calibration(&mut self) -> u32 {
        let first = *self.first_check_frame.get_or_insert(self.frames);
        if let Some(s) = self.scenario.inkwell_s
            && self.calibration != consts::HD_CALIBRATION_OK
        {
            let waited_s = (self.frames - first) as f64 * self.cfg.env.physics_dt();
            return if waited_s < s {
                consts::HD_CALIBRATION_NEEDS_MANUAL_INPUT
            } else {
                self.calibration
            };
        }
        self.calibration
    }

    pub fn update_calibration(&mut self) {
        if self.calibration == consts::HD_CALIBRATION_NEEDS_UPDATE {
            self.calibration = consts::HD_CALIBRATION_OK;
            log("calibrated");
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

    /// After the frame: the scheduled fault, the stylus moved one tick under the force.
    pub fn step(&mut self) {
        self.frames += 1;
        let applied = if self.force_enabled {
            self.force
        } else {
            [0.0; 3]
        };
        self.watch_fault(applied);
        if let Some(p) = self.scenario.hold_mm {
            self.pos_mm = p;
            return;
        }
        let (plane_n, depth_n) = self.map.force_to_plane(applied);
        self.patient.write(Some(plane_n));
        let r = self.patient.read(0);
        let dt = self.cfg.env.physics_dt();
        let a = (depth_n + self.scenario.drift_n - HAND_DAMPING * self.depth_v) / HAND_MASS_KG;
        self.depth_v += a * 100.0 * dt;
        self.depth_cm += self.depth_v * dt;
        self.pos_mm = self.map.to_device(r.position, self.depth_cm);
        self.vel_mm_s = self.map.velocity_to_device(r.velocity, self.depth_v);
    }

    fn watch_fault(&mut self, applied: [f64; 3]) {
        if let Some((code, at_s)) = self.scenario.error_at
            && self.fault_frame.is_none()
            && self.frames as f64 * self.cfg.env.physics_dt() >= at_s
            && self.calibration == consts::HD_CALIBRATION_OK
        {
            self.errors.push(HDErrorInfo {
                error_code: code,
                internal_error_code: 0,
                hhd: 1,
            });
            self.fault_frame = Some(self.frames);
            log(&format!(
                "fault {} at frame {}, force {:?}",
                consts::error_name(code),
                self.frames,
                applied
            ));
            return;
        }
        if let Some(f) = self.fault_frame
            && !self.zero_reported
            && applied == [0.0; 3]
        {
            self.zero_reported = true;
            log(&format!(
                "zero force {} frames after the fault",
                self.frames - f
            ));
        }
    }
}

impl World {
    /// Calibrated, without counting a check.
    pub fn check_calibration_quiet(&self) -> bool {
        self.calibration == consts::HD_CALIBRATION_OK
    }
}

/// The trials of the system the patient works in (`instance=` in `AR3N_FAKE_HD`), read
/// from the feed process beside this library (see `ar3n-fake-hd-feed`).
pub struct TrialFeed {
    newest: std::sync::Arc<std::sync::Mutex<Vec<Box<Trial>>>>,
    child: std::process::Child,
}

impl TrialFeed {
    pub fn open() -> Option<TrialFeed> {
        use std::io::Read;
        let name = Scenario::from_env().instance?;
        let dir = std::env::var("AR3N_HD_LIB")
            .ok()
            .and_then(|p| std::path::Path::new(&p).parent().map(|d| d.to_path_buf()))?;
        let mut child = std::process::Command::new(dir.join("ar3n-fake-hd-feed"))
            .arg(&name)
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
        log(&format!("the patient follows the trials of `{name}`"));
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
