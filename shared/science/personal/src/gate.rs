//! The gate: a personalised policy is used only if it beats the generalist on the patient's
//! fitted model and on draws of the fit's uncertainty (paired, Holm-corrected, the lower
//! bound above zero), stays inside the generalist's safety envelope there, and still beats
//! ER on the standard population. Otherwise the generalist stays.
//!
//! It also asks how ER does on the fitted patient itself (issue 36): a candidate, or the
//! generalist, resolved worse than ER there is said in the report's warnings (and in the
//! decision's record), so that a policy preferred to the generalist is never silently worse
//! than the rule on the very patient it was fitted to.

use ar3n_core::{Assistance, Config, EpisodeMetrics, PatientParams, Shape};
use ar3n_policy::{Limits, Policy, PolicyError};
use ar3n_sim::{PolicyController, Rule, SeedStream, run_controller};
use ar3n_stats::PairedComparison;
use serde::{Deserialize, Serialize};

/// What the gate runs and how much it allows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GateSettings {
    /// Episodes on the fitted patient (report-stream seeds: neither the fine-tune's
    /// training nor its validation patients).
    pub fitted_episodes: usize,
    /// Draws of the fit's uncertainty (other draws than the fine-tune trained on), and
    /// episodes on each.
    pub draws: usize,
    pub episodes_per_draw: usize,
    /// Episodes of the standard population against ER.
    pub er_episodes: usize,
    /// Family-wise level of the two comparisons with the generalist (Holm), and of the one
    /// with ER.
    pub alpha: f64,
    pub resamples: usize,
    /// The envelope, against the generalist on the same episodes (fitted and draws): the
    /// largest peak force may exceed the generalist's by this much (N)…
    pub peak_force_margin_n: f64,
    /// …the mean κ̇² may be this many times the generalist's…
    pub kappa_rate_sq_ratio: f64,
    /// …and assistance may switch on (primary onset definition, mean error at onset) at
    /// most this much earlier, cm.
    pub onset_margin_cm: f64,
}

impl Default for GateSettings {
    fn default() -> Self {
        GateSettings {
            fitted_episodes: 64,
            draws: 32,
            episodes_per_draw: 2,
            er_episodes: 200,
            alpha: 0.05,
            resamples: 2000,
            peak_force_margin_n: 0.25,
            kappa_rate_sq_ratio: 1.25,
            onset_margin_cm: 0.05,
        }
    }
}

/// A gate setting out of its range: the keys and what they must be.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("gate: {0}")]
pub struct GateSettingsError(&'static str);

impl GateSettingsError {
    pub(crate) fn new(what: &'static str) -> GateSettingsError {
        GateSettingsError(what)
    }
}

impl GateSettings {
    pub fn validate(&self) -> Result<(), GateSettingsError> {
        if self.fitted_episodes < 3
            || self.draws * self.episodes_per_draw < 3
            || self.er_episodes < 3
        {
            return Err(GateSettingsError(
                "fitted_episodes, draws × episodes_per_draw and er_episodes must each be at least 3 (the paired tests' smallest sample)",
            ));
        }
        if !(self.alpha > 0.0 && self.alpha < 0.5) {
            return Err(GateSettingsError("alpha must be in (0, 0.5)"));
        }
        if self.resamples < 100 {
            return Err(GateSettingsError("resamples must be at least 100"));
        }
        if !(self.peak_force_margin_n >= 0.0
            && self.kappa_rate_sq_ratio >= 1.0
            && self.onset_margin_cm >= 0.0)
        {
            return Err(GateSettingsError(
                "the envelope's margins must be ≥ 0 (the κ̇² ratio ≥ 1)",
            ));
        }
        Ok(())
    }
}

/// One envelope quantity, the candidate's and the generalist's on the same episodes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Bound {
    pub candidate: f64,
    pub generalist: f64,
    pub within: bool,
}

/// The safety envelope over the fitted patient's and the draws' episodes together.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Envelope {
    /// The largest peak force of any episode, N.
    pub peak_force_n: Bound,
    /// The mean κ̇² per decision.
    pub kappa_rate_sq: Bound,
    /// The mean error at assistance onset (κ rising to 0.5), cm: lower switches on earlier.
    pub onset_error_cm: Bound,
}

/// What the gate measured and decided.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GateReport {
    /// Mean reward per decision, candidate − generalist: on the fitted patient, on the
    /// draws (one Holm family of two).
    pub fitted: PairedComparison,
    pub draws: PairedComparison,
    /// Candidate − ER on the standard population (a family of one).
    pub against_er: PairedComparison,
    /// Candidate − ER and generalist − ER on the fitted patient, on the same episodes as
    /// `fitted` (each a family of one).
    pub fitted_against_er: PairedComparison,
    pub generalist_fitted_against_er: PairedComparison,
    pub envelope: Envelope,
    pub passed: bool,
    /// Why it did not pass, each failed condition in words (empty when it passed).
    pub reasons: Vec<String>,
    /// What it saw beside the decision, in words: a policy resolved worse than ER on the
    /// fitted patient.
    pub warnings: Vec<String>,
    pub wall_s: f64,
}

