//! Protocol files: the phases a subject goes through, each a set of shapes traced a number
//! of times under one assistance (`none`, a fixed mode, or `arm`: the subject's allocated
//! assistance), with a break after it and instructions for the subject.

use ar3n_types::Assistance;
use serde::Deserialize;
use std::fmt::Write;

/// The paper's protocol (Sec. V): T0 acclimatisation, T1 baseline without assistance,
/// T2 training with the arm's assistance, T3 post-test without assistance; each of T1–T3
/// traces the four test shapes (about two minutes at 30 s a shape), two-minute breaks
/// between them; the device's motions mirrored in x and z, as the paper did to make the
/// task new to healthy subjects. T0 uses two training shapes, so that acclimatising is not
/// practice on the shapes measured.
pub const PAPER: &str = r#"
name = "AR3n T0–T3 (Pareek et al.)"
mirror = true
countdown_s = 3

[[phase]]
name = "T0"
instructions = "Get to know the device: follow each shape with the pen, at your own pace."
shapes = "circle,square"
assistance = "none"
time_limit_s = 20
break_s = 30

[[phase]]
name = "T1"
instructions = "Trace each shape as accurately as you can."
shapes = "test"
assistance = "none"
time_limit_s = 30
break_s = 120

[[phase]]
name = "T2"
instructions = "Trace each shape as accurately as you can. The device may help you."
shapes = "test"
assistance = "arm"
time_limit_s = 30
break_s = 120

[[phase]]
name = "T3"
instructions = "Trace each shape as accurately as you can."
shapes = "test"
assistance = "none"
time_limit_s = 30
"#;

/// The paper's protocol shortened for tests and demonstrations: one test shape per phase,
/// short tracings and breaks.
pub const PAPER_SHORT: &str = r#"
name = "AR3n T0–T3, shortened"
mirror = true
countdown_s = 1

[[phase]]
name = "T0"
instructions = "Get to know the device."
shapes = "circle"
assistance = "none"
time_limit_s = 4
break_s = 0.5

[[phase]]
name = "T1"
instructions = "Trace the shape as accurately as you can."
shapes = "triangle"
assistance = "none"
time_limit_s = 8
break_s = 0.5

[[phase]]
name = "T2"
instructions = "Trace the shape as accurately as you can. The device may help you."
shapes = "triangle"
assistance = "arm"
time_limit_s = 8
break_s = 0.5

[[phase]]
name = "T3"
instructions = "Trace the shape as accurately as you can."
shapes = "triangle"
assistance = "none"
time_limit_s = 8
"#;

/// A session of a course of therapy (docs/courses.md): an assessment without assistance,
/// practice with the course's assistance, the assessment again. The paper's shapes and trial
/// length; twice the paper's practice (each test shape twice), so that a session's
/// assistance is measured over eight tracings; not mirrored (the paper mirrored the device to
/// make the task new to healthy subjects; a patient's task is new enough).
pub const COURSE: &str = r#"
name = "Course session: assess, practise, assess"
mirror = false
countdown_s = 3

[[phase]]
name = "A1"
instructions = "Trace each shape as accurately as you can."
shapes = "test"
assistance = "none"
time_limit_s = 30
break_s = 30

[[phase]]
name = "P"
instructions = "Practise: trace each shape as accurately as you can. The device may help you."
shapes = "test"
repetitions = 2
assistance = "arm"
time_limit_s = 30
break_s = 30

[[phase]]
name = "A2"
instructions = "Trace each shape as accurately as you can."
shapes = "test"
assistance = "none"
time_limit_s = 30
"#;

