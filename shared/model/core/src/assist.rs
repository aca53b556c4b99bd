//! Assistance laws, evaluated at 1 kHz by the environment and by the servo alike.
//!
//! This module is the one registration of a law: the mode's tick law and its parameters
//! ([`AssistLaw::for_assistance`]), the law as the trial message carries it to the servo
//! ([`AssistLaw::to_wire`], [`AssistLaw::from_wire`]), its words ([`AssistLaw::describe`])
//! and its configuration's checks ([`AssistParams::check`]). A law whose κ adapts from
//! one trial to the next has its rule in a submodule ([`emken`]).

pub mod emken;

use crate::Vec2;
use crate::geometry::Projection;
use serde::{Deserialize, Serialize};

pub use emken::EmkenParams;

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
    /// Largest change of the assistive force per second, N/s (per tick: this / physics rate).
    /// A guard against force steps, set high enough (1 N per 1 kHz tick) that ER's switching
    /// at 0.9 N passes unchanged.
    pub force_rate_limit_n_per_s: f64,
    /// The `emken` mode's trial-to-trial rule (`[assist.emken]`).
    pub emken: EmkenParams,
    /// The clinical error ceiling, cm: the error practice should stay under (the
    /// therapist's setting; issue 35). The burden the analysis and the reports show is the
    /// time above it; a ceiling the device cannot hold is refused before a session
    /// ([`held_error_cm`]). The learning-aware policy was trained for 1 cm
    /// (`reward.ceiling_cm` of its training configuration).
    pub ceiling_cm: f64,
}

impl Default for AssistParams {
    fn default() -> Self {
        AssistParams {
            rho_n_per_cm: 3.0,
            er_zone_cm: 0.3,
            er_gain_n_per_cm: 3.0,
            force_limit_n: 3.3,
            force_rate_limit_n_per_s: 1000.0,
            emken: EmkenParams::default(),
            ceiling_cm: 1.0,
        }
    }
}

/// A law's parameter out of its range: the key, its value and what it must be.
#[derive(Debug, Clone, PartialEq)]
pub struct BadParam {
    pub key: &'static str,
    pub value: f64,
    pub reason: String,
}

