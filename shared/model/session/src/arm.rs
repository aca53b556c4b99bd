//! What a study arm assists with: one of the session's assistances, or `personalised` — the
//! policy, personalised to the subject in the break before the arm's first phase (issue 24).
//! The session the task runs only ever says `policy` (blinded): the personalisation is the
//! runner's, between trials. Stored as its kind and its gain in columns of their own
//! (`arms.kind`, `arms.kappa`; schema version 8), as an interruption is.

use ar3n_types::{Assistance, AssistanceError};

/// The arm label of a personalised policy.
pub const PERSONALISED: &str = "personalised";

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Arm {
    Assist(Assistance),
    Personalised,
}

impl std::str::FromStr for Arm {
    type Err = AssistanceError;
    fn from_str(s: &str) -> Result<Arm, AssistanceError> {
        if s == PERSONALISED {
            return Ok(Arm::Personalised);
        }
        s.parse().map(Arm::Assist)
    }
}

impl std::fmt::Display for Arm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.label())
    }
}

/// An arm's columns: its kind's code and, for a constant gain, κ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmColumns {
    pub kind: &'static str,
    pub kappa: Option<f64>,
}

/// Columns that name no arm this build knows: a file a newer version wrote, or changed by
/// hand.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "an arm of kind `{kind}` (κ {kappa:?}) is not one this version knows (none, er, const with \
     0 ≤ κ ≤ 1, policy, emken, personalised); a newer version of ar3n-rt wrote it"
)]
pub struct UnknownArm {
    pub kind: String,
    pub kappa: Option<f64>,
}

impl Arm {
    /// Every kind, a constant gain's with κ 0 (for tests and help texts).
    pub const KINDS: [&'static str; 6] = ["none", "er", "const", "policy", "emken", "personalised"];

    /// The column codes.
    pub fn columns(&self) -> ArmColumns {
        let (kind, kappa) = match self {
            Arm::Assist(Assistance::None) => ("none", None),
            Arm::Assist(Assistance::ErrorReduction) => ("er", None),
            Arm::Assist(Assistance::Constant(k)) => ("const", Some(*k)),
            Arm::Assist(Assistance::Policy) => ("policy", None),
            Arm::Assist(Assistance::Emken) => ("emken", None),
            Arm::Personalised => ("personalised", None),
        };
        ArmColumns { kind, kappa }
    }

    /// The arm of its columns.
    pub fn from_columns(kind: &str, kappa: Option<f64>) -> Result<Arm, UnknownArm> {
        let unknown = || UnknownArm {
            kind: kind.to_owned(),
            kappa,
        };
        let arm = match (kind, kappa) {
            ("none", None) => Arm::Assist(Assistance::None),
            ("er", None) => Arm::Assist(Assistance::ErrorReduction),
            ("const", Some(k)) if (0.0..=1.0).contains(&k) => Arm::Assist(Assistance::Constant(k)),
            ("policy", None) => Arm::Assist(Assistance::Policy),
            ("emken", None) => Arm::Assist(Assistance::Emken),
            ("personalised", None) => Arm::Personalised,
            _ => return Err(unknown()),
        };
        Ok(arm)
    }

    /// As the study stores it and `--arms` spells it.
    pub fn label(&self) -> String {
        match self {
            Arm::Assist(a) => a.label(),
            Arm::Personalised => PERSONALISED.into(),
        }
    }

    /// What the session's arm trials run: the policy daemon's, for a personalised arm.
    pub fn assistance(&self) -> Assistance {
        match self {
            Arm::Assist(a) => *a,
            Arm::Personalised => Assistance::Policy,
        }
    }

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
    }

    #[test]
    fn every_arm_comes_back_from_its_columns() {
        let arms = [
            "none",
            "er",
            "const:0.25",
            "const:1",
            "policy",
            "emken",
            "personalised",
        ];
        let mut kinds = std::collections::BTreeSet::new();
        for text in arms {
            let a: Arm = text.parse().unwrap();
            let c = a.columns();
            kinds.insert(c.kind);
            assert_eq!(Arm::from_columns(c.kind, c.kappa), Ok(a), "{text}");
            assert_eq!(a.label(), text);
        }
        assert_eq!(kinds, Arm::KINDS.into_iter().collect());
        assert_eq!(
            Arm::from_columns("const", Some(0.25)).unwrap().label(),
            "const:0.25"
        );
        for (kind, kappa) in [
            ("const", None),
            ("const", Some(1.5)),
            ("er", Some(0.2)),
            ("pid", None),
        ] {
            let e = Arm::from_columns(kind, kappa).unwrap_err();
            assert!(e.to_string().contains(kind), "{e}");
        }
    }
}
