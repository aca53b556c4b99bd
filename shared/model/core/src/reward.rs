//! The reward of the paper's eq. 5: r = −α ê − β û − δ κ̇²; and, for a policy that teaches
//! (issue 35), ê read against a clinical error ceiling instead of from zero.

use serde::{Deserialize, Serialize};

/// How ê is read from the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ErrorTerm {
    /// ê = (1/n)(Σ e)², exactly as typeset: n times the squared mean error. Under it
    /// full assistance (κ = 1) beats every assist-as-needed schedule (docs/training.md).
    AsTypeset,
    /// ê = ((1/n) Σ e)², the squared mean error, as the paper's words describe it. The
    /// default: it is the reading under which assistance "as needed" is optimal.
    SquaredMean,
    /// ê = ((1/n) Σ max(e − (c − m), 0))², c the ceiling (`ceiling_cm`), m its margin
    /// (`ceiling_margin_cm`): error below the margin costs nothing, so that the patient keeps
    /// the error they learn from (the guidance hypothesis), and error approaching the
    /// ceiling costs as the paper's does.
    AboveCeiling,
}

/// The unit of κ̇, which the paper does not give.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KappaRate {
    /// κ̇ = κ_t − κ_{t−1}, the change per 50 Hz decision.
    PerStep,
    /// κ̇ = (κ_t − κ_{t−1}) / Δt, per second: 2500 times PerStep's penalty at 50 Hz.
    PerSecond,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardParams {
    /// α, weight of the error term. Paper: 1.
    pub alpha: f64,
    /// β, weight of the force term, per newton. Paper: 0.45.
    pub beta: f64,
    /// δ, weight of the gain-rate term. Paper: 0.5.
    pub delta: f64,
    pub error_term: ErrorTerm,
    pub kappa_rate: KappaRate,
    /// `above-ceiling`: the clinical error ceiling, cm.
    pub ceiling_cm: f64,
    /// `above-ceiling`: how far below the ceiling the error starts to cost, cm.
    pub ceiling_margin_cm: f64,
}

impl Default for RewardParams {
    fn default() -> Self {
        RewardParams {
            alpha: 1.0,
            beta: 0.45,
            delta: 0.5,
            error_term: ErrorTerm::SquaredMean,
            kappa_rate: KappaRate::PerStep,
            ceiling_cm: 1.0,
            ceiling_margin_cm: 0.3,
        }
    }
}

/// The three penalties of one reward, each already weighted, and their sum.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct RewardTerms {
    pub error: f64,
    pub force: f64,
    pub smoothness: f64,
    pub total: f64,
}

impl RewardParams {
    /// κ̇ in the configured unit from the change of κ over one decision of `control_dt` s.
    pub fn kappa_rate(&self, dkappa: f64, control_dt: f64) -> f64 {
        match self.kappa_rate {
            KappaRate::PerStep => dkappa,
            KappaRate::PerSecond => dkappa / control_dt,
        }
    }

    /// The reward over a window of n samples: `errors` (cm) and `forces` (‖u‖, N),
    /// and the last change of κ.
    pub fn reward(
        &self,
        errors: &[f64],
        forces: &[f64],
        dkappa: f64,
        control_dt: f64,
    ) -> RewardTerms {
        let n = errors.len() as f64;
        let sum_e: f64 = errors.iter().sum();
        let e_hat = match self.error_term {
            ErrorTerm::AsTypeset => sum_e * sum_e / n,
            ErrorTerm::SquaredMean => (sum_e / n) * (sum_e / n),
            ErrorTerm::AboveCeiling => {
                let onset = self.ceiling_cm - self.ceiling_margin_cm;
                let over = errors.iter().map(|e| (e - onset).max(0.0)).sum::<f64>() / n;
                over * over
            }
        };
        let u_hat = forces.iter().sum::<f64>() / forces.len() as f64;
        let kdot = self.kappa_rate(dkappa, control_dt);
        let error = -self.alpha * e_hat;
        let force = -self.beta * u_hat;
        let smoothness = -self.delta * kdot * kdot;
        RewardTerms {
            error,
            force,
            smoothness,
            total: error + force + smoothness,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Hand-computed references: 25 errors of 0.4 cm, forces of 1.2 N, Δκ = 0.1 at 50 Hz.
    #[test]
    fn reference_values() {
        let e = [0.4; 25];
        let u = [1.2; 25];
        let p = RewardParams {
            error_term: ErrorTerm::AsTypeset,
            ..RewardParams::default()
        };
        let r = p.reward(&e, &u, 0.1, 0.02);
        // ê = (25 · 0.4)² / 25 = 4; û = 1.2; κ̇² = 0.01.
        assert!((r.error + 4.0).abs() < 1e-12);
        assert!((r.force + 0.54).abs() < 1e-12);
        assert!((r.smoothness + 0.005).abs() < 1e-12);
        assert!((r.total + 4.545).abs() < 1e-12);

        let sq = RewardParams {
            error_term: ErrorTerm::SquaredMean,
            kappa_rate: KappaRate::PerSecond,
            ..p
        };
        let r = sq.reward(&e, &u, 0.1, 0.02);
        // ê = 0.4² = 0.16; κ̇ = 5 /s, δ κ̇² = 12.5.
        assert!((r.error + 0.16).abs() < 1e-12);
        assert!((r.smoothness + 12.5).abs() < 1e-12);
        assert!((r.total + (0.16 + 0.54 + 12.5)).abs() < 1e-12);
    }

    /// Errors of 0.5 and 0.9 cm against a ceiling of 1 cm with a 0.3 cm margin: only 0.2 cm
    /// of the second counts, ê = (0.2 / 2)² = 0.01.
    #[test]
    fn above_the_ceiling_only_the_error_past_its_margin_costs() {
        let p = RewardParams {
            error_term: ErrorTerm::AboveCeiling,
            ..RewardParams::default()
        };
        let r = p.reward(&[0.5, 0.9], &[0.0, 0.0], 0.0, 0.02);
        assert!((r.error + 0.01).abs() < 1e-12, "{r:?}");
        assert_eq!(p.reward(&[0.5, 0.7], &[0.0; 2], 0.0, 0.02).error, 0.0);
    }

    #[test]
    fn uneven_window() {
        // errors 0, 0.1, ..., 2.4 (sum 30), forces 0..24 N (mean 12).
        let e: Vec<f64> = (0..25).map(|i| i as f64 * 0.1).collect();
        let u: Vec<f64> = (0..25).map(|i| i as f64).collect();
        let as_typeset = RewardParams {
            error_term: ErrorTerm::AsTypeset,
            ..RewardParams::default()
        };
        let r = as_typeset.reward(&e, &u, -0.2, 0.02);
        assert!((r.error + 900.0 / 25.0).abs() < 1e-9);
        assert!((r.force + 0.45 * 12.0).abs() < 1e-12);
        assert!((r.smoothness + 0.5 * 0.04).abs() < 1e-12);
        assert_eq!(r.total, r.error + r.force + r.smoothness);
    }

    #[test]
    fn names_in_toml() {
        let p: RewardParams =
            toml::from_str("error_term = \"squared-mean\"\nkappa_rate = \"per-second\"").unwrap();
        assert_eq!(p.error_term, ErrorTerm::SquaredMean);
        assert_eq!(p.kappa_rate, KappaRate::PerSecond);
    }
}