/// A built-in protocol by name: `paper`, `paper-short` or `course`.
pub fn builtin(name: &str) -> Option<&'static str> {
    match name {
        "paper" => Some(PAPER),
        "paper-short" => Some(PAPER_SHORT),
        "course" => Some(COURSE),
        _ => None,
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ProtocolFile {
    name: String,
    /// Mirror the device's motions in x and z (the screen cursor moves opposite the hand).
    #[serde(default)]
    mirror: bool,
    /// The countdown the patient sees before each trial, s.
    #[serde(default)]
    countdown_s: f64,
    phase: Vec<PhaseEntry>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct PhaseEntry {
    name: String,
    #[serde(default)]
    instructions: String,
    /// As a session's: `train`, `test`, names or CSV files, comma-separated.
    shapes: String,
    #[serde(default = "one")]
    repetitions: u32,
    /// `none`, `er`, `const:K`, `policy`, or `arm`.
    assistance: String,
    time_limit_s: Option<f64>,
    /// The break after the phase, s.
    #[serde(default)]
    break_s: f64,
}

fn one() -> u32 {
    1
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PhaseAssistance {
    Fixed(Assistance),
    /// The subject's allocated arm.
    Arm,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ProtocolPhase {
    pub name: String,
    pub instructions: String,
    pub shapes: String,
    pub repetitions: u32,
    pub assistance: PhaseAssistance,
    pub time_limit_s: Option<f64>,
    pub break_s: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Protocol {
    pub name: String,
    pub mirror: bool,
    pub countdown_s: f64,
    pub phases: Vec<ProtocolPhase>,
    /// The text it was read from (stored with the study).
    pub text: String,
}

#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    #[error("protocol {origin}: {source}")]
    Parse {
        origin: String,
        #[source]
        source: Box<toml::de::Error>,
    },
    #[error("protocol {origin}: no phases: add at least one [[phase]] table")]
    NoPhases { origin: String },
    #[error("protocol {origin}, phase `{phase}`: {problem}")]
    Phase {
        origin: String,
        phase: String,
        problem: String,
    },
    #[error("protocol {origin}: {problem}")]
    Session { origin: String, problem: String },
    #[error(
        "protocol `{protocol}`'s phase `{phase}` runs the policy outside the arms, beside a \
         `teach` arm: a subject runs one policy file a session, so that phase would run the \
         learning-aware policy for the teach arm and the generalist for the others; make the \
         phase's assistance `arm`, or another mode"
    )]
    TeachBesideFixedPolicy { protocol: String, phase: String },
}

impl Protocol {
    /// Parses and checks a protocol; its shapes are checked against `cfg` by making the
    /// session of a subject of every assistance.
    pub fn parse(
        text: &str,
        origin: &str,
        cfg: &ar3n_core::Config,
    ) -> Result<Protocol, ProtocolError> {
        let f: ProtocolFile = toml::from_str(text).map_err(|e| ProtocolError::Parse {
            origin: origin.to_owned(),
            source: Box::new(e),
        })?;
        if f.phase.is_empty() {
            return Err(ProtocolError::NoPhases {
                origin: origin.to_owned(),
            });
        }
        let mut phases = Vec::new();
        for p in f.phase {
            let bad = |problem: String| ProtocolError::Phase {
                origin: origin.to_owned(),
                phase: p.name.clone(),
                problem,
            };
            if p.name.trim().is_empty() {
                return Err(bad("the name is empty".into()));
            }
            if phases.iter().any(|q: &ProtocolPhase| q.name == p.name) {
                return Err(bad("another phase has this name".into()));
            }
            if !(p.break_s.is_finite() && p.break_s >= 0.0) {
                return Err(bad(format!("break_s must be ≥ 0 s, got {}", p.break_s)));
            }
            let assistance = match p.assistance.as_str() {
                "arm" => PhaseAssistance::Arm,
                a => PhaseAssistance::Fixed(a.parse().map_err(|e| {
                    bad(format!("assistance: {e}; or `arm` for the subject's arm"))
                })?),
            };
            phases.push(ProtocolPhase {
                name: p.name.clone(),
                instructions: p.instructions.clone(),
                shapes: p.shapes.clone(),
                repetitions: p.repetitions,
                assistance,
                time_limit_s: p.time_limit_s,
                break_s: p.break_s,
            });
        }
        let protocol = Protocol {
            name: f.name,
            mirror: f.mirror,
            countdown_s: f.countdown_s,
            phases,
            text: text.to_owned(),
        };
        // The session checks shapes, repetitions and time limits.
        ar3n_session::Session::parse(
            &protocol.session_toml(Assistance::ErrorReduction, 1),
            origin,
            None,
            cfg,
        )
        .map_err(|e| ProtocolError::Session {
            origin: origin.to_owned(),
            problem: e.to_string(),
        })?;
        Ok(protocol)
    }

    /// Whether these arms can run under this protocol: a `teach` arm cannot beside a phase
    /// fixed to `policy` (each subject's session runs one policy file).
    pub fn check_arms(&self, arms: &[crate::Arm]) -> Result<(), ProtocolError> {
        let fixed = self
            .phases
            .iter()
            .find(|p| p.assistance == PhaseAssistance::Fixed(Assistance::Policy));
        match (arms.contains(&crate::Arm::Teach), fixed) {
            (true, Some(phase)) => Err(ProtocolError::TeachBesideFixedPolicy {
                protocol: self.name.clone(),
                phase: phase.name.clone(),
            }),
            _ => Ok(()),
        }
    }

    /// Whether any phase uses the subject's arm.
    pub fn uses_arm(&self) -> bool {
        self.phases
            .iter()
            .any(|p| p.assistance == PhaseAssistance::Arm)
    }

    /// The session a subject of arm `arm` runs, its patients seeded by `seed`; the arm's
    /// trials are marked blinded (their assistance is never shown).
    pub fn session_toml(&self, arm: Assistance, seed: u64) -> String {
        let mut s = format!("# {} — generated by ar3n study\nseed = {seed}\n", self.name);
        if self.countdown_s > 0.0 {
            let _ = writeln!(s, "countdown_s = {:?}", self.countdown_s);
        }
        for p in &self.phases {
            let (assistance, blinded) = match p.assistance {
                PhaseAssistance::Fixed(a) => (a, false),
                PhaseAssistance::Arm => (arm, true),
            };
            let _ = write!(
                s,
                "\n[[trial]]\nname = {}\nshapes = {}\nrepetitions = {}\nassistance = \"{}\"\n",
                toml_str(&p.name),
                toml_str(&p.shapes),
                p.repetitions,
                assistance.label()
            );
            if let Some(t) = p.time_limit_s {
                let _ = writeln!(s, "time_limit_s = {t:?}");
            }
            if p.break_s > 0.0 {
                let _ = writeln!(s, "break_s = {:?}", p.break_s);
            }
            if blinded {
                s.push_str("blinded = true\n");
            }
            if !p.instructions.is_empty() {
                let _ = writeln!(s, "instructions = {}", toml_str(&p.instructions));
            }
        }
        s
    }
}

fn toml_str(s: &str) -> String {
    toml::Value::String(s.to_owned()).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ar3n_session::Session;

    #[test]
    fn the_paper_protocol_makes_the_sessions_of_both_arms() {
        let cfg = ar3n_core::Config::default();
        let p = Protocol::parse(PAPER, "paper", &cfg).unwrap();
        assert!(p.mirror && p.uses_arm());
        assert_eq!(
            p.phases.iter().map(|p| p.name.as_str()).collect::<Vec<_>>(),
            ["T0", "T1", "T2", "T3"]
        );
        for (arm, label) in [
            (Assistance::ErrorReduction, "er"),
            (Assistance::Policy, "policy"),
        ] {
            let text = p.session_toml(arm, 42);
            let s = Session::parse(&text, "gen", None, &cfg).unwrap();
            // T0 two shapes, then the four test shapes in T1, T2, T3.
            assert_eq!(s.runs.len(), 2 + 3 * 4);
            let t2: Vec<_> = s.runs.iter().filter(|r| r.trial == "T2").collect();
            assert!(
                t2.iter()
                    .all(|r| r.assistance.label() == label && r.blinded)
            );
            assert!(
                s.runs
                    .iter()
                    .filter(|r| r.trial != "T2")
                    .all(|r| !r.blinded)
            );
            // The break comes after each phase's last tracing only.
            let breaks: Vec<f64> = s.runs.iter().map(|r| r.break_after_s).collect();
            assert_eq!(breaks[1], 30.0);
            assert_eq!(breaks[5], 120.0);
            assert_eq!(breaks[4], 0.0);
            assert_eq!(breaks[13], 0.0);
            assert_eq!(s.seed, 42);
        }
        Protocol::parse(PAPER_SHORT, "paper-short", &cfg).unwrap();
    }

    #[test]
    fn a_teach_arm_is_refused_beside_a_phase_fixed_to_the_policy() {
        let cfg = ar3n_core::Config::default();
        let text = "name = \"x\"\n[[phase]]\nname = \"warm\"\nshapes = \"test\"\n\
                    assistance = \"policy\"\n[[phase]]\nname = \"P\"\nshapes = \"test\"\n\
                    assistance = \"arm\"\n";
        let p = Protocol::parse(text, "p.toml", &cfg).unwrap();
        let arms = |l: &str| crate::admin::parse_arms(l).unwrap();
        p.check_arms(&arms("er,policy,personalised")).unwrap();
        let m = p.check_arms(&arms("er,teach")).unwrap_err().to_string();
        assert!(m.contains("`warm`") && m.contains("teach"), "{m}");
        let paper = Protocol::parse(PAPER, "paper", &cfg).unwrap();
        paper.check_arms(&arms("teach,policy,er")).unwrap();
    }

    #[test]
    fn bad_protocols_say_what_and_where() {
        let cfg = ar3n_core::Config::default();
        let e = |t: &str| Protocol::parse(t, "p.toml", &cfg).unwrap_err().to_string();
        assert!(e("name = \"x\"\nphase = []\n").contains("no phases"));
        let m =
            e("name = \"x\"\n[[phase]]\nname = \"T1\"\nshapes = \"test\"\nassistance = \"pid\"\n");
        assert!(
            m.contains("phase `T1`") && m.contains("pid") && m.contains("arm"),
            "{m}"
        );
        let m = e(
            "name = \"x\"\n[[phase]]\nname = \"T1\"\nshapes = \"hexagon\"\nassistance = \"arm\"\n",
        );
        assert!(m.contains("hexagon"), "{m}");
        let m = e(
            "name = \"x\"\n[[phase]]\nname = \"T1\"\nshapes = \"test\"\nassistance = \"none\"\nbreak_s = -1\n",
        );
        assert!(m.contains("break_s"), "{m}");
        let two = "name = \"x\"\n[[phase]]\nname = \"T1\"\nshapes = \"test\"\nassistance = \"none\"\n\
                   [[phase]]\nname = \"T1\"\nshapes = \"test\"\nassistance = \"none\"\n";
        assert!(e(two).contains("another phase"));
        assert!(e("name = \"x\"\nfoo = 1\n[[phase]]\nname = \"T1\"\nshapes = \"test\"\nassistance = \"none\"\n").contains("foo"));
    }
}
