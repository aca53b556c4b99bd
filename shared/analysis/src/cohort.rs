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
    arms: &[(String, String)],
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

/// The cohort's sections of the report (power, sensitivity, the paper beside), with their
/// figures; nothing for a study without a cohort's numbers.
pub(crate) fn report(
    a: &crate::Analysis,
    out: &std::path::Path,
    h: &mut String,
) -> Result<Vec<crate::report::Figure>, AnalyzeError> {
    use crate::report::esc;
    use std::fmt::Write as _;
    let c = &a.cohort;
    let mut figs = Vec::new();
    if c.power.is_empty() && c.grid.is_empty() && c.paired.is_empty() {
        return Ok(figs);
    }
    let improved: Vec<String> = a
        .arms
        .iter()
        .map(|r| format!("{}: {} of {}", esc(&r.arm), r.improved, r.subjects))
        .collect();
    let _ = write!(
        *h,
        "<h2>The simulation beside the paper</h2><p>The paper's human study: {PAPER_OUTCOME}. \
         This cohort, subjects whose T1→T3 test found a significant improvement: {}. The virtual \
         patients' learning and slacking models and their parameters are stated in docs/model.md; they \
         were not tuned to reproduce the paper.</p>",
        improved.join("; ")
    );
    if !c.paired.is_empty() {
        paired_section(c, h);
    }
    if !c.power.is_empty() {
        figs.push(power_section(c, out, h)?);
    }
    sensitivity_sections(c, out, h, &mut figs)?;
    Ok(figs)
}

/// The same patients' differences between arms.
fn paired_section(c: &CohortResult, h: &mut String) {
    use crate::report::esc;
    use std::fmt::Write as _;
    h.push_str(
        "<h2>The same patients in each arm</h2><p>Each virtual patient ran in every arm: the difference of \
         its T1→T3 change between two arms, averaged over the patients both arms have, with its t-based 95 % \
         interval and the paired test (Shapiro–Wilk on the differences choosing the paired t-test or \
         Wilcoxon's). Patients' differences cancel: this is the simulation's answer to which arm trains \
         better, which a human study (one arm per person) can only estimate as above.</p><table><tr><th>arms</th>\
         <th>patients</th><th>mean difference (points)</th><th>95 % CI</th><th>test</th><th>p</th></tr>",
    );
    for p in &c.paired {
        let _ = write!(
            *h,
            "<tr><td>{} − {}</td><td>{}</td><td>{:+.2}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            esc(&p.arms.0),
            esc(&p.arms.1),
            p.patients,
            p.difference_pct,
            p.ci95_pct
                .map_or("—".into(), |(l, h)| format!("{l:+.2} … {h:+.2}")),
            p.test.map_or("—", |t| t.test),
            crate::report::p_str(p.test.map(|t| t.p))
        );
    }
    h.push_str("</table>");
}

/// The power table and its curves.
fn power_section(
    c: &CohortResult,
    out: &std::path::Path,
    h: &mut String,
) -> Result<crate::report::Figure, AnalyzeError> {
    use crate::report::{esc, werr};
    use std::fmt::Write as _;
    h.push_str(
        "<h2>Power</h2><p>The chance that the between-arm test (as this analysis runs it: Shapiro–Wilk \
         choosing Welch's t or Mann–Whitney's U, α = 0.05) finds the difference the cohort shows, with n \
         subjects per arm, by drawing n of the cohort's subjects per arm with replacement (1000 times per n).</p>\
         <table><tr><th>arms</th><th>difference (points)</th><th>power at 4 per arm</th><th>n for 80 %</th>\
         <th>n for 80 % (normal approximation)</th></tr>",
    );
    for p in &c.power {
        let at4 = p
            .points
            .iter()
            .find(|q| q.n == 4)
            .map_or("—".into(), |q| format!("{:.2}", q.power));
        let _ = write!(
            *h,
            "<tr><td>{} − {}</td><td>{:+.1}</td><td>{at4}</td><td>{}</td><td>{}</td></tr>",
            esc(&p.arms.0),
            esc(&p.arms.1),
            p.difference_pct,
            p.n80
                .map_or(format!("> {}", POWER_N[POWER_N.len() - 1]), |n| n
                    .to_string()),
            p.n80_normal
                .map_or("—".into(), |n| format!("{:.0}", n.ceil()))
        );
    }
    h.push_str("</table>");
    let curves: Vec<(String, Vec<(f64, f64)>)> = c
        .power
        .iter()
        .map(|p| {
            (
                format!(
                    "{} − {} ({:+.1} points)",
                    p.arms.0, p.arms.1, p.difference_pct
                ),
                p.points.iter().map(|q| (q.n as f64, q.power)).collect(),
            )
        })
        .collect();
    let file = out.join("power.png");
    ar3n_plot::cohort::power_curves(&file, "Power of the between-arm test", &curves)
        .map_err(werr)?;
    Ok((
        file,
        "Power against subjects per arm, each pair of arms (80 % line; the paper had 4 per arm)."
            .into(),
    ))
}

