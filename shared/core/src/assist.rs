//! Assistance laws, evaluated at 1 kHz by the environment and by the servo alike.

use crate::Vec2;
use crate::geometry::Projection;
use serde::{Deserialize, Serialize};

/// Parameters of the assistance laws and of the device's force limit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AssistParams {
    /// ρ, the proportional controller's scale, N/cm at κ = 1. Paper: 3.
    pub rho_n_per_cm: f64,
    /// ER's error zone: assistance is on only when e exceeds it, cm. Paper: 0.3.
    pub er_zone_cm: f64,
    /// ER's gain while on, N/cm. Paper: 3.
    pub er_gain_n_per_cm: f64,
    /// Largest assistive force the device may exert, N. Geomagic Touch: 3.3.
    pub force_limit_n: f64,
}

impl Default for AssistParams {
    fn default() -> Self {
        AssistParams {
            rho_n_per_cm: 3.0,
            er_zone_cm: 0.3,
            er_gain_n_per_cm: 3.0,
            force_limit_n: 3.3,
        }
    }
}

/// How the assistive force is computed each 1 kHz tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AssistLaw {
    /// No assistance.
    None,
    /// u = ρ κ (x_d − x), with κ ∈ [0, 1] set from outside (a constant or the policy).
    Proportional { rho_n_per_cm: f64 },
    /// Rule-based error reduction: u = g (x_d − x) when e > zone, else 0.
    ErrorReduction { zone_cm: f64, gain_n_per_cm: f64 },
}

/// The output of one evaluation of an assistance law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AssistCommand {
    /// The assistive force after saturation, N.
    pub force: Vec2,
    /// The gain the law applied, N/cm (before saturation).
    pub gain_n_per_cm: f64,
    /// The force hit the device limit and was scaled down.
    pub saturated: bool,
}

impl AssistCommand {
    pub const ZERO: AssistCommand = AssistCommand {
        force: Vec2::new(0.0, 0.0),
        gain_n_per_cm: 0.0,
        saturated: false,
    };
}

impl AssistLaw {
    pub fn proportional(p: &AssistParams) -> AssistLaw {
        AssistLaw::Proportional {
            rho_n_per_cm: p.rho_n_per_cm,
        }
    }

    pub fn error_reduction(p: &AssistParams) -> AssistLaw {
        AssistLaw::ErrorReduction {
            zone_cm: p.er_zone_cm,
            gain_n_per_cm: p.er_gain_n_per_cm,
        }
    }

    /// The gain this law applies at error `e` with external gain `kappa`, N/cm.
    pub fn gain(&self, kappa: f64, error_cm: f64) -> f64 {
        match *self {
            AssistLaw::None => 0.0,
            AssistLaw::Proportional { rho_n_per_cm } => rho_n_per_cm * kappa,
            AssistLaw::ErrorReduction {
                zone_cm,
                gain_n_per_cm,
            } => {
                if error_cm > zone_cm {
                    gain_n_per_cm
                } else {
                    0.0
                }
            }
        }
    }

    /// The assistive force at `x`, saturated to `force_limit_n`.
    pub fn command(
        &self,
        kappa: f64,
        x: Vec2,
        proj: &Projection,
        force_limit_n: f64,
    ) -> AssistCommand {
        let gain = self.gain(kappa, proj.error);
        if gain == 0.0 {
            return AssistCommand::ZERO;
        }
        let (force, saturated) = saturate((proj.point - x) * gain, force_limit_n);
        AssistCommand {
            force,
            gain_n_per_cm: gain,
            saturated,
        }
    }
}

/// Scales `f` down to magnitude `limit` if it is larger; direction is kept.
pub fn saturate(f: Vec2, limit: f64) -> (Vec2, bool) {
    let n = f.norm();
    if n > limit {
        (f * (limit / n), true)
    } else {
        (f, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn proj_at(error: f64) -> (Vec2, Projection) {
        let x = Vec2::new(0.0, error);
        let p = Projection {
            s: 0.0,
            point: Vec2::zeros(),
            tangent: Vec2::new(1.0, 0.0),
            normal: Vec2::new(0.0, 1.0),
            error,
        };
        (x, p)
    }

    #[test]
    fn er_switches_exactly_at_the_zone() {
        let law = AssistLaw::error_reduction(&AssistParams::default());
        let zone = 0.3;
        let (x, p) = proj_at(zone);
        assert_eq!(law.command(0.0, x, &p, 3.3), AssistCommand::ZERO);
        let above = f64::from_bits(zone.to_bits() + 1);
        let (x, p) = proj_at(above);
        let c = law.command(0.0, x, &p, 3.3);
        assert_eq!(c.gain_n_per_cm, 3.0);
        assert!((c.force - Vec2::new(0.0, -3.0 * above)).norm() < 1e-15);
        let below = f64::from_bits(zone.to_bits() - 1);
        let (x, p) = proj_at(below);
        assert_eq!(law.command(0.0, x, &p, 3.3), AssistCommand::ZERO);
    }

    #[test]
    fn proportional_law_and_saturation() {
        let law = AssistLaw::proportional(&AssistParams::default());
        let (x, p) = proj_at(0.5);
        let c = law.command(0.5, x, &p, 3.3);
        assert!((c.force - Vec2::new(0.0, -0.75)).norm() < 1e-12);
        assert!(!c.saturated);
        let (x, p) = proj_at(2.0);
        let c = law.command(1.0, x, &p, 3.3);
        assert!((c.force.norm() - 3.3).abs() < 1e-12);
        assert!(c.saturated);
        assert_eq!(
            AssistLaw::None.command(1.0, x, &p, 3.3),
            AssistCommand::ZERO
        );
    }

    proptest! {
        #[test]
        fn saturation_never_exceeds_the_limit(fx in -1e6f64..1e6, fy in -1e6f64..1e6, limit in 0.0f64..10.0) {
            let f = Vec2::new(fx, fy);
            let (s, _) = saturate(f, limit);
            prop_assert!(s.norm() <= limit * (1.0 + 1e-12));
            prop_assert!(s.norm() <= f.norm() + 1e-9);
            if s.norm() > 0.0 { prop_assert!(s.normalize().dot(&f.normalize()) > 1.0 - 1e-9); }
        }
    }
}
