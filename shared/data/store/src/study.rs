//! The study tables: studies with their protocol and their concealed arms, pseudonymous
//! subjects with their allocation, and an audit log (creation, enrolment, sessions,
//! unblinding). What an arm label means is read only by [`Store::arm_assistance`] (the
//! runner, to assist) and, once the study is unblinded, by [`Store::arms`].

use crate::{Store, StudyKey, SubjectKey};
use ar3n_session::{Arm, UnknownArm};
use rusqlite::{OptionalExtension, params};

/// A study to create: its protocol, its arms (label → assistance, concealed) and the seed
/// of its allocation.
#[derive(Debug, Clone, PartialEq)]
pub struct NewStudy {
    pub name: String,
    pub created_unix_ms: i64,
    pub protocol_toml: String,
    pub allocation_seed: u64,
    pub block_size: u32,
    /// Label → what the arm assists with.
    pub arms: Vec<(String, Arm)>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct StudyRow {
    pub key: StudyKey,
    pub name: String,
    pub created_unix_ms: i64,
    pub protocol_toml: String,
    pub allocation_seed: u64,
    pub block_size: u32,
    /// When and by whom the arms were revealed.
    pub unblinded: Option<(i64, String)>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SubjectRow {
    pub key: SubjectKey,
    pub code: String,
    pub enrolled_unix_ms: i64,
    pub allocation_index: u32,
    /// The arm's label (never its assistance).
    pub arm: String,
    pub patient_seed: u64,
}

/// A trial of a subject's sessions, as recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct SubjectTrial {
    pub trial: crate::TrialKey,
    /// The protocol's run index (the task's trial id − 1).
    pub index: u32,
    pub name: String,
    pub shape: String,
    pub interrupted: bool,
    pub interruption: Option<ar3n_session::Interruption>,
    pub completeness: crate::Completeness,
    /// Run under the subject's arm: its assistance (κ) is not shown until the study is
    /// unblinded.
    pub blinded: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    #[error("a study named `{0}` exists already in this database; choose another name")]
    Exists(String),
    #[error("no study named `{name}` in this database (it has: {have})")]
    NoStudy { name: String, have: String },
    #[error("study `{study}` has no subject `{code}`; enrol it first (`ar3n study enroll`)")]
    NoSubject { study: String, code: String },
    #[error("study `{study}` has a subject `{code}` already")]
    SubjectExists { study: String, code: String },
    #[error("study `{0}` is still blinded; `ar3n study unblind` reveals its arms (and records it)")]
    Blinded(String),
    #[error("study `{0}` was unblinded already")]
    Unblinded(String),
    #[error("study `{study}` has no arm `{label}`")]
    NoArm { study: String, label: String },
    #[error("study `{study}`, arm `{label}`: {source}")]
    UnknownArm {
        study: String,
        label: String,
        #[source]
        source: UnknownArm,
    },
    #[error("the study database: {0}")]
    Db(crate::StoreError),
}

/// SQLite's result as the study's: a crate-private conversion, so that no rusqlite type is
/// in `StudyError`'s public API.
pub(crate) trait StudySql<T> {
    fn sql(self) -> Result<T, StudyError>;
}

impl<T> StudySql<T> for rusqlite::Result<T> {
    fn sql(self) -> Result<T, StudyError> {
        self.map_err(|e| StudyError::Db(crate::StoreError::sql("a study")(e)))
    }
}

impl From<crate::StoreError> for StudyError {
    fn from(e: crate::StoreError) -> Self {
        StudyError::Db(e)
    }
}

fn study_row(r: &rusqlite::Row) -> rusqlite::Result<StudyRow> {
    study_row_at(r, 0)
}

/// A study row from `STUDY_COLUMNS` starting at column `at`.
pub(crate) fn study_row_at(r: &rusqlite::Row, at: usize) -> rusqlite::Result<StudyRow> {
    let when: Option<i64> = r.get(at + 6)?;
    let by: Option<String> = r.get(at + 7)?;
    Ok(StudyRow {
        key: StudyKey(r.get(at)?),
        name: r.get(at + 1)?,
        created_unix_ms: r.get(at + 2)?,
        protocol_toml: r.get(at + 3)?,
        allocation_seed: r.get::<_, i64>(at + 4)? as u64,
        block_size: r.get::<_, i64>(at + 5)? as u32,
        unblinded: when.zip(by),
    })
}

/// An arm's row, in its columns.
pub(crate) fn insert_arm(
    tx: &rusqlite::Transaction,
    study: StudyKey,
    label: &str,
    arm: &Arm,
) -> rusqlite::Result<usize> {
    let c = arm.columns();
    tx.execute(
        "INSERT INTO arms (study, label, kind, param_1, param_2) VALUES (?1, ?2, ?3, ?4, ?5)",
        params![study.0, label, c.kind, c.params[0], c.params[1]],
    )
}

fn arm_of(
    study: &StudyRow,
    label: &str,
    kind: &str,
    params: [Option<f64>; 2],
) -> Result<Arm, StudyError> {
    Arm::from_columns(kind, params).map_err(|source| StudyError::UnknownArm {
        study: study.name.clone(),
        label: label.to_owned(),
        source,
    })
}

pub(crate) const STUDY_COLUMNS: &str = "id, name, created_unix_ms, protocol_toml, allocation_seed, \
                             block_size, unblinded_unix_ms, unblinded_by";

impl Store {
    pub fn create_study(&mut self, s: &NewStudy) -> Result<StudyKey, StudyError> {
        // Any study of the name, a course's too (the name is unique in the table).
        let taken: Option<i64> = self
            .conn
            .query_row("SELECT id FROM studies WHERE name = ?1", [&s.name], |r| {
                r.get(0)
            })
            .optional()
            .sql()?;
        if taken.is_some() {
            return Err(StudyError::Exists(s.name.clone()));
        }
        let tx = self.conn.transaction().sql()?;
        tx.execute(
            "INSERT INTO studies (name, created_unix_ms, protocol_toml, allocation_seed, block_size)
             VALUES (?1, ?2, ?3, ?4, ?5)",
            params![
                s.name,
                s.created_unix_ms,
                s.protocol_toml,
                s.allocation_seed as i64,
                s.block_size as i64
            ],
        ).sql()?;
        let key = StudyKey(tx.last_insert_rowid());
        for (label, arm) in &s.arms {
            insert_arm(&tx, key, label, arm).sql()?;
        }
        tx.execute(
            "INSERT INTO study_events VALUES (?1, ?2, ?3)",
            params![
                key.0,
                s.created_unix_ms,
                format!("created with {} arms", s.arms.len())
            ],
        )
        .sql()?;
        tx.commit().sql()?;
        Ok(key)
    }

