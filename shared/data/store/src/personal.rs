//! A subject's personalisations (issue 24): which policy the subject runs from which trial
//! on, why, and what it was made from. The figures come as JSON from the caller
//! (`ar3n_study`): the store keeps them whole and does not interpret them.

use crate::{Store, SubjectKey, WriteError};
use rusqlite::params;

/// A decision as its column holds it (`personalisations.decision`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Decision {
    Personalised,
    Generalist,
}

impl Decision {
    fn of(personalised: bool) -> Decision {
        if personalised {
            Decision::Personalised
        } else {
            Decision::Generalist
        }
    }

    fn code(self) -> &'static str {
        match self {
            Decision::Personalised => "personalised",
            Decision::Generalist => "generalist",
        }
    }

    fn from_code(code: &str) -> Option<Decision> {
        [Decision::Personalised, Decision::Generalist]
            .into_iter()
            .find(|d| d.code() == code)
    }
}

/// One decision, as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct Personalisation {
    pub subject: SubjectKey,
    pub created_unix_ms: i64,
    /// The first run (0-based) the decision applies to.
    pub before_run: u32,
    /// The trials fitted (1-based, as `ar3n study status` counts them).
    pub fitted_trials: Vec<u32>,
    pub data_sha256: String,
    pub seed: u64,
    /// The personalised policy is used (false: the generalist stays).
    pub personalised: bool,
    /// Why the generalist stays, when it does; a personalised decision's caveat (the gate's
    /// warnings), when it has one.
    pub reason: Option<String>,
    pub generalist_sha256: String,
    /// The file the subject runs.
    pub policy_sha256: String,
    /// The fit (none when it failed).
    pub profile_json: Option<String>,
    pub card_json: String,
    /// The personalised file, when used.
    pub policy: Option<Vec<u8>>,
}

impl Store {
    /// Records the decision for `p.subject` before `p.before_run`, unless one is recorded
    /// already: a decision is made once, and whichever was recorded first (the one the
    /// subject ran) stands. Returns whether this one was recorded.
    pub fn put_personalisation(&mut self, p: &Personalisation) -> Result<bool, WriteError> {
        let trials = serde_json::to_string(&p.fitted_trials).expect("integers serialise");
        self.conn
            .execute(
                "INSERT INTO personalisations (subject, created_unix_ms, before_run, fitted_trials_json,
                 data_sha256, seed, decision, reason, generalist_sha256, policy_sha256, profile_json,
                 card_json, policy) SELECT ?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13
                 WHERE NOT EXISTS (SELECT 1 FROM personalisations WHERE subject = ?1 AND before_run = ?3)",
                params![
                    p.subject.0,
                    p.created_unix_ms,
                    p.before_run,
                    trials,
                    p.data_sha256,
                    p.seed as i64,
                    Decision::of(p.personalised).code(),
                    p.reason,
                    p.generalist_sha256,
                    p.policy_sha256,
                    p.profile_json,
                    p.card_json,
                    p.policy,
                ],
            )
            .map(|n| n == 1)
            .map_err(|e| self.write_err("a personalisation", e))
    }

    /// The subject's decisions, oldest first.
    pub fn personalisations(
        &self,
        subject: SubjectKey,
    ) -> Result<Vec<Personalisation>, crate::StoreError> {
        use crate::Read as _;
        self.personalisations_q(subject, None)
            .reading("personalisations")
    }

    /// The decision in force at run `run` (0-based): the latest made before it.
    pub fn personalisation_for(
        &self,
        subject: SubjectKey,
        run: u32,
    ) -> Result<Option<Personalisation>, crate::StoreError> {
        use crate::Read as _;
        self.personalisations_q(subject, Some(run))
            .map(|mut v| v.pop())
            .reading("personalisations")
    }

    fn personalisations_q(
        &self,
        subject: SubjectKey,
        upto: Option<u32>,
    ) -> rusqlite::Result<Vec<Personalisation>> {
        let mut q = self.conn.prepare(
            "SELECT created_unix_ms, before_run, fitted_trials_json, data_sha256, seed, decision,
             reason, generalist_sha256, policy_sha256, profile_json, card_json, policy
             FROM personalisations WHERE subject = ?1 AND before_run <= ?2 ORDER BY before_run, id",
        )?;
        let rows = q.query_map(params![subject.0, upto.map_or(i64::MAX, i64::from)], |r| {
            let trials: String = r.get(2)?;
            let code: String = r.get(5)?;
            let decision = Decision::from_code(&code).ok_or_else(|| {
                rusqlite::Error::FromSqlConversionFailure(
                    5,
                    rusqlite::types::Type::Text,
                    format!(
                        "decision `{code}` is neither `personalised` nor `generalist`: the \
                         database was changed by hand or written by a newer version"
                    )
                    .into(),
                )
            })?;
            Ok(Personalisation {
                subject,
                created_unix_ms: r.get(0)?,
                before_run: r.get(1)?,
                fitted_trials: crate::read::json_column(2, &trials)?,
                data_sha256: r.get(3)?,
                seed: r.get::<_, i64>(4)? as u64,
                personalised: decision == Decision::Personalised,
                reason: r.get(6)?,
                generalist_sha256: r.get(7)?,
                policy_sha256: r.get(8)?,
                profile_json: r.get(9)?,
                card_json: r.get(10)?,
                policy: r.get(11)?,
            })
        })?;
        rows.collect()
    }
}
