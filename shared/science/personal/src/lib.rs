//! The generalist personalised to one patient (issue 24): fine-tuned on the patient's fitted
//! model and on draws of the fit's uncertainty (so that it does not depend on the fit being
//! exact), anchored to the generalist (so that it cannot forget how to assist), then gated
//! ([`gate`]). Whatever happens — a fine-tune that diverges, a file the loader refuses, a
//! gate that fails — the outcome says which policy to use and why; nothing here stops a
//! session.

pub mod gate;
pub mod learning;

pub use gate::{GateReport, GateSettings, Patients, gate};
pub use learning::{LearningGateSettings, LearningReport, learning_gate};

use ar3n_core::{Config, PatientParams, Shape};
use ar3n_ident::Profile;
use ar3n_trainer::{FineTuneFrom, SacParams};
use serde::{Deserialize, Serialize};

/// How a policy is personalised: the fine-tune and the gate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// SAC's settings for the fine-tune (`warm_start` must stay unset).
    pub sac: SacParams,
    /// The pull toward the generalist's gain (0: a plain fine-tune).
    pub anchor: f64,
    /// Pulls to choose among on validation (issue 36): one fine-tune each, the same seed
    /// and budget, the one whose exported step validated best kept (empty: `anchor` alone).
    /// A weaker pull lets the error-to-gain map move where the patient's data asks.
    pub anchor_choices: Vec<f64>,
    pub initial_log_std: f32,
    /// Draws of the fit's uncertainty the episodes cycle through, besides the fitted patient.
    pub train_draws: usize,
    pub gate: GateSettings,
    /// The learning gate a course's refit asks of the learning-aware policy ([`learning`]).
    pub learning: LearningGateSettings,
}

impl Default for Settings {
    /// Sized for the protocol's 120 s break on a 2-core machine (docs/personalisation.md
    /// has the figures): the shipped policy's SAC settings, 40 000 steps of which the first
    /// 10 000 train only the critics.
    fn default() -> Self {
        Settings {
            sac: SacParams {
                steps: 40_000,
                learning_rate: 1e-4,
                gamma: 0.98,
                entropy_temperature: 0.02,
                validate_every: 5_000,
                validation_episodes: 16,
                keep_best: true,
                critic_previous_gain: true,
                exploration_correlation: 0.9,
                actor_delay: 10_000,
                terminal_on_completion: false,
                ..SacParams::default()
            },
            anchor: 5.0,
            anchor_choices: Vec::new(),
            initial_log_std: -2.0,
            train_draws: 16,
            gate: GateSettings::default(),
            learning: LearningGateSettings::default(),
        }
    }
}

/// The personalisation settings could not be used.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    #[error("cannot read personalisation settings {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("personalisation settings {path}: {source}")]
    Parse {
        path: String,
        #[source]
        source: toml::de::Error,
    },
    #[error("personalisation's sac: {0}")]
    Sac(String),
    #[error("personalisation: {0}")]
    FineTune(String),
    #[error(transparent)]
    Gate(#[from] gate::GateSettingsError),
}

impl Settings {
    /// `file` (TOML), or the defaults; checked.
    pub fn load(file: Option<&std::path::Path>) -> Result<Settings, SettingsError> {
        let s: Settings = match file {
            Some(f) => {
                let path = || f.display().to_string();
                let t = std::fs::read_to_string(f).map_err(|source| SettingsError::Read {
                    path: path(),
                    source,
                })?;
                toml::from_str(&t).map_err(|source| SettingsError::Parse {
                    path: path(),
                    source,
                })?
            }
            None => Settings::default(),
        };
        s.validate()?;
        Ok(s)
    }

    /// Checks everything before a session relies on it.
    pub fn validate(&self) -> Result<(), SettingsError> {
        self.sac
            .validate()
            .map_err(|e| SettingsError::Sac(e.to_string()))?;
        for a in std::iter::once(self.anchor).chain(self.anchor_choices.iter().copied()) {
            ar3n_trainer::finetune::validate(a, self.initial_log_std, &self.sac)
                .map_err(|e| SettingsError::FineTune(e.to_string()))?;
        }
        self.learning.validate()?;
        Ok(self.gate.validate()?)
    }
}

