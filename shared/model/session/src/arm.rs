//! What a study arm assists with: one of the session's assistances, `personalised` — the
//! policy, personalised to the subject in the break before the arm's first phase (issue 24)
//! — or `teach`, the learning-aware policy (`policies/ar3n-teach.onnx`, issue 35). The
//! session the task runs only ever says `policy` (blinded): which policy file the policy
//! daemon runs is the runner's choice. Stored as its kind and its parameters in columns of their own
//! (`arms.kind`, `arms.param_1`, `arms.param_2`; schema version 8), as an interruption is.

use ar3n_types::{Assistance, AssistanceError};

/// The arm label of a personalised policy.
pub const PERSONALISED: &str = "personalised";
/// The arm label of the learning-aware policy.
pub const TEACH: &str = "teach";

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Arm {
    Assist(Assistance),
    Personalised,
    /// The learning-aware policy's trials (`policy` to the session).
    Teach,
}

/// Which policy file an arm's policy trials run: the generalist (`--policy`, the paper's
/// AR3n; a personalised arm's starting point) or the learning-aware one (`--teach-policy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyKind {
    Generalist,
    Teach,
}

/// The shipped generalist, relative to the working directory (the repository, or the
/// installed data directory).
pub const DEFAULT_POLICY: &str = "policies/ar3n-default.onnx";
/// The learning-aware policy shipped beside it (issue 35; docs/teaching.md).
pub const DEFAULT_TEACH_POLICY: &str = "policies/ar3n-teach.onnx";

impl PolicyKind {
    /// The shipped file of this kind.
    pub fn shipped(self) -> &'static str {
        match self {
            PolicyKind::Generalist => DEFAULT_POLICY,
            PolicyKind::Teach => DEFAULT_TEACH_POLICY,
        }
    }
}

impl std::str::FromStr for Arm {
    type Err = AssistanceError;
    fn from_str(s: &str) -> Result<Arm, AssistanceError> {
        match s {
            PERSONALISED => return Ok(Arm::Personalised),
            TEACH => return Ok(Arm::Teach),
            _ => {}
        }
        s.parse().map(Arm::Assist)
    }
}

impl std::fmt::Display for Arm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.label())
    }
}

/// An arm's columns: its kind's code (the mode's word) and its parameters: a constant's κ,
/// a band's or a tunnel's width (none for `er` at the configured band), a schedule's start
/// and ratio.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmColumns {
    pub kind: &'static str,
    pub params: [Option<f64>; 2],
}

/// Columns that name no arm this build knows: a file a newer version wrote, or changed by
/// hand.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "an arm of kind `{kind}` (parameters {params:?}) is not one this version knows ({}); a \
     newer version of ar3n-rt wrote it, or the file was changed by hand",
    Arm::KINDS.join(", ")
)]
pub struct UnknownArm {
    pub kind: String,
    pub params: [Option<f64>; 2],
}

impl Arm {
    /// Every kind.
    pub const KINDS: [&'static str; 9] = [
        "none",
        "er",
        "const",
        "policy",
        "emken",
        "tunnel",
        "fade",
        "personalised",
        "teach",
    ];

    /// The column codes.
    pub fn columns(&self) -> ArmColumns {
        let (kind, params) = match *self {
            Arm::Assist(Assistance::None) => ("none", [None, None]),
            Arm::Assist(Assistance::ErrorReduction) => ("er", [None, None]),
            Arm::Assist(Assistance::ErrorReductionZone(z)) => ("er", [Some(z), None]),
            Arm::Assist(Assistance::Constant(k)) => ("const", [Some(k), None]),
            Arm::Assist(Assistance::Policy) => ("policy", [None, None]),
            Arm::Assist(Assistance::Emken) => ("emken", [None, None]),
            Arm::Assist(Assistance::Tunnel(w)) => ("tunnel", [Some(w), None]),
            Arm::Assist(Assistance::Fade { start, ratio }) => ("fade", [Some(start), Some(ratio)]),
            Arm::Personalised => ("personalised", [None, None]),
            Arm::Teach => ("teach", [None, None]),
        };
        ArmColumns { kind, params }
    }

