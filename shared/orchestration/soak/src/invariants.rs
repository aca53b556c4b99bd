//! What the soak checks: the violations it can find, each of one invariant, counted in full
//! with a bounded number of examples kept; the invariants computed from them; and the pure
//! checks of the sessions' summaries and the resources' growth.

use crate::types::FaultKind;
use ar3n_msg::{Daemon, DeviceState, ServoTelemetry};
use serde::Serialize;
use std::fmt;
use std::path::PathBuf;
use std::process::ExitStatus;

/// One invariant in the report: held or broken, with its examples.
#[derive(Debug, Clone, Serialize)]
pub struct InvariantResult {
    pub name: &'static str,
    pub ok: bool,
    /// `held`, or the examples kept, with how many more there were.
    pub detail: String,
    /// Every violation counted.
    pub violations: u64,
    /// Violations counted but not kept as examples.
    pub dropped: u64,
}

/// Examples kept per invariant; past that, violations are only counted.
pub const EXAMPLES_KEPT: usize = 20;

/// The soak's invariants, in the report's order (docs/soak.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Invariant {
    NoForceAfterServoDeath,
    Finite,
    Summaries,
    NoGrowth,
    NoShmLeft,
    FaultsRecovered,
    PolicyBehaved,
    Recorded,
    NothingElse,
}

impl Invariant {
    pub const ALL: [Invariant; 9] = [
        Invariant::NoForceAfterServoDeath,
        Invariant::Finite,
        Invariant::Summaries,
        Invariant::NoGrowth,
        Invariant::NoShmLeft,
        Invariant::FaultsRecovered,
        Invariant::PolicyBehaved,
        Invariant::Recorded,
        Invariant::NothingElse,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Invariant::NoForceAfterServoDeath => {
                "no force while the servo is dead past the command expiry"
            }
            Invariant::Finite => "every value finite",
            Invariant::Summaries => {
                "every trial summary whole, in order, and interrupted where a fault hit it"
            }
            Invariant::NoGrowth => "no resource grows steadily",
            Invariant::NoShmLeft => "no shared memory left after shutdown",
            Invariant::FaultsRecovered => "every fault reached its safe state and recovered",
            Invariant::PolicyBehaved => "policy swaps and refusals behaved",
            Invariant::Recorded => {
                "every completed trial recorded with all its samples, or its gaps counted"
            }
            Invariant::NothingElse => "nothing else went wrong",
        }
    }
}

/// Something that breaks an invariant: one variant per invariant, with what its message
/// needs.
#[derive(Debug)]
pub enum Violation {
    /// The device applied force later than the servo's kill plus the command expiry.
    ForceAfterServoDied {
        force_n: f64,
        after_ms: f64,
        expiry_ms: f64,
    },
    NonFinite(NonFinite),
    Summary(SummaryViolation),
    Growth(Growth),
    /// Files of the instance in /dev/shm after shutdown (the domain's node counter aside).
    ShmLeft(Vec<String>),
    Fault(FaultViolation),
    Policy(PolicyViolation),
    Recording(RecordingViolation),
    Other(OtherViolation),
}

#[derive(Debug)]
pub enum NonFinite {
    DeviceState(DeviceState),
    Telemetry(ServoTelemetry),
    /// A policy gain not finite or outside [0, 1].
    Gain(f64),
}

#[derive(Debug)]
pub enum SummaryViolation {
    /// A session's summaries file is not whole or not in order.
    Session(SessionError),
    /// A kill hit this trial, yet its summary is not marked interrupted.
    NotMarked {
        session: usize,
        trial: u64,
        fault: FaultKind,
    },
    /// `summaries.jsonl.partial` outlived the task.
    CheckpointLeft,
}

#[derive(Debug, Clone, PartialEq)]
pub enum FaultViolation {
    NoSafeState {
        index: usize,
        kind: FaultKind,
    },
    NoRecovery {
        index: usize,
        kind: FaultKind,
    },
    SafeTooLate {
        index: usize,
        kind: FaultKind,
        safe_ms: f64,
        limit_ms: f64,
    },
    /// The supervisor reached its restart limit.
    SupervisionGaveUp(String),
}