/// What a personalisation produced, used or not.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Card {
    pub generalist_sha256: String,
    /// The fine-tuned file's hash (none when the fine-tune failed before a file existed).
    pub candidate_sha256: Option<String>,
    pub seed: u64,
    pub settings: Settings,
    /// The patients trained on: the fitted one, then the draws.
    pub train_patients: usize,
    /// The step whose actor was kept (0: the generalist validated best).
    pub exported_step: Option<u64>,
    /// Each pull tried ([`Settings::anchor_choices`]) with its exported step's validation
    /// reward per decision, and the pull kept.
    pub anchors_tried: Vec<(f64, f64)>,
    pub anchor: f64,
    pub fine_tune_s: f64,
    pub gate: Option<GateReport>,
}

/// Which policy a subject gets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "use", rename_all = "kebab-case")]
pub enum Decision {
    Personalised,
    /// The generalist stays, for this reason.
    Generalist {
        reason: String,
    },
}

/// A personalisation's outcome: the decision, the fine-tuned file (when one was made) and
/// its card.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub decision: Decision,
    pub candidate: Option<Vec<u8>>,
    pub card: Card,
}

impl Outcome {
    /// The policy file to run: the personalised one if the gate passed it, else `generalist`.
    pub fn policy<'a>(&'a self, generalist: &'a [u8]) -> &'a [u8] {
        match (&self.decision, &self.candidate) {
            (Decision::Personalised, Some(c)) => c,
            _ => generalist,
        }
    }
}

/// The population a personalised policy must still beat ER on: the paper's patient (the
/// generalist's) on `cfg`'s device, tracker and task (`cfg`'s own patient may be anyone's).
pub fn standard_population(cfg: &Config) -> Config {
    Config {
        patient: PatientParams::default(),
        ..cfg.clone()
    }
}

/// The patient as the fit saw it, neither learning nor slacking any further: the fitted
/// λ_W and λ_N already hold what it had learned and how much it slacked ((1 − c)·λ_W and
/// η·λ_N, docs/personalisation.md), and a patient that went on learning over a fine-tune's
/// hundreds of episodes would become one the subject is not (the weak cohort's first run:
/// candidates better on such a patient, worse on the draws, every one refused).
pub fn as_fitted(p: PatientParams) -> PatientParams {
    PatientParams {
        learning: ar3n_core::learning::LearningParams {
            model: ar3n_core::learning::LearningModel::None,
            ..p.learning
        },
        slacking: ar3n_core::learning::SlackingParams {
            model: ar3n_core::learning::SlackingModel::None,
            ..p.slacking
        },
        ..p
    }
}

/// The fitted patient and `n` draws of its uncertainty (seeded), as the fit saw them.
pub fn train_patients(profile: &Profile, cfg: &Config, n: usize, seed: u64) -> Vec<PatientParams> {
    let mut p = vec![as_fitted(profile.patient)];
    p.extend(
        profile
            .uncertainty_draws(cfg, n, seed)
            .into_iter()
            .map(as_fitted),
    );
    p
}

/// The models and shapes a personalisation works on.
#[derive(Debug, Clone, Copy)]
pub struct World<'a> {
    /// The base configuration the profile was fitted with (dynamics, tracker, rates).
    pub cfg: &'a Config,
    /// The population the personalised policy must still beat ER on.
    pub standard: &'a Config,
    /// The fine-tune traces these…
    pub train_shapes: &'a [Shape],
    /// …and the gate these (the shapes a subject's assisted phase traces).
    pub test_shapes: &'a [Shape],
}

