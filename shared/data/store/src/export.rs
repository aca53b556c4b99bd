//! Every table for pandas and R: as CSV here, and through [`TableSink`] to any other writer
//! (the Parquet export, `ar3n-export`). Until the study is unblinded, what would tell a
//! blinded trial's arm is masked here, in the one place that knows the schema, for every
//! format alike: its assistance is written as its arm label, κ is left out (the samples' and
//! the summaries' metrics), an interruption whose kind reveals the arm
//! ([`Interruption::reveals_arm`]) is written as kind `blinded`, and the arms table is left
//! out.

use crate::{Store, StoreError};
use ar3n_session::{Interruption, InterruptionColumns};
use rusqlite::types::{Value, ValueRef};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The kind a masked interruption is exported as.
pub const BLINDED_KIND: &str = "blinded";

/// One table written.
#[derive(Debug, Clone, PartialEq)]
pub struct Exported {
    pub table: &'static str,
    pub rows: u64,
    pub file: PathBuf,
}

/// A column's type, for writers that need one before the rows (Parquet).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColumnType {
    Integer,
    Real,
    Text,
}

/// One exported value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Field<'a> {
    Null,
    Integer(i64),
    Real(f64),
    Text(&'a str),
}

impl<'a> Field<'a> {
    fn from_sql(v: ValueRef<'a>) -> Field<'a> {
        match v {
            ValueRef::Null | ValueRef::Blob(_) => Field::Null,
            ValueRef::Integer(i) => Field::Integer(i),
            ValueRef::Real(f) => Field::Real(f),
            ValueRef::Text(t) => Field::Text(std::str::from_utf8(t).unwrap_or("")),
        }
    }
}

/// Where the exported tables go: each table begun with its columns, its rows, then ended.
pub trait TableSink {
    fn begin(
        &mut self,
        table: &'static str,
        columns: &[(String, ColumnType)],
    ) -> Result<(), StoreError>;
    fn row(&mut self, fields: &[Field]) -> Result<(), StoreError>;
    fn end(&mut self) -> Result<Exported, StoreError>;
}

/// The type of an exported column: SQLite's declared type, or for a computed column (the
/// masked ones) the type of the column it masks.
fn column_type(decl: Option<&str>, name: &str) -> ColumnType {
    match decl.map(str::to_ascii_uppercase).as_deref() {
        Some("INTEGER") => ColumnType::Integer,
        Some("REAL") => ColumnType::Real,
        Some(_) => ColumnType::Text,
        None => match name {
            "kappa" | "scale" => ColumnType::Real,
            "policy_id" | "session" => ColumnType::Integer,
            _ => ColumnType::Text,
        },
    }
}

/// The tables that go out as they are, and what to select from each.
fn plain_queries(blinded: bool) -> Vec<(&'static str, String)> {
    let masked = |masked: &str, plain: &str| -> String {
        if blinded {
            format!("CASE WHEN t.blinded = 1 THEN {masked} ELSE {plain} END")
        } else {
            plain.to_owned()
        }
    };
    let assistance = masked("'arm ' || sub.arm", "t.assistance");
    let kappa = masked("NULL", "x.kappa");
    let mut q = vec![
        ("studies", "SELECT id, name, created_unix_ms, protocol_toml, block_size, unblinded_unix_ms, unblinded_by FROM studies".to_string()),
        ("subjects", "SELECT id, study, code, enrolled_unix_ms, allocation_index, arm, patient_seed FROM subjects".into()),
        ("runs", "SELECT id, started_unix_ms, software_version, instance, uid, subject, config_toml FROM runs".into()),
        ("trials", format!(
            "SELECT t.id, t.run, t.session, t.trial_id, t.name, t.shape, {assistance} AS assistance, \
             t.patient_seed, t.blinded, r.subject
             FROM trials t JOIN runs r ON t.run = r.id LEFT JOIN subjects sub ON r.subject = sub.id"
        )),
        ("samples", format!(
            "SELECT x.trial, x.tick, x.t_ns, x.x, x.y, x.xd, x.yd, x.error_cm, x.progress_cm, {kappa} AS kappa, \
             x.force_x, x.force_y, x.applied_x, x.applied_y, x.flags, x.fault
             FROM samples x JOIN trials t ON x.trial = t.id"
        )),
        // Which policy answered tells a personalised subject (a second id after the break).
        (
            "gains",
            format!(
                "SELECT run, seq, t_ns, kappa, {} AS policy_id, {} AS scale FROM gains",
                if blinded { "NULL" } else { "policy_id" },
                // The online layer runs in the policy's trials only: its factor tells them.
                if blinded { "NULL" } else { "scale" }
            ),
        ),
        (
            "gaps",
            "SELECT trial, first_tick, ticks, reason_kind, reason_text FROM gaps".into(),
        ),
        ("study_events", "SELECT study, unix_ms, event FROM study_events".into()),
        // Courses of therapy: nothing in them is concealed (a course's study is unblinded).
        ("patients", "SELECT id, code, created_unix_ms, patient_seed FROM patients".into()),
        // The assistance is the course study's one arm (`arms.kind`, `param_1`, `param_2`).
        ("courses", format!(
            "SELECT patient, study, plan, \
             (SELECT kind FROM arms a WHERE a.study = courses.study AND a.label = '{arm}') AS assistance_kind, \
             (SELECT param_1 FROM arms a WHERE a.study = courses.study AND a.label = '{arm}') AS assistance_param_1, \
             (SELECT param_2 FROM arms a WHERE a.study = courses.study AND a.label = '{arm}') AS assistance_param_2, \
             start_date, weekdays, weeks FROM courses",
            arm = crate::COURSE_ARM
        )),
        ("sessions", "SELECT cs.patient, p.code AS patient_code, cs.slot + 1 AS session, cs.scheduled_date, \
                      cs.held_date, cs.subject, cs.started_unix_ms \
                      FROM course_sessions cs JOIN patients p ON p.id = cs.patient".into()),
    ];
    if !blinded {
        q.push((
            "arms",
            "SELECT study, label, kind, param_1, param_2 FROM arms".into(),
        ));
        // A swap in the break, or a personalisation at all, tells a subject's arm.
        q.push((
            "policy_swaps",
            "SELECT run, t_ns, policy_id FROM policy_swaps".into(),
        ));
        q.push((
            "personalisations",
            "SELECT p.id, p.subject, p.created_unix_ms, p.before_run, p.fitted_trials_json, \
             p.data_sha256, p.seed, p.decision, p.reason, p.generalist_sha256, p.policy_sha256, \
             p.profile_json, p.card_json FROM personalisations p"
                .into(),
        ));
    }
    q
}

/// The rows of `table` that belong to `study` (a `WHERE` clause for its query in
/// [`plain_queries`]); every row when no study is given.
fn scope(table: &str, study: Option<crate::StudyKey>) -> String {
    let Some(crate::StudyKey(s)) = study else {
        return String::new();
    };
    let subjects = format!("(SELECT id FROM subjects WHERE study = {s})");
    let runs = format!("(SELECT id FROM runs WHERE subject IN {subjects})");
    let trials = format!("(SELECT id FROM trials WHERE run IN {runs})");
    let patients = format!("(SELECT patient FROM courses WHERE study = {s})");
    match table {
        "studies" => format!(" WHERE id = {s}"),
        "subjects" | "study_events" | "arms" | "courses" => format!(" WHERE study = {s}"),
        "runs" => format!(" WHERE subject IN {subjects}"),
        "trials" => format!(" WHERE r.subject IN {subjects}"),
        "samples" => format!(" WHERE x.trial IN {trials}"),
        "gains" | "policy_swaps" => format!(" WHERE run IN {runs}"),
        "gaps" => format!(" WHERE trial IN {trials}"),
        "personalisations" => format!(" WHERE p.subject IN {subjects}"),
        "summaries" => format!(" WHERE r.subject IN {subjects}"),
        "patients" => format!(" WHERE id IN {patients}"),
        "sessions" => format!(" WHERE cs.patient IN {patients}"),
        other => unreachable!("the export's table `{other}` has no scope"),
    }
}

const SUMMARY_COLUMNS: [(&str, ColumnType); 11] = [
    ("trial", ColumnType::Integer),
    ("interrupted", ColumnType::Integer),
    ("interruption", ColumnType::Text),
    ("interruption_kind", ColumnType::Text),
    ("interruption_ms", ColumnType::Real),
    ("interruption_fault", ColumnType::Integer),
    ("interruption_action", ColumnType::Text),
    ("interruption_text", ColumnType::Text),
    ("summary_readable", ColumnType::Integer),
    ("ticks", ColumnType::Integer),
    ("summary_json", ColumnType::Text),
];

fn csv_field(v: &Field) -> String {
    let s = match *v {
        Field::Null => return String::new(),
        Field::Integer(i) => return i.to_string(),
        Field::Real(f) => return format!("{f:?}"),
        Field::Text(t) => t,
    };
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_owned()
    }
}

