//! κ that a trial sets before it starts: a constant's, or Emken's rule's over the session's
//! earlier trials. The live task and the offline runner both call [`trial_kappa`], so a
//! session gives the same κ in both for the same errors.

use crate::TrialSummary;
use ar3n_core::AssistParams;
use ar3n_types::Assistance;

/// κ the trial of assistance `a` runs at, given the session's trials `earlier` (in order):
/// a constant's own, Emken's rule folded over the earlier trials of that mode that ended
/// without an interruption (a stopped or degraded trial is not a movement the patient made
/// under the rule), a fading schedule's K0·Rⁿ after n such trials of the same schedule, 0
/// for the modes whose κ the trial does not set (none, ER, a tunnel, the policy).
pub fn trial_kappa(a: Assistance, assist: &AssistParams, earlier: &[TrialSummary]) -> f64 {
    match a {
        Assistance::Constant(k) => k,
        Assistance::Emken => assist.emken.kappa_after(
            earlier
                .iter()
                .filter(|s| !s.interrupted && s.assistance.parse() == Ok(Assistance::Emken))
                .map(|s| s.metrics.mean_error_cm),
        ),
        Assistance::Fade { start, ratio } => {
            let n = earlier
                .iter()
                .filter(|s| !s.interrupted && s.assistance.parse() == Ok(a))
                .count();
            start * ratio.powi(n.min(i32::MAX as usize) as i32)
        }
        Assistance::None
        | Assistance::ErrorReduction
        | Assistance::ErrorReductionZone(_)
        | Assistance::Tunnel(_)
        | Assistance::Policy => 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Session;
    use ar3n_core::Config;
    use ar3n_core::metrics::MetricsAccumulator;

    #[test]
    fn a_fading_schedule_multiplies_by_its_ratio_after_each_of_its_trials() {
        let cfg = Config::default();
        let session = Session::parse(
            "[[trial]]\nshapes = \"circle\"\nrepetitions = 4\nassistance = \"fade:0.5:0.8\"\n",
            "t",
            None,
            &cfg,
        )
        .unwrap();
        let fade = session.runs[0].assistance;
        let summary = |i: usize, interrupted: bool, assistance: &str| {
            let m = MetricsAccumulator::default().finish("circle", 0, 0.001, 31.4, true);
            let mut s = TrialSummary::new(&session, &session.runs[i], i as u64 + 1, None, m);
            s.interrupted = interrupted;
            s.assistance = assistance.into();
            s
        };
        assert_eq!(trial_kappa(fade, &cfg.assist, &[]), 0.5);
        let earlier = [
            summary(0, false, "fade:0.5:0.8"),
            summary(1, true, "fade:0.5:0.8"),
            summary(2, false, "fade:0.5:0.9"),
            summary(3, false, "fade:0.5:0.8"),
        ];
        // Two of its own whole trials: 0.5 · 0.8².
        assert!((trial_kappa(fade, &cfg.assist, &earlier) - 0.32).abs() < 1e-12);
    }

    #[test]
    fn emken_folds_only_its_own_uninterrupted_trials() {
        let cfg = Config::default();
        let session = Session::parse(
            "[[trial]]\nshapes = \"circle\"\nrepetitions = 4\nassistance = \"emken\"\n",
            "t",
            None,
            &cfg,
        )
        .unwrap();
        let summary = |i: usize, e: f64, interrupted: bool, assistance: &str| {
            let mut m = MetricsAccumulator::default().finish("circle", 0, 0.001, 31.4, true);
            m.mean_error_cm = e;
            let mut s = TrialSummary::new(&session, &session.runs[i], i as u64 + 1, None, m);
            s.interrupted = interrupted;
            s.assistance = assistance.into();
            s
        };
        let p = cfg.assist;
        assert_eq!(trial_kappa(Assistance::Emken, &p, &[]), 0.5);
        let earlier = [
            summary(0, 0.6, false, "emken"),
            summary(1, 2.0, true, "emken"),
            summary(2, 2.0, false, "er"),
            summary(3, 0.2, false, "emken"),
        ];
        // 0.5 → 0.65 (e 0.6) → 0.455 (e 0.2): the interrupted and the ER trial skipped.
        let k = trial_kappa(Assistance::Emken, &p, &earlier);
        assert!((k - 0.455).abs() < 1e-15, "{k}");
        assert_eq!(trial_kappa(Assistance::Constant(0.3), &p, &earlier), 0.3);
        assert_eq!(trial_kappa(Assistance::Policy, &p, &earlier), 0.0);
    }
}
