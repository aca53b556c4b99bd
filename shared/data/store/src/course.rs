//! Patients outside any study and their courses of therapy: a pseudonymous code, a plan
//! (a protocol), an assistance and a schedule; the sessions held, each a subject of the
//! course's own study (`studies.course = 1`, one arm, not blinded) so that a session's
//! trials are recorded, measured and exported as a study subject's are. The schedule's
//! meaning (which dates, what is missed) is `ar3n-study`'s; this is its storage.

use crate::{Store, StudyKey, SubjectKey, study::StudyRow};
use ar3n_session::Arm;
use rusqlite::{OptionalExtension, params};

/// The one arm of a course's study.
pub const COURSE_ARM: &str = "course";

/// A patient to add, with their course.
#[derive(Debug, Clone, PartialEq)]
pub struct NewPatient {
    pub code: String,
    pub created_unix_ms: i64,
    pub patient_seed: u64,
    pub plan: String,
    pub protocol_toml: String,
    pub assistance: Arm,
    /// YYYY-MM-DD.
    pub start_date: String,
    /// Comma-separated weekday names, as the schedule writes them.
    pub weekdays: String,
    pub weeks: u32,
}

#[derive(Debug, Clone, PartialEq)]
pub struct PatientRow {
    pub id: i64,
    pub code: String,
    pub created_unix_ms: i64,
    pub patient_seed: u64,
    pub course: CourseRow,
}

#[derive(Debug, Clone, PartialEq)]
pub struct CourseRow {
    /// The course's own study (its sessions are its subjects).
    pub study: StudyRow,
    pub plan: String,
    /// The course study's one arm.
    pub assistance: Arm,
    pub start_date: String,
    pub weekdays: String,
    pub weeks: u32,
}

/// A session held or begun.
#[derive(Debug, Clone, PartialEq)]
pub struct CourseSessionRow {
    /// The schedule's slot (0-based).
    pub slot: u32,
    pub scheduled_date: String,
    pub held_date: String,
    pub subject: SubjectKey,
    pub subject_code: String,
    pub started_unix_ms: i64,
    pub virtual_state_json: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum CourseError {
    #[error(
        "a patient `{have}` exists already (codes are compared without case: `{code}` would be \
         confused with it); choose another code"
    )]
    PatientExists { code: String, have: String },
    #[error("no patient `{code}` in this database (it has: {have}); `ar3n patient add` adds one")]
    NoPatient { code: String, have: String },
    #[error("{code}'s session {slot} was held already, on {held}")]
    SlotHeld {
        code: String,
        slot: u32,
        held: String,
    },
    #[error("the patients' tables: {0}")]
    Db(crate::StoreError),
    #[error(transparent)]
    Study(#[from] crate::StudyError),
}

/// SQLite's result as the course tables': crate-private, so that no rusqlite type is in
/// `CourseError`'s public API.
trait CourseSql<T> {
    fn sql(self) -> Result<T, CourseError>;
}

impl<T> CourseSql<T> for rusqlite::Result<T> {
    fn sql(self) -> Result<T, CourseError> {
        self.map_err(|e| CourseError::Db(crate::StoreError::sql("a course")(e)))
    }
}

impl From<crate::StoreError> for CourseError {
    fn from(e: crate::StoreError) -> Self {
        CourseError::Db(e)
    }
}

/// The name of a patient's course study (never shown with the studies).
pub fn course_study_name(code: &str) -> String {
    format!("course:{code}")
}