    pub fn study(&self, name: &str) -> Result<StudyRow, StudyError> {
        let row = self
            .conn
            .query_row(
                &format!("SELECT {STUDY_COLUMNS} FROM studies WHERE name = ?1 AND course = 0"),
                [name],
                study_row,
            )
            .optional()
            .sql()?;
        row.ok_or_else(|| StudyError::NoStudy {
            name: name.to_owned(),
            have: self
                .studies()
                .map(|s| s.into_iter().map(|s| s.name).collect::<Vec<_>>().join(", "))
                .ok()
                .filter(|s| !s.is_empty())
                .unwrap_or_else(|| "none".into()),
        })
    }

    pub fn studies(&self) -> Result<Vec<StudyRow>, crate::StoreError> {
        use crate::Read as _;
        self.studies_q().reading("studies")
    }

    fn studies_q(&self) -> rusqlite::Result<Vec<StudyRow>> {
        let mut q = self.conn.prepare(&format!(
            "SELECT {STUDY_COLUMNS} FROM studies WHERE course = 0 ORDER BY id"
        ))?;
        q.query_map([], study_row)?.collect()
    }

    /// The arms' labels, in order (what every operator-visible output shows).
    pub fn arm_labels(&self, study: StudyKey) -> Result<Vec<String>, crate::StoreError> {
        use crate::Read as _;
        self.arm_labels_q(study).reading("arm labels")
    }

