//! One TOML file configures the whole system: the model's sections (as `ar3n config`
//! prints them) and one section per daemon. Every process reads the same file, so the
//! device, servo, task and offline simulator can never disagree on a parameter.

use ar3n_core::assist::AssistParams;
use ar3n_core::config::{Config, ConfigError};
use ar3n_core::dynamics::DynamicsParams;
use ar3n_core::env::EnvParams;
use ar3n_core::geometry::TrackingParams;
use ar3n_core::patient::PatientParams;
use ar3n_core::reward::RewardParams;
use ar3n_core::shapes::ShapeParams;
use serde::{Deserialize, Serialize};

mod device;
mod dhd;
mod touch;
pub use device::{
    Axis, DEVICES, DeviceFrame, DeviceInfo, DeviceKind, DhdFrame, PlaneParams, TouchFrame,
    UnknownDevice,
};
pub use dhd::{DHD_TYPES, DhdParams, DhdType, UnknownWorkspace};
pub use touch::TouchParams;
mod web;
pub use web::{MIN_TOKEN_LEN, WebParams};

/// What a daemon's realtime thread asks for (`ar3n_daemon::make_realtime` applies it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtParams {
    /// SCHED_FIFO priority (1–99) for the loop thread; 0 to stay SCHED_OTHER.
    pub fifo_priority: u8,
    /// CPU to pin the loop thread to; -1 for none.
    pub cpu: i32,
    /// mlockall(MCL_CURRENT | MCL_FUTURE) so no page fault stalls the loop.
    pub lock_memory: bool,
}

impl Default for RtParams {
    fn default() -> Self {
        RtParams {
            fifo_priority: 80,
            cpu: -1,
            lock_memory: true,
        }
    }
}

/// The device process's own parameters, whichever device it drives.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DeviceParams {
    /// Which device process runs: `sim`, `touch` (the `[touch]` section configures it) or
    /// `dhd` (`[dhd]`); every kind is registered in `device::DEVICES`.
    pub kind: DeviceKind,
    pub rt: RtParams,
    /// The device's own force clamp, N, enforced whatever the servo sends (Touch: 3.3).
    pub force_limit_n: f64,
    /// Longest command life the device accepts, ms: a command's own expiry is capped to it.
    pub max_command_expiry_ms: f64,
}

impl Default for DeviceParams {
    fn default() -> Self {
        DeviceParams {
            kind: DeviceKind::Sim,
            rt: RtParams {
                cpu: 0,
                ..RtParams::default()
            },
            force_limit_n: 3.3,
            max_command_expiry_ms: 10.0,
        }
    }
}

/// The servo's safety chain and timing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServoParams {
    pub rt: RtParams,
    /// The servo's force limit, N; never above `assist.force_limit_n` or the device's.
    pub force_limit_n: f64,
    /// Life of each command: the device zeroes force when the newest is older, ms.
    pub command_expiry_ms: f64,
    /// No new device state for this long: stale device, zero force and fault, ms.
    pub state_timeout_ms: f64,
    /// No policy gain for this long (policy mode): the gain is stale and κ ramps to zero, ms.
    pub gain_stale_ms: f64,
    /// No error history from the task for this long during a trial: the task is gone and
    /// the servo treats the trial as ended (zero force), ms.
    pub task_stale_ms: f64,
    /// Rate at which κ ramps to zero when the gain is stale, per second.
    pub kappa_ramp_per_s: f64,
    /// Consecutive overruns (cycles over budget or missed device states) that make a fault.
    pub max_consecutive_overruns: u32,
    /// A cycle whose compute time exceeds this is an overrun, µs.
    pub compute_budget_us: f64,
    /// Inputs valid again for this long clear a fault, ms.
    pub fault_clear_ms: f64,
}

impl Default for ServoParams {
    fn default() -> Self {
        ServoParams {
            rt: RtParams {
                cpu: 1,
                ..RtParams::default()
            },
            force_limit_n: 3.3,
            command_expiry_ms: 5.0,
            // Ten device periods: this VM's device ticks arrive up to ~6 ms apart now and then
            // (docs/realtime.md), and each stale device interrupts a trial.
            state_timeout_ms: 10.0,
            gain_stale_ms: 60.0,
            task_stale_ms: 200.0,
            kappa_ramp_per_s: 2.0,
            max_consecutive_overruns: 5,
            compute_budget_us: 500.0,
            fault_clear_ms: 500.0,
        }
    }
}

