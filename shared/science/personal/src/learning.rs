//! The learning gate (issue 36): between a course's sessions, the learning-aware policy
//! (`ar3n-teach`) is run instead of the policy otherwise chosen (the generalist, or the
//! personalised fine-tune the reward gate passed) only if, on the patient fitted from the
//! sessions so far, it leaves more learned under every learning model of the family — the
//! models disagree on what guidance costs (docs/teaching.md), so the question is asked of
//! each — without a burden or a force the incumbent would not have given.
//!
//! The reward gate cannot ask this: the reward pays for tracking well now, and the policy
//! trained on it wins there by construction. What is asked, written before the first run:
//! - learning: the skill the patient keeps after a session's practice (the slow state, what
//!   remains at the next visit), candidate − incumbent on the same tracings, resolved above
//!   zero under each model (paired, Holm over the models);
//! - burden: the share of decisions with the error above the clinical ceiling
//!   (`assist.ceiling_cm`) at most `burden_margin_pct` points above the incumbent's, under
//!   each model;
//! - safety: the largest peak force at most `peak_force_margin_n` above the incumbent's.
//!
//! ER on the same tracings is reported beside it, and a chosen policy resolved to leave less
//! learned than ER is said in the warnings.

use crate::gate::{Bound, GateError, load};
use ar3n_core::learning::{ErrorResponse, LearningModel};
use ar3n_core::{Assistance, Config, Env, LearnerState, PatientParams, Shape};
use ar3n_sim::{Controller, Rule, SeedStream};
use ar3n_stats::PairedComparison;
use serde::{Deserialize, Serialize};

/// What the learning gate runs and allows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearningGateSettings {
    /// Virtual sessions per learning model (each its own tracings' seeds, the same for
    /// every policy: the pairing).
    pub sessions: usize,
    /// Assisted tracings in a virtual session (the course plan's practice is about this).
    pub tracings: usize,
    /// The learning models asked (the family of docs/teaching.md).
    pub responses: Vec<ErrorResponse>,
    pub alpha: f64,
    pub resamples: usize,
    /// The burden may exceed the incumbent's by this many percentage points.
    pub burden_margin_pct: f64,
    /// The largest peak force may exceed the incumbent's by this much, N.
    pub peak_force_margin_n: f64,
}

impl Default for LearningGateSettings {
    fn default() -> Self {
        LearningGateSettings {
            sessions: 12,
            tracings: 12,
            responses: vec![
                ErrorResponse::Saturating,
                ErrorResponse::Linear,
                ErrorResponse::ChallengePoint,
            ],
            alpha: 0.05,
            resamples: 2000,
            burden_margin_pct: 5.0,
            peak_force_margin_n: 0.25,
        }
    }
}

impl LearningGateSettings {
    pub fn validate(&self) -> Result<(), crate::gate::GateSettingsError> {
        use crate::gate::GateSettingsError as E;
        if self.sessions < 3 || self.tracings < 1 {
            return Err(E::new(
                "learning.sessions must be at least 3 (the paired tests' smallest sample) and learning.tracings at least 1",
            ));
        }
        if self.responses.is_empty() {
            return Err(E::new(
                "learning.responses must name at least one learning model (saturating, linear, challenge-point)",
            ));
        }
        if !(self.alpha > 0.0 && self.alpha < 0.5) || self.resamples < 100 {
            return Err(E::new(
                "learning.alpha must be in (0, 0.5) and learning.resamples at least 100",
            ));
        }
        if !(self.burden_margin_pct >= 0.0 && self.peak_force_margin_n >= 0.0) {
            return Err(E::new("learning's margins must be ≥ 0"));
        }
        Ok(())
    }
}

/// One learning model's answer.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelAnswer {
    pub response: ErrorResponse,
    /// Skill kept, candidate − incumbent (Holm over the models).
    pub learned: PairedComparison,
    /// Skill kept, candidate − ER (a family of one per model), and the mean skill each kept.
    pub learned_against_er: PairedComparison,
    pub kept: [f64; 3],
    /// The share of decisions above the ceiling, %, candidate and incumbent (in the
    /// bound's `generalist`).
    pub burden_pct: Bound,
}