    fn arm_labels_q(&self, study: StudyKey) -> rusqlite::Result<Vec<String>> {
        let mut q = self
            .conn
            .prepare("SELECT label FROM arms WHERE study = ?1 ORDER BY label")?;
        q.query_map([study.0], |r| r.get(0))?.collect()
    }

    /// The assistance behind an arm label: for the runner alone, which assists with it and
    /// never shows it.
    pub fn arm_assistance(&self, study: &StudyRow, label: &str) -> Result<Arm, StudyError> {
        let (kind, p1, p2): (String, Option<f64>, Option<f64>) = self
            .conn
            .query_row(
                "SELECT kind, param_1, param_2 FROM arms WHERE study = ?1 AND label = ?2",
                params![study.key.0, label],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
            )
            .optional()
            .sql()?
            .ok_or_else(|| StudyError::NoArm {
                study: study.name.clone(),
                label: label.to_owned(),
            })?;
        arm_of(study, label, &kind, [p1, p2])
    }

    /// Label → assistance, once the study is unblinded.
    pub fn arms(&self, study: &StudyRow) -> Result<Vec<(String, Arm)>, StudyError> {
        if study.unblinded.is_none() {
            return Err(StudyError::Blinded(study.name.clone()));
        }
        let mut q = self
            .conn
            .prepare(
                "SELECT label, kind, param_1, param_2 FROM arms WHERE study = ?1 ORDER BY label",
            )
            .sql()?;
        type Row = (String, String, Option<f64>, Option<f64>);
        let rows: Vec<Row> = q
            .query_map([study.key.0], |r| {
                Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?))
            })
            .sql()?
            .collect::<Result<_, _>>()
            .sql()?;
        rows.into_iter()
            .map(|(label, kind, p1, p2)| {
                let arm = arm_of(study, &label, &kind, [p1, p2])?;
                Ok((label, arm))
            })
            .collect()
    }

    /// Reveals the arms, recording when and by whom; an error if already done.
    pub fn unblind(
        &mut self,
        study: &StudyRow,
        by: &str,
        unix_ms: i64,
    ) -> Result<Vec<(String, Arm)>, StudyError> {
        if study.unblinded.is_some() {
            return Err(StudyError::Unblinded(study.name.clone()));
        }
        let tx = self.conn.transaction().sql()?;
        tx.execute(
            "UPDATE studies SET unblinded_unix_ms = ?2, unblinded_by = ?3 WHERE id = ?1",
            params![study.key.0, unix_ms, by],
        )
        .sql()?;
        tx.execute(
            "INSERT INTO study_events VALUES (?1, ?2, ?3)",
            params![study.key.0, unix_ms, format!("unblinded by {by}")],
        )
        .sql()?;
        tx.commit().sql()?;
        self.arms(&self.study(&study.name)?)
    }

    /// Enrols `code` as the next subject: `allocate(index)` gives its arm label and its
    /// virtual patient's seed.
    pub fn enroll(
        &mut self,
        study: &StudyRow,
        code: &str,
        unix_ms: i64,
        allocate: impl FnOnce(u32) -> (String, u64),
    ) -> Result<SubjectRow, StudyError> {
        if self.subject(study, code).is_ok() {
            return Err(StudyError::SubjectExists {
                study: study.name.clone(),
                code: code.to_owned(),
            });
        }
        let tx = self.conn.transaction().sql()?;
        let index: i64 = tx
            .query_row(
                "SELECT COUNT(*) FROM subjects WHERE study = ?1",
                [study.key.0],
                |r| r.get(0),
            )
            .sql()?;
        let (arm, seed) = allocate(index as u32);
        tx.execute(
            "INSERT INTO subjects (study, code, enrolled_unix_ms, allocation_index, arm, patient_seed)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![study.key.0, code, unix_ms, index, arm, seed as i64],
        ).sql()?;
        let key = SubjectKey(tx.last_insert_rowid());
        tx.execute(
            "INSERT INTO study_events VALUES (?1, ?2, ?3)",
            params![study.key.0, unix_ms, format!("enrolled {code} (arm {arm})")],
        )
        .sql()?;
        tx.commit().sql()?;
        Ok(SubjectRow {
            key,
            code: code.to_owned(),
            enrolled_unix_ms: unix_ms,
            allocation_index: index as u32,
            arm,
            patient_seed: seed,
        })
    }

    pub fn subjects(&self, study: &StudyRow) -> Result<Vec<SubjectRow>, crate::StoreError> {
        use crate::Read as _;
        self.subjects_q(study).reading("subjects")
    }

    fn subjects_q(&self, study: &StudyRow) -> rusqlite::Result<Vec<SubjectRow>> {
        let mut q = self.conn.prepare(
            "SELECT id, code, enrolled_unix_ms, allocation_index, arm, patient_seed
             FROM subjects WHERE study = ?1 ORDER BY allocation_index",
        )?;
        q.query_map([study.key.0], |r| {
            Ok(SubjectRow {
                key: SubjectKey(r.get(0)?),
                code: r.get(1)?,
                enrolled_unix_ms: r.get(2)?,
                allocation_index: r.get::<_, i64>(3)? as u32,
                arm: r.get(4)?,
                patient_seed: r.get::<_, i64>(5)? as u64,
            })
        })?
        .collect()
    }

    pub fn subject(&self, study: &StudyRow, code: &str) -> Result<SubjectRow, StudyError> {
        self.subjects(study)?
            .into_iter()
            .find(|s| s.code == code)
            .ok_or_else(|| StudyError::NoSubject {
                study: study.name.clone(),
                code: code.to_owned(),
            })
    }

    pub fn log_event(
        &self,
        study: StudyKey,
        unix_ms: i64,
        event: &str,
    ) -> Result<(), crate::StoreError> {
        use crate::Read as _;
        self.log_event_q(study, unix_ms, event).reading("log event")
    }

    fn log_event_q(&self, study: StudyKey, unix_ms: i64, event: &str) -> rusqlite::Result<()> {
        self.conn
            .execute(
                "INSERT INTO study_events VALUES (?1, ?2, ?3)",
                params![study.0, unix_ms, event],
            )
            .map(|_| ())
    }

    /// Every trial of the subject's sessions that has ended (its summary in), by protocol
    /// index; a trial recorded twice (a session re-run) keeps its latest recording.
    pub fn subject_trials(
        &self,
        subject: SubjectKey,
    ) -> Result<Vec<SubjectTrial>, crate::StoreError> {
        use crate::Read as _;
        self.subject_trials_q(subject).reading("subject trials")
    }

    fn subject_trials_q(&self, subject: SubjectKey) -> rusqlite::Result<Vec<SubjectTrial>> {
        let mut q = self.conn.prepare(
            "SELECT t.id, t.trial_id, t.name, t.shape, s.interrupted, s.interruption_kind,
                    s.interruption_ms, s.interruption_fault, s.interruption_action,
                    s.interruption_text, t.blinded
             FROM trials t JOIN runs r ON t.run = r.id JOIN summaries s ON s.trial = t.id
             WHERE r.subject = ?1 ORDER BY t.trial_id, t.id",
        )?;
        type Row = (
            i64,
            i64,
            String,
            String,
            bool,
            Option<ar3n_session::Interruption>,
            bool,
        );
        let rows: Vec<Row> = q
            .query_map([subject.0], |r| {
                Ok((
                    r.get(0)?,
                    r.get(1)?,
                    r.get(2)?,
                    r.get(3)?,
                    r.get(4)?,
                    crate::read::interruption(r, 5)?,
                    r.get(10)?,
                ))
            })?
            .collect::<Result<_, _>>()?;
        let mut out: Vec<SubjectTrial> = Vec::new();
        for (id, trial_id, name, shape, interrupted, interruption, blinded) in rows {
            let t = SubjectTrial {
                trial: crate::TrialKey(id),
                index: (trial_id - 1).max(0) as u32,
                name,
                shape,
                interrupted,
                interruption,
                completeness: self.completeness_q(crate::TrialKey(id))?,
                blinded,
            };
            match out.last_mut() {
                Some(last) if last.index == t.index => *last = t,
                _ => out.push(t),
            }
        }
        Ok(out)
    }
}
