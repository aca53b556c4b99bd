//! The study database: every 1 kHz servo cycle of every trial, every 50 Hz gain, every trial's
//! summary, every gap and policy swap, with the software version and configuration of each
//! run, in one SQLite file (WAL, batched transactions, a versioned schema with migrations).
//!
//! No IPC and no clock: the recorder daemon feeds it what it receives, the offline study
//! runner what the simulator computes, the analysis reads it. Plain values in, rows out.

mod course;
mod error;
mod export;
mod personal;
mod read;
mod records;
mod schema;
mod sensitivity;
mod study;
mod trial;

pub use course::{
    COURSE_ARM, CourseError, CourseRow, CourseSessionRow, NewPatient, PatientRow, course_study_name,
};
pub(crate) use error::Read;
pub use error::{OpenError, SqlError, StoreError, WriteError};
pub use export::{BLINDED_KIND, ColumnType, Exported, Field, TableSink};
pub use personal::Personalisation;
pub use read::{RecordedEnd, RecordedTrial};
pub use records::{
    Batch, Completeness, Gain, RunInfo, RunKey, Sample, StudyKey, SubjectKey, Summary, TrialInfo,
    TrialKey,
};
pub use schema::VERSION;
pub use sensitivity::SensitivityRow;
pub use study::{NewStudy, StudyError, StudyRow, SubjectRow, SubjectTrial};
pub use trial::{GapReason, TrialRecorder};

use ar3n_session::Interruption;
use rusqlite::{Connection, ErrorCode, OptionalExtension, params};

use std::path::{Path, PathBuf};

pub struct Store {
    conn: Connection,
    path: PathBuf,
}

impl Store {
    /// Opens (creating) `path`, in WAL mode, migrated to [`VERSION`].
    pub fn open(path: &Path) -> Result<Store, OpenError> {
        let open = |source| OpenError::Open {
            path: path.to_owned(),
            source: SqlError(source),
        };
        let conn = Connection::open(path).map_err(open)?;
        // WAL: readers (the analysis, `ar3n study status`) never block the writer; NORMAL
        // sync: a power cut may lose the last transaction, never corrupt the file.
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(open)?;
        conn.pragma_update(None, "synchronous", "NORMAL")
            .map_err(open)?;
        // The recorder and `ar3n study` may write the same file: wait for the other's
        // transaction (they are short) rather than fail.
        conn.busy_timeout(std::time::Duration::from_secs(5))
            .map_err(open)?;
        // Off while migrating (rusqlite's bundled SQLite enforces them by default): a
        // migration may rebuild a table that others refer to.
        conn.pragma_update(None, "foreign_keys", "OFF")
            .map_err(open)?;
        let mut store = Store {
            conn,
            path: path.to_owned(),
        };
        store.migrate()?;
        store
            .conn
            .pragma_update(None, "foreign_keys", "ON")
            .map_err(|source| OpenError::Open {
                path: path.to_owned(),
                source: SqlError(source),
            })?;
        Ok(store)
    }

    fn migrate(&mut self) -> Result<(), OpenError> {
        let found: i64 = self
            .conn
            .pragma_query_value(None, "user_version", |r| r.get(0))
            .map_err(|source| OpenError::Open {
                path: self.path.clone(),
                source: SqlError(source),
            })?;
        if found > VERSION {
            return Err(OpenError::Newer {
                path: self.path.clone(),
                found,
                supported: VERSION,
            });
        }
        let err = |source| OpenError::Migrate {
            path: self.path.clone(),
            from: found,
            to: VERSION,
            source: SqlError(source),
        };
        if found == VERSION {
            return Ok(());
        }
        // Immediate: a second process opening the file at the same time waits, then finds
        // it migrated (the version is read again under the lock).
        let tx = self
            .conn
            .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)
            .map_err(err)?;
        let found: i64 = tx
            .pragma_query_value(None, "user_version", |r| r.get(0))
            .map_err(err)?;
        for (i, step) in schema::MIGRATIONS.iter().enumerate().skip(found as usize) {
            match step {
                schema::Migration::Sql(sql) => tx.execute_batch(sql),
                schema::Migration::Rust(f) => f(&tx),
            }
            .map_err(err)?;
            tx.pragma_update(None, "user_version", i as i64 + 1)
                .map_err(err)?;
        }
        // A rebuilt table must leave every reference whole.
        let broken: Option<String> = tx
            .query_row("PRAGMA foreign_key_check", [], |r| r.get(0))
            .optional()
            .map_err(err)?;
        if let Some(table) = broken {
            return Err(err(rusqlite::Error::SqliteFailure(
                rusqlite::ffi::Error::new(rusqlite::ffi::SQLITE_CONSTRAINT_FOREIGNKEY),
                Some(format!(
                    "migrating left a broken reference in table {table}"
                )),
            )));
        }
        tx.commit().map_err(err)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The schema version of the open file.
    pub fn version(&self) -> i64 {
        self.conn
            .pragma_query_value(None, "user_version", |r| r.get(0))
            .unwrap_or(0)
    }