/// The task (game state) daemon.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskParams {
    /// Pause between two trials, s.
    pub inter_trial_s: f64,
    /// How long to wait for the device and servo before starting a session (or, after an
    /// interrupted trial, before the next one), s.
    pub startup_timeout_s: f64,
    /// No telemetry from the servo for this long during a trial: the servo is gone and the
    /// trial is interrupted, ms.
    pub telemetry_gap_ms: f64,
    /// In a policy trial, a gain stale for this long (the policy daemon is down or stopped)
    /// interrupts the trial: its assistance was not the policy's, ms.
    pub policy_outage_ms: f64,
}

impl TaskParams {
    /// The pause after a trial whose protocol asks for a break of `break_after_s`: the
    /// longer of the two (the task waits it; a break's preparation has it).
    pub fn pause_after_s(&self, break_after_s: f64) -> f64 {
        self.inter_trial_s.max(break_after_s)
    }
}

impl Default for TaskParams {
    fn default() -> Self {
        TaskParams {
            inter_trial_s: 0.5,
            startup_timeout_s: 10.0,
            telemetry_gap_ms: 100.0,
            policy_outage_ms: 200.0,
        }
    }
}

/// `ar3n up`'s supervision of the daemons, after systemd's `Restart=on-failure`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorParams {
    /// Restarts of one daemon allowed within `restart_window_s`; one more and the system
    /// stops (systemd's `StartLimitBurst`). 0: never restart.
    pub restart_limit: u32,
    /// The window the restart limit counts in, s (`StartLimitIntervalSec`).
    pub restart_window_s: f64,
    /// Delay before the first restart, ms; it doubles with each restart in the window.
    pub restart_delay_ms: f64,
    /// Longest delay before a restart, ms.
    pub restart_delay_max_ms: f64,
    /// Watchdog interval given to each daemon (`WATCHDOG_USEC`); a daemon silent for two
    /// intervals is killed and restarted, s.
    pub watchdog_s: f64,
    /// A (re)started daemon must report ready within this long, s.
    pub ready_timeout_s: f64,
}

impl Default for SupervisorParams {
    fn default() -> Self {
        SupervisorParams {
            restart_limit: 5,
            restart_window_s: 60.0,
            restart_delay_ms: 100.0,
            restart_delay_max_ms: 5000.0,
            watchdog_s: 2.0,
            ready_timeout_s: 15.0,
        }
    }
}

/// The policy daemon.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyParams {
    /// Directory watched for policy files (`*.onnx`); empty: `<run dir>/policies`.
    pub dir: String,
    /// Largest policy file accepted, bytes.
    pub max_file_bytes: u64,
    /// Largest p99 inference time over the probe histories, µs.
    pub max_inference_us: f64,
    /// How long before the next expected history the daemon runs one throw-away inference
    /// on the previous one, µs; 0: never. After 20 ms idle the model's code and plan are
    /// out of the core's caches and an inference costs 270 µs instead of 8–11 µs; one just
    /// before brings it to 16–19 µs (docs/PERFORMANCE.md).
    pub prewarm_us: f64,
    /// The online layer (an experiment, issue 36): the daemon scales the policy's gain by a
    /// factor chosen within the session by Thompson sampling over blocks of decisions
    /// (`[online]`, `ar3n_core::online`), as `ar3n study run --offline --online-scale` does.
    /// Off unless asked for; every gain's factor is recorded (`gains.scale`).
    pub online_scale: bool,
}

impl Default for PolicyParams {
    fn default() -> Self {
        PolicyParams {
            dir: String::new(),
            max_file_bytes: 16 << 20,
            max_inference_us: 2000.0,
            prewarm_us: 1000.0,
            online_scale: false,
        }
    }
}

/// The recorder: where it writes and how often it commits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderParams {
    /// The database file; empty: `<run dir>/recording.sqlite`.
    pub db: String,
    /// Time between transactions, ms (at 1 kHz, 100 ms is 100 samples: measured at
    /// 275 000 samples/s in `benches/store.rs`, well above real time).
    pub commit_ms: f64,
    /// How much recording the recorder holds in memory while the database cannot be
    /// written, s; beyond it the oldest samples become gaps with their reason.
    pub max_pending_s: f64,
}