impl Store {
    /// Adds a patient and their course, in one transaction: the course's study with its one
    /// arm (unblinded from the start: a course has nothing to conceal), the patient and
    /// the course.
    pub fn add_patient(&mut self, p: &NewPatient) -> Result<PatientRow, CourseError> {
        let have: Option<String> = self
            .conn
            .query_row(
                "SELECT code FROM patients WHERE code = ?1",
                [&p.code],
                |r| r.get(0),
            )
            .optional()
            .sql()?;
        if let Some(have) = have {
            return Err(CourseError::PatientExists {
                code: p.code.clone(),
                have,
            });
        }
        let tx = self.conn.transaction().sql()?;
        tx.execute(
            "INSERT INTO studies (name, created_unix_ms, protocol_toml, allocation_seed, block_size,
                                  unblinded_unix_ms, unblinded_by, course)
             VALUES (?1, ?2, ?3, ?4, 1, ?2, 'a course (not blinded)', 1)",
            params![
                course_study_name(&p.code),
                p.created_unix_ms,
                p.protocol_toml,
                p.patient_seed as i64
            ],
        ).sql()?;
        let study = StudyKey(tx.last_insert_rowid());
        crate::study::insert_arm(&tx, study, COURSE_ARM, &p.assistance).sql()?;
        tx.execute(
            "INSERT INTO patients (code, created_unix_ms, patient_seed) VALUES (?1, ?2, ?3)",
            params![p.code, p.created_unix_ms, p.patient_seed as i64],
        )
        .sql()?;
        let patient = tx.last_insert_rowid();
        tx.execute(
            "INSERT INTO courses (patient, study, plan, start_date, weekdays, weeks)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![
                patient,
                study.0,
                p.plan,
                p.start_date,
                p.weekdays,
                p.weeks as i64
            ],
        )
        .sql()?;
        tx.execute(
            "INSERT INTO study_events VALUES (?1, ?2, ?3)",
            params![
                study.0,
                p.created_unix_ms,
                format!(
                    "course of {} created: plan {}, {} on {} for {} weeks from {}",
                    p.code,
                    p.plan,
                    p.assistance.label(),
                    p.weekdays,
                    p.weeks,
                    p.start_date
                )
            ],
        )
        .sql()?;
        tx.commit().sql()?;
        self.patient(&p.code)
    }

    /// Every patient, in the order added.
    pub fn patients(&self) -> Result<Vec<PatientRow>, CourseError> {
        let ids: Vec<String> = self
            .conn
            .prepare("SELECT code FROM patients ORDER BY id")
            .sql()?
            .query_map([], |r| r.get(0))
            .sql()?
            .collect::<Result<_, _>>()
            .sql()?;
        ids.iter().map(|c| self.patient(c)).collect()
    }

    /// The patient of `code` (compared without case).
    pub fn patient(&self, code: &str) -> Result<PatientRow, CourseError> {
        let row = self
            .conn
            .query_row(
                &format!(
                    "SELECT p.id, p.code, p.created_unix_ms, p.patient_seed, c.plan, a.kind,
                            c.start_date, c.weekdays, c.weeks, a.param_1, a.param_2, {}
                     FROM patients p JOIN courses c ON c.patient = p.id
                     JOIN studies s ON s.id = c.study
                     JOIN arms a ON a.study = c.study AND a.label = '{COURSE_ARM}'
                     WHERE p.code = ?1",
                    crate::study::STUDY_COLUMNS
                        .split(", ")
                        .map(|c| format!("s.{}", c.trim()))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                [code],
                |r| {
                    let study = crate::study::study_row_at(r, 11)?;
                    let kind: String = r.get(5)?;
                    let assistance =
                        Arm::from_columns(&kind, [r.get(9)?, r.get(10)?]).map_err(|e| {
                            rusqlite::Error::FromSqlConversionFailure(
                                5,
                                rusqlite::types::Type::Text,
                                Box::new(e),
                            )
                        })?;
                    Ok(PatientRow {
                        id: r.get(0)?,
                        code: r.get(1)?,
                        created_unix_ms: r.get(2)?,
                        patient_seed: r.get::<_, i64>(3)? as u64,
                        course: CourseRow {
                            study,
                            plan: r.get(4)?,
                            assistance,
                            start_date: r.get(6)?,
                            weekdays: r.get(7)?,
                            weeks: r.get::<_, i64>(8)? as u32,
                        },
                    })
                },
            )
            .optional()
            .sql()?;
        row.ok_or_else(|| {
            let have: Vec<String> = self
                .conn
                .prepare("SELECT code FROM patients ORDER BY id")
                .and_then(|mut q| q.query_map([], |r| r.get(0))?.collect())
                .unwrap_or_default();
            CourseError::NoPatient {
                code: code.to_owned(),
                have: if have.is_empty() {
                    "none".into()
                } else {
                    have.join(", ")
                },
            }
        })
    }

    /// The sessions held or begun, by slot.
    pub fn course_sessions(&self, p: &PatientRow) -> Result<Vec<CourseSessionRow>, CourseError> {
        self.conn
            .prepare(
                "SELECT cs.slot, cs.scheduled_date, cs.held_date, cs.subject, s.code,
                        cs.started_unix_ms, cs.virtual_state_json
                 FROM course_sessions cs JOIN subjects s ON s.id = cs.subject
                 WHERE cs.patient = ?1 ORDER BY cs.slot",
            )
            .sql()?
            .query_map([p.id], |r| {
                Ok(CourseSessionRow {
                    slot: r.get::<_, i64>(0)? as u32,
                    scheduled_date: r.get(1)?,
                    held_date: r.get(2)?,
                    subject: SubjectKey(r.get(3)?),
                    subject_code: r.get(4)?,
                    started_unix_ms: r.get(5)?,
                    virtual_state_json: r.get(6)?,
                })
            })
            .sql()?
            .collect::<Result<_, _>>()
            .sql()
    }

    /// Begins the session of `slot` on `held_date`: the course study's subject that holds
    /// its trials (`CODE-s03` for slot 2), whose virtual patient's seed is `session_seed`
    /// (the session's own noise; the patient is the patient's seed's).
    pub fn begin_course_session(
        &mut self,
        p: &PatientRow,
        slot: u32,
        scheduled_date: &str,
        held_date: &str,
        session_seed: u64,
        unix_ms: i64,
    ) -> Result<CourseSessionRow, CourseError> {
        if let Some(s) = self
            .course_sessions(p)?
            .into_iter()
            .find(|s| s.slot == slot)
        {
            return Err(CourseError::SlotHeld {
                code: p.code.clone(),
                slot: slot + 1,
                held: s.held_date,
            });
        }
        let code = format!("{}-s{:02}", p.code, slot + 1);
        let subject = self.enroll(&p.course.study, &code, unix_ms, |_| {
            (COURSE_ARM.to_owned(), session_seed)
        })?;
        self.conn
            .execute(
                "INSERT INTO course_sessions VALUES (?1, ?2, ?3, ?4, ?5, ?6, NULL)",
                params![
                    p.id,
                    slot as i64,
                    scheduled_date,
                    held_date,
                    subject.key.0,
                    unix_ms
                ],
            )
            .sql()?;
        Ok(CourseSessionRow {
            slot,
            scheduled_date: scheduled_date.to_owned(),
            held_date: held_date.to_owned(),
            subject: subject.key,
            subject_code: code,
            started_unix_ms: unix_ms,
            virtual_state_json: None,
        })
    }

    /// Keeps a virtual patient's learning at the end of a session, for the next.
    pub fn set_course_virtual_state(
        &mut self,
        p: &PatientRow,
        slot: u32,
        json: &str,
    ) -> Result<(), CourseError> {
        self.conn.execute(
            "UPDATE course_sessions SET virtual_state_json = ?3 WHERE patient = ?1 AND slot = ?2",
            params![p.id, slot as i64, json],
        ).sql()?;
        Ok(())
    }
}