#[derive(Debug, Clone, PartialEq)]
pub enum PolicyViolation {
    SwapFailed { file: PathBuf, message: String },
    BadFileActivated { before: u64, after: u64 },
}

#[derive(Debug)]
pub enum OtherViolation {
    StoppedOnRequest,
    NextSession(ar3n_system::StartError),
    MonitorFailed(crate::MonitorError),
    MonitorPanicked,
    MonitorNeverRan,
    UncleanStop { daemon: Daemon, status: ExitStatus },
}

impl Violation {
    /// The invariant this breaks.
    pub fn invariant(&self) -> Invariant {
        match self {
            Violation::ForceAfterServoDied { .. } => Invariant::NoForceAfterServoDeath,
            Violation::NonFinite(_) => Invariant::Finite,
            Violation::Summary(_) => Invariant::Summaries,
            Violation::Growth(_) => Invariant::NoGrowth,
            Violation::ShmLeft(_) => Invariant::NoShmLeft,
            Violation::Fault(_) => Invariant::FaultsRecovered,
            Violation::Policy(_) => Invariant::PolicyBehaved,
            Violation::Recording(_) => Invariant::Recorded,
            Violation::Other(_) => Invariant::NothingElse,
        }
    }
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Violation::ForceAfterServoDied {
                force_n,
                after_ms,
                expiry_ms,
            } => write!(
                f,
                "the device applied {force_n:.3} N {after_ms:.1} ms after the servo died \
                 (expiry {expiry_ms:.1} ms)"
            ),
            Violation::NonFinite(v) => v.fmt(f),
            Violation::Summary(v) => v.fmt(f),
            Violation::Growth(v) => v.fmt(f),
            Violation::ShmLeft(files) => write!(f, "{} files: {}", files.len(), files.join(", ")),
            Violation::Fault(v) => v.fmt(f),
            Violation::Policy(v) => v.fmt(f),
            Violation::Recording(v) => v.fmt(f),
            Violation::Other(v) => v.fmt(f),
        }
    }
}

impl fmt::Display for NonFinite {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NonFinite::DeviceState(s) => write!(f, "non-finite device state {s:?}"),
            NonFinite::Telemetry(t) => write!(f, "non-finite servo telemetry {t:?}"),
            NonFinite::Gain(k) => write!(f, "policy gain out of range: {k}"),
        }
    }
}

impl fmt::Display for SummaryViolation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SummaryViolation::Session(e) => write!(f, "trial summaries: {e}"),
            SummaryViolation::NotMarked {
                session,
                trial,
                fault,
            } => write!(
                f,
                "session {session} trial {trial} was hit by {} but its summary is not marked \
                 interrupted",
                fault.name()
            ),
            SummaryViolation::CheckpointLeft => {
                f.write_str("a trial checkpoint was left behind: its summary was never written")
            }
        }
    }
}

impl fmt::Display for FaultViolation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FaultViolation::NoSafeState { index, kind } => write!(
                f,
                "fault {index} ({}): no safe state ({}) within 30 s",
                kind.name(),
                kind.safe_state()
            ),
            FaultViolation::NoRecovery { index, kind } => {
                write!(
                    f,
                    "fault {index} ({}): no recovery within 30 s",
                    kind.name()
                )
            }
            FaultViolation::SafeTooLate {
                index,
                kind,
                safe_ms,
                limit_ms,
            } => write!(
                f,
                "fault {index} ({}): safe only after {safe_ms:.1} ms, beyond its bound of \
                 {limit_ms:.1} ms",
                kind.name()
            ),
            FaultViolation::SupervisionGaveUp(why) => write!(f, "supervision gave up: {why}"),
        }
    }
}

impl fmt::Display for PolicyViolation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PolicyViolation::SwapFailed { file, message } => {
                write!(f, "policy swap to {} failed: {message}", file.display())
            }
            PolicyViolation::BadFileActivated { before, after } => write!(
                f,
                "a bad policy file changed the active policy ({before:016x} → {after:016x})"
            ),
        }
    }
}

