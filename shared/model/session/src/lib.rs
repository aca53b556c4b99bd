//! Session files: a list of trials, each a set of shapes traced a number of times under
//! one assistance mode, expanded into runs (one tracing of one shape each); and the
//! summaries file, one line per run, that the task writes and the tools read.

mod arm;
pub mod interruption;
mod kappa;
pub mod summary;
pub use arm::{
    Arm, ArmColumns, DEFAULT_POLICY, DEFAULT_TEACH_POLICY, PERSONALISED, PolicyKind, TEACH,
    UnknownArm,
};
pub use interruption::{
    BLINDED_REASON, Interruption, InterruptionColumns, OperatorAction, UnknownKind,
};
pub use kappa::trial_kappa;
pub use summary::{Recovered, TrialSummary, partial_file, recover};

use ar3n_core::rng::derive_seed;
use ar3n_core::{Config, Shape, ShapeError};
use ar3n_sim::{ShapeSelection, ShapeSelectionError};
pub use ar3n_types::Assistance;
use ar3n_types::AssistanceError;
use serde::Deserialize;
use std::path::Path;

/// The session `ar3n up` runs when given none: the same shape without assistance, with
/// ER, and with a constant gain.
pub const DEFAULT_SESSION: &str = r#"
seed = 1

[[trial]]
name = "no assistance"
shapes = "triangle"
assistance = "none"

[[trial]]
name = "error reduction"
shapes = "triangle"
assistance = "er"

[[trial]]
name = "constant gain"
shapes = "triangle"
assistance = "const:0.5"
"#;

/// The default session plus a trial assisted by the policy daemon's active policy.
pub fn default_session_with_policy() -> String {
    format!(
        "{DEFAULT_SESSION}\n[[trial]]\nname = \"policy\"\nshapes = \"triangle\"\nassistance = \"policy\"\n"
    )
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SessionFile {
    #[serde(default = "default_seed")]
    seed: u64,
    /// The countdown shown before each trial, s (the trial starts at its end).
    #[serde(default)]
    countdown_s: f64,
    trial: Vec<TrialEntry>,
}

fn default_seed() -> u64 {
    1
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct TrialEntry {
    name: Option<String>,
    /// As `ar3n simulate --shapes`: `train`, `test`, names, CSV files, comma-separated.
    shapes: String,
    #[serde(default = "default_repetitions")]
    repetitions: u32,
    /// `none`, `er`, `const:K` or `policy`.
    assistance: String,
    time_limit_s: Option<f64>,
    /// A break after the trial's last run, s (the task's pause between runs otherwise).
    #[serde(default)]
    break_s: f64,
    /// The assistance is a study arm's: logs and reports do not name it.
    #[serde(default)]
    blinded: bool,
    /// What the subject is told before the trial.
    #[serde(default)]
    instructions: String,
}

fn default_repetitions() -> u32 {
    1
}

/// How a session's trial is assisted: `none`, `er`, `const:K` or `policy`.
fn parse_assistance(s: &str) -> Result<Assistance, TrialProblem> {
    if s.starts_with("policy:") {
        return Err(TrialProblem::PolicyFile);
    }
    s.parse().map_err(TrialProblem::Assistance)
}

/// One tracing of one shape: what the task publishes as a trial.
#[derive(Debug, Clone)]
pub struct Run {
    /// Position in the session, from 0.
    pub index: usize,
    pub trial: String,
    pub repetition: u32,
    pub shape: Shape,
    pub assistance: Assistance,
    pub seed: u64,
    pub time_limit_s: f64,
    /// The break after this run, s: the trial's `break_s` after its last run, else 0.
    pub break_after_s: f64,
    /// Its assistance is a study arm's, never shown.
    pub blinded: bool,
    pub instructions: String,
}

impl Run {
    /// The assistance as logs and reports may show it: `blinded` for a study arm's.
    pub fn shown_assistance(&self) -> String {
        if self.blinded {
            "blinded".to_owned()
        } else {
            self.assistance.label()
        }
    }
}

/// Most runs (shape tracings) a session may expand into: at the default one-minute time
/// limit, about a week of tracing. More is a typo (`repetitions = 1000000`), and expanding
/// it would take all the memory before the session could be refused.
pub const MAX_RUNS: usize = 10_000;

/// A validated session, expanded into runs.
#[derive(Debug, Clone)]
pub struct Session {
    pub origin: String,
    pub seed: u64,
    /// Before each trial, s.
    pub countdown_s: f64,
    pub runs: Vec<Run>,
}

#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("cannot read session file {file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("session {origin}: {source}")]
    Parse {
        origin: String,
        #[source]
        source: Box<toml::de::Error>,
    },
    #[error("session {origin}: countdown_s must be ≥ 0 s, got {value}")]
    Countdown { origin: String, value: f64 },
    #[error("session {origin}: no trials: add at least one [[trial]] table")]
    NoTrials { origin: String },
    #[error("session {origin}, trial {index} (`{name}`): {problem}")]
    Trial {
        origin: String,
        index: usize,
        name: String,
        #[source]
        problem: TrialProblem,
    },
}

/// What is wrong with one trial of a session.
#[derive(Debug, thiserror::Error)]
pub enum TrialProblem {
    #[error("assistance: {0}")]
    Assistance(#[source] AssistanceError),
    #[error(
        "assistance: `policy:FILE` is for `ar3n simulate`; in a session write `policy` (the \
         policy daemon's active policy, chosen with `ar3n up --policy` or `ar3n policy activate`)"
    )]
    PolicyFile,
    #[error("repetitions must be at least 1")]
    NoRepetitions,
    #[error("time_limit_s must be positive, got {0}")]
    TimeLimit(f64),
    #[error("break_s must be ≥ 0, got {0}")]
    Break(f64),
    #[error("shapes: {0}")]
    Selection(#[source] ShapeSelectionError),
    #[error("shapes: {0}")]
    Shape(#[source] ShapeError),
    #[error(
        "{repetitions} repetitions of {shapes} shapes make {added} runs, which with the {before} \
         before exceed the limit of {MAX_RUNS} runs per session"
    )]
    TooManyRuns {
        repetitions: u32,
        shapes: usize,
        added: u64,
        before: usize,
    },
}

