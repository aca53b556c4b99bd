//! The paper's analysis of a study, from the raw samples in its database: for each subject
//! the tracking error before (T1) and after (T3) training, compared at matched arc-length
//! positions ([`pairing`]) by the paired t-test or Wilcoxon's signed-rank test as
//! Shapiro–Wilk on the differences decides; for each arm the percent change with its
//! confidence interval; between the arms Welch's t-test or Mann–Whitney's U by normality,
//! with effect sizes. Arms are shown by label until the study is unblinded.

pub mod cohort;
mod load;
pub mod measures;
pub mod pairing;
pub mod practice;
pub mod progress;
mod report;

pub use report::patient::{patient_page, verdict, write_atomic, write_patient_report};
pub use report::pdf::{PdfError, print_pdf};
pub use report::write_report;

use ar3n_stats as st;
use ar3n_store::{Store, StudyRow};
use serde::Serialize;

/// Which phases to compare, and how pairs are made.
#[derive(Debug, Clone)]
pub struct Options {
    pub before: String,
    pub after: String,
    pub training: String,
    pub pair_every_cm: f64,
    /// The clinical error ceiling practice is judged against, cm (the burden: time above it).
    pub ceiling_cm: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            before: "T1".into(),
            after: "T3".into(),
            training: "T2".into(),
            pair_every_cm: 0.5,
            ceiling_cm: ar3n_core::AssistParams::default().ceiling_cm,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct SubjectResult {
    pub code: String,
    /// The arm as shown: its label, with its assistance once unblinded.
    pub arm: String,
    pub before_mean_cm: f64,
    pub before_sd_cm: f64,
    pub after_mean_cm: f64,
    pub after_sd_cm: f64,
    pub pairs: usize,
    pub shapiro_p: Option<f64>,
    pub test: Option<st::TestResult>,
    pub change_pct: f64,
    pub cohen_dz: Option<f64>,
    pub training_mean_kappa: Option<f64>,
    pub training_mean_force_n: Option<f64>,
    pub trials: usize,
    pub interrupted: usize,
    pub gap_ticks: u64,
    pub unaccounted: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct ArmResult {
    pub arm: String,
    pub subjects: usize,
    pub mean_change_pct: f64,
    pub ci95_pct: Option<(f64, f64)>,
    pub shapiro_p: Option<f64>,
    pub improved: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct Between {
    pub arms: (String, String),
    pub test: st::TestResult,
    /// The test's p-value after Holm's correction across every pair of arms.
    pub p_holm: f64,
    /// mean(first) − mean(second), percentage points, Welch's 95 % interval.
    pub difference_pct: f64,
    pub ci95_pct: Option<(f64, f64)>,
    pub hedges_g: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Analysis {
    pub study: String,
    pub protocol: String,
    pub blinded: bool,
    pub db_sha256: String,
    pub software: String,
    pub options: OptionsOut,
    pub subjects: Vec<SubjectResult>,
    pub arms: Vec<ArmResult>,
    /// Every pair of arms (one with two arms).
    pub between: Vec<Between>,
    /// A virtual cohort's power curves and sensitivity grid (`cohort`).
    pub cohort: cohort::CohortResult,
    /// Each decision of a `personalised` arm (empty while the study is blinded: a decision
    /// tells the arm).
    pub personalisations: Vec<PersonalisationOut>,
    /// Each arm's practice in the training phase: time above the ceiling, assistance,
    /// smoothness ([`practice`]).
    pub practice: Vec<practice::PracticeResult>,
    /// Problems that left a subject or arm out, in words.
    pub notes: Vec<String>,
}

/// One subject's personalisation as the report shows it.
#[derive(Debug, Clone, Serialize)]
pub struct PersonalisationOut {
    pub subject: String,
    /// Before which trial (1-based) it took effect.
    pub before_trial: u32,
    pub personalised: bool,
    pub reason: Option<String>,
    /// The gate's lower bounds of the reward gain per decision: over the generalist on the
    /// fitted patient and on the uncertainty draws, over ER on the standard population.
    pub fitted_low: Option<f64>,
    pub draws_low: Option<f64>,
    pub er_low: Option<f64>,
    pub fine_tune_s: Option<f64>,
    pub policy_sha256: String,
}

fn personalisations(
    store: &Store,
    study: &StudyRow,
    blinded: bool,
) -> Result<Vec<PersonalisationOut>, AnalyzeError> {
    let mut out = Vec::new();
    if blinded {
        return Ok(out);
    }
    for s in store.subjects(study)? {
        for p in store.personalisations(s.key)? {
            let card: serde_json::Value =
                serde_json::from_str(&p.card_json).map_err(|source| AnalyzeError::Corrupt {
                    what: format!(
                        "the model card of {}'s personalisation before trial {}",
                        s.code,
                        p.before_run + 1
                    ),
                    source,
                })?;
            let low = |k: &str, c: &str| card["gate"][k]["ci"][c].as_f64();
            out.push(PersonalisationOut {
                subject: s.code.clone(),
                before_trial: p.before_run + 1,
                personalised: p.personalised,
                reason: p.reason,
                fitted_low: low("fitted", "low"),
                draws_low: low("draws", "low"),
                er_low: low("against_er", "low"),
                fine_tune_s: card["fine_tune_s"].as_f64(),
                policy_sha256: p.policy_sha256,
            });
        }
    }
    Ok(out)
}

#[derive(Debug, Clone, Serialize)]
pub struct OptionsOut {
    pub before: String,
    pub after: String,
    pub training: String,
    pub pair_every_cm: f64,
    pub ceiling_cm: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum AnalyzeError {
    #[error(transparent)]
    Study(#[from] ar3n_store::StudyError),
    #[error("reading the study database: {0}")]
    Db(#[from] ar3n_store::StoreError),
    #[error("cannot read {path} to hash it: {source}")]
    Hash {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("writing the report: {0}")]
    Write(String),
    #[error(
        "{what} in the study database is not valid JSON ({source}): the database was changed by hand or is damaged"
    )]
    Corrupt {
        what: String,
        #[source]
        source: serde_json::Error,
    },
}

/// What the analysis drew its figures from, per subject.
pub struct Figures {
    pub data: Vec<load::SubjectData>,
    pub labels: Vec<(String, String)>,
    /// κ would tell the arm: figures show the force instead.
    pub blinded: bool,
}

fn mean_sd(x: &[f64]) -> (f64, f64) {
    if x.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    (st::mean(x), if x.len() > 1 { st::sd(x) } else { 0.0 })
}

/// The arm as shown: its label, and its assistance once the study is unblinded.
fn arm_shown(label: &str, arms: &[(String, ar3n_session::Arm)]) -> String {
    match arms.iter().find(|(l, _)| l == label) {
        Some((_, a)) => format!("{label} ({})", a.label()),
        None => label.to_owned(),
    }
}

/// One subject's comparison of `opt.before` against `opt.after`; `None` (with a note) when
/// either phase is missing.
fn subject_result(
    d: &load::SubjectData,
    opt: &Options,
    arms: &[(String, ar3n_session::Arm)],
    blinded: bool,
    notes: &mut Vec<String>,
) -> Option<SubjectResult> {
    type Tracings<'a> = Vec<(&'a str, &'a [pairing::Point])>;
    let of = |phase: &str| -> Tracings {
        d.tracings
            .iter()
            .filter(|t| t.phase == phase)
            .map(|t| (t.shape.as_str(), t.points.as_slice()))
            .collect()
    };
    let (before, after) = (of(&opt.before), of(&opt.after));
    if before.is_empty() || after.is_empty() {
        notes.push(format!(
            "{}: no {} or no {} recorded yet; left out",
            d.subject.code, opt.before, opt.after
        ));
        return None;
    }
    let all = |v: &Tracings| -> Vec<f64> {
        v.iter()
            .flat_map(|(_, p)| p.iter().map(|q| q.error_cm))
            .collect()
    };
    let (eb, ea) = (all(&before), all(&after));
    if eb.is_empty() || ea.is_empty() {
        notes.push(format!(
            "{}: {} or {} has no samples recorded; left out",
            d.subject.code, opt.before, opt.after
        ));
        return None;
    }
    let (bm, bs) = mean_sd(&eb);
    let (am, asd) = mean_sd(&ea);
    let (pb, pa) = pairing::matched_pairs(&before, &after, opt.pair_every_cm);
    let diffs: Vec<f64> = pa.iter().zip(&pb).map(|(a, b)| a - b).collect();
    let tested = st::paired_by_normality(&pa, &pb).ok();
    let training: Vec<&pairing::Point> = d
        .tracings
        .iter()
        .filter(|t| t.phase == opt.training)
        .flat_map(|t| t.points.iter())
        .collect();
    let tmean = |f: fn(&pairing::Point) -> f64| {
        (!training.is_empty())
            .then(|| training.iter().map(|p| f(p)).sum::<f64>() / training.len() as f64)
    };
    Some(SubjectResult {
        code: d.subject.code.clone(),
        arm: arm_shown(&d.subject.arm, arms),
        before_mean_cm: bm,
        before_sd_cm: bs,
        after_mean_cm: am,
        after_sd_cm: asd,
        pairs: pb.len(),
        shapiro_p: tested.map(|(sw, _)| sw.p),
        test: tested.map(|(_, t)| t),
        change_pct: st::percent_change(bm, am),
        cohen_dz: (diffs.len() > 1).then(|| st::cohen_dz(&diffs)),
        // κ would tell the arm (a constant, zero under ER): not shown while blinded.
        training_mean_kappa: if blinded { None } else { tmean(|p| p.kappa) },
        training_mean_force_n: tmean(|p| p.force_n),
        trials: d.tracings.len(),
        interrupted: d.tracings.iter().filter(|t| t.interrupted).count(),
        gap_ticks: d.tracings.iter().map(|t| t.gap_ticks).sum(),
        unaccounted: d.tracings.iter().filter(|t| !t.accounted).count(),
    })
}

/// Each arm's percent changes, and their summary.
fn arm_result(shown: &str, subjects: &[SubjectResult]) -> (ArmResult, Vec<f64>) {
    let of: Vec<&SubjectResult> = subjects.iter().filter(|s| s.arm == shown).collect();
    let c: Vec<f64> = of.iter().map(|s| s.change_pct).collect();
    let r = ArmResult {
        arm: shown.to_owned(),
        subjects: c.len(),
        mean_change_pct: if c.is_empty() { f64::NAN } else { st::mean(&c) },
        ci95_pct: st::mean_ci95(&c),
        shapiro_p: st::shapiro_wilk(&c).ok().map(|r| r.p),
        improved: of
            .iter()
            .filter(|s| s.change_pct < 0.0 && s.test.is_some_and(|t| t.p < 0.05))
            .count(),
    };
    (r, c)
}

/// Every pair of arms compared, with Holm's correction across the pairs.
fn between(changes: &[(String, Vec<f64>)], notes: &mut Vec<String>) -> Vec<Between> {
    if changes.len() < 2 {
        notes.push(format!(
            "{} arm: the between-arm test needs two",
            changes.len()
        ));
        return Vec::new();
    }
    let mut out = Vec::new();
    for (i, (a, ca)) in changes.iter().enumerate() {
        for (b, cb) in &changes[i + 1..] {
            match st::independent_by_normality(ca, cb) {
                Ok((_, _, test)) => out.push(Between {
                    arms: (a.clone(), b.clone()),
                    test,
                    p_holm: test.p,
                    difference_pct: st::mean(ca) - st::mean(cb),
                    ci95_pct: st::welch_ci95(ca, cb),
                    hedges_g: st::hedges_g(ca, cb),
                }),
                Err(e) => notes.push(format!("between {a} and {b}: {e}")),
            }
        }
    }
    let p: Vec<f64> = out.iter().map(|b| b.test.p).collect();
    for (b, h) in out.iter_mut().zip(st::holm(&p)) {
        b.p_holm = h;
    }
    out
}

pub fn analyze(
    store: &Store,
    study: &StudyRow,
    protocol_name: &str,
    db_sha256: String,
    opt: &Options,
) -> Result<(Analysis, Figures), AnalyzeError> {
    // A blinded study has no arms to show; any other failure is the database's.
    let arms = match store.arms(study) {
        Ok(arms) => arms,
        Err(ar3n_store::StudyError::Blinded(_)) => Vec::new(),
        Err(e) => return Err(e.into()),
    };
    let data = load::subjects(store, study)?;
    let mut notes = Vec::new();
    let blinded = study.unblinded.is_none();
    let subjects: Vec<SubjectResult> = data
        .iter()
        .filter_map(|d| subject_result(d, opt, &arms, blinded, &mut notes))
        .collect();
    let mut labels: Vec<String> = store.arm_labels(study.key)?;
    labels.sort();
    let (arm_results, changes): (Vec<ArmResult>, Vec<(String, Vec<f64>)>) = labels
        .iter()
        .map(|l| {
            let shown = arm_shown(l, &arms);
            let (r, c) = arm_result(&shown, &subjects);
            (r, (shown, c))
        })
        .unzip();
    let between = between(&changes, &mut notes);
    let practice: Vec<practice::PracticeResult> = labels
        .iter()
        .filter_map(|l| {
            let of: Vec<practice::SubjectPractice> = data
                .iter()
                .filter(|d| d.subject.arm == *l)
                .filter_map(|d| practice::subject(d, &opt.training, opt.ceiling_cm))
                .collect();
            practice::arm(&arm_shown(l, &arms), &of)
        })
        .collect();
    let cohort = cohort::analyze(store, study, &changes, &subjects, &arms, &mut notes)?;
    let personalisations = personalisations(store, study, blinded)?;
    let analysis = Analysis {
        study: study.name.clone(),
        protocol: protocol_name.to_owned(),
        blinded: study.unblinded.is_none(),
        db_sha256,
        software: format!("ar3n {}", env!("CARGO_PKG_VERSION")),
        options: OptionsOut {
            before: opt.before.clone(),
            after: opt.after.clone(),
            training: opt.training.clone(),
            pair_every_cm: opt.pair_every_cm,
            ceiling_cm: opt.ceiling_cm,
        },
        subjects,
        arms: arm_results,
        between,
        cohort,
        personalisations,
        practice,
        notes,
    };
    let shown_labels = labels
        .iter()
        .map(|l| (l.clone(), arm_shown(l, &arms)))
        .collect();
    Ok((
        analysis,
        Figures {
            data,
            labels: shown_labels,
            blinded,
        },
    ))
}

/// SHA-256 of the database file, after folding the WAL into it (so the hash is of the
/// whole content); it says so when a writer kept part of the WAL out (the hash is then of
/// the file without it).
pub fn db_hash(store: &Store) -> Result<String, AnalyzeError> {
    use sha2::Digest;
    let whole = store.checkpoint().unwrap_or(false);
    let bytes = std::fs::read(store.path()).map_err(|source| AnalyzeError::Hash {
        path: store.path().display().to_string(),
        source,
    })?;
    let hash = format!("{:x}", sha2::Sha256::digest(&bytes));
    Ok(if !whole {
        format!("{hash} (of the file without its WAL: a writer was recording)")
    } else {
        hash
    })
}