impl fmt::Display for OtherViolation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            OtherViolation::StoppedOnRequest => f.write_str("stopped on request before the end"),
            OtherViolation::NextSession(e) => write!(f, "cannot start the next session: {e}"),
            OtherViolation::MonitorFailed(e) => {
                write!(f, "the monitor failed: {e}")?;
                let mut cause = std::error::Error::source(e);
                while let Some(c) = cause {
                    write!(f, ": {c}")?;
                    cause = c.source();
                }
                Ok(())
            }
            OtherViolation::MonitorPanicked => f.write_str("the monitor panicked"),
            OtherViolation::MonitorNeverRan => f.write_str("the monitor never ran"),
            OtherViolation::UncleanStop { daemon, status } => write!(
                f,
                "{daemon} did not stop cleanly at the end: {}",
                ar3n_system::describe_exit(*status)
            ),
        }
    }
}

/// The violations of one invariant: how many, and the first few.
#[derive(Debug, Default)]
pub struct Tally {
    pub count: u64,
    pub examples: Vec<Violation>,
}

impl Tally {
    /// Violations counted but not kept as examples.
    pub fn dropped(&self) -> u64 {
        self.count - self.examples.len() as u64
    }
}

/// Every violation counted, per invariant, with at most [`EXAMPLES_KEPT`] examples each.
#[derive(Debug, Default)]
pub struct Violations {
    tallies: [Tally; Invariant::ALL.len()],
}

impl Violations {
    pub fn push(&mut self, v: impl Into<Violation>) {
        let v = v.into();
        let inv = v.invariant();
        let t = &mut self.tallies[inv as usize];
        t.count += 1;
        if t.examples.len() < EXAMPLES_KEPT {
            tracing::error!("invariant broken: {v}");
            t.examples.push(v);
        } else if t.count == EXAMPLES_KEPT as u64 + 1 {
            tracing::error!(
                "invariant broken again: {v}; further violations of `{}` are counted, not kept",
                inv.name()
            );
        }
    }

    pub fn extend(&mut self, vs: impl IntoIterator<Item = Violation>) {
        for v in vs {
            self.push(v);
        }
    }

    /// Adds `other`'s counts and keeps its examples while there is room.
    pub fn merge(&mut self, other: Violations) {
        for (t, o) in self.tallies.iter_mut().zip(other.tallies) {
            let room = EXAMPLES_KEPT.saturating_sub(t.examples.len());
            t.count += o.count;
            t.examples.extend(o.examples.into_iter().take(room));
        }
    }

    pub fn tally(&self, inv: Invariant) -> &Tally {
        &self.tallies[inv as usize]
    }

    /// Each invariant, held or broken, with its examples and how many were not kept.
    pub fn invariants(&self) -> Vec<InvariantResult> {
        Invariant::ALL
            .into_iter()
            .map(|inv| {
                let t = self.tally(inv);
                let mut detail = t
                    .examples
                    .iter()
                    .map(|v| v.to_string())
                    .collect::<Vec<_>>()
                    .join("; ");
                if t.count == 0 {
                    detail = "held".into();
                } else if t.dropped() > 0 {
                    detail += &format!("; and {} more not kept ({} in all)", t.dropped(), t.count);
                }
                InvariantResult {
                    name: inv.name(),
                    ok: t.count == 0,
                    detail,
                    violations: t.count,
                    dropped: t.dropped(),
                }
            })
            .collect()
    }
}

macro_rules! into_violation {
    ($($t:ty => $v:ident),* $(,)?) => {
        $(impl From<$t> for Violation {
            fn from(x: $t) -> Violation {
                Violation::$v(x)
            }
        })*
    };
}

into_violation! {
    NonFinite => NonFinite,
    SummaryViolation => Summary,
    Growth => Growth,
    FaultViolation => Fault,
    PolicyViolation => Policy,
    RecordingViolation => Recording,
    OtherViolation => Other,
}

impl From<SessionError> for Violation {
    fn from(e: SessionError) -> Violation {
        Violation::Summary(SummaryViolation::Session(e))
    }
}

mod growth;
mod recorded;
mod sessions;

pub use growth::{Growth, Series, growth};
pub use recorded::{RecordedSession, RecordingTotals, RecordingViolation, check_recording};
pub use sessions::{CheckedSession, Hit, SessionError, check_session, unmarked};

#[cfg(test)]
mod tests;