/// A summary's JSON with what would tell the arm masked: its assistance as the arm label,
/// κ's metrics left out, an interruption that reveals the arm as kind `blinded`.
/// JSON that does not parse (a summary recorded unreadable) is left out whole.
fn masked_json(json: &str, arm: &str) -> String {
    let Ok(mut v) = serde_json::from_str::<serde_json::Value>(json) else {
        return String::new();
    };
    if let Some(o) = v.as_object_mut() {
        o.insert("assistance".into(), format!("arm {arm}").into());
        if let Some(i) = o.get("interruption") {
            let reveals =
                serde_json::from_value::<Interruption>(i.clone()).map_or(true, |i| i.reveals_arm());
            if reveals {
                o.insert(
                    "interruption".into(),
                    serde_json::json!({ "kind": BLINDED_KIND }),
                );
            }
        }
        if let Some(m) = o.get_mut("metrics").and_then(|m| m.as_object_mut()) {
            m.remove("mean_kappa");
            m.remove("mean_kappa_rate_sq");
        }
    }
    v.to_string()
}

/// The CSV writer: `TABLE.csv` per table in one directory.
struct CsvSink {
    dir: PathBuf,
    open: Option<Csv>,
}

/// One table's CSV file being written.
struct Csv {
    table: &'static str,
    file: PathBuf,
    partial: PathBuf,
    w: std::io::BufWriter<std::fs::File>,
    rows: u64,
}

