//! Every table as CSV, for pandas and R. Until the study is unblinded, what would tell a
//! blinded trial's arm is masked here, in the one place that knows the schema: its
//! assistance is written as its arm label, κ is left out (the samples' and the summaries'
//! metrics), an interruption whose kind reveals the arm ([`Interruption::reveals_arm`]) is
//! written as kind `blinded`, and the arms table is left out.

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
                "SELECT run, seq, t_ns, kappa, {} AS policy_id FROM gains",
                if blinded { "NULL" } else { "policy_id" }
            ),
        ),
        ("gaps", "SELECT trial, first_tick, ticks, reason FROM gaps".into()),
        ("study_events", "SELECT study, unix_ms, event FROM study_events".into()),
    ];
    if !blinded {
        q.push(("arms", "SELECT study, label, assistance FROM arms".into()));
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

const SUMMARY_COLUMNS: [&str; 11] = [
    "trial",
    "interrupted",
    "interruption",
    "interruption_kind",
    "interruption_ms",
    "interruption_fault",
    "interruption_action",
    "interruption_text",
    "summary_readable",
    "ticks",
    "summary_json",
];

fn csv_field(v: ValueRef) -> String {
    let s = match v {
        ValueRef::Null => return String::new(),
        ValueRef::Integer(i) => return i.to_string(),
        ValueRef::Real(f) => return format!("{f:?}"),
        ValueRef::Text(t) => String::from_utf8_lossy(t).into_owned(),
        ValueRef::Blob(b) => format!("<{} bytes>", b.len()),
    };
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s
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

/// One table's CSV file being written.
struct Csv {
    table: &'static str,
    file: PathBuf,
    w: std::io::BufWriter<std::fs::File>,
    rows: u64,
}

impl Csv {
    fn create(
        dir: &Path,
        table: &'static str,
        header: &[impl AsRef<str>],
    ) -> Result<Csv, StoreError> {
        let file = dir.join(format!("{table}.csv"));
        let f = std::fs::File::create(&file).map_err(|source| StoreError::Io {
            what: "write",
            path: file.clone(),
            source,
        })?;
        let mut csv = Csv {
            table,
            file,
            w: std::io::BufWriter::new(f),
            rows: 0,
        };
        let names: Vec<&str> = header.iter().map(AsRef::as_ref).collect();
        writeln!(csv.w, "{}", names.join(",")).map_err(|e| csv.io(e))?;
        Ok(csv)
    }

    fn io(&self, source: std::io::Error) -> StoreError {
        StoreError::Io {
            what: "write",
            path: self.file.clone(),
            source,
        }
    }

    fn row<'a>(
        &mut self,
        fields: impl IntoIterator<Item = ValueRef<'a>>,
    ) -> Result<(), StoreError> {
        let line: Vec<String> = fields.into_iter().map(csv_field).collect();
        writeln!(self.w, "{}", line.join(",")).map_err(|e| self.io(e))?;
        self.rows += 1;
        Ok(())
    }

    fn finish(mut self) -> Result<Exported, StoreError> {
        self.w.flush().map_err(|e| self.io(e))?;
        Ok(Exported {
            table: self.table,
            rows: self.rows,
            file: self.file,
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
        let mut out = Vec::new();
        for (table, sql) in plain_queries(blinded) {
            out.push(self.export_query(dir, table, &sql)?);
            if table == "trials" {
                out.push(self.export_summaries(dir, blinded)?);
            }
        }
        Ok(out)
    }

    fn export_query(
        &self,
        dir: &Path,
        table: &'static str,
        sql: &str,
    ) -> Result<Exported, StoreError> {
        let err = StoreError::sql("an export");
        let mut stmt = self.conn.prepare(sql).map_err(&err)?;
        let names: Vec<String> = stmt.column_names().iter().map(|s| s.to_string()).collect();
        let mut csv = Csv::create(dir, table, &names)?;
        let mut rows = stmt.query([]).map_err(&err)?;
        while let Some(row) = rows.next().map_err(&err)? {
            let fields: Vec<ValueRef> = (0..names.len())
                .map(|i| row.get_ref(i))
                .collect::<Result<_, _>>()
                .map_err(&err)?;
            csv.row(fields)?;
        }
        csv.finish()
    }

    /// The summaries, masked in Rust: whether an interruption reveals the arm is its
    /// kind's to say, not a pattern over its words.
    fn export_summaries(&self, dir: &Path, blinded: bool) -> Result<Exported, StoreError> {
        let mut csv = Csv::create(dir, "summaries", &SUMMARY_COLUMNS)?;
        let mut stmt = self
            .conn
            .prepare(
                "SELECT s.trial, s.interrupted, s.interruption_kind, s.interruption_ms,
                 s.interruption_fault, s.interruption_action, s.interruption_text,
                 s.summary_readable, s.ticks, s.summary_json, t.blinded, sub.arm
                 FROM summaries s JOIN trials t ON s.trial = t.id JOIN runs r ON t.run = r.id
                 LEFT JOIN subjects sub ON r.subject = sub.id ORDER BY s.trial",
            )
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
            csv.row(fields.iter().map(ValueRef::from))?;
        }
        csv.finish()
    }
}