/// Why the gate could not run (not a failed gate: the caller keeps the generalist and
/// records this).
#[derive(Debug, thiserror::Error)]
pub enum GateError {
    #[error("the {which} policy fails the policy loader's checks: {source}")]
    Load {
        which: &'static str,
        source: PolicyError,
    },
    #[error("the paired comparison {what}: {source}")]
    Stats {
        what: &'static str,
        source: ar3n_stats::StatsError,
    },
}

pub(crate) fn load(bytes: &[u8], which: &'static str) -> Result<PolicyController, GateError> {
    Policy::load_bytes(bytes, which, &Limits::default())
        .map(PolicyController::new)
        .map_err(|source| GateError::Load { which, source })
}

/// Both policies on the same episodes of each patient in `patients` (`per` episodes each,
/// report-stream seeds from `seed`).
fn paired_runs(
    cfg: &Config,
    patients: &[PatientParams],
    per: usize,
    shapes: &[Shape],
    seed: u64,
    a: &mut PolicyController,
    b: &mut PolicyController,
) -> (Vec<EpisodeMetrics>, Vec<EpisodeMetrics>) {
    let (mut ea, mut eb) = (Vec::new(), Vec::new());
    let mut c = cfg.clone();
    for (i, p) in patients.iter().enumerate() {
        c.patient = *p;
        let plan = SeedStream::Report.plan(
            shapes.len(),
            per,
            ar3n_core::rng::derive_seed(seed, i as u64),
        );
        ea.extend(run_controller(&c, "candidate", a, shapes, &plan).episodes);
        eb.extend(run_controller(&c, "generalist", b, shapes, &plan).episodes);
    }
    (ea, eb)
}

fn reward(e: &[EpisodeMetrics]) -> Vec<f64> {
    e.iter().map(|m| m.mean_reward).collect()
}

fn onset(e: &[EpisodeMetrics]) -> f64 {
    let v: Vec<f64> = e
        .iter()
        .flat_map(|m| m.gain_onset_errors_cm[0].iter().copied())
        .collect();
    if v.is_empty() {
        f64::INFINITY
    } else {
        ar3n_stats::mean(&v)
    }
}

/// Whom the gate evaluates on.
#[derive(Debug, Clone, Copy)]
pub struct Patients<'a> {
    /// The base configuration the patient was fitted with.
    pub cfg: &'a Config,
    pub fitted: &'a PatientParams,
    /// Draws of the fit's uncertainty (at least `draws` of the settings; others than the
    /// fine-tune trained on).
    pub draws: &'a [PatientParams],
    /// The population ER must still be beaten on.
    pub standard: &'a Config,
    pub shapes: &'a [Shape],
}