impl Csv {
    fn io(&self, source: std::io::Error) -> StoreError {
        StoreError::Io {
            what: "write",
            path: self.partial.clone(),
            source,
        }
    }
}

impl TableSink for CsvSink {
    fn begin(
        &mut self,
        table: &'static str,
        columns: &[(String, ColumnType)],
    ) -> Result<(), StoreError> {
        let file = self.dir.join(format!("{table}.csv"));
        // Written as `.TABLE.csv.partial`, renamed when whole: a reader never sees half a table.
        let partial = self.dir.join(format!(".{table}.csv.partial"));
        let f = std::fs::File::create(&partial).map_err(|source| StoreError::Io {
            what: "write",
            path: partial.clone(),
            source,
        })?;
        let mut csv = Csv {
            table,
            file,
            partial,
            w: std::io::BufWriter::new(f),
            rows: 0,
        };
        let names: Vec<&str> = columns.iter().map(|(n, _)| n.as_str()).collect();
        writeln!(csv.w, "{}", names.join(",")).map_err(|e| csv.io(e))?;
        self.open = Some(csv);
        Ok(())
    }

    fn row(&mut self, fields: &[Field]) -> Result<(), StoreError> {
        let csv = self.open.as_mut().expect("a row after begin");
        let line: Vec<String> = fields.iter().map(csv_field).collect();
        writeln!(csv.w, "{}", line.join(",")).map_err(|e| csv.io(e))?;
        csv.rows += 1;
        Ok(())
    }

    fn end(&mut self) -> Result<Exported, StoreError> {
        let mut csv = self.open.take().expect("end after begin");
        csv.w.flush().map_err(|e| csv.io(e))?;
        std::fs::rename(&csv.partial, &csv.file).map_err(|source| StoreError::Io {
            what: "rename into place",
            path: csv.file.clone(),
            source,
        })?;
        Ok(Exported {
            table: csv.table,
            rows: csv.rows,
            file: csv.file,
        })
    }
}

impl Store {
    /// Writes every table as `TABLE.csv` into `dir` (made if missing), masked while
    /// `blinded` (a study not yet unblinded).
    pub fn export_csv(&self, dir: &Path, blinded: bool) -> Result<Vec<Exported>, StoreError> {
        std::fs::create_dir_all(dir).map_err(|source| StoreError::Io {
            what: "create",
            path: dir.to_owned(),
            source,
        })?;
        self.export_to(
            blinded,
            &mut CsvSink {
                dir: dir.to_owned(),
                open: None,
            },
        )
    }

    /// Every table into `sink`, masked while `blinded`, as [`Store::export_csv`] writes them.
    pub fn export_to(
        &self,
        blinded: bool,
        sink: &mut dyn TableSink,
    ) -> Result<Vec<Exported>, StoreError> {
        self.export_scoped(blinded, None, sink)
    }

    /// As [`Store::export_to`], only the rows of `study` (a study's, or a patient's course's)
    /// when one is given.
    pub fn export_scoped(
        &self,
        blinded: bool,
        study: Option<crate::StudyKey>,
        sink: &mut dyn TableSink,
    ) -> Result<Vec<Exported>, StoreError> {
        let mut out = Vec::new();
        for (table, sql) in plain_queries(blinded) {
            let sql = format!("{sql}{}", scope(table, study));
            out.push(self.export_query(sink, table, &sql)?);
            if table == "trials" {
                out.push(self.export_summaries(sink, blinded, study)?);
            }
        }
        Ok(out)
    }

    /// [`Store::export_csv`] of one study's (or course's) rows.
    pub fn export_csv_scoped(
        &self,
        dir: &Path,
        blinded: bool,
        study: Option<crate::StudyKey>,
    ) -> Result<Vec<Exported>, StoreError> {
        std::fs::create_dir_all(dir).map_err(|source| StoreError::Io {
            what: "create",
            path: dir.to_owned(),
            source,
        })?;
        self.export_scoped(
            blinded,
            study,
            &mut CsvSink {
                dir: dir.to_owned(),
                open: None,
            },
        )
    }

