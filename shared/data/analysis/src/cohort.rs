//! What a virtual cohort adds to a study's analysis: the power of each between-arm test at
//! other numbers of subjects per arm (by resampling the cohort's subjects, `ar3n-stats`), and
//! the sensitivity grid `ar3n study sensitivity` stored (the between-arm difference of the
//! T1→T3 change over scaled learning and slacking parameters). A human study of a few
//! subjects per arm has neither: both need the cohort's many subjects.

use crate::AnalyzeError;
use ar3n_stats as st;
use ar3n_store::{Store, StudyRow};
use serde::Serialize;

/// Subjects per arm at which power is estimated.
pub const POWER_N: [usize; 16] = [2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 70, 100];
/// Resamples per point (Monte-Carlo se ≤ 0.016).
pub const POWER_REPS: usize = 1000;
/// An arm needs this many subjects before its resampled power means anything.
pub const POWER_MIN_SUBJECTS: usize = 10;

/// The paper's result (Pareek et al., T1→T3 in the human study): how many of 4 subjects per
/// arm improved significantly.
pub const PAPER_OUTCOME: &str =
    "under ER none of 4 subjects improved from T1 to T3; under AR3n 3 of 4 did";

#[derive(Debug, Clone, Serialize)]
pub struct PowerCurve {
    pub arms: (String, String),
    pub difference_pct: f64,
    pub points: Vec<st::Power>,
    /// The least n of `POWER_N` with power ≥ 0.8.
    pub n80: Option<usize>,
    /// The normal approximation's n for 80 % (pooled sd).
    pub n80_normal: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct GridCell {
    pub learning_scale: f64,
    pub slacking_scale: f64,
    pub arms: (String, String),
    pub subjects: (usize, usize),
    /// mean change of the first arm − the second's, percentage points.
    pub difference_pct: f64,
    pub ci95_pct: Option<(f64, f64)>,
    /// The same patients in both arms (the grid keeps them in order): the interval of the
    /// mean per-patient difference, t-based.
    pub paired_ci95_pct: Option<(f64, f64)>,
}

/// Two arms compared on the same virtual patients (codes `V001-A`, `V001-B`, …): what a
/// simulation can do and a human study cannot.
#[derive(Debug, Clone, Serialize)]
pub struct PairedArms {
    pub arms: (String, String),
    pub patients: usize,
    /// mean over patients of (first arm's change − second's), percentage points.
    pub difference_pct: f64,
    pub ci95_pct: Option<(f64, f64)>,
    /// Shapiro–Wilk on the differences choosing the paired t-test or Wilcoxon's.
    pub test: Option<st::TestResult>,
}

#[derive(Debug, Clone, Serialize, Default)]
pub struct CohortResult {
    pub power: Vec<PowerCurve>,
    pub paired: Vec<PairedArms>,
    pub grid: Vec<GridCell>,
}

/// Every pair of arms on the patients both arms have (virtual subjects of the same index:
/// the same patient in each arm).
fn paired(changes: &[(String, Vec<f64>)], subjects: &[crate::SubjectResult]) -> Vec<PairedArms> {
    use std::collections::BTreeMap;
    let of = |arm: &str| -> BTreeMap<u32, f64> {
        subjects
            .iter()
            .filter(|s| s.arm == arm)
            .filter_map(|s| {
                let v: ar3n_study::VirtualSubject = s.code.parse().ok()?;
                Some((v.index, s.change_pct))
            })
            .collect()
    };
    let mut out = Vec::new();
    for (i, (a, _)) in changes.iter().enumerate() {
        let ma = of(a);
        for (b, _) in &changes[i + 1..] {
            let mb = of(b);
            let (xa, xb): (Vec<f64>, Vec<f64>) = ma
                .iter()
                .filter_map(|(k, v)| Some((*v, *mb.get(k)?)))
                .unzip();
            if xa.len() < POWER_MIN_SUBJECTS {
                continue;
            }
            let d: Vec<f64> = xa.iter().zip(&xb).map(|(x, y)| x - y).collect();
            out.push(PairedArms {
                arms: (a.clone(), b.clone()),
                patients: d.len(),
                difference_pct: st::mean(&d),
                ci95_pct: st::mean_ci95(&d),
                test: st::paired_by_normality(&xa, &xb).ok().map(|(_, t)| t),
            });
        }
    }
    out
}

/// Power curves for every pair of arms with enough subjects; the stored grid, its arms
/// shown as the analysis shows them.
pub fn analyze(
    store: &Store,
    study: &StudyRow,
    changes: &[(String, Vec<f64>)],
    subjects: &[crate::SubjectResult],
    arms: &[(String, ar3n_session::Arm)],
    notes: &mut Vec<String>,
) -> Result<CohortResult, AnalyzeError> {
    let mut power = Vec::new();
    let big: Vec<&(String, Vec<f64>)> = changes
        .iter()
        .filter(|(_, c)| c.len() >= POWER_MIN_SUBJECTS)
        .collect();
    for (i, (a, ca)) in big.iter().enumerate() {
        for (b, cb) in &big[i + 1..] {
            let points: Vec<st::Power> = POWER_N
                .iter()
                .filter_map(|&n| {
                    st::power_by_resampling(ca, cb, n, 0.05, POWER_REPS, n as u64).ok()
                })
                .collect();
            power.push(PowerCurve {
                arms: (a.clone(), b.clone()),
                difference_pct: st::mean(ca) - st::mean(cb),
                n80: points.iter().find(|p| p.power >= 0.8).map(|p| p.n),
                n80_normal: st::n_for_power_normal(ca, cb, 0.05, 0.8),
                points,
            });
        }
    }
    if !changes.is_empty() && big.len() < 2 {
        notes.push(format!(
            "power: fewer than two arms with {POWER_MIN_SUBJECTS} subjects or more (a virtual cohort, \
             `ar3n study run --offline --cohort N`, has them)"
        ));
    }
    let shown = |label: &str| match arms.iter().find(|(l, _)| l == label) {
        Some((_, a)) if study.unblinded.is_some() => format!("{label} ({a})"),
        _ => label.to_owned(),
    };
    let rows = store.sensitivity(study.key)?;
    let mut grid = Vec::new();
    let mut k = 0;
    while k < rows.len() {
        let (ls, ss) = (rows[k].0, rows[k].1);
        let cell: Vec<_> = rows[k..]
            .iter()
            .take_while(|r| (r.0, r.1) == (ls, ss))
            .collect();
        k += cell.len();
        for (i, a) in cell.iter().enumerate() {
            for b in &cell[i + 1..] {
                if a.3.len() < 2 || b.3.len() < 2 {
                    continue;
                }
                grid.push(GridCell {
                    learning_scale: ls,
                    slacking_scale: ss,
                    arms: (shown(&a.2), shown(&b.2)),
                    subjects: (a.3.len(), b.3.len()),
                    difference_pct: st::mean(&a.3) - st::mean(&b.3),
                    ci95_pct: st::welch_ci95(&a.3, &b.3),
                    paired_ci95_pct: (a.3.len() == b.3.len())
                        .then(|| {
                            let d: Vec<f64> = a.3.iter().zip(&b.3).map(|(x, y)| x - y).collect();
                            st::mean_ci95(&d)
                        })
                        .flatten(),
                });
            }
        }
    }
    Ok(CohortResult {
        power,
        paired: paired(changes, subjects),
        grid,
    })
}