impl Default for RecorderParams {
    fn default() -> Self {
        RecorderParams {
            db: String::new(),
            commit_ms: 100.0,
            max_pending_s: 60.0,
        }
    }
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SystemConfig {
    pub patient: PatientParams,
    pub dynamics: DynamicsParams,
    pub assist: AssistParams,
    pub reward: RewardParams,
    pub env: EnvParams,
    pub tracking: TrackingParams,
    pub shapes: ShapeParams,
    pub device: DeviceParams,
    pub touch: TouchParams,
    pub dhd: DhdParams,
    pub servo: ServoParams,
    pub task: TaskParams,
    pub policy: PolicyParams,
    pub recorder: RecorderParams,
    pub web: WebParams,
    pub supervisor: SupervisorParams,
    /// The online layer's scales and blocks (used when `policy.online_scale` is on, and by
    /// the offline `--online-scale` without a file).
    pub online: ar3n_core::online::OnlineParams,
}

impl SystemConfig {
    /// The model's part, shared with the offline simulator and the trainer.
    pub fn model(&self) -> Config {
        Config {
            patient: self.patient,
            dynamics: self.dynamics,
            assist: self.assist,
            reward: self.reward,
            env: self.env,
            tracking: self.tracking,
            shapes: self.shapes,
        }
    }

    pub fn from_toml_str(text: &str, origin: &str) -> Result<SystemConfig, ConfigError> {
        // A key of a file written before the devices' `plane` tables: say where it went
        // (serde would only call it unknown).
        if let Ok(table) = text.parse::<toml::Table>() {
            device::moved_key(&table, origin)?;
        }
        let c: SystemConfig = ar3n_core::config::parse_toml(text, origin)?;
        c.validate(origin)?;
        Ok(c)
    }

    pub fn load(file: &std::path::Path) -> Result<SystemConfig, ConfigError> {
        let (text, shown) = ar3n_core::config::read_file(file)?;
        SystemConfig::from_toml_str(&text, &shown)
    }

    /// Loads `file`, or the defaults when there is none.
    pub fn load_or_default(file: Option<&std::path::Path>) -> Result<SystemConfig, ConfigError> {
        file.map_or(Ok(SystemConfig::default()), SystemConfig::load)
    }

    /// The online layer the configuration turns on (`policy.online_scale`): the policy
    /// daemon runs it live, the offline runners over every policy run, with these settings.
    pub fn online_layer(&self) -> Option<ar3n_core::online::OnlineParams> {
        self.policy.online_scale.then(|| self.online.clone())
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("the configuration always serialises")
    }

    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        self.model().validate(origin)?;
        let bad = |key: &'static str, value: f64, reason: &str| {
            Err(ConfigError::Invalid {
                origin: origin.to_owned(),
                key: key.into(),
                value: value.to_string(),
                reason: reason.to_owned(),
            })
        };
        let pos = |x: f64| x.is_finite() && x > 0.0;
        let s = &self.servo;
        let d = &self.device;
        for (key, v) in [
            ("device.force_limit_n", d.force_limit_n),
            ("device.max_command_expiry_ms", d.max_command_expiry_ms),
            ("servo.force_limit_n", s.force_limit_n),
            ("servo.command_expiry_ms", s.command_expiry_ms),
            ("servo.state_timeout_ms", s.state_timeout_ms),
            ("servo.gain_stale_ms", s.gain_stale_ms),
            ("servo.task_stale_ms", s.task_stale_ms),
            ("servo.kappa_ramp_per_s", s.kappa_ramp_per_s),
            ("servo.compute_budget_us", s.compute_budget_us),
            ("servo.fault_clear_ms", s.fault_clear_ms),
            ("task.startup_timeout_s", self.task.startup_timeout_s),
            ("task.telemetry_gap_ms", self.task.telemetry_gap_ms),
            ("task.policy_outage_ms", self.task.policy_outage_ms),
            ("recorder.commit_ms", self.recorder.commit_ms),
            ("recorder.max_pending_s", self.recorder.max_pending_s),
            (
                "supervisor.restart_window_s",
                self.supervisor.restart_window_s,
            ),
            (
                "supervisor.restart_delay_ms",
                self.supervisor.restart_delay_ms,
            ),
            (
                "supervisor.restart_delay_max_ms",
                self.supervisor.restart_delay_max_ms,
            ),
            ("supervisor.watchdog_s", self.supervisor.watchdog_s),
            (
                "supervisor.ready_timeout_s",
                self.supervisor.ready_timeout_s,
            ),
            ("policy.max_inference_us", self.policy.max_inference_us),
        ] {
            if !pos(v) {
                return bad(key, v, "must be a positive finite number");
            }
        }
        // The daemon polls for up to twice the lead: more than a quarter period would make it
        // poll most of the time.
        let most_us = 0.25 * 1e6 / self.env.control_hz.max(1) as f64;
        let lead = self.policy.prewarm_us;
        if !(lead.is_finite() && (0.0..=most_us).contains(&lead)) {
            return bad(
                "policy.prewarm_us",
                lead,
                &format!(
                    "must be ≥ 0 (0: off) and at most a quarter of the policy period ({most_us} µs)"
                ),
            );
        }
        if !(self.task.inter_trial_s.is_finite() && self.task.inter_trial_s >= 0.0) {
            return bad("task.inter_trial_s", self.task.inter_trial_s, "must be ≥ 0");
        }
        if d.force_limit_n > self.assist.force_limit_n + 1e-12 {
            return bad(
                "device.force_limit_n",
                d.force_limit_n,
                "must not exceed assist.force_limit_n (the device's rating)",
            );
        }
        if s.max_consecutive_overruns == 0 {
            return bad("servo.max_consecutive_overruns", 0.0, "must be at least 1");
        }
        self.validate_timing(origin)?;
        self.touch.validate(origin)?;
        self.dhd.validate(origin)?;
        self.web.validate(origin)?;
        if let Err(ar3n_core::online::OnlineParamsError::Invalid { key, reason }) =
            self.online.validate()
        {
            return Err(ConfigError::Invalid {
                origin: origin.to_owned(),
                key: format!("online.{key}").into(),
                value: "(as given)".into(),
                reason,
            });
        }
        for (key, rt) in [
            ("device.rt.fifo_priority", d.rt),
            ("servo.rt.fifo_priority", s.rt),
        ] {
            if rt.fifo_priority > 99 {
                return bad(key, rt.fifo_priority as f64, "must be 0 (off) to 99");
            }
        }
        Ok(())
    }
}

