//! The report's practice table: each arm's learning beside its burden and smoothness (the
//! frontier of issue 35), and its CSV rows.

use super::{esc, opt};
use crate::Analysis;
use std::fmt::Write;

/// The table into `h`; the CSV rows (`practice.csv`).
pub(super) fn table(a: &Analysis, h: &mut String) -> Vec<String> {
    let mut rows = Vec::new();
    if a.practice.is_empty() {
        return rows;
    }
    let _ = write!(
        *h,
        "<h2>Learning against the practice's burden and smoothness</h2>\
         <p>In {}: the share of time above the ceiling of {} cm, the error, the force, the gain's \
         changes (Σ Δκ² per second) and the force's rate of change (rms between kept samples: \
         compare arms of one study only). Learning is the {}→{} change above.</p>\
         <table><tr><th>arm</th><th>learning (%)</th><th>time above the ceiling (%)</th>\
         <th>error (cm)</th><th>force (N)</th><th>Σ Δκ² per s</th><th>force rate (N/s)</th></tr>",
        esc(&a.options.training),
        a.options.ceiling_cm,
        esc(&a.options.before),
        esc(&a.options.after)
    );
    for p in &a.practice {
        let learning = a
            .arms
            .iter()
            .find(|r| r.arm == p.arm)
            .map(|r| r.mean_change_pct);
        let ci = p
            .above_ceiling_ci95_pct
            .map_or("".into(), |(lo, hi)| format!(" [{lo:.1}, {hi:.1}]"));
        let _ = write!(
            *h,
            "<tr><td>{}</td><td>{}</td><td>{:.1}{ci}</td><td>{:.3}</td><td>{:.3}</td><td>{:.4}</td><td>{:.1}</td></tr>",
            esc(&p.arm),
            learning.map_or("—".into(), |l| format!("{l:+.1}")),
            p.above_ceiling_pct,
            p.mean_error_cm,
            p.mean_force_n,
            p.kappa_change_sq_per_s,
            p.force_rate_rms_n_per_s
        );
        rows.push(format!(
            "{},{},{},{},{},{},{},{},{},{}",
            p.arm,
            p.subjects,
            opt(learning, 4),
            p.above_ceiling_pct,
            opt(p.above_ceiling_ci95_pct.map(|c| c.0), 4),
            opt(p.above_ceiling_ci95_pct.map(|c| c.1), 4),
            p.mean_error_cm,
            p.mean_force_n,
            p.kappa_change_sq_per_s,
            p.force_rate_rms_n_per_s
        ));
    }
    h.push_str("</table>");
    rows
}