    /// The arm of its columns (their values checked as the mode's words are).
    pub fn from_columns(kind: &str, params: [Option<f64>; 2]) -> Result<Arm, UnknownArm> {
        let unknown = || UnknownArm {
            kind: kind.to_owned(),
            params,
        };
        let words = match (kind, params) {
            ("personalised", [None, None]) => return Ok(Arm::Personalised),
            ("teach", [None, None]) => return Ok(Arm::Teach),
            ("none" | "er" | "policy" | "emken", [None, None]) => kind.to_owned(),
            ("er" | "const" | "tunnel", [Some(p), None]) => format!("{kind}:{p}"),
            ("fade", [Some(p), Some(q)]) => format!("fade:{p}:{q}"),
            _ => return Err(unknown()),
        };
        words.parse().map(Arm::Assist).map_err(|_| unknown())
    }

    /// As the study stores it and `--arms` spells it.
    pub fn label(&self) -> String {
        match self {
            Arm::Assist(a) => a.label(),
            Arm::Personalised => PERSONALISED.into(),
            Arm::Teach => TEACH.into(),
        }
    }

    /// What the session's arm trials run: the policy daemon's, for a personalised or a
    /// teach arm.
    pub fn assistance(&self) -> Assistance {
        match self {
            Arm::Assist(a) => *a,
            Arm::Personalised | Arm::Teach => Assistance::Policy,
        }
    }

    /// The policy file the arm's trials run, if they run one.
    pub fn policy_kind(&self) -> Option<PolicyKind> {
        match self {
            Arm::Teach => Some(PolicyKind::Teach),
            Arm::Personalised | Arm::Assist(Assistance::Policy) => Some(PolicyKind::Generalist),
            Arm::Assist(_) => None,
        }
    }

    /// The arm's trials run a policy file, whichever kind ([`Arm::policy_kind`]).
    pub fn uses_policy(&self) -> bool {
        self.assistance() == Assistance::Policy
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn personalised_is_an_arm_that_runs_the_policy() {
        let a: Arm = "personalised".parse().unwrap();
        assert_eq!(a, Arm::Personalised);
        assert_eq!(a.label(), "personalised");
        assert_eq!(a.assistance(), Assistance::Policy);
        assert!(a.uses_policy());
        let er: Arm = "er".parse().unwrap();
        assert_eq!(er, Arm::Assist(Assistance::ErrorReduction));
        assert!(!er.uses_policy());
        assert!("personalized".parse::<Arm>().is_err());
        let t: Arm = "teach".parse().unwrap();
        assert_eq!(t.assistance(), Assistance::Policy);
        assert_eq!(t.policy_kind(), Some(PolicyKind::Teach));
        assert_eq!(a.policy_kind(), Some(PolicyKind::Generalist));
        assert_eq!(er.policy_kind(), None);
    }

    #[test]
    fn every_arm_comes_back_from_its_columns() {
        let arms = [
            "none",
            "er",
            "er:0.7",
            "tunnel:0.5",
            "fade:0.5:0.8",
            "const:0.25",
            "const:1",
            "policy",
            "emken",
            "personalised",
            "teach",
        ];
        let mut kinds = std::collections::BTreeSet::new();
        for text in arms {
            let a: Arm = text.parse().unwrap();
            let c = a.columns();
            kinds.insert(c.kind);
            assert_eq!(Arm::from_columns(c.kind, c.params), Ok(a), "{text}");
            assert_eq!(a.label(), text);
        }
        assert_eq!(kinds, Arm::KINDS.into_iter().collect());
        assert_eq!(
            Arm::from_columns("const", [Some(0.25), None])
                .unwrap()
                .label(),
            "const:0.25"
        );
        for (kind, params) in [
            ("const", [None, None]),
            ("const", [Some(1.5), None]),
            ("er", [Some(-0.2), None]),
            ("fade", [Some(0.5), None]),
            ("pid", [None, None]),
        ] {
            let e = Arm::from_columns(kind, params).unwrap_err();
            assert!(e.to_string().contains(kind), "{e}");
        }
    }
}