/// Personalises `generalist` (a policy file's bytes) for the patient of `profile`:
/// fine-tune with the fitted patient and draws, then the gate. Deterministic for a seed.
/// `settings` must have passed [`Settings::validate`].
pub fn personalise(
    generalist: &[u8],
    profile: &Profile,
    world: &World,
    settings: &Settings,
    seed: u64,
) -> Outcome {
    let World {
        cfg,
        standard,
        train_shapes,
        test_shapes,
    } = *world;
    let mut card = Card {
        generalist_sha256: ar3n_policy::sha256_hex(generalist),
        candidate_sha256: None,
        seed,
        settings: settings.clone(),
        train_patients: 1 + settings.train_draws,
        exported_step: None,
        anchors_tried: Vec::new(),
        anchor: settings.anchor,
        fine_tune_s: 0.0,
        gate: None,
    };
    let keep = |card: Card, reason: String| {
        // Debug only: what the operator sees must not tell the arm (the database has it).
        tracing::debug!("personalisation: the generalist stays: {reason}");
        Outcome {
            decision: Decision::Generalist { reason },
            candidate: None,
            card,
        }
    };
    let started = std::time::Instant::now();
    let layers = match ar3n_policy::reader::read_mlp(generalist) {
        Ok(l) => l,
        Err(e) => return keep(card, format!("the generalist cannot be fine-tuned: {e}")),
    };
    let mut fitted = cfg.clone();
    fitted.patient = as_fitted(profile.patient);
    let patients = train_patients(profile, cfg, settings.train_draws, seed);
    let anchors = match settings.anchor_choices.is_empty() {
        true => vec![settings.anchor],
        false => settings.anchor_choices.clone(),
    };
    let mut kept: Option<(f64, ar3n_trainer::Trained)> = None;
    for anchor in anchors {
        let from = FineTuneFrom {
            generalist: &layers,
            anchor,
            initial_log_std: settings.initial_log_std,
            patients: &patients,
        };
        let trained = match ar3n_trainer::fine_tune(
            &fitted,
            &settings.sac,
            train_shapes,
            seed,
            &from,
            |_| {},
        ) {
            Ok(t) => t,
            Err(e) => {
                card.fine_tune_s = started.elapsed().as_secs_f64();
                return keep(card, format!("the fine-tune failed: {e}"));
            }
        };
        let validated = trained
            .validation
            .iter()
            .find(|v| v.step == trained.exported_step)
            .map_or(f64::NEG_INFINITY, |v| v.mean_reward);
        card.anchors_tried.push((anchor, validated));
        if kept.as_ref().is_none_or(|(best, _)| validated > *best) {
            card.anchor = anchor;
            kept = Some((validated, trained));
        }
    }
    card.fine_tune_s = started.elapsed().as_secs_f64();
    let (_, trained) = kept.expect("at least one pull is tried");
    card.exported_step = Some(trained.exported_step);
    if settings.sac.keep_best && trained.exported_step == 0 {
        return keep(
            card,
            "the fine-tune found nothing that validated better than the generalist on the fitted patient".into(),
        );
    }
    let mut policy = trained.policy;
    policy.metadata.push((
        "ar3n.personalised_from".into(),
        card.generalist_sha256.clone(),
    ));
    let bytes = match policy.to_onnx() {
        Ok(b) => b,
        Err(e) => {
            return keep(
                card,
                format!("the fine-tuned network cannot be written: {e}"),
            );
        }
    };
    card.candidate_sha256 = Some(ar3n_policy::sha256_hex(&bytes));
    // Draws for the gate: others than the fine-tune's.
    let gate_draws: Vec<PatientParams> = profile
        .uncertainty_draws(cfg, settings.gate.draws, seed ^ 0x6a7e)
        .into_iter()
        .map(as_fitted)
        .collect();
    let now = as_fitted(profile.patient);
    let on = gate::Patients {
        cfg,
        fitted: &now,
        draws: &gate_draws,
        standard,
        shapes: test_shapes,
    };
    let report = match gate(&bytes, generalist, &on, &settings.gate, seed) {
        Ok(r) => r,
        Err(e) => {
            let out = keep(card, format!("the gate could not run: {e}"));
            return Outcome {
                candidate: Some(bytes),
                ..out
            };
        }
    };
    let decision = if report.passed {
        tracing::debug!("personalisation: the gate passed the personalised policy");
        Decision::Personalised
    } else {
        let reason = format!(
            "the gate refused the personalised policy: {}",
            report.reasons.join("; ")
        );
        tracing::debug!("personalisation: {reason}");
        Decision::Generalist { reason }
    };
    card.gate = Some(report);
    Outcome {
        decision,
        candidate: Some(bytes),
        card,
    }
}