/// What the learning gate measured and decided.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LearningReport {
    pub models: Vec<ModelAnswer>,
    /// The incumbent's in the bound's `generalist`.
    pub peak_force_n: Bound,
    pub ceiling_cm: f64,
    pub passed: bool,
    pub reasons: Vec<String>,
    pub warnings: Vec<String>,
    pub wall_s: f64,
}

/// One virtual session's outcome.
struct Practised {
    kept: f64,
    above: usize,
    decisions: usize,
    peak_force_n: f64,
}

/// A virtual session: `plan`'s tracings in order, the learner carried from one to the next,
/// from nothing learned (the fitted λ already hold what the patient had learned).
fn practise(
    cfg: &Config,
    c: &mut dyn Controller,
    shapes: &[Shape],
    plan: &[(usize, u64)],
) -> Practised {
    let mut learned = LearnerState::default();
    let mut out = Practised {
        kept: 0.0,
        above: 0,
        decisions: 0,
        peak_force_n: 0.0,
    };
    for &(shape, seed) in plan {
        let mut env = Env::new(cfg, c.law(&cfg.assist), &shapes[shape], seed);
        env.set_learner_state(learned);
        c.reset();
        loop {
            let kappa = c.gain(env.observation());
            let done = env.step(kappa).done();
            out.decisions += 1;
            out.above += usize::from(env.projection().error > cfg.assist.ceiling_cm);
            if done {
                break;
            }
        }
        let m = env.metrics();
        out.peak_force_n = out.peak_force_n.max(m.peak_force_n);
        c.end_episode(&m);
        learned = env.learner_state();
    }
    // What is left at the next visit: the slow state (the fast one decays within minutes).
    out.kept = learned.slow;
    out
}

/// `fitted` as a learner of `response`: the configuration's learning and slacking, the
/// two-state learner where the configuration has none.
pub fn learner(cfg: &Config, fitted: &PatientParams, response: ErrorResponse) -> Config {
    let mut c = cfg.clone();
    c.patient = *fitted;
    c.patient.learning = cfg.patient.learning;
    c.patient.slacking = cfg.patient.slacking;
    if c.patient.learning.model == LearningModel::None {
        c.patient.learning.model = LearningModel::TwoState;
    }
    c.patient.learning.response = response;
    c
}