impl Session {
    pub fn load(file: &Path, cfg: &Config) -> Result<Session, SessionError> {
        let shown = file.display().to_string();
        let text = std::fs::read_to_string(file).map_err(|source| SessionError::Io {
            file: shown.clone(),
            source,
        })?;
        Session::parse(&text, &shown, file.parent(), cfg)
    }

    pub fn default_session(cfg: &Config) -> Session {
        Session::parse(DEFAULT_SESSION, "(built-in default)", None, cfg)
            .expect("the built-in session is valid")
    }

    /// Parses and validates a session; relative CSV paths are resolved against `base`.
    pub fn parse(
        text: &str,
        origin: &str,
        base: Option<&Path>,
        cfg: &Config,
    ) -> Result<Session, SessionError> {
        let f: SessionFile = toml::from_str(text).map_err(|e| SessionError::Parse {
            origin: origin.to_owned(),
            source: Box::new(e),
        })?;
        if f.trial.is_empty() {
            return Err(SessionError::NoTrials {
                origin: origin.to_owned(),
            });
        }
        if !(f.countdown_s.is_finite() && f.countdown_s >= 0.0) {
            return Err(SessionError::Countdown {
                origin: origin.to_owned(),
                value: f.countdown_s,
            });
        }
        let mut runs = Vec::new();
        for (i, t) in f.trial.iter().enumerate() {
            let name = t.name.clone().unwrap_or_else(|| format!("trial {}", i + 1));
            let bad = |problem: TrialProblem| SessionError::Trial {
                origin: origin.to_owned(),
                index: i + 1,
                name: name.clone(),
                problem,
            };
            let assistance = parse_assistance(&t.assistance).map_err(bad)?;
            if t.repetitions == 0 {
                return Err(bad(TrialProblem::NoRepetitions));
            }
            let time_limit_s = t.time_limit_s.unwrap_or(cfg.env.time_limit_s);
            if !(time_limit_s.is_finite() && time_limit_s > 0.0) {
                return Err(bad(TrialProblem::TimeLimit(time_limit_s)));
            }
            if !(t.break_s.is_finite() && t.break_s >= 0.0) {
                return Err(bad(TrialProblem::Break(t.break_s)));
            }
            // Relative shape files are relative to the session file.
            let spec: String = t
                .shapes
                .split(',')
                .map(str::trim)
                .map(|p| match base {
                    Some(b) if p.ends_with(".csv") && Path::new(p).is_relative() => {
                        b.join(p).display().to_string()
                    }
                    _ => p.to_owned(),
                })
                .collect::<Vec<_>>()
                .join(",");
            // The core refuses paths longer than a trial carries when it builds them.
            let sel: ShapeSelection = spec.parse().map_err(|e| bad(TrialProblem::Selection(e)))?;
            let shapes = sel.resolve(cfg).map_err(|e| bad(TrialProblem::Shape(e)))?;
            let added = u64::from(t.repetitions).saturating_mul(shapes.len() as u64);
            if runs.len() as u64 + added > MAX_RUNS as u64 {
                return Err(bad(TrialProblem::TooManyRuns {
                    repetitions: t.repetitions,
                    shapes: shapes.len(),
                    added,
                    before: runs.len(),
                }));
            }
            for repetition in 0..t.repetitions {
                for shape in &shapes {
                    let index = runs.len();
                    runs.push(Run {
                        index,
                        trial: name.clone(),
                        repetition,
                        shape: shape.clone(),
                        assistance,
                        seed: derive_seed(f.seed, index as u64),
                        time_limit_s,
                        break_after_s: 0.0,
                        blinded: t.blinded,
                        instructions: t.instructions.clone(),
                    });
                }
            }
            if let Some(last) = runs.last_mut() {
                last.break_after_s = t.break_s;
            }
        }
        Ok(Session {
            origin: origin.to_owned(),
            seed: f.seed,
            countdown_s: f.countdown_s,
            runs,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expands_trials_into_runs_with_plan_seeds() {
        let cfg = Config::default();
        let s = Session::parse(
            "seed = 3\n[[trial]]\nname = \"T1\"\nshapes = \"circle,square\"\nrepetitions = 2\nassistance = \"er\"\n\
             [[trial]]\nshapes = \"test\"\nassistance = \"const:0.25\"\ntime_limit_s = 20\n",
            "t",
            None,
            &cfg,
        )
        .unwrap();
        assert_eq!(s.runs.len(), 8);
        assert_eq!(s.runs[1].shape.name, "square");
        assert_eq!(s.runs[2].repetition, 1);
        assert_eq!(s.runs[4].trial, "trial 2");
        assert_eq!(s.runs[4].assistance, Assistance::Constant(0.25));
        assert_eq!(s.runs[4].time_limit_s, 20.0);
        // The same seeds as `ar3n simulate --seed 3` gives its episodes.
        assert_eq!(s.runs[5].seed, derive_seed(3, 5));
        assert_eq!(Session::default_session(&cfg).runs.len(), 3);
    }

    #[test]
    fn errors_say_where() {
        let cfg = Config::default();
        let e = |t: &str| {
            Session::parse(t, "s.toml", None, &cfg)
                .unwrap_err()
                .to_string()
        };
        assert!(e("seed = 1\n").contains("trial"));
        assert!(e("trial = []\n").contains("no trials"));
        let m = e("[[trial]]\nname = \"warm-up\"\nshapes = \"hexagon\"\nassistance = \"er\"\n");
        assert!(
            m.contains("trial 1 (`warm-up`)") && m.contains("hexagon"),
            "{m}"
        );
        let m = e("[[trial]]\nshapes = \"circle\"\nassistance = \"pid\"\n");
        assert!(m.contains("assistance") && m.contains("pid"), "{m}");
        let m = e("[[trial]]\nshapes = \"circle\"\nassistance = \"er\"\nrepetitions = 0\n");
        assert!(m.contains("repetitions"), "{m}");
        let m = e("[[trial]]\nshapes = \"circle\"\nassistance = \"er\"\nspeed = 2\n");
        assert!(m.contains("speed"), "{m}");
        let m = e("[[trial]]\nshapes = \"nan.csv\"\nassistance = \"er\"\n");
        assert!(m.contains("nan.csv"), "{m}");
    }

    /// Found while fuzzing sessions (tests/fuzz, this input run through the `session` target:
    /// libFuzzer's out-of-memory): a large `repetitions` expanded into billions of runs and took
    /// all the memory instead of being refused.
    #[test]
    fn huge_repetitions_are_refused_not_expanded() {
        let cfg = Config::default();
        let e = |t: &str| {
            Session::parse(t, "s.toml", None, &cfg)
                .unwrap_err()
                .to_string()
        };
        let m =
            e("[[trial]]\nshapes = \"circle\"\nassistance = \"er\"\nrepetitions = 4000000000\n");
        assert!(
            m.contains("trial 1") && m.contains("limit of 10000 runs"),
            "{m}"
        );
        // The limit counts the runs of every trial: shapes × repetitions, added up.
        let two = "[[trial]]\nshapes = \"train\"\nassistance = \"er\"\nrepetitions = 2000\n\
                   [[trial]]\nshapes = \"circle,square\"\nassistance = \"none\"\nrepetitions = 1001\n";
        let m = e(two);
        assert!(m.contains("trial 2") && m.contains("8000 before"), "{m}");
        let ok = "[[trial]]\nshapes = \"circle\"\nassistance = \"er\"\nrepetitions = 10000\n";
        assert_eq!(
            Session::parse(ok, "s.toml", None, &cfg).unwrap().runs.len(),
            MAX_RUNS
        );
    }
}