/// Gates `candidate` against `generalist` (both policy files' bytes) on `patients`.
pub fn gate(
    candidate: &[u8],
    generalist: &[u8],
    patients: &Patients,
    settings: &GateSettings,
    seed: u64,
) -> Result<GateReport, GateError> {
    let Patients {
        cfg,
        fitted,
        draws,
        standard,
        shapes,
    } = *patients;
    let started = std::time::Instant::now();
    let mut cand = load(candidate, "personalised")?;
    let mut general = load(generalist, "generalist")?;
    let (fc, fg) = paired_runs(
        cfg,
        std::slice::from_ref(fitted),
        settings.fitted_episodes,
        shapes,
        seed,
        &mut cand,
        &mut general,
    );
    // ER on the fitted patient's very episodes (paired_runs' plan for its first patient).
    let fitted_er = {
        let mut c = cfg.clone();
        c.patient = *fitted;
        let plan = SeedStream::Report.plan(
            shapes.len(),
            settings.fitted_episodes,
            ar3n_core::rng::derive_seed(seed, 0),
        );
        let mut er = Rule::new(Assistance::ErrorReduction).expect("ER is a rule");
        run_controller(&c, "er", &mut er, shapes, &plan).episodes
    };
    let versus_er = |mine: &[EpisodeMetrics], what: &'static str| {
        ar3n_stats::compare_paired(
            &reward(mine),
            &[(what, &reward(&fitted_er))],
            settings.alpha,
            settings.resamples,
            seed,
        )
        .map(|mut v| v.remove(0))
        .map_err(|source| GateError::Stats {
            what: "with ER on the fitted patient",
            source,
        })
    };
    let fitted_against_er = versus_er(&fc, "er, fitted patient")?;
    let generalist_fitted_against_er = versus_er(&fg, "er, fitted patient (generalist)")?;
    let n = settings.draws.min(draws.len());
    let (dc, dg) = paired_runs(
        cfg,
        &draws[..n],
        settings.episodes_per_draw,
        shapes,
        seed ^ 0xd1,
        &mut cand,
        &mut general,
    );
    let family = ar3n_stats::compare_paired_family(
        &[
            ("generalist, fitted patient", &reward(&fc), &reward(&fg)),
            ("generalist, uncertainty draws", &reward(&dc), &reward(&dg)),
        ],
        settings.alpha,
        settings.resamples,
        seed,
    )
    .map_err(|source| GateError::Stats {
        what: "with the generalist",
        source,
    })?;
    let plan = SeedStream::Report.plan(shapes.len(), settings.er_episodes, seed ^ 0xe4);
    let mine = run_controller(standard, "candidate", &mut cand, shapes, &plan);
    let mut er = Rule::new(Assistance::ErrorReduction).expect("ER is a rule");
    let er = run_controller(standard, "er", &mut er, shapes, &plan);
    let against_er = ar3n_stats::compare_paired(
        &reward(&mine.episodes),
        &[("er, standard population", &reward(&er.episodes))],
        settings.alpha,
        settings.resamples,
        seed,
    )
    .map_err(|source| GateError::Stats {
        what: "with ER",
        source,
    })?
    .remove(0);
    let (all_c, all_g): (Vec<_>, Vec<_>) = (
        fc.iter().chain(&dc).cloned().collect::<Vec<_>>(),
        fg.iter().chain(&dg).cloned().collect::<Vec<_>>(),
    );
    let peak = |e: &[EpisodeMetrics]| e.iter().map(|m| m.peak_force_n).fold(0.0, f64::max);
    let kdot = |e: &[EpisodeMetrics]| {
        ar3n_stats::mean(&e.iter().map(|m| m.mean_kappa_rate_sq).collect::<Vec<_>>())
    };
    let bound = |candidate: f64, generalist: f64, within: bool| Bound {
        candidate,
        generalist,
        within,
    };
    let (pc, pg) = (peak(&all_c), peak(&all_g));
    let (kc, kg) = (kdot(&all_c), kdot(&all_g));
    let (oc, og) = (onset(&all_c), onset(&all_g));
    let envelope = Envelope {
        peak_force_n: bound(pc, pg, pc <= pg + settings.peak_force_margin_n),
        kappa_rate_sq: bound(kc, kg, kc <= kg * settings.kappa_rate_sq_ratio),
        onset_error_cm: bound(
            oc,
            og,
            // A generalist that never switches on bounds a candidate that does.
            oc >= og - settings.onset_margin_cm,
        ),
    };
    let [fitted_cmp, draws_cmp]: [PairedComparison; 2] =
        family.try_into().expect("a family of two");
    let mut reasons = Vec::new();
    for (c, what) in [
        (&fitted_cmp, "on the fitted patient"),
        (&draws_cmp, "on the uncertainty draws"),
    ] {
        if !c.resolved_above_zero() {
            reasons.push(format!(
                "not better than the generalist {what}: reward {:+.4} per decision, Holm-corrected interval [{:+.4}, {:+.4}]",
                c.mean_difference, c.ci.low, c.ci.high
            ));
        }
    }
    if !against_er.resolved_above_zero() {
        reasons.push(format!(
            "does not beat ER on the standard population: {:+.4} [{:+.4}, {:+.4}]",
            against_er.mean_difference, against_er.ci.low, against_er.ci.high
        ));
    }
    let e = &envelope;
    if !e.peak_force_n.within {
        reasons.push(format!(
            "peak force {pc:.2} N against the generalist's {pg:.2} N (margin {} N)",
            settings.peak_force_margin_n
        ));
    }
    if !e.kappa_rate_sq.within {
        reasons.push(format!(
            "mean κ̇² {kc:.5} against the generalist's {kg:.5} (at most ×{})",
            settings.kappa_rate_sq_ratio
        ));
    }
    if !e.onset_error_cm.within {
        reasons.push(format!("assistance switches on at {oc:.3} cm against the generalist's {og:.3} cm (at most {} cm earlier)", settings.onset_margin_cm));
    }
    let mut warnings = Vec::new();
    for (c, who) in [
        (&fitted_against_er, "the personalised policy"),
        (&generalist_fitted_against_er, "the generalist"),
    ] {
        if c.ci.high < 0.0 {
            warnings.push(format!(
                "{who} is worse than ER on the fitted patient: reward {:+.4} per decision [{:+.4}, {:+.4}]",
                c.mean_difference, c.ci.low, c.ci.high
            ));
        }
    }
    Ok(GateReport {
        passed: reasons.is_empty(),
        fitted: fitted_cmp,
        draws: draws_cmp,
        against_er,
        fitted_against_er,
        generalist_fitted_against_er,
        envelope,
        reasons,
        warnings,
        wall_s: started.elapsed().as_secs_f64(),
    })
}
