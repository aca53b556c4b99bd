//! What practice cost, arm by arm (issue 35's frontier): in the training phase, the time the
//! patient spent above the clinical error ceiling (the burden), the assistance given, and how
//! smoothly it was given — the gain's changes and the force's rate of change, where ER's
//! 1 kHz switching is rough. Learning itself is the T1→T3 change of [`crate::ArmResult`].
//!
//! From the recorded samples as kept: a virtual cohort keeps every 20th tick (50 Hz, one per
//! decision), a live session every tick. The time above the ceiling is the share of samples
//! above it (samples are evenly spaced in time). The gain's roughness is Σ Δκ² per second of
//! practice, which counts each change once whatever the sampling, as long as it is at least
//! the decision rate; the force's is the rms of ‖Δu‖/Δt between kept samples, so it depends
//! on the sampling: compare arms of the same study (the same sampling) only.

use crate::load::SubjectData;
use ar3n_stats as st;
use serde::Serialize;

/// One arm's practice.
#[derive(Debug, Clone, Serialize)]
pub struct PracticeResult {
    pub arm: String,
    pub subjects: usize,
    /// Mean over subjects of the share of practice time above the ceiling, %.
    pub above_ceiling_pct: f64,
    pub above_ceiling_ci95_pct: Option<(f64, f64)>,
    /// Mean tracking error in practice, cm.
    pub mean_error_cm: f64,
    /// Mean applied force in practice, N.
    pub mean_force_n: f64,
    /// Σ Δκ² per second of practice.
    pub kappa_change_sq_per_s: f64,
    /// rms of ‖Δu‖/Δt between kept samples, N/s.
    pub force_rate_rms_n_per_s: f64,
}

/// One subject's practice figures, or `None` without a training-phase sample.
pub(crate) struct SubjectPractice {
    pub above_pct: f64,
    pub error_cm: f64,
    pub force_n: f64,
    pub kappa_sq_per_s: f64,
    pub force_rate_rms: f64,
}

pub(crate) fn subject(d: &SubjectData, training: &str, ceiling_cm: f64) -> Option<SubjectPractice> {
    let (mut n, mut above, mut e, mut f) = (0usize, 0usize, 0.0, 0.0);
    let (mut dk2, mut seconds, mut rate2, mut rates) = (0.0, 0.0, 0.0, 0usize);
    for t in d.tracings.iter().filter(|t| t.phase == training) {
        for p in &t.points {
            n += 1;
            above += usize::from(p.error_cm > ceiling_cm);
            e += p.error_cm;
            f += p.force_n;
        }
        for w in t.points.windows(2) {
            let dt = w[1].t_s - w[0].t_s;
            if dt <= 0.0 {
                continue;
            }
            dk2 += (w[1].kappa - w[0].kappa).powi(2);
            let du = ((w[1].force[0] - w[0].force[0]).powi(2)
                + (w[1].force[1] - w[0].force[1]).powi(2))
            .sqrt();
            rate2 += (du / dt).powi(2);
            rates += 1;
        }
        if let (Some(a), Some(b)) = (t.points.first(), t.points.last()) {
            seconds += b.t_s - a.t_s;
        }
    }
    (n > 0).then(|| SubjectPractice {
        above_pct: 100.0 * above as f64 / n as f64,
        error_cm: e / n as f64,
        force_n: f / n as f64,
        kappa_sq_per_s: if seconds > 0.0 { dk2 / seconds } else { 0.0 },
        force_rate_rms: if rates > 0 {
            (rate2 / rates as f64).sqrt()
        } else {
            0.0
        },
    })
}

/// The arm's practice from its subjects' (`None` when none practised).
pub(crate) fn arm(shown: &str, of: &[SubjectPractice]) -> Option<PracticeResult> {
    if of.is_empty() {
        return None;
    }
    let mean = |f: fn(&SubjectPractice) -> f64| st::mean(&of.iter().map(f).collect::<Vec<_>>());
    let above: Vec<f64> = of.iter().map(|s| s.above_pct).collect();
    Some(PracticeResult {
        arm: shown.to_owned(),
        subjects: of.len(),
        above_ceiling_pct: st::mean(&above),
        above_ceiling_ci95_pct: st::mean_ci95(&above),
        mean_error_cm: mean(|s| s.error_cm),
        mean_force_n: mean(|s| s.force_n),
        kappa_change_sq_per_s: mean(|s| s.kappa_sq_per_s),
        force_rate_rms_n_per_s: mean(|s| s.force_rate_rms),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::load::Tracing;
    use crate::pairing::Point;

    fn point(t_s: f64, error_cm: f64, kappa: f64, force: [f64; 2]) -> Point {
        Point {
            t_s,
            x: 0.0,
            y: 0.0,
            error_cm,
            progress_cm: 0.0,
            kappa,
            force_n: (force[0] * force[0] + force[1] * force[1]).sqrt(),
            force,
        }
    }

    /// By hand: four samples 20 ms apart in T2, one above 1 cm; κ 0 → 0.2 → 0.2 → 0.5
    /// (Σ Δκ² = 0.13 over 0.06 s); forces (0,0), (0.3,0.4), (0.3,0.4), (0,0): ‖Δu‖/Δt 25, 0, 25
    /// N/s, rms √(1250/3); the mean force (0 + 0.5 + 0.5 + 0)/4 = 0.25 N.
    #[test]
    fn reference_values() {
        let points = vec![
            point(0.0, 0.5, 0.0, [0.0, 0.0]),
            point(0.02, 1.5, 0.2, [0.3, 0.4]),
            point(0.04, 0.8, 0.2, [0.3, 0.4]),
            point(0.06, 0.2, 0.5, [0.0, 0.0]),
        ];
        let tracing = |phase: &str| Tracing {
            index: 0,
            phase: phase.into(),
            shape: "circle".into(),
            interrupted: false,
            accounted: true,
            gap_ticks: 0,
            points: points.clone(),
            reference: vec![],
        };
        let d = SubjectData {
            subject: ar3n_store::SubjectRow {
                key: ar3n_store::SubjectKey(1),
                code: "S1".into(),
                enrolled_unix_ms: 0,
                allocation_index: 0,
                arm: "A".into(),
                patient_seed: 1,
            },
            // Another phase's trials do not count.
            tracings: vec![tracing("T2"), tracing("T1")],
        };
        let s = subject(&d, "T2", 1.0).unwrap();
        assert_eq!(s.above_pct, 25.0);
        assert!((s.error_cm - 0.75).abs() < 1e-12);
        assert!((s.force_n - 0.25).abs() < 1e-12);
        assert!((s.kappa_sq_per_s - 0.13 / 0.06).abs() < 1e-9);
        assert!((s.force_rate_rms - (1250.0f64 / 3.0).sqrt()).abs() < 1e-9);
        assert!(subject(&d, "T0", 1.0).is_none());
        let a = arm("A (er)", &[s]).unwrap();
        assert_eq!((a.subjects, a.above_ceiling_pct), (1, 25.0));
    }
}