/// One grid of learning and slacking scales per pair of arms, each a section and a figure.
fn sensitivity_sections(
    c: &CohortResult,
    out: &std::path::Path,
    h: &mut String,
    figs: &mut Vec<crate::report::Figure>,
) -> Result<(), AnalyzeError> {
    use crate::report::{esc, werr};
    use std::fmt::Write as _;
    let pairs: Vec<(String, String)> = {
        let mut v: Vec<(String, String)> = c.grid.iter().map(|g| g.arms.clone()).collect();
        v.dedup();
        v.sort();
        v.dedup();
        v
    };
    for (k, pair) in pairs.iter().enumerate() {
        let cells: Vec<&GridCell> = c.grid.iter().filter(|g| &g.arms == pair).collect();
        let mut xs: Vec<f64> = cells.iter().map(|g| g.learning_scale).collect();
        let mut ys: Vec<f64> = cells.iter().map(|g| g.slacking_scale).collect();
        for v in [&mut xs, &mut ys] {
            v.sort_by(f64::total_cmp);
            v.dedup();
        }
        let grid: Vec<Vec<Option<ar3n_plot::cohort::Cell>>> = ys
            .iter()
            .map(|y| {
                xs.iter()
                    .map(|x| {
                        cells
                            .iter()
                            .find(|g| g.learning_scale == *x && g.slacking_scale == *y)
                            .map(|g| ar3n_plot::cohort::Cell {
                                difference: g.difference_pct,
                                ci: g.ci95_pct,
                                paired: g.paired_ci95_pct,
                            })
                    })
                    .collect()
            })
            .collect();
        let file = out.join(format!("sensitivity-{}.png", k + 1));
        let title = format!("T1→T3 change, {} − {} (points)", pair.0, pair.1);
        ar3n_plot::cohort::sensitivity_grid(&file, &title, &xs, &ys, &grid).map_err(werr)?;
        // Judged on the same patients where the grid has them (it does: every arm runs the
        // cohort's first seeds), else on Welch's interval.
        let ci = |g: &GridCell| g.paired_ci95_pct.or(g.ci95_pct);
        let higher: Vec<String> = cells
            .iter()
            .filter(|g| ci(g).is_some_and(|(lo, _)| lo > 0.0))
            .map(|g| format!("(×{}, ×{})", g.learning_scale, g.slacking_scale))
            .collect();
        let flips = higher.len();
        let wins = cells
            .iter()
            .filter(|g| ci(g).is_some_and(|(_, hi)| hi < 0.0))
            .count();
        let _ = write!(
            *h,
            "<h2>Sensitivity: {} − {}</h2><p>Over {} cells of learning-rate and slacking scales, the first arm's \
             T1→T3 change is resolved lower (better) in {wins}, resolved higher in {flips}, and not resolved (the \
             95 % interval of the same patients' differences holds zero) in {}.{}</p>",
            esc(&pair.0),
            esc(&pair.1),
            cells.len(),
            cells.len() - wins - flips,
            if higher.is_empty() {
                String::new()
            } else {
                format!(" Higher at (learning, slacking) = {}.", higher.join(", "))
            }
        );
        figs.push((file, format!("{title}: each cell's difference in mean change, its Welch 95 % CI (as a study of different people would see it) and the same patients' paired CI (P); blue: the first arm improves more; pale: the paired CI holds zero.")));
    }
    Ok(())
}