    fn write_err(&self, what: &'static str, source: rusqlite::Error) -> WriteError {
        let path = self.path.clone();
        match source.sqlite_error_code() {
            Some(ErrorCode::DiskFull) => WriteError::Full { path },
            Some(ErrorCode::ReadOnly | ErrorCode::CannotOpen | ErrorCode::PermissionDenied) => {
                WriteError::ReadOnly {
                    path,
                    source: SqlError(source),
                }
            }
            _ => WriteError::Other {
                path,
                what,
                source: SqlError(source),
            },
        }
    }

    /// The run's row: made, or found by its uid (a restarted recorder).
    pub fn begin_run(&mut self, run: &RunInfo) -> Result<RunKey, WriteError> {
        if let Some(uid) = &run.uid {
            let found: Option<i64> = self
                .conn
                .query_row("SELECT id FROM runs WHERE uid = ?1", [uid], |r| r.get(0))
                .optional()
                .map_err(|e| self.write_err("a run", e))?;
            if let Some(id) = found {
                return Ok(RunKey(id));
            }
        }
        self.conn
            .execute(
                "INSERT INTO runs (started_unix_ms, software_version, instance, config_toml, uid, subject)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![
                    run.started_unix_ms,
                    run.software_version,
                    run.instance,
                    run.config_toml,
                    run.uid,
                    run.subject.map(|s| s.0)
                ],
            )
            .map_err(|e| self.write_err("a run", e))?;
        Ok(RunKey(self.conn.last_insert_rowid()))
    }

    /// The trial's row (made on first sight); with the last tick already recorded when a
    /// restarted recorder meets a trial it had begun.
    pub fn trial(
        &mut self,
        run: RunKey,
        t: &TrialInfo,
    ) -> Result<(TrialKey, Option<u64>), WriteError> {
        let existing: Option<i64> = self
            .conn
            .query_row(
                "SELECT id FROM trials WHERE run = ?1 AND session = ?2 AND trial_id = ?3",
                params![run.0, t.session as i64, t.trial_id as i64],
                |r| r.get(0),
            )
            .optional()
            .map_err(|e| self.write_err("a trial", e))?;
        if let Some(id) = existing {
            let last: Option<i64> = self
                .conn
                .query_row(
                    "SELECT MAX(t) FROM (SELECT MAX(tick) AS t FROM samples WHERE trial = ?1
                     UNION ALL SELECT MAX(first_tick + ticks - 1) FROM gaps WHERE trial = ?1)",
                    [id],
                    |r| r.get(0),
                )
                .map_err(|e| self.write_err("a trial", e))?;
            return Ok((TrialKey(id), last.map(|l| l as u64)));
        }
        self.conn
            .execute(
                "INSERT INTO trials (run, session, trial_id, name, shape, assistance, patient_seed, blinded)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                params![
                    run.0,
                    t.session as i64,
                    t.trial_id as i64,
                    t.name,
                    t.shape,
                    t.assistance,
                    t.patient_seed as i64,
                    t.blinded
                ],
            )
            .map_err(|e| self.write_err("a trial", e))?;
        Ok((TrialKey(self.conn.last_insert_rowid()), None))
    }

    /// Writes `batch` in one transaction and empties it; on an error nothing of it is
    /// written and the batch is kept (to retry, or to count as lost).
    pub fn write(&mut self, batch: &mut Batch) -> Result<(), WriteError> {
        self.write_tx(batch)
            .map_err(|e| self.write_err("a batch of samples", e))?;
        batch.samples.clear();
        batch.gains.clear();
        batch.gaps.clear();
        batch.swaps.clear();
        Ok(())
    }

    fn write_tx(&mut self, b: &Batch) -> rusqlite::Result<()> {
        let tx = self.conn.transaction()?;
        {
            let mut s = tx.prepare_cached(
                "INSERT OR IGNORE INTO samples VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16)",
            )?;
            for (t, tick, x) in &b.samples {
                s.execute(params![
                    t.0,
                    *tick as i64,
                    x.t_ns as i64,
                    x.position[0],
                    x.position[1],
                    x.desired[0],
                    x.desired[1],
                    x.error_cm,
                    x.progress_cm,
                    x.kappa,
                    x.force[0],
                    x.force[1],
                    x.flags,
                    x.fault,
                    x.applied[0],
                    x.applied[1]
                ])?;
            }
            let mut g =
                tx.prepare_cached("INSERT OR IGNORE INTO gains (run, seq, t_ns, kappa, policy_id, scale) VALUES (?1, ?2, ?3, ?4, ?5, ?6)")?;
            for (r, x) in &b.gains {
                g.execute(params![
                    r.0,
                    x.seq as i64,
                    x.t_ns as i64,
                    x.kappa,
                    x.policy_id as i64,
                    x.scale
                ])?;
            }
            let mut gap = tx.prepare_cached(
                "INSERT INTO gaps (trial, first_tick, ticks, reason_kind) VALUES (?1, ?2, ?3, ?4)",
            )?;
            for (t, first, n, why) in &b.gaps {
                gap.execute(params![t.0, *first as i64, *n as i64, why.code()])?;
            }
            let mut sw =
                tx.prepare_cached("INSERT OR IGNORE INTO policy_swaps VALUES (?1, ?2, ?3)")?;
            for (r, t, id) in &b.swaps {
                sw.execute(params![r.0, *t as i64, *id as i64])?;
            }
        }
        tx.commit()
    }

    /// The trial's end (its summary as the task wrote it).
    pub fn finish(&mut self, trial: TrialKey, s: &Summary) -> Result<(), WriteError> {
        self.finish_tx(trial, s)
            .map_err(|e| self.write_err("a summary", e))
    }

    fn finish_tx(&mut self, trial: TrialKey, s: &Summary) -> rusqlite::Result<()> {
        let tx = self.conn.transaction()?;
        let i = s.interruption.as_ref().map(Interruption::to_columns);
        let i = i.as_ref();
        tx.execute(
            "INSERT OR REPLACE INTO summaries (trial, interrupted, ticks, summary_json,
             interruption_kind, interruption_ms, interruption_fault, interruption_action,
             interruption_text, summary_readable)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
            params![
                trial.0,
                s.interrupted,
                s.ticks as i64,
                s.json,
                i.map(|c| &c.kind),
                i.and_then(|c| c.ms),
                i.and_then(|c| c.fault),
                i.and_then(|c| c.action.as_ref()),
                i.and_then(|c| c.text.as_ref()),
                s.readable,
            ],
        )?;
        if let Some(i) = &s.info {
            tx.execute(
                "UPDATE trials SET name = ?2, shape = ?3, assistance = ?4, patient_seed = ?5,
                 blinded = ?6 WHERE id = ?1",
                params![
                    trial.0,
                    i.name,
                    i.shape,
                    i.assistance,
                    i.patient_seed as i64,
                    i.blinded
                ],
            )?;
        }
        tx.commit()
    }

    /// Whether the trial's summary is in.
    pub fn is_finished(&self, trial: TrialKey) -> Result<bool, crate::StoreError> {
        use crate::Read as _;
        self.is_finished_q(trial).reading("is finished")
    }

    fn is_finished_q(&self, trial: TrialKey) -> rusqlite::Result<bool> {
        self.conn
            .query_row(
                "SELECT 1 FROM summaries WHERE trial = ?1",
                [trial.0],
                |_| Ok(()),
            )
            .optional()
            .map(|r| r.is_some())
    }

    /// The trial's samples and gaps within the ticks its summary says it ran (the servo's
    /// cycles after the task's end are kept but are not part of the trial).
    pub fn completeness(&self, trial: TrialKey) -> Result<Completeness, crate::StoreError> {
        use crate::Read as _;
        self.completeness_q(trial).reading("completeness")
    }

    pub(crate) fn completeness_q(&self, trial: TrialKey) -> rusqlite::Result<Completeness> {
        let ticks: Option<i64> = self
            .conn
            .query_row(
                "SELECT ticks FROM summaries WHERE trial = ?1",
                [trial.0],
                |r| r.get(0),
            )
            .optional()?;
        let end = ticks.unwrap_or(i64::MAX);
        let samples: i64 = self.conn.query_row(
            "SELECT COUNT(*) FROM samples WHERE trial = ?1 AND tick < ?2",
            [trial.0, end],
            |r| r.get(0),
        )?;
        let gap_ticks: i64 = self.conn.query_row(
            "SELECT COALESCE(SUM(MIN(ticks, ?2 - first_tick)), 0) FROM gaps
             WHERE trial = ?1 AND first_tick < ?2",
            [trial.0, end],
            |r| r.get(0),
        )?;
        let every: i64 = self.conn.query_row(
            "SELECT sample_every FROM trials WHERE id = ?1",
            [trial.0],
            |r| r.get(0),
        )?;
        Ok(Completeness {
            samples: samples as u64,
            gap_ticks: gap_ticks as u64,
            ticks: ticks.map(|t| t as u64),
            sample_every: every.max(1) as u64,
        })
    }

    /// The trial keeps only every `k`-th tick, by design (an offline cohort).
    pub fn set_sample_every(&mut self, trial: TrialKey, k: u64) -> Result<(), WriteError> {
        self.conn
            .execute(
                "UPDATE trials SET sample_every = ?2 WHERE id = ?1",
                params![trial.0, k.max(1) as i64],
            )
            .map(drop)
            .map_err(|e| self.write_err("a trial", e))
    }

    /// Caps the file at `pages` pages (of 4 KiB by default): writes past it fail as a full
    /// disk would ([`WriteError::Full`]). What the tests of a full database use.
    pub fn set_max_pages(&self, pages: i64) -> Result<(), StoreError> {
        self.conn
            .pragma_update(None, "max_page_count", pages)
            .reading("the page limit")
    }

    /// The file's size in pages.
    pub fn page_count(&self) -> Result<i64, StoreError> {
        self.conn
            .pragma_query_value(None, "page_count", |r| r.get(0))
            .reading("the page count")
    }

    /// How many runs the file holds.
    pub fn run_count(&self) -> Result<u64, StoreError> {
        self.conn
            .query_row("SELECT COUNT(*) FROM runs", [], |r| r.get::<_, i64>(0))
            .map(|n| n as u64)
            .reading("the runs")
    }

    /// Folds the write-ahead log into the file: `true` when all of it went in (`false`: a
    /// writer holds part of it), so a hash of the file is of the whole content.
    pub fn checkpoint(&self) -> Result<bool, StoreError> {
        self.conn
            .query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |r| {
                r.get::<_, i64>(0)
            })
            .map(|busy| busy == 0)
            .reading("a checkpoint")
    }

    /// The trial's samples within the ticks its summary says it ran, in tick order.
    pub fn samples(&self, trial: TrialKey) -> Result<Vec<(u64, Sample)>, StoreError> {
        let mut q = self
            .conn
            .prepare_cached(
                "SELECT s.tick, s.t_ns, s.x, s.y, s.xd, s.yd, s.error_cm, s.progress_cm, s.kappa,
                 s.force_x, s.force_y, s.applied_x, s.applied_y, s.flags, s.fault
                 FROM samples s JOIN summaries m ON m.trial = s.trial
                 WHERE s.trial = ?1 AND s.tick < m.ticks ORDER BY s.tick",
            )
            .reading("a trial's samples")?;
        let rows = q
            .query_map([trial.0], |r| {
                Ok((
                    r.get::<_, i64>(0)? as u64,
                    Sample {
                        t_ns: r.get::<_, i64>(1)? as u64,
                        position: [r.get(2)?, r.get(3)?],
                        desired: [r.get(4)?, r.get(5)?],
                        error_cm: r.get(6)?,
                        progress_cm: r.get(7)?,
                        kappa: r.get(8)?,
                        force: [r.get(9)?, r.get(10)?],
                        applied: [r.get(11)?, r.get(12)?],
                        flags: r.get(13)?,
                        fault: r.get(14)?,
                    },
                ))
            })
            .reading("a trial's samples")?;
        rows.collect::<rusqlite::Result<_>>()
            .reading("a trial's samples")
    }
}

#[cfg(test)]
mod tests;