impl SystemConfig {
    /// The force the assistance may exert: the least of the model's, the servo's and the
    /// device's limits, N.
    pub fn force_limit_n(&self) -> f64 {
        self.assist
            .force_limit_n
            .min(self.servo.force_limit_n)
            .min(self.device.force_limit_n)
    }

    /// Whether the configured patient can be held under `assist.ceiling_cm` at full gain
    /// and the force limit (`ar3n_core::assist::held_error_cm`); why not, with the fix.
    pub fn ceiling_held(&self) -> Result<(), String> {
        let limit = self.force_limit_n();
        let held = ar3n_core::assist::held_error_cm(&self.patient, self.assist.rho_n_per_cm, limit);
        if held <= self.assist.ceiling_cm {
            return Ok(());
        }
        let (at, fix) = match held.is_finite() {
            true => (
                format!("holds the error at {held:.2} cm"),
                format!("raise the ceiling to at least {held:.2} cm, or the force limit"),
            ),
            false => (
                "is not balanced at any error".into(),
                "raise the force limit".into(),
            ),
        };
        Err(format!(
            "cannot be held by the device: at full gain ({} N/cm) and the force limit of {limit} N \
             (the least of assist, servo and device force_limit_n), the patient's strongest \
             wind ([patient] lambda_w_max and the wind angles) {at}; {fix}",
            self.assist.rho_n_per_cm,
        ))
    }

    /// [`SystemConfig::ceiling_held`] as the configuration's error: what a session on the
    /// simulated device (whose patient is the configured one) is refused with before it
    /// starts, live (`ar3n_system::prepare`) or offline. A hardware device's patient is a
    /// person: its launch warns instead.
    pub fn refuse_unheld_ceiling(&self, origin: &str) -> Result<(), ConfigError> {
        self.ceiling_held().map_err(|why| ConfigError::Invalid {
            origin: origin.to_owned(),
            key: "assist.ceiling_cm".into(),
            value: self.assist.ceiling_cm.to_string(),
            reason: why,
        })
    }

