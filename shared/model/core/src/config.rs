//! The model's configuration file: every parameter, with the paper's values as defaults.

use crate::assist::AssistParams;
use crate::dynamics::DynamicsParams;
use crate::geometry::TrackingParams;
use crate::patient::PatientParams;
use crate::reward::RewardParams;
use crate::shapes::{MAX_EXTENT_CM, ShapeParams, ShapeSettings};
use crate::timing::{EnvParams, MAX_COMMAND_DELAY_TICKS};
use ar3n_types::HISTORY_LEN;
use serde::{Deserialize, Serialize};

/// Every parameter of the model. Sections and keys are those of the TOML file; a
/// missing key takes its default, an unknown key is an error.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub patient: PatientParams,
    pub dynamics: DynamicsParams,
    pub assist: AssistParams,
    pub reward: RewardParams,
    pub env: EnvParams,
    pub tracking: TrackingParams,
    pub shapes: ShapeParams,
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read configuration file {file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("configuration {origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("configuration {origin}: `{key}` = {value}: {reason}")]
    Invalid {
        origin: String,
        /// The key as written in the file, e.g. `assist.er_zone_cm`.
        key: std::borrow::Cow<'static, str>,
        value: String,
        reason: String,
    },
}

impl ConfigError {
    /// `key` of the file `origin` holds `value`, which cannot run, for `reason`.
    pub fn invalid(
        origin: &str,
        key: impl Into<std::borrow::Cow<'static, str>>,
        value: impl ToString,
        reason: impl Into<String>,
    ) -> ConfigError {
        ConfigError::Invalid {
            origin: origin.to_owned(),
            key: key.into(),
            value: value.to_string(),
            reason: reason.into(),
        }
    }
}

/// Parses a TOML document into a configuration type; `origin` names it in errors.
pub fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    origin: &str,
) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e| ConfigError::Parse {
        origin: origin.to_owned(),
        message: e.to_string(),
    })
}

/// Reads a configuration file: its text, and its name for errors.
pub fn read_file(file: &std::path::Path) -> Result<(String, String), ConfigError> {
    let shown = file.display().to_string();
    let text = std::fs::read_to_string(file).map_err(|source| ConfigError::Io {
        file: shown.clone(),
        source,
    })?;
    Ok((text, shown))
}