    fn export_query(
        &self,
        sink: &mut dyn TableSink,
        table: &'static str,
        sql: &str,
    ) -> Result<Exported, StoreError> {
        let err = StoreError::sql("an export");
        let mut stmt = self.conn.prepare(sql).map_err(&err)?;
        let columns: Vec<(String, ColumnType)> = stmt
            .columns()
            .iter()
            .map(|c| (c.name().to_string(), column_type(c.decl_type(), c.name())))
            .collect();
        sink.begin(table, &columns)?;
        let mut rows = stmt.query([]).map_err(&err)?;
        // A row's fields on the stack: a vector a row was 5 % of a 3.6 M-sample export.
        const MOST: usize = 32;
        assert!(
            columns.len() <= MOST,
            "{table} has more than {MOST} columns"
        );
        while let Some(row) = rows.next().map_err(&err)? {
            let mut fields = [Field::Null; MOST];
            for (i, f) in fields.iter_mut().enumerate().take(columns.len()) {
                *f = Field::from_sql(row.get_ref(i).map_err(&err)?);
            }
            sink.row(&fields[..columns.len()])?;
        }
        sink.end()
    }

    /// The summaries, masked in Rust: whether an interruption reveals the arm is its
    /// kind's to say, not a pattern over its words.
    fn export_summaries(
        &self,
        sink: &mut dyn TableSink,
        blinded: bool,
        study: Option<crate::StudyKey>,
    ) -> Result<Exported, StoreError> {
        let columns: Vec<(String, ColumnType)> = SUMMARY_COLUMNS
            .iter()
            .map(|(n, t)| (n.to_string(), *t))
            .collect();
        sink.begin("summaries", &columns)?;
        let mut stmt = self
            .conn
            .prepare(&format!(
                "SELECT s.trial, s.interrupted, s.interruption_kind, s.interruption_ms,
                 s.interruption_fault, s.interruption_action, s.interruption_text,
                 s.summary_readable, s.ticks, s.summary_json, t.blinded, sub.arm
                 FROM summaries s JOIN trials t ON s.trial = t.id JOIN runs r ON t.run = r.id
                 LEFT JOIN subjects sub ON r.subject = sub.id{} ORDER BY s.trial",
                scope("summaries", study)
            ))
            .map_err(StoreError::sql("the summaries"))?;
        let mut rows = stmt.query([]).map_err(StoreError::sql("the summaries"))?;
        while let Some(r) = rows.next().map_err(StoreError::sql("the summaries"))? {
            let get = |i| {
                r.get::<_, Value>(i)
                    .map_err(StoreError::sql("the summaries"))
            };
            let columns = crate::read::interruption_columns(r, 2)
                .map_err(StoreError::sql("the summaries"))?;
            let masked = blinded && r.get::<_, bool>(10).unwrap_or(false);
            let arm: Option<String> = r.get(11).map_err(StoreError::sql("the summaries"))?;
            let interruption = columns.as_ref().map(|c| {
                Interruption::from_columns(c).unwrap_or_else(|_| Interruption::Unrecognised {
                    text: c.kind.clone(),
                })
            });
            let hide = masked && interruption.as_ref().is_some_and(Interruption::reveals_arm);
            let (words, columns) = match (&interruption, hide) {
                (None, _) => (None, None),
                (Some(_), true) => (
                    Some(ar3n_session::BLINDED_REASON.to_string()),
                    Some(InterruptionColumns {
                        kind: BLINDED_KIND.into(),
                        ..Default::default()
                    }),
                ),
                (Some(i), false) => (Some(i.to_string()), columns),
            };
            let c = columns.unwrap_or_default();
            let json: String = r.get(9).map_err(StoreError::sql("the summaries"))?;
            let json = if masked {
                masked_json(&json, arm.as_deref().unwrap_or("?"))
            } else {
                json
            };
            let text = |s: Option<String>| s.map_or(Value::Null, Value::Text);
            let fields = [
                get(0)?,
                get(1)?,
                text(words),
                text((!c.kind.is_empty()).then(|| c.kind.clone())),
                c.ms.map_or(Value::Null, Value::Real),
                c.fault.map_or(Value::Null, |f| Value::Integer(f as i64)),
                text(c.action),
                text(c.text),
                get(7)?,
                get(8)?,
                Value::Text(json),
            ];
            let fields: Vec<Field> = fields.iter().map(|v| Field::from_sql(v.into())).collect();
            sink.row(&fields)?;
        }
        sink.end()
    }
}