/// Asks whether `candidate` (the learning-aware policy's file) leaves `fitted` more learned
/// than `incumbent` (the file the session would otherwise run) under every model of
/// `settings`, on `shapes` (the shapes a session's practice traces). Deterministic for a seed.
pub fn learning_gate(
    candidate: &[u8],
    incumbent: &[u8],
    cfg: &Config,
    fitted: &PatientParams,
    shapes: &[Shape],
    settings: &LearningGateSettings,
    seed: u64,
) -> Result<LearningReport, GateError> {
    let started = std::time::Instant::now();
    let mut cand = load(candidate, "learning-aware")?;
    let mut inc = load(incumbent, "incumbent")?;
    let mut er = Rule::new(Assistance::ErrorReduction).expect("ER is a rule");
    let ceiling = cfg.assist.ceiling_cm;
    let mut runs = Vec::new();
    let (mut peak_c, mut peak_i) = (0.0f64, 0.0f64);
    for (m, &response) in settings.responses.iter().enumerate() {
        let c = learner(cfg, fitted, response);
        let mut per: [Vec<Practised>; 3] = Default::default();
        for s in 0..settings.sessions {
            let plan = SeedStream::Report.plan(
                shapes.len(),
                settings.tracings,
                ar3n_core::rng::derive_seed(seed, (m * 10_000 + s) as u64),
            );
            per[0].push(practise(&c, &mut cand, shapes, &plan));
            per[1].push(practise(&c, &mut inc, shapes, &plan));
            per[2].push(practise(&c, &mut er, shapes, &plan));
        }
        peak_c = per[0].iter().map(|p| p.peak_force_n).fold(peak_c, f64::max);
        peak_i = per[1].iter().map(|p| p.peak_force_n).fold(peak_i, f64::max);
        runs.push((response, per));
    }
    let kept = |v: &[Practised]| v.iter().map(|p| p.kept).collect::<Vec<_>>();
    let burden = |v: &[Practised]| {
        let (a, n) = v
            .iter()
            .fold((0, 0), |(a, n), p| (a + p.above, n + p.decisions));
        100.0 * a as f64 / n.max(1) as f64
    };
    let names: Vec<String> = runs
        .iter()
        .map(|(r, _)| format!("incumbent, {} learner", response_name(*r)))
        .collect();
    let kepts: Vec<[Vec<f64>; 3]> = runs
        .iter()
        .map(|(_, per)| [kept(&per[0]), kept(&per[1]), kept(&per[2])])
        .collect();
    let family: Vec<(&str, &[f64], &[f64])> = names
        .iter()
        .zip(&kepts)
        .map(|(n, k)| (n.as_str(), k[0].as_slice(), k[1].as_slice()))
        .collect();
    let stats = |source| GateError::Stats {
        what: "of the skill kept",
        source,
    };
    let learned =
        ar3n_stats::compare_paired_family(&family, settings.alpha, settings.resamples, seed)
            .map_err(stats)?;
    let mut models = Vec::new();
    let (mut reasons, mut warnings) = (Vec::new(), Vec::new());
    for (((response, per), k), learned) in runs.iter().zip(&kepts).zip(learned) {
        let name = response_name(*response);
        let against_er = ar3n_stats::compare_paired(
            &k[0],
            &[("er", &k[2])],
            settings.alpha,
            settings.resamples,
            seed,
        )
        .map_err(stats)?
        .remove(0);
        let (bc, bi) = (burden(&per[0]), burden(&per[1]));
        let burden_pct = Bound {
            candidate: bc,
            generalist: bi,
            within: bc <= bi + settings.burden_margin_pct,
        };
        if !learned.resolved_above_zero() {
            reasons.push(format!(
                "does not leave more learned than the incumbent under the {name} learner: skill kept {:+.4} [{:+.4}, {:+.4}]",
                learned.mean_difference, learned.ci.low, learned.ci.high
            ));
        }
        if !burden_pct.within {
            reasons.push(format!(
                "{bc:.1} % of practice above {ceiling} cm under the {name} learner against the incumbent's {bi:.1} % (at most {} points more)",
                settings.burden_margin_pct
            ));
        }
        if against_er.ci.high < 0.0 {
            warnings.push(format!(
                "the learning-aware policy leaves less learned than ER under the {name} learner: {:+.4} [{:+.4}, {:+.4}]",
                against_er.mean_difference, against_er.ci.low, against_er.ci.high
            ));
        }
        let mean = |v: &[f64]| ar3n_stats::mean(v);
        models.push(ModelAnswer {
            response: *response,
            learned,
            learned_against_er: against_er,
            kept: [mean(&k[0]), mean(&k[1]), mean(&k[2])],
            burden_pct,
        });
    }
    let peak_force_n = Bound {
        candidate: peak_c,
        generalist: peak_i,
        within: peak_c <= peak_i + settings.peak_force_margin_n,
    };
    if !peak_force_n.within {
        reasons.push(format!(
            "peak force {peak_c:.2} N against the incumbent's {peak_i:.2} N (margin {} N)",
            settings.peak_force_margin_n
        ));
    }
    Ok(LearningReport {
        models,
        peak_force_n,
        ceiling_cm: ceiling,
        passed: reasons.is_empty(),
        reasons,
        warnings,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// A learning model's name as the configuration writes it.
pub fn response_name(r: ErrorResponse) -> &'static str {
    match r {
        ErrorResponse::Saturating => "saturating",
        ErrorResponse::Linear => "linear",
        ErrorResponse::ChallengePoint => "challenge-point",
    }
}