impl Config {
    /// Parses and validates a TOML document; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Config, ConfigError> {
        let cfg: Config = parse_toml(text, origin)?;
        cfg.validate(origin)?;
        Ok(cfg)
    }

    /// Reads, parses and validates a TOML file.
    pub fn load(file: &std::path::Path) -> Result<Config, ConfigError> {
        let (text, shown) = read_file(file)?;
        Config::from_toml_str(&text, &shown)
    }

    /// The configuration as TOML, every key written out.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("the configuration always serialises")
    }

    /// Checks every value against its meaningful range; the error names the key.
    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        let mut v = Validator { origin, err: None };
        self.validate_patient(&mut v);
        let d = &self.dynamics;
        v.positive("dynamics.mass_kg", d.mass_kg);
        v.non_negative("dynamics.damping_n_s_per_m", d.damping_n_s_per_m);
        if let Err(b) = self.assist.check() {
            v.fail(b.key, b.value.to_string(), b.reason);
        }
        let r = &self.reward;
        v.non_negative("reward.alpha", r.alpha);
        v.non_negative("reward.beta", r.beta);
        v.non_negative("reward.delta", r.delta);
        v.positive("reward.ceiling_cm", r.ceiling_cm);
        v.range(
            "reward.ceiling_margin_cm",
            r.ceiling_margin_cm,
            0.0,
            r.ceiling_cm.max(0.0),
        );
        self.validate_env(&mut v);
        let t = &self.tracking;
        v.non_negative("tracking.window_back_cm", t.window_back_cm);
        v.positive("tracking.spacing_cm", t.spacing_cm);
        v.at_least(
            "tracking.window_ahead_cm",
            t.window_ahead_cm,
            t.spacing_cm,
            "tracking.spacing_cm",
        );
        v.range("shapes.size_cm", self.shapes.size_cm, 1.0, MAX_EXTENT_CM);
        v.err.map_or(Ok(()), Err)
    }

    fn validate_patient(&self, v: &mut Validator) {
        let p = &self.patient;
        v.non_negative("patient.lambda_t", p.lambda_t);
        v.non_negative("patient.lambda_n", p.lambda_n);
        v.non_negative("patient.lambda_w_min", p.lambda_w_min);
        v.at_least(
            "patient.lambda_w_max",
            p.lambda_w_max,
            p.lambda_w_min,
            "patient.lambda_w_min",
        );
        let pi = std::f64::consts::PI;
        v.range("patient.wind_angle_min_rad", p.wind_angle_min_rad, -pi, pi);
        v.range("patient.wind_angle_max_rad", p.wind_angle_max_rad, -pi, pi);
        v.at_least(
            "patient.wind_angle_max_rad",
            p.wind_angle_max_rad,
            p.wind_angle_min_rad,
            "patient.wind_angle_min_rad",
        );
        v.positive("patient.wind_interval_min_s", p.wind_interval_min_s);
        v.at_least(
            "patient.wind_interval_max_s",
            p.wind_interval_max_s,
            p.wind_interval_min_s,
            "patient.wind_interval_min_s",
        );
        v.positive("patient.force_unit_n", p.force_unit_n);
        v.non_negative(
            "patient.normal_stiffness_n_per_cm",
            p.normal_stiffness_n_per_cm,
        );
        let l = &p.learning;
        v.range("patient.learning.retention", l.retention, 0.0, 1.0);
        v.range(
            "patient.learning.fast_retention",
            l.fast_retention,
            0.0,
            1.0,
        );
        v.range(
            "patient.learning.slow_retention",
            l.slow_retention,
            0.0,
            1.0,
        );
        v.non_negative("patient.learning.rate", l.rate);
        v.non_negative("patient.learning.fast_rate", l.fast_rate);
        v.non_negative("patient.learning.slow_rate", l.slow_rate);
        v.positive("patient.learning.trial_s", l.trial_s);
        v.positive("patient.learning.error_ref_cm", l.error_ref_cm);
        v.range("patient.learning.linear_cap", l.linear_cap, 1.0, 100.0);
        v.positive("patient.learning.relevance_cm", l.relevance_cm);
        v.range("patient.learning.skill_max", l.skill_max, 0.0, 1.0);
        v.range("patient.learning.spread", l.spread, 0.0, 2.0);
        let s = &p.slacking;
        v.range("patient.slacking.retention", s.retention, 0.0, 1.0);
        v.positive("patient.slacking.error_ref_cm", s.error_ref_cm);
        v.range("patient.slacking.effort_min", s.effort_min, 0.0, 1.0);
        v.range("patient.slacking.spread", s.spread, 0.0, 2.0);
    }

    fn validate_env(&self, v: &mut Validator) {
        let (e, d) = (&self.env, &self.dynamics);
        if e.control_hz == 0 || e.physics_hz == 0 || e.physics_hz % e.control_hz != 0 {
            v.fail(
                "env.physics_hz",
                e.physics_hz.to_string(),
                format!(
                    "must be a positive multiple of env.control_hz ({})",
                    e.control_hz
                ),
            );
        }
        if e.history_len != HISTORY_LEN {
            v.fail(
                "env.history_len",
                e.history_len.to_string(),
                format!(
                    "must be {HISTORY_LEN}: the error-history message, the policy files and the \
                     trainer's networks all take the paper's {HISTORY_LEN} samples"
                ),
            );
        }
        v.positive("env.time_limit_s", e.time_limit_s);
        v.non_negative("env.end_tolerance_cm", e.end_tolerance_cm);
        if e.command_delay_ticks > MAX_COMMAND_DELAY_TICKS {
            v.fail(
                "env.command_delay_ticks",
                e.command_delay_ticks.to_string(),
                format!("must be at most {MAX_COMMAND_DELAY_TICKS}"),
            );
        }
        if e.physics_hz > 0 && d.mass_kg > 0.0 {
            // Semi-implicit Euler on the damper is stable for dt·b/m < 2; keep a margin.
            let stiff = d.damping_n_s_per_m / d.mass_kg / e.physics_hz as f64;
            if stiff >= 1.0 {
                v.fail(
                    "dynamics.damping_n_s_per_m",
                    d.damping_n_s_per_m.to_string(),
                    format!(
                        "too stiff for {} Hz physics with {} kg (damping / mass / rate = {stiff:.2}, must be < 1); \
                         raise env.physics_hz or dynamics.mass_kg",
                        e.physics_hz, d.mass_kg
                    ),
                );
            }
        }
    }
}

struct Validator<'a> {
    origin: &'a str,
    err: Option<ConfigError>,
}

