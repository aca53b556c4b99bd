//! A subject's next session, from the study database: what `ar3n study run` and the
//! console's start both run.

use crate::{PhaseAssistance, Protocol};
use ar3n_session::PolicyKind;
use ar3n_session::Session;
use ar3n_store::{StudyRow, SubjectRow};
use ar3n_types::Assistance;

/// The protocol, the subject's arm, and the session it makes.
pub struct SubjectSession {
    pub study: StudyRow,
    pub subject: SubjectRow,
    pub protocol: Protocol,
    /// The session file's text (its blinded trials marked).
    pub session_text: String,
    pub session: Session,
    /// The first run not yet done.
    pub first: usize,
    /// Some arm or phase of the study uses the generalist policy: every subject's run needs
    /// it, so that a missing policy file cannot tell which subjects are in the policy's arm.
    pub uses_policy: bool,
    /// Some arm of the study is `teach`: every subject's run needs the learning-aware
    /// policy's file, for the same reason.
    pub uses_teach: bool,
    /// The subject's arm is `teach`: the policy daemon runs the learning-aware policy.
    pub teaches: bool,
    /// The subject's arm is `personalised`: the runner personalises the policy before the
    /// first arm trial ([`SubjectSession::personalise_before`]).
    pub personalised: bool,
    /// Some arm of the study is `personalised`: every subject's trials before the arm's
    /// first are kept at every tick ([`SubjectSession::keep_every`]).
    pub study_personalised: bool,
    /// A session of a `personalised` course: its policy is chosen before it from the
    /// patient's earlier sessions (`ar3n_study::refit`), not in a break within it (set by
    /// `course::begin_session`; `personalised` is then false).
    pub course_refit: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum SubjectSessionError {
    #[error(transparent)]
    Store(#[from] ar3n_store::StudyError),
    #[error("the study database: {0}")]
    Sql(#[from] ar3n_store::StoreError),
    #[error(transparent)]
    Protocol(#[from] crate::ProtocolError),
    #[error(transparent)]
    Session(#[from] ar3n_session::SessionError),
}

impl SubjectSession {
    /// Subject `code` of `study`: its protocol as a session, from the next trial it has
    /// not done.
    pub fn prepare(
        store: &ar3n_store::Store,
        study: StudyRow,
        code: &str,
        cfg: &ar3n_core::Config,
    ) -> Result<SubjectSession, SubjectSessionError> {
        let subject = store.subject(&study, code)?;
        let protocol = Protocol::parse(&study.protocol_toml, &study.name, cfg)?;
        let arm = store.arm_assistance(&study, &subject.arm)?;
        let session_text = protocol.session_toml(arm.assistance(), subject.patient_seed);
        let origin = format!("study `{}` subject {}", study.name, subject.code);
        let session = Session::parse(&session_text, &origin, None, cfg)?;
        let first = store
            .subject_trials(subject.key)?
            .last()
            .map_or(0, |t| t.index as usize + 1);
        let mut uses_policy = protocol
            .phases
            .iter()
            .any(|p| p.assistance == PhaseAssistance::Fixed(Assistance::Policy));
        let mut arms = Vec::new();
        for label in store.arm_labels(study.key)? {
            arms.push(store.arm_assistance(&study, &label)?);
        }
        protocol.check_arms(&arms)?;
        uses_policy |= arms
            .iter()
            .any(|a| a.policy_kind() == Some(PolicyKind::Generalist));
        let uses_teach = arms.contains(&crate::Arm::Teach);
        let study_personalised = arms.contains(&crate::Arm::Personalised);
        Ok(SubjectSession {
            study,
            subject,
            protocol,
            session_text,
            session,
            first,
            uses_policy,
            uses_teach,
            teaches: arm == crate::Arm::Teach,
            personalised: arm == crate::Arm::Personalised,
            study_personalised,
            course_refit: false,
        })
    }

    /// For a personalised subject, the run (0-based) before which the policy is
    /// personalised: the first arm trial (the break after T1 in the paper's protocol).
    pub fn personalise_before(&self) -> Option<usize> {
        if !self.personalised {
            return None;
        }
        self.session.runs.iter().position(|r| r.blinded)
    }

    /// Which ticks of run `i` an offline run keeps, `every` asked: in a study with a
    /// `personalised` arm, every tick before the arm's first trial (the fit needs them; kept
    /// in every arm, so that the recording does not tell the arm).
    pub fn keep_every(&self, every: u64) -> impl Fn(usize) -> u64 + use<> {
        let arm_from = self
            .session
            .runs
            .iter()
            .position(|r| r.blinded)
            .unwrap_or(0);
        let full = self.study_personalised;
        move |i| if full && i < arm_from { 1 } else { every }
    }

    /// The policy file this subject's session starts with, if the study uses one: `file`
    /// gives a kind's file or fails. Every kind the study uses is resolved for every subject,
    /// and a subject whose arm runs no policy starts with one the study uses, so that neither
    /// a missing file nor a daemon without a policy tells which subjects are in which arm.
    pub fn policy_file<E>(
        &self,
        mut file: impl FnMut(PolicyKind) -> Result<std::path::PathBuf, E>,
    ) -> Result<Option<std::path::PathBuf>, E> {
        let generalist = match self.uses_policy {
            true => Some(file(PolicyKind::Generalist)?),
            false => None,
        };
        let teach = match self.uses_teach {
            true => Some(file(PolicyKind::Teach)?),
            false => None,
        };
        Ok(if self.teaches {
            teach
        } else {
            generalist.or(teach)
        })
    }

    /// Every trial of the protocol is done.
    pub fn done(&self) -> bool {
        self.first >= self.session.runs.len()
    }
}
