//! The schema, one migration per version. `PRAGMA user_version` holds the version a file is
//! at; opening migrates it forward in one transaction and refuses a file newer than this
//! build knows (it would be written by a later version's rules).

use crate::GapReason;
use ar3n_session::{Arm, Interruption, InterruptionColumns};
use rusqlite::{Transaction, params};

/// One version's step: SQL, or Rust where the rows must be read and rewritten.
pub enum Migration {
    Sql(&'static str),
    Rust(fn(&Transaction) -> rusqlite::Result<()>),
}

/// Each entry takes a database from version `i` to `i + 1`.
pub const MIGRATIONS: &[Migration] = &[
    // 1: runs, trials, every servo cycle, every gain, summaries, gaps, policy swaps.
    Migration::Sql(
        "
    CREATE TABLE runs (
        id INTEGER PRIMARY KEY,
        started_unix_ms INTEGER NOT NULL,
        software_version TEXT NOT NULL,
        instance TEXT NOT NULL,
        config_toml TEXT NOT NULL
    );
    CREATE TABLE trials (
        id INTEGER PRIMARY KEY,
        run INTEGER NOT NULL REFERENCES runs(id),
        trial_id INTEGER NOT NULL,
        name TEXT NOT NULL,
        shape TEXT NOT NULL,
        assistance TEXT NOT NULL,
        patient_seed INTEGER NOT NULL,
        UNIQUE (run, trial_id)
    );
    -- One row per 1 kHz servo cycle of a trial; `tick` counts from the trial's first state.
    CREATE TABLE samples (
        trial INTEGER NOT NULL REFERENCES trials(id),
        tick INTEGER NOT NULL,
        t_ns INTEGER NOT NULL,
        x REAL NOT NULL, y REAL NOT NULL,
        xd REAL NOT NULL, yd REAL NOT NULL,
        error_cm REAL NOT NULL,
        progress_cm REAL NOT NULL,
        kappa REAL NOT NULL,
        force_x REAL NOT NULL, force_y REAL NOT NULL,
        flags INTEGER NOT NULL,
        fault INTEGER NOT NULL,
        PRIMARY KEY (trial, tick)
    ) WITHOUT ROWID;
    CREATE TABLE gains (
        run INTEGER NOT NULL REFERENCES runs(id),
        seq INTEGER NOT NULL,
        t_ns INTEGER NOT NULL,
        kappa REAL NOT NULL,
        policy_id INTEGER NOT NULL,
        PRIMARY KEY (run, seq)
    ) WITHOUT ROWID;
    -- Ticks of a trial that were never recorded, and why.
    CREATE TABLE gaps (
        trial INTEGER NOT NULL REFERENCES trials(id),
        first_tick INTEGER NOT NULL,
        ticks INTEGER NOT NULL,
        reason TEXT NOT NULL
    );
    CREATE TABLE summaries (
        trial INTEGER PRIMARY KEY REFERENCES trials(id),
        interrupted INTEGER NOT NULL,
        interruption TEXT,
        ticks INTEGER NOT NULL,
        summary_json TEXT NOT NULL
    );
    CREATE TABLE policy_swaps (
        run INTEGER NOT NULL REFERENCES runs(id),
        t_ns INTEGER NOT NULL,
        policy_id INTEGER NOT NULL
    );
    ",
    ),
    // 2: the force the device applied; a run's unique id (a restarted recorder finds its
    // run) and its subject; trials keyed by their session too (a run may hold several
    // sessions, each counting its trials from 1); studies, their concealed arms, subjects
    // and an audit log. (Foreign keys are enforced after migrating: a table is rebuilt.)
    Migration::Sql(
        "
    CREATE TABLE trials_v2 (
        id INTEGER PRIMARY KEY,
        run INTEGER NOT NULL REFERENCES runs(id),
        session INTEGER NOT NULL,
        trial_id INTEGER NOT NULL,
        name TEXT NOT NULL,
        shape TEXT NOT NULL,
        assistance TEXT NOT NULL,
        patient_seed INTEGER NOT NULL,
        blinded INTEGER NOT NULL DEFAULT 0,
        UNIQUE (run, session, trial_id)
    );
    INSERT INTO trials_v2 SELECT id, run, 0, trial_id, name, shape, assistance, patient_seed, 0
        FROM trials;
    DROP TABLE trials;
    ALTER TABLE trials_v2 RENAME TO trials;
    ALTER TABLE samples ADD COLUMN applied_x REAL NOT NULL DEFAULT 0;
    ALTER TABLE samples ADD COLUMN applied_y REAL NOT NULL DEFAULT 0;
    CREATE TABLE studies (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL UNIQUE,
        created_unix_ms INTEGER NOT NULL,
        protocol_toml TEXT NOT NULL,
        allocation_seed INTEGER NOT NULL,
        block_size INTEGER NOT NULL,
        unblinded_unix_ms INTEGER,
        unblinded_by TEXT
    );
    -- What each arm label means: read only by the runner (to assist) and after unblinding.
    CREATE TABLE arms (
        study INTEGER NOT NULL REFERENCES studies(id),
        label TEXT NOT NULL,
        assistance TEXT NOT NULL,
        PRIMARY KEY (study, label)
    ) WITHOUT ROWID;
    -- Pseudonymous: a code, never a name or a birth date.
    CREATE TABLE subjects (
        id INTEGER PRIMARY KEY,
        study INTEGER NOT NULL REFERENCES studies(id),
        code TEXT NOT NULL,
        enrolled_unix_ms INTEGER NOT NULL,
        allocation_index INTEGER NOT NULL,
        arm TEXT NOT NULL,
        patient_seed INTEGER NOT NULL,
        UNIQUE (study, code),
        UNIQUE (study, allocation_index)
    );
    CREATE TABLE study_events (
        study INTEGER NOT NULL REFERENCES studies(id),
        unix_ms INTEGER NOT NULL,
        event TEXT NOT NULL
    );
    ALTER TABLE runs ADD COLUMN uid TEXT;
    ALTER TABLE runs ADD COLUMN subject INTEGER REFERENCES subjects(id);
    CREATE UNIQUE INDEX runs_uid ON runs(uid);
    -- A restarted policy daemon counts its gains from 1 again: key them by time too.
    CREATE TABLE gains_v2 (
        run INTEGER NOT NULL REFERENCES runs(id),
        seq INTEGER NOT NULL,
        t_ns INTEGER NOT NULL,
        kappa REAL NOT NULL,
        policy_id INTEGER NOT NULL,
        PRIMARY KEY (run, t_ns, seq)
    ) WITHOUT ROWID;
    INSERT INTO gains_v2 SELECT run, seq, t_ns, kappa, policy_id FROM gains;
    DROP TABLE gains;
    ALTER TABLE gains_v2 RENAME TO gains;
    -- A restarted recorder is given the policy's current state again: one row per swap.
    DELETE FROM policy_swaps WHERE rowid NOT IN
        (SELECT MIN(rowid) FROM policy_swaps GROUP BY run, t_ns, policy_id);
    CREATE UNIQUE INDEX policy_swaps_once ON policy_swaps(run, t_ns, policy_id);
    ",
    ),
    // 3: trials recorded at every k-th tick (offline cohorts: a 100-subject cohort at 1 kHz
    // would be gigabytes); a virtual cohort's sensitivity grid, each cell's per-subject
    // T1→T3 changes per arm.
    Migration::Sql(
        "
    ALTER TABLE trials ADD COLUMN sample_every INTEGER NOT NULL DEFAULT 1;
    CREATE TABLE sensitivity (
        study INTEGER NOT NULL REFERENCES studies(id),
        learning_scale REAL NOT NULL,
        slacking_scale REAL NOT NULL,
        arm TEXT NOT NULL,
        changes_json TEXT NOT NULL,
        created_unix_ms INTEGER NOT NULL,
        PRIMARY KEY (study, learning_scale, slacking_scale, arm)
    ) WITHOUT ROWID;
    ",
    ),
    // 4: a trial's interruption as its kind and parameters in columns of their own (it was
    // the task's sentence, and blinding matched words of it); whether the summary that
    // came with the trial's end could be read.
    Migration::Rust(typed_interruptions),
    // 5: personalised policies (issue 24): each decision for a subject, with what it was
    // fitted to, its figures and the file the subject runs. Read only by the runner and
    // after unblinding (a row tells the subject's arm).
    Migration::Sql(
        "
    CREATE TABLE personalisations (
        id INTEGER PRIMARY KEY,
        subject INTEGER NOT NULL REFERENCES subjects(id),
        created_unix_ms INTEGER NOT NULL,
        -- Before which trial (0-based run index) the decision took effect.
        before_run INTEGER NOT NULL,
        fitted_trials_json TEXT NOT NULL,
        data_sha256 TEXT NOT NULL,
        seed INTEGER NOT NULL,
        -- 'personalised' or 'generalist'.
        decision TEXT NOT NULL,
        reason TEXT,
        generalist_sha256 TEXT NOT NULL,
        -- The file the subject runs from `before_run` on (the generalist's when kept).
        policy_sha256 TEXT NOT NULL,
        profile_json TEXT,
        card_json TEXT NOT NULL,
        -- The personalised file, when it is the one used.
        policy BLOB
    );
    CREATE INDEX personalisations_subject ON personalisations(subject, before_run);
    ",
    ),
    // 6: patients outside any study and their courses of therapy (issue 25). A course's
    // sessions are held as subjects of a study of its own (`studies.course = 1`, one
    // unconcealed arm, never listed with the studies), so that the runner, the recorder,
    // the measures and the exports treat a session as they treat a study subject's.
    Migration::Sql(
        "
    ALTER TABLE studies ADD COLUMN course INTEGER NOT NULL DEFAULT 0;
    -- Pseudonymous, as subjects are; a code collides with another whatever its case.
    CREATE TABLE patients (
        id INTEGER PRIMARY KEY,
        code TEXT NOT NULL UNIQUE COLLATE NOCASE,
        created_unix_ms INTEGER NOT NULL,
        -- The virtual patient's seed (the simulated device, offline sessions).
        patient_seed INTEGER NOT NULL
    );
    CREATE TABLE courses (
        patient INTEGER PRIMARY KEY REFERENCES patients(id),
        study INTEGER NOT NULL UNIQUE REFERENCES studies(id),
        -- The plan as given (`paper`, `paper-short` or a file's path); its text is the study's.
        plan TEXT NOT NULL,
        assistance TEXT NOT NULL,
        -- YYYY-MM-DD, local dates: a session is a day's.
        start_date TEXT NOT NULL,
        weekdays TEXT NOT NULL,
        weeks INTEGER NOT NULL
    );
    -- A session held (or begun) on a day: the slot of the schedule it is, and the subject
    -- of the course's study whose runs hold its trials.
    CREATE TABLE course_sessions (
        patient INTEGER NOT NULL REFERENCES patients(id),
        slot INTEGER NOT NULL,
        scheduled_date TEXT NOT NULL,
        held_date TEXT NOT NULL,
        subject INTEGER NOT NULL UNIQUE REFERENCES subjects(id),
        started_unix_ms INTEGER NOT NULL,
        -- A virtual patient's learning at the session's end (JSON), carried into the next.
        virtual_state_json TEXT,
        PRIMARY KEY (patient, slot)
    ) WITHOUT ROWID;
    ",
    ),
    // 7: a gap's reason as its kind (issue 34), the sentences of versions 1–6 read back.
    Migration::Rust(typed_gap_reasons),
    // 8: an arm's assistance as its kind and parameters (issue 34), the labels of versions
    // 1–7 read back; a course's assistance is its study's one arm (no second copy).
    Migration::Rust(typed_arms),
    // 9: the online layer's factor on each gain (issue 36; 1 where it was off, and in
    // every file before it).
    Migration::Sql("ALTER TABLE gains ADD COLUMN scale REAL NOT NULL DEFAULT 1.0;"),
];

/// Version 8: each arm's label (`er`, `const:0.25`, `personalised`, …) read back as its
/// kind and parameters. Every version wrote those labels from a parsed arm, so a label that does not
/// parse was changed by hand: the migration stops, naming it, and the file is left as it was.
fn typed_arms(tx: &Transaction) -> rusqlite::Result<()> {
    tx.execute_batch(
        "
        ALTER TABLE arms ADD COLUMN kind TEXT NOT NULL DEFAULT '';
        -- The mode's parameters (ar3n_session::ArmColumns): a constant's κ, a dead band's
        -- or a tunnel's width in cm, a fading schedule's start and ratio; NULL where none.
        ALTER TABLE arms ADD COLUMN param_1 REAL;
        ALTER TABLE arms ADD COLUMN param_2 REAL;
        ",
    )?;
    let rows: Vec<(i64, String, String)> = tx
        .prepare("SELECT study, label, assistance FROM arms")?
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))?
        .collect::<Result<_, _>>()?;
    let mut update = tx.prepare(
        "UPDATE arms SET kind = ?3, param_1 = ?4, param_2 = ?5 WHERE study = ?1 AND label = ?2",
    )?;
    for (study, label, text) in rows {
        let arm: Arm = text.parse().map_err(|e| {
            rusqlite::Error::SqliteFailure(
                rusqlite::ffi::Error::new(rusqlite::ffi::SQLITE_CONSTRAINT),
                Some(format!(
                    "arm `{label}` of study {study} stores `{text}`, which no version wrote \
                     ({e}); correct it with sqlite3 (`UPDATE arms SET assistance = …`) and open \
                     the file again"
                )),
            )
        })?;
        let c = arm.columns();
        update.execute(params![study, label, c.kind, c.params[0], c.params[1]])?;
    }
    tx.execute_batch(
        "
        ALTER TABLE arms DROP COLUMN assistance;
        ALTER TABLE courses DROP COLUMN assistance;
        ",
    )
}

/// Version 7: each gap's sentence read back as its kind (the one place that still reads
/// those words); words no version wrote are kept beside the kind `unknown`.
fn typed_gap_reasons(tx: &Transaction) -> rusqlite::Result<()> {
    tx.execute_batch(
        "
        ALTER TABLE gaps ADD COLUMN reason_kind TEXT NOT NULL DEFAULT 'unknown';
        -- The words of a reason whose kind is `unknown`; NULL otherwise.
        ALTER TABLE gaps ADD COLUMN reason_text TEXT;
        ",
    )?;
    let words: Vec<String> = tx
        .prepare("SELECT DISTINCT reason FROM gaps")?
        .query_map([], |r| r.get(0))?
        .collect::<Result<_, _>>()?;
    let mut update =
        tx.prepare("UPDATE gaps SET reason_kind = ?2, reason_text = ?3 WHERE reason = ?1")?;
    for w in words {
        let kind = GapReason::from_legacy_words(&w);
        let text = (kind == GapReason::Unknown).then_some(&w);
        update.execute(params![w, kind.code(), text])?;
    }
    tx.execute_batch("ALTER TABLE gaps DROP COLUMN reason;")
}

/// Version 4: the sentences of versions 1–3 read back as their kinds (the one place that
/// still reads those words), in the columns and in each summary's JSON.
fn typed_interruptions(tx: &Transaction) -> rusqlite::Result<()> {
    tx.execute_batch(
        "
        ALTER TABLE summaries ADD COLUMN interruption_kind TEXT;
        ALTER TABLE summaries ADD COLUMN interruption_ms REAL;
        ALTER TABLE summaries ADD COLUMN interruption_fault INTEGER;
        ALTER TABLE summaries ADD COLUMN interruption_action TEXT;
        ALTER TABLE summaries ADD COLUMN interruption_text TEXT;
        -- 0: the summary's JSON that came with the trial's end could not be read; the
        -- row then holds what the message's typed fields said.
        ALTER TABLE summaries ADD COLUMN summary_readable INTEGER NOT NULL DEFAULT 1;
        ",
    )?;
    let rows: Vec<(i64, String, String)> = tx
        .prepare("SELECT trial, interruption, summary_json FROM summaries WHERE interruption IS NOT NULL")?
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))?
        .collect::<Result<_, _>>()?;
    let mut update = tx.prepare(
        "UPDATE summaries SET interruption_kind = ?2, interruption_ms = ?3, interruption_fault = ?4,
         interruption_action = ?5, interruption_text = ?6, summary_json = ?7 WHERE trial = ?1",
    )?;
    for (trial, words, json) in rows {
        let i = Interruption::from_legacy_words(&words);
        let InterruptionColumns {
            kind,
            ms,
            fault,
            action,
            text,
        } = i.to_columns();
        let json = match serde_json::from_str::<serde_json::Value>(&json) {
            Ok(mut v) if v.get("interruption").is_some() => {
                v["interruption"] = serde_json::to_value(&i).expect("an interruption serialises");
                v.to_string()
            }
            _ => json,
        };
        update.execute(params![trial, kind, ms, fault, action, text, json])?;
    }
    tx.execute_batch("ALTER TABLE summaries DROP COLUMN interruption;")
}

/// The version this build writes.
pub const VERSION: i64 = MIGRATIONS.len() as i64;