impl Validator<'_> {
    fn fail(&mut self, key: &'static str, value: String, reason: String) {
        if self.err.is_none() {
            self.err = Some(ConfigError::Invalid {
                origin: self.origin.to_owned(),
                key: key.into(),
                value,
                reason,
            });
        }
    }
    fn positive(&mut self, key: &'static str, x: f64) {
        if !(x.is_finite() && x > 0.0) {
            self.fail(
                key,
                x.to_string(),
                "must be a positive finite number".into(),
            );
        }
    }
    fn non_negative(&mut self, key: &'static str, x: f64) {
        if !(x.is_finite() && x >= 0.0) {
            self.fail(key, x.to_string(), "must be a finite number ≥ 0".into());
        }
    }
    fn range(&mut self, key: &'static str, x: f64, lo: f64, hi: f64) {
        if !(x.is_finite() && x >= lo && x <= hi) {
            self.fail(key, x.to_string(), format!("must be between {lo} and {hi}"));
        }
    }
    fn at_least(&mut self, key: &'static str, x: f64, lo: f64, lo_key: &str) {
        if !(x.is_finite() && x >= lo) {
            self.fail(
                key,
                x.to_string(),
                format!("must be finite and ≥ {lo_key} ({lo})"),
            );
        }
    }
}

impl Config {
    /// What the 50 Hz decision window needs.
    pub fn window_params(&self) -> crate::window::WindowParams {
        crate::window::WindowParams {
            history_len: self.env.history_len,
            substeps: self.env.substeps(),
            control_dt: self.env.control_dt(),
            rho_n_per_cm: self.assist.rho_n_per_cm,
            reward: self.reward,
        }
    }
}

impl ShapeSettings for Config {
    fn size_cm(&self) -> f64 {
        self.shapes.size_cm
    }
    fn spacing_cm(&self) -> f64 {
        self.tracking.spacing_cm
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reward::ErrorTerm;

    #[test]
    fn defaults_are_the_papers_and_valid() {
        let c = Config::default();
        c.validate("defaults").unwrap();
        assert_eq!((c.patient.lambda_t, c.patient.lambda_n), (1.0, 0.4));
        assert_eq!((c.patient.lambda_w_min, c.patient.lambda_w_max), (1.8, 2.2));
        assert_eq!(
            (c.reward.alpha, c.reward.beta, c.reward.delta),
            (1.0, 0.45, 0.5)
        );
        assert_eq!(c.env.history_len, 25);
        assert_eq!(c.env.substeps(), 20);
        assert_eq!(c.assist.rho_n_per_cm, 3.0);
        assert_eq!(c.assist.force_limit_n, 3.3);
        assert_eq!((c.assist.er_zone_cm, c.assist.er_gain_n_per_cm), (0.3, 3.0));
    }

    #[test]
    fn round_trips_through_toml() {
        let c = Config::default();
        let back = Config::from_toml_str(&c.to_toml(), "round trip").unwrap();
        assert_eq!(c, back);
    }

    #[test]
    fn partial_file_keeps_other_defaults() {
        let c = Config::from_toml_str(
            "[reward]\nerror_term = \"as-typeset\"\n[patient]\nlambda_n = 0.5\n",
            "t",
        )
        .unwrap();
        assert_eq!(c.reward.error_term, ErrorTerm::AsTypeset);
        assert_eq!(c.patient.lambda_n, 0.5);
        assert_eq!(c.patient.lambda_t, 1.0);
    }

    #[test]
    fn errors_name_the_key() {
        let e = Config::from_toml_str("[patient]\nlamda_n = 0.5\n", "t").unwrap_err();
        let s = e.to_string();
        assert!(s.contains("lamda_n") && s.contains("lambda_n"), "{s}");

        let e = Config::from_toml_str("[reward]\nbeta = \"high\"\n", "t").unwrap_err();
        assert!(e.to_string().contains("beta"), "{e}");

        let e = Config::from_toml_str("[patient]\nlambda_w_max = 1.0\n", "t").unwrap_err();
        let s = e.to_string();
        assert!(
            s.contains("patient.lambda_w_max") && s.contains("patient.lambda_w_min"),
            "{s}"
        );

        let e = Config::from_toml_str("[env]\ncontrol_hz = 30\n", "t").unwrap_err();
        assert!(e.to_string().contains("env.physics_hz"), "{e}");

        let e = Config::from_toml_str("[dynamics]\nmass_kg = 0.01\n", "t").unwrap_err();
        assert!(e.to_string().contains("too stiff"), "{e}");

        let e = Config::from_toml_str("[assist]\nforce_limit_n = -1\n", "t").unwrap_err();
        assert!(e.to_string().contains("assist.force_limit_n"), "{e}");

        // Emken's rule must forget, and start within its bound.
        for (text, key) in [
            (
                "[assist.emken]\nforgetting = 1.0\n",
                "assist.emken.forgetting",
            ),
            (
                "[assist.emken]\nmax_kappa = 0.4\ninitial_kappa = 0.5\n",
                "assist.emken.initial_kappa",
            ),
        ] {
            let e = Config::from_toml_str(text, "t").unwrap_err().to_string();
            assert!(e.contains(key), "{text}: {e}");
        }

        let e = Config::from_toml_str("[wind]\n", "t").unwrap_err();
        assert!(e.to_string().contains("wind"), "{e}");
    }
}
