//! The schema, one migration per version. `PRAGMA user_version` holds the version a file is
//! at; opening migrates it forward in one transaction and refuses a file newer than this
//! build knows (it would be written by a later version's rules).

/// Each entry takes a database from version `i` to `i + 1`.
pub const MIGRATIONS: &[&str] = &[
    // 1: runs, trials, every servo cycle, every gain, summaries, gaps, policy swaps.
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
];

/// The version this build writes.
pub const VERSION: i64 = MIGRATIONS.len() as i64;