impl AssistParams {
    /// Every value against its meaningful range (the configuration reports the first
    /// that is not, by its key).
    pub fn check(&self) -> Result<(), BadParam> {
        let e = &self.emken;
        let max_kappa = e.max_kappa.clamp(0.0, 1.0);
        let non_negative = |x: f64| x.is_finite() && x >= 0.0;
        let positive = |x: f64| x.is_finite() && x > 0.0;
        let within = |x: f64, lo: f64, hi: f64| x.is_finite() && (lo..=hi).contains(&x);
        let checks: [(&'static str, f64, bool, String); 11] = [
            (
                "assist.rho_n_per_cm",
                self.rho_n_per_cm,
                non_negative(self.rho_n_per_cm),
                "must be a finite number ≥ 0".into(),
            ),
            (
                "assist.er_zone_cm",
                self.er_zone_cm,
                non_negative(self.er_zone_cm),
                "must be a finite number ≥ 0".into(),
            ),
            (
                "assist.er_gain_n_per_cm",
                self.er_gain_n_per_cm,
                non_negative(self.er_gain_n_per_cm),
                "must be a finite number ≥ 0".into(),
            ),
            (
                "assist.force_limit_n",
                self.force_limit_n,
                positive(self.force_limit_n),
                "must be a positive finite number".into(),
            ),
            (
                "assist.ceiling_cm",
                self.ceiling_cm,
                positive(self.ceiling_cm),
                "must be a positive finite number".into(),
            ),
            (
                "assist.force_rate_limit_n_per_s",
                self.force_rate_limit_n_per_s,
                positive(self.force_rate_limit_n_per_s),
                "must be a positive finite number".into(),
            ),
            // f = 1 never forgets: the assistance could not fade (Emken et al.'s condition).
            (
                "assist.emken.forgetting",
                e.forgetting,
                e.forgetting.is_finite() && (0.0..1.0).contains(&e.forgetting),
                "must be ≥ 0 and < 1 (1 would never let the assistance fade)".into(),
            ),
            (
                "assist.emken.gain_per_cm",
                e.gain_per_cm,
                non_negative(e.gain_per_cm),
                "must be a finite number ≥ 0".into(),
            ),
            (
                "assist.emken.zone_cm",
                e.zone_cm,
                non_negative(e.zone_cm),
                "must be a finite number ≥ 0".into(),
            ),
            (
                "assist.emken.max_kappa",
                e.max_kappa,
                within(e.max_kappa, 0.0, 1.0),
                "must be between 0 and 1".into(),
            ),
            (
                "assist.emken.initial_kappa",
                e.initial_kappa,
                within(e.initial_kappa, 0.0, max_kappa),
                format!("must be between 0 and assist.emken.max_kappa ({max_kappa})"),
            ),
        ];
        match checks.into_iter().find(|c| !c.2) {
            Some((key, value, _, reason)) => Err(BadParam { key, value, reason }),
            None => Ok(()),
        }
    }
}

/// The smallest error the device can hold the patient at, cm: at full gain (κ = 1, `rho`
/// N/cm) and its force limit, against the strongest push across the path the configured
/// patient's wind can give (λ_W's upper bound at the widest wind angle), the patient's own
/// pull toward the path at full effort helping. Quasi-static: the wind holds for 0.75–1.5 s,
/// long against the arm's settling, so the error reaches this balance. A ceiling below it
/// cannot be held by any assistance; infinite when not even the force limit balances it.
pub fn held_error_cm(patient: &crate::PatientParams, rho_n_per_cm: f64, force_limit_n: f64) -> f64 {
    let angle = patient
        .wind_angle_min_rad
        .abs()
        .max(patient.wind_angle_max_rad.abs())
        .min(std::f64::consts::FRAC_PI_2);
    let push = patient.lambda_w_max * patient.force_unit_n * angle.sin();
    let own = patient.lambda_n * patient.normal_stiffness_n_per_cm;
    let unsaturated = push / (own + rho_n_per_cm).max(1e-12);
    if rho_n_per_cm * unsaturated <= force_limit_n {
        return unsaturated;
    }
    match own > 0.0 {
        true => (push - force_limit_n) / own,
        false => f64::INFINITY,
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
    /// A virtual tunnel: u = g (e − w)/e · (x_d − x) when e > w, else 0 (a spring from the
    /// tunnel's wall: no force step at the wall).
    Tunnel { width_cm: f64, gain_n_per_cm: f64 },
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

    /// The law of an assistance mode: none, the configured error reduction, or the
    /// proportional law (whose κ is a constant's, the policy's or Emken's rule's). The one
    /// place a mode becomes a law: the environment and, through the trial message, the
    /// servo both take it from here.
    pub fn for_assistance(a: crate::Assistance, p: &AssistParams) -> AssistLaw {
        match a {
            crate::Assistance::None => AssistLaw::None,
            crate::Assistance::ErrorReduction => AssistLaw::error_reduction(p),
            crate::Assistance::ErrorReductionZone(zone_cm) => AssistLaw::ErrorReduction {
                zone_cm,
                gain_n_per_cm: p.er_gain_n_per_cm,
            },
            crate::Assistance::Tunnel(width_cm) => AssistLaw::Tunnel {
                width_cm,
                gain_n_per_cm: p.er_gain_n_per_cm,
            },
            crate::Assistance::Constant(_)
            | crate::Assistance::Policy
            | crate::Assistance::Emken
            | crate::Assistance::Fade { .. } => AssistLaw::proportional(p),
        }
    }

    /// The law as the trial message carries it: a code and up to two parameters.
    pub fn to_wire(&self) -> (u32, [f64; 2]) {
        match *self {
            AssistLaw::None => (0, [0.0; 2]),
            AssistLaw::Proportional { rho_n_per_cm } => (1, [rho_n_per_cm, 0.0]),
            AssistLaw::ErrorReduction {
                zone_cm,
                gain_n_per_cm,
            } => (2, [zone_cm, gain_n_per_cm]),
            AssistLaw::Tunnel {
                width_cm,
                gain_n_per_cm,
            } => (3, [width_cm, gain_n_per_cm]),
        }
    }

    /// The law of a trial message's code and parameters; `None` for a code no task sends
    /// or a parameter that is not finite and ≥ 0.
    pub fn from_wire(code: u32, params: [f64; 2]) -> Option<AssistLaw> {
        let usable = |v: f64| v.is_finite() && v >= 0.0;
        if !params.into_iter().all(usable) {
            return None;
        }
        match code {
            0 => Some(AssistLaw::None),
            1 => Some(AssistLaw::Proportional {
                rho_n_per_cm: params[0],
            }),
            2 => Some(AssistLaw::ErrorReduction {
                zone_cm: params[0],
                gain_n_per_cm: params[1],
            }),
            3 => Some(AssistLaw::Tunnel {
                width_cm: params[0],
                gain_n_per_cm: params[1],
            }),
            _ => None,
        }
    }

    /// The law and its parameters in words (`ar3n status`).
    pub fn describe(&self) -> String {
        match *self {
            AssistLaw::None => "no force".into(),
            AssistLaw::Proportional { rho_n_per_cm } => {
                format!("proportional, ρ {rho_n_per_cm} N/cm")
            }
            AssistLaw::ErrorReduction {
                zone_cm,
                gain_n_per_cm,
            } => format!("zone {zone_cm} cm, gain {gain_n_per_cm} N/cm"),
            AssistLaw::Tunnel {
                width_cm,
                gain_n_per_cm,
            } => format!("tunnel {width_cm} cm, wall {gain_n_per_cm} N/cm"),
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
            AssistLaw::Tunnel {
                width_cm,
                gain_n_per_cm,
            } => {
                if error_cm > width_cm {
                    gain_n_per_cm * (1.0 - width_cm / error_cm)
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

/// An assistance law with its saturation and rate limit: the force stage shared by the
/// environment and the servo, so both compute the same force from the same inputs.
#[derive(Debug, Clone, Copy)]
pub struct Assistant {
    law: AssistLaw,
    force_limit_n: f64,
    max_step_n: f64,
    last: Vec2,
}

impl Assistant {
    /// `force_limit_n` may be lower than the configuration's (a servo's own limit), never higher.
    pub fn new(law: AssistLaw, params: &AssistParams, physics_hz: f64, force_limit_n: f64) -> Self {
        Assistant {
            law,
            force_limit_n: force_limit_n.min(params.force_limit_n),
            max_step_n: params.force_rate_limit_n_per_s / physics_hz,
            last: Vec2::zeros(),
        }
    }

    pub fn law(&self) -> AssistLaw {
        self.law
    }

    pub fn set_law(&mut self, law: AssistLaw) {
        self.law = law;
    }

    /// Forgets the last force, so the next may step from zero within the rate limit.
    pub fn reset(&mut self) {
        self.last = Vec2::zeros();
    }

    /// Starts the rate limit from `force` (e.g. zero after a fault).
    pub fn set_last(&mut self, force: Vec2) {
        self.last = force;
    }

    /// One step of the last force towards zero within the rate limit (an operator's stop).
    pub fn release(&mut self) -> Vec2 {
        let n = self.last.norm();
        self.last = if n > self.max_step_n {
            self.last * (1.0 - self.max_step_n / n)
        } else {
            Vec2::zeros()
        };
        self.last
    }

    /// The force for this tick: the law, then saturation, then the rate limit.
    #[inline]
    pub fn command(&mut self, kappa: f64, x: Vec2, proj: &Projection) -> AssistCommand {
        let mut c = self.law.command(kappa, x, proj, self.force_limit_n);
        let step = c.force - self.last;
        let n = step.norm();
        if n > self.max_step_n {
            c.force = self.last + step * (self.max_step_n / n);
            c.saturated = true;
        }
        self.last = c.force;
        c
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
    /// The paper's patient (λ_W ≤ 2.2 at ±60°: a 1.91 N push; its own pull 1 N/cm) on the
    /// Touch (ρ 3 N/cm, 3.3 N): held at 1.91 / 4 = 0.48 cm. With 1 N the force saturates:
    /// (1.91 − 1) / 1 = 0.91 cm; with no pull of its own and too little force, never.
    #[test]
    fn the_held_error_balances_the_strongest_wind() {
        let p = crate::PatientParams::default();
        let push = 2.2 * (std::f64::consts::PI / 3.0).sin();
        assert!((held_error_cm(&p, 3.0, 3.3) - push / 4.0).abs() < 1e-12);
        assert!((held_error_cm(&p, 3.0, 1.0) - (push - 1.0)).abs() < 1e-12);
        let limp = crate::PatientParams { lambda_n: 0.0, ..p };
        assert_eq!(held_error_cm(&limp, 3.0, 1.0), f64::INFINITY);
        assert!((held_error_cm(&limp, 3.0, 3.3) - push / 3.0).abs() < 1e-12);
    }

    use super::*;

    /// A tunnel's force grows from zero at its wall; ER's steps to its full gain there.
    #[test]
    fn a_tunnel_is_continuous_at_its_wall_where_er_steps() {
        let p = AssistParams::default();
        let tunnel = AssistLaw::for_assistance(crate::Assistance::Tunnel(0.5), &p);
        let er = AssistLaw::for_assistance(crate::Assistance::ErrorReductionZone(0.5), &p);
        assert_eq!(tunnel.gain(0.0, 0.5), 0.0);
        // Just beyond the wall: g (e − w)/e · e = 3 N/cm × 0.001 cm of force.
        assert!((tunnel.gain(0.0, 0.501) * 0.501 - 0.003).abs() < 1e-12);
        assert_eq!(er.gain(0.0, 0.501), 3.0);
        // Far out, the tunnel's spring approaches ER's gain.
        assert!((tunnel.gain(0.0, 5.0) - 2.7).abs() < 1e-12);
        assert_eq!(
            AssistLaw::from_wire(tunnel.to_wire().0, tunnel.to_wire().1),
            Some(tunnel)
        );
        assert!(tunnel.describe().contains("tunnel 0.5 cm"));
        // `er` keeps the configured band, `er:Z` its own.
        assert_eq!(
            AssistLaw::for_assistance(crate::Assistance::ErrorReduction, &p),
            AssistLaw::error_reduction(&p)
        );
        assert_eq!(
            er,
            AssistLaw::ErrorReduction {
                zone_cm: 0.5,
                gain_n_per_cm: 3.0
            }
        );
    }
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

    #[test]
    fn rate_limit_bounds_each_step() {
        let p = AssistParams::default();
        let mut a = Assistant::new(AssistLaw::proportional(&p), &p, 1000.0, 3.3);
        let (x, pr) = proj_at(1.0);
        // 3 N wanted at once: 1 N per tick at 1000 N/s.
        let c1 = a.command(1.0, x, &pr);
        assert!((c1.force.norm() - 1.0).abs() < 1e-12 && c1.saturated);
        let c2 = a.command(1.0, x, &pr);
        assert!((c2.force.norm() - 2.0).abs() < 1e-12);
        let c3 = a.command(1.0, x, &pr);
        assert!((c3.force.norm() - 3.0).abs() < 1e-12 && !c3.saturated);
        // ER's 0.9 N switch-on step passes unchanged.
        let mut er = Assistant::new(AssistLaw::error_reduction(&p), &p, 1000.0, 3.3);
        let (x, pr) = proj_at(0.30001);
        assert!(!er.command(0.0, x, &pr).saturated);
        // A lower servo limit wins; a higher one does not.
        let mut lo = Assistant::new(AssistLaw::proportional(&p), &p, 1.0, 2.0);
        let (x, pr) = proj_at(5.0);
        assert!((lo.command(1.0, x, &pr).force.norm() - 2.0).abs() < 1e-12);
        let mut hi = Assistant::new(AssistLaw::proportional(&p), &p, 1.0, 10.0);
        assert!((hi.command(1.0, x, &pr).force.norm() - 3.3).abs() < 1e-12);
    }

    #[test]
    fn every_law_crosses_the_wire_and_bad_parameters_do_not() {
        let p = AssistParams::default();
        for a in ["none", "er", "const:0.3", "policy", "emken"] {
            let law = AssistLaw::for_assistance(a.parse().unwrap(), &p);
            let (code, params) = law.to_wire();
            assert_eq!(AssistLaw::from_wire(code, params), Some(law), "{a}");
        }
        assert_eq!(AssistLaw::from_wire(2, [f64::NAN, 3.0]), None);
        assert_eq!(AssistLaw::from_wire(1, [-1.0, 0.0]), None);
        assert_eq!(AssistLaw::from_wire(7, [0.0, 0.0]), None);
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