    /// Combinations that cannot run: a timeout shorter than the period of what it waits for
    /// would make every state stale, expire every command before the next, or ramp every
    /// policy gain away before it could be used.
    fn validate_timing(&self, origin: &str) -> Result<(), ConfigError> {
        let physics_ms = 1e3 / self.env.physics_hz.max(1) as f64;
        let control_ms = 1e3 / self.env.control_hz.max(1) as f64;
        let s = &self.servo;
        for (key, value, at_least, what) in [
            (
                "servo.state_timeout_ms",
                s.state_timeout_ms,
                physics_ms,
                "one device period",
            ),
            (
                "servo.command_expiry_ms",
                s.command_expiry_ms,
                physics_ms,
                "one device period",
            ),
            (
                "device.max_command_expiry_ms",
                self.device.max_command_expiry_ms,
                physics_ms,
                "one device period",
            ),
            (
                "servo.gain_stale_ms",
                s.gain_stale_ms,
                control_ms,
                "one policy period",
            ),
            (
                "servo.task_stale_ms",
                s.task_stale_ms,
                control_ms,
                "one policy period",
            ),
        ] {
            if value <= at_least {
                return Err(ConfigError::Invalid {
                    origin: origin.to_owned(),
                    key: key.into(),
                    value: value.to_string(),
                    reason: format!(
                        "must be longer than {what} ({at_least} ms at env.physics_hz = {}, \
                         env.control_hz = {}), or nothing it waits for can ever be on time",
                        self.env.physics_hz, self.env.control_hz
                    ),
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    /// A ceiling the device cannot hold is refused with its key, the balance and the fix;
    /// the same ceiling with more force is not.
    #[test]
    fn a_ceiling_the_device_cannot_hold_is_refused_before_a_session() {
        let refused = |text: &str| {
            SystemConfig::from_toml_str(text, "c.toml")
                .unwrap()
                .refuse_unheld_ceiling("c.toml")
                .map_err(|e| e.to_string())
        };
        let e = refused("[assist]\nceiling_cm = 0.3\n").unwrap_err();
        assert!(
            e.contains("assist.ceiling_cm") && e.contains("0.48 cm") && e.contains("3.3 N"),
            "{e}"
        );
        refused("[assist]\nceiling_cm = 0.5\n").unwrap();
        let e = refused("[assist]\nceiling_cm = 0.5\n[servo]\nforce_limit_n = 1.0\n").unwrap_err();
        assert!(e.contains("0.91 cm") && e.contains("1 N"), "{e}");
        let e = SystemConfig::from_toml_str("[assist]\nceiling_cm = 0\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("assist.ceiling_cm"), "{e}");
    }

    use super::*;

    #[test]
    fn defaults_round_trip_and_model_matches_core_defaults() {
        let c = SystemConfig::default();
        c.validate("defaults").unwrap();
        assert_eq!(c.model(), Config::default());
        let back = SystemConfig::from_toml_str(&c.to_toml(), "rt").unwrap();
        assert_eq!(back, c);
        // A model-only file (as `ar3n config` prints) is a valid system file.
        let m = SystemConfig::from_toml_str(&Config::default().to_toml(), "model").unwrap();
        assert_eq!(m, c);
    }

    #[test]
    fn errors_name_the_key() {
        let e = SystemConfig::from_toml_str("[servo]\ncommand_expiry_ms = 0\n", "t").unwrap_err();
        assert!(e.to_string().contains("servo.command_expiry_ms"), "{e}");
        let e = SystemConfig::from_toml_str("[servo]\nexpiry = 3\n", "t").unwrap_err();
        assert!(e.to_string().contains("expiry"), "{e}");
        let e = SystemConfig::from_toml_str("[device]\nforce_limit_n = 5\n", "t").unwrap_err();
        assert!(e.to_string().contains("device.force_limit_n"), "{e}");
        let e = SystemConfig::from_toml_str("[servo.rt]\nfifo_priority = 120\n", "t").unwrap_err();
        assert!(e.to_string().contains("fifo_priority"), "{e}");
    }

    #[test]
    fn combinations_that_cannot_run_are_refused() {
        let e = |t: &str| SystemConfig::from_toml_str(t, "t").unwrap_err().to_string();
        // Every state would be stale at 1 kHz with a 0.5 ms timeout.
        let m = e("[servo]\nstate_timeout_ms = 0.5\n");
        assert!(
            m.contains("servo.state_timeout_ms") && m.contains("one device period"),
            "{m}"
        );
        // A gain that goes stale before the next one at 50 Hz.
        let m = e("[servo]\ngain_stale_ms = 15\n");
        assert!(
            m.contains("servo.gain_stale_ms") && m.contains("one policy period"),
            "{m}"
        );
        // The history length is the messages' and the policy files'.
        let m = e("[env]\nhistory_len = 30\n");
        assert!(
            m.contains("env.history_len") && m.contains("must be 25"),
            "{m}"
        );
        // At a slower device rate the default 5 ms command life is too short.
        let m = e("[env]\nphysics_hz = 200\n");
        assert!(
            m.contains("servo.command_expiry_ms") && m.contains("5 ms"),
            "{m}"
        );
        // A warm-up lead that would keep the policy daemon polling most of the period.
        let m = e("[policy]\nprewarm_us = 6000\n");
        assert!(
            m.contains("policy.prewarm_us") && m.contains("5000 µs"),
            "{m}"
        );
        assert!(e("[policy]\nprewarm_us = -1\n").contains("policy.prewarm_us"));
        SystemConfig::from_toml_str("[servo]\nstate_timeout_ms = 2\ngain_stale_ms = 25\n", "t")
            .unwrap();
        SystemConfig::from_toml_str("[policy]\nprewarm_us = 0\n", "t").unwrap();
    }
}
