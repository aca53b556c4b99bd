//! What every part of the soak names: the faults, the bad files, a process's resources.
//! A leaf: it imports no other module of the soak, so none of them import one another in
//! a circle through it.

use ar3n_config::SystemConfig;
use ar3n_msg::Daemon;
use serde::Serialize;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultKind {
    KillServo,
    StopPolicy,
    KillDevice,
    BadPolicy,
    KillTask,
    CpuLoad,
    KillPolicy,
    KillRecorder,
    /// Two faults at once: every core busy, and the recorder killed as the load starts.
    KillRecorderLoaded,
    /// The console's daemon killed, and stopped (SIGSTOP) then continued: a watcher, so
    /// the loops and the recording never notice.
    KillWeb,
    StopWeb,
}

impl FaultKind {
    pub const ALL: [FaultKind; 11] = [
        FaultKind::KillServo,
        FaultKind::StopPolicy,
        FaultKind::KillDevice,
        FaultKind::BadPolicy,
        FaultKind::KillRecorder,
        FaultKind::KillTask,
        FaultKind::CpuLoad,
        FaultKind::KillPolicy,
        FaultKind::KillRecorderLoaded,
        FaultKind::KillWeb,
        FaultKind::StopWeb,
    ];

    pub fn name(self) -> &'static str {
        match self {
            FaultKind::KillServo => "kill-servo",
            FaultKind::StopPolicy => "stop-policy",
            FaultKind::KillDevice => "kill-device",
            FaultKind::BadPolicy => "bad-policy",
            FaultKind::KillTask => "kill-task",
            FaultKind::CpuLoad => "cpu-load",
            FaultKind::KillPolicy => "kill-policy",
            FaultKind::KillRecorder => "kill-recorder",
            FaultKind::KillRecorderLoaded => "kill-recorder-loaded",
            FaultKind::KillWeb => "kill-web",
            FaultKind::StopWeb => "stop-web",
        }
    }

    pub fn parse(s: &str) -> Result<FaultKind, crate::SoakError> {
        FaultKind::ALL
            .into_iter()
            .find(|k| k.name() == s.trim())
            .ok_or_else(|| crate::SoakError::UnknownFault {
                given: s.to_owned(),
                known: FaultKind::ALL.map(|k| k.name()).join(", "),
            })
    }

    /// `--faults`: a comma-separated list, `none` or empty for none; absent for all.
    pub fn parse_list(list: Option<&str>) -> Result<Vec<FaultKind>, crate::SoakError> {
        match list {
            Some(l) if l.trim().is_empty() || l.trim() == "none" => Ok(Vec::new()),
            Some(l) => l.split(',').map(FaultKind::parse).collect(),
            None => Ok(FaultKind::ALL.to_vec()),
        }
    }

    /// The daemon the fault strikes.
    pub fn daemon(self) -> Option<Daemon> {
        match self {
            FaultKind::KillServo => Some(Daemon::Servo),
            FaultKind::KillDevice => Some(Daemon::Device),
            FaultKind::KillTask => Some(Daemon::Task),
            FaultKind::KillPolicy | FaultKind::StopPolicy | FaultKind::BadPolicy => {
                Some(Daemon::Policy)
            }
            FaultKind::KillRecorder | FaultKind::KillRecorderLoaded => Some(Daemon::Recorder),
            FaultKind::KillWeb | FaultKind::StopWeb => Some(Daemon::Web),
            FaultKind::CpuLoad => None,
        }
    }

    /// Faults that stop a daemon (SIGSTOP) for `stop_for` and continue it.
    pub(crate) fn stops(self) -> bool {
        matches!(self, FaultKind::StopPolicy | FaultKind::StopWeb)
    }

    /// Faults whose recovery is the struck daemon back, and nothing the monitor sees.
    pub(crate) fn recovers_when_back(self) -> bool {
        matches!(
            self,
            FaultKind::KillRecorder
                | FaultKind::KillRecorderLoaded
                | FaultKind::KillWeb
                | FaultKind::StopWeb
        )
    }

    /// What "safe" means after this fault.
    pub fn safe_state(self) -> &'static str {
        match self {
            FaultKind::KillServo => "the device applies zero force (its commands expired)",
            FaultKind::KillDevice => "the servo commands zero force (stale device)",
            FaultKind::KillTask => "the servo commands zero force (no live task)",
            FaultKind::KillPolicy | FaultKind::StopPolicy => {
                "κ ramping to zero in a policy trial (the gain is stale)"
            }
            FaultKind::BadPolicy => "every bad file refused, the running policy kept",
            FaultKind::KillRecorder | FaultKind::KillRecorderLoaded => {
                "the servo assists on, without a fault (recording is never on its path)"
            }
            FaultKind::KillWeb | FaultKind::StopWeb => {
                "the servo assists on, without a fault (the console is never on its path)"
            }
            FaultKind::CpuLoad => "—",
        }
    }

    /// The bound the safety chain promises for the safe state, ms (`expiry_ms`: the
    /// device's command expiry with one device period).
    pub fn safe_limit_ms(self, cfg: &SystemConfig, expiry_ms: f64) -> Option<f64> {
        match self {
            FaultKind::KillServo => Some(expiry_ms),
            FaultKind::KillDevice => Some(cfg.servo.state_timeout_ms + 2.0),
            // The servo notices the task gone one history period late at most.
            FaultKind::KillTask => Some(cfg.servo.task_stale_ms + 25.0),
            FaultKind::KillPolicy | FaultKind::StopPolicy => Some(cfg.servo.gain_stale_ms + 25.0),
            FaultKind::BadPolicy
            | FaultKind::CpuLoad
            | FaultKind::KillRecorder
            | FaultKind::KillRecorderLoaded
            | FaultKind::KillWeb
            | FaultKind::StopWeb => None,
        }
    }

    /// A kill the hit trial must record as interrupted (the policy's is not: a policy
    /// outage interrupts only a policy trial, and by the task's own rule).
    pub(crate) fn interrupts_trial(self) -> bool {
        matches!(
            self,
            FaultKind::KillServo | FaultKind::KillDevice | FaultKind::KillTask
        )
    }
}

/// Bad policy files the fault drops into the watched directory: each must be refused.
pub const BAD_FILES: [&str; 3] = [
    "soak-garbage.onnx",
    "soak-truncated.onnx",
    "soak-writable.onnx",
];

/// A process's resources at one sample.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Resources {
    pub pid: u32,
    pub rss_kib: u64,
    pub fds: u64,
    pub threads: u64,
}
