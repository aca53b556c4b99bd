//! A virtual patient that learns and slacks: the state that carries over from one tracing to
//! the next (`docs/model.md`, "Patients who learn and slack").
//!
//! Two slow variables change the patient of eq. 1 into
//! F_P = λ_T F_T + η·λ_N F_N + (1 − c)·λ_W F_W:
//! - c, the **skill**: the fraction of the impairment the patient has learned to cancel, the
//!   sum of a fast and a slow state (Smith, Ghazizadeh & Shadmehr 2006), or one state with
//!   retention (a single-state learner; Emken et al. 2007's greedy learner has this form);
//! - η, the **effort** of the patient's own correction, which decays with a forgetting factor
//!   while the error felt is small and recovers when it grows (slacking; Emken, Benitez,
//!   Sideris, Bobrow & Reinkensmeyer 2007).
//!
//! The published rates are per reaching trial; here one trial is `trial_s` seconds of
//! tracing, and a rate per trial is turned into one per physics tick that keeps both the time
//! constant and the steady state: A_tick = A^(dt/T), B_tick = B·(1 − A_tick)/(1 − A). Nothing
//! changes between tracings (breaks neither teach nor make the patient forget).

use crate::rng::{ModelRng, rng_for, stream};
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// What learns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum LearningModel {
    /// The paper's patient: c stays 0.
    #[default]
    None,
    /// One state with retention: c ← A c + B s.
    OneState,
    /// Smith et al. 2006: a fast and a slow state, c = c_f + c_s.
    TwoState,
}

/// Which error teaches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ErrorSignal {
    /// The guidance hypothesis: the error left after the robot's correction (what the
    /// robot removed does not teach).
    #[default]
    Experienced,
    /// The error the patient would have had without the robot: the error felt plus the
    /// robot's force over the patient's corrective stiffness (our approximation).
    Own,
}

/// How the learning signal grows with the error felt ε (in units of `error_ref_cm`, x):
/// the models of the family disagree on what large errors teach, which is what decides how
/// much an assistance that removes error costs the patient's learning.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ErrorResponse {
    /// s = min(x, 1): errors teach up to `error_ref_cm`, larger ones no more (the model
    /// every earlier cohort used).
    #[default]
    Saturating,
    /// s = min(x, `linear_cap`): every millimetre teaches, up to a few times the scale (an
    /// error-proportional learner, e.g. the greedy learner of Emken et al. 2007 without a
    /// saturation): assistance costs the most here.
    Linear,
    /// The challenge point: s = min(x, 1) · R(ε), where R, the relevance of the error (Wei
    /// & Körding 2009, J Neurophysiol 101:655), falls from 1 to about 0.57 at `relevance_cm`
    /// (where the unnormalised posterior is ½) and towards 0 beyond: errors far beyond what the patient can correct teach less, so the
    /// less skilled (larger errors) learn more with moderate guidance and the skilled most
    /// without (Guadagnoli & Lee 2004; Marchal-Crespo et al. 2010; Milot et al. 2010).
    ChallengePoint,
}

/// How the patient's effort changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SlackingModel {
    /// η stays 1.
    #[default]
    None,
    /// Emken et al. 2007: η ← f η + (1 − f)·(η_min + (1 − η_min)·min(e/e_0, 1)).
    Emken,
}

/// `[patient.learning]`. Rates are per reaching trial (converted per tick, see the module).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearningParams {
    pub model: LearningModel,
    pub signal: ErrorSignal,
    /// One state: retention A and rate B. Smith et al. 2006's single-state fit: 0.99, 0.013.
    pub retention: f64,
    pub rate: f64,
    /// Two states: Smith et al. 2006's values, 0.92, 0.03 (fast) and 0.996, 0.004 (slow).
    pub fast_retention: f64,
    pub fast_rate: f64,
    pub slow_retention: f64,
    pub slow_rate: f64,
    /// Seconds of tracing that count as one reaching trial (our assumption: a reach lasts
    /// about a second).
    pub trial_s: f64,
    /// The error that is a unit learning signal, cm (what larger errors teach: `response`).
    pub error_ref_cm: f64,
    /// The learning signal's response to the error.
    pub response: ErrorResponse,
    /// `linear`: the most a large error teaches, in units of `error_ref_cm`.
    pub linear_cap: f64,
    /// `challenge-point`: the error at which the posterior that it is the patient's own is ½
    /// (R ≈ 0.57 after normalising R(0) to 1), cm.
    pub relevance_cm: f64,
    /// The most of the impairment a patient can learn to cancel.
    pub skill_max: f64,
    /// Between-subject spread: log-sd of a factor that multiplies the rates of each
    /// subject (`PatientParams::for_subject`). 0: every subject the same.
    pub spread: f64,
}

impl Default for LearningParams {
    fn default() -> Self {
        LearningParams {
            model: LearningModel::None,
            signal: ErrorSignal::Experienced,
            retention: 0.99,
            rate: 0.013,
            fast_retention: 0.92,
            fast_rate: 0.03,
            slow_retention: 0.996,
            slow_rate: 0.004,
            trial_s: 1.0,
            error_ref_cm: 0.5,
            response: ErrorResponse::Saturating,
            linear_cap: 4.0,
            relevance_cm: 1.5,
            skill_max: 1.0,
            spread: 0.0,
        }
    }
}

/// `[patient.slacking]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlackingParams {
    pub model: SlackingModel,
    /// f, the effort's retention per trial (trial length: `learning.trial_s`).
    pub retention: f64,
    /// e_0: the error at which the patient gives full effort, cm.
    pub error_ref_cm: f64,
    /// The least effort a patient gives.
    pub effort_min: f64,
    /// Learning is scaled by the effort (Reinkensmeyer et al. 2009: slacking harms
    /// use-dependent recovery).
    pub gates_learning: bool,
    /// Between-subject spread: log-sd of a factor on each subject's 1 − f.
    pub spread: f64,
}

impl Default for SlackingParams {
    fn default() -> Self {
        SlackingParams {
            model: SlackingModel::None,
            retention: 0.95,
            error_ref_cm: 0.5,
            effort_min: 0.2,
            gates_learning: true,
            spread: 0.0,
        }
    }
}

/// What carries over from one tracing to the next.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LearnerState {
    pub fast: f64,
    pub slow: f64,
    /// η.
    pub effort: f64,
}

impl Default for LearnerState {
    fn default() -> Self {
        LearnerState {
            fast: 0.0,
            slow: 0.0,
            effort: 1.0,
        }
    }
}

impl LearningParams {
    /// The learning signal of an error felt of `error_cm` (before slacking's gate).
    #[inline]
    pub fn signal(&self, error_cm: f64) -> f64 {
        let x = error_cm / self.error_ref_cm;
        match self.response {
            ErrorResponse::Saturating => x.min(1.0),
            ErrorResponse::Linear => x.min(self.linear_cap),
            ErrorResponse::ChallengePoint => x.min(1.0) * relevance(error_cm, self.relevance_cm),
        }
    }
}

/// Wei & Körding 2009's relevance of an error ε: the posterior that it is the mover's own
/// (a Gaussian of width σ against a broad alternative), which falls as a logistic in ε².
/// We take σ = r/2 and scale so that R(0) = 1: R(r) ≈ 0.57, R(1.5 r) ≈ 0.09. The paper fits
/// its own reaching data; r and σ here are our assumptions, not its numbers (docs/model.md
/// says how r = 1.5 cm was chosen).
#[inline]
fn relevance(error_cm: f64, r: f64) -> f64 {
    let z = 2.0 * ((error_cm / r).powi(2) - 1.0);
    let at_zero = 1.0 / (1.0 + (-2.0f64).exp());
    (1.0 / (1.0 + z.exp())) / at_zero
}

/// One rate per trial turned into one per tick (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
struct PerTick {
    a: f64,
    b: f64,
}

impl PerTick {
    fn new(a: f64, b: f64, ticks_per_trial: f64) -> PerTick {
        let at = a.powf(1.0 / ticks_per_trial);
        let b = if a < 1.0 {
            b * (1.0 - at) / (1.0 - a)
        } else {
            b / ticks_per_trial
        };
        PerTick { a: at, b }
    }

    #[inline]
    fn step(&self, x: f64, s: f64) -> f64 {
        self.a * x + self.b * s
    }
}

/// The learner of one patient: its parameters per tick and its state.
#[derive(Debug, Clone, PartialEq)]
pub struct Learner {
    learning: LearningParams,
    slacking: SlackingParams,
    fast: PerTick,
    slow: PerTick,
    effort: PerTick,
    state: LearnerState,
}

impl Learner {
    pub fn new(l: &LearningParams, s: &SlackingParams, physics_hz: f64) -> Learner {
        let n = l.trial_s * physics_hz;
        let (fast, slow) = match l.model {
            LearningModel::TwoState => (
                PerTick::new(l.fast_retention, l.fast_rate, n),
                PerTick::new(l.slow_retention, l.slow_rate, n),
            ),
            _ => (
                PerTick::new(l.retention, l.rate, n),
                PerTick { a: 1.0, b: 0.0 },
            ),
        };
        Learner {
            learning: *l,
            slacking: *s,
            fast,
            slow,
            effort: PerTick::new(s.retention, 1.0 - s.retention, n),
            state: LearnerState::default(),
        }
    }

    /// Neither learns nor slacks: the paper's patient.
    pub fn is_fixed(&self) -> bool {
        self.learning.model == LearningModel::None && self.slacking.model == SlackingModel::None
    }

    pub fn state(&self) -> LearnerState {
        self.state
    }

    pub fn set_state(&mut self, s: LearnerState) {
        self.state = s;
    }

    /// c, the fraction of the impairment cancelled.
    #[inline]
    pub fn skill(&self) -> f64 {
        (self.state.fast + self.state.slow).clamp(0.0, self.learning.skill_max)
    }

    /// η, the effort of the patient's correction.
    #[inline]
    pub fn effort(&self) -> f64 {
        self.state.effort
    }

    /// One physics tick of practice: `error_cm` felt, `robot_cm` the error the robot's
    /// force took away (its force over the patient's corrective stiffness).
    #[inline]
    pub fn tick(&mut self, error_cm: f64, robot_cm: f64) {
        let st = &mut self.state;
        if self.slacking.model == SlackingModel::Emken {
            let s = self.slacking;
            let target = s.effort_min + (1.0 - s.effort_min) * (error_cm / s.error_ref_cm).min(1.0);
            st.effort = self.effort.step(st.effort, target).clamp(s.effort_min, 1.0);
        }
        if self.learning.model == LearningModel::None {
            return;
        }
        let felt = match self.learning.signal {
            ErrorSignal::Experienced => error_cm,
            ErrorSignal::Own => error_cm + robot_cm,
        };
        let mut signal = self.learning.signal(felt);
        if self.slacking.model != SlackingModel::None && self.slacking.gates_learning {
            signal *= st.effort;
        }
        st.fast = self.fast.step(st.fast, signal);
        if self.learning.model == LearningModel::TwoState {
            st.slow = self.slow.step(st.slow, signal);
        }
    }
}

/// A log-normal factor with median 1 and log-sd `sigma` (1 when `sigma` is 0).
fn factor(rng: &mut ModelRng, sigma: f64) -> f64 {
    if sigma > 0.0 {
        (Normal::new(0.0, sigma)
            .expect("validated: finite, non-negative")
            .sample(rng))
        .exp()
    } else {
        1.0
    }
}

/// Subject `seed`'s own parameters: the rates (and the effort's forgetting) scaled by
/// log-normal factors of the configured spreads, drawn from the seed alone; the spreads of
/// the result are 0 (it is one subject).
pub fn for_subject(
    l: &LearningParams,
    s: &SlackingParams,
    seed: u64,
) -> (LearningParams, SlackingParams) {
    let mut rng = rng_for(seed, stream::SUBJECT);
    let (fl, fs) = (factor(&mut rng, l.spread), factor(&mut rng, s.spread));
    let mut l = *l;
    let mut s = *s;
    l.rate *= fl;
    l.fast_rate *= fl;
    l.slow_rate *= fl;
    // Faster forgetting is a larger 1 − f; kept below 1.
    s.retention = 1.0 - ((1.0 - s.retention) * fs).min(0.999);
    l.spread = 0.0;
    s.spread = 0.0;
    (l, s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_state() -> LearningParams {
        LearningParams {
            model: LearningModel::TwoState,
            ..LearningParams::default()
        }
    }

    /// A trial of ticks at a constant error moves each state as one trial of the published
    /// recursion would, to within the discretisation (ticks compound within the trial).
    #[test]
    fn a_trial_of_ticks_is_one_published_trial() {
        let l = two_state();
        let mut m = Learner::new(&l, &SlackingParams::default(), 1000.0);
        for _ in 0..1000 {
            m.tick(0.25, 0.0);
        }
        let s = 0.5;
        let (f, sl) = (m.state().fast, m.state().slow);
        // One published trial from 0 is B·s: the ticks' sum B_tick·s·(1 − A)/(1 − A_tick)
        // is exactly that.
        assert!((f - 0.03 * s).abs() < 1e-12, "fast {f}");
        assert!((sl - 0.004 * s).abs() < 1e-12, "slow {sl}");
        // The steady state is the published one: B s / (1 − A).
        for _ in 0..3_000_000 {
            m.tick(0.25, 0.0);
        }
        let (f, sl) = (m.state().fast, m.state().slow);
        assert!((f - 0.03 * s / 0.08).abs() < 1e-6, "fast {f}");
        assert!((sl - 0.004 * s / 0.004).abs() < 1e-3, "slow {sl}");
    }

    /// Reference values of each response (by hand: L(z) = 1/(1 + eᶻ), L(−2) = 0.880797).
    #[test]
    fn each_response_gives_its_signal() {
        let with = |response| LearningParams {
            response,
            ..LearningParams::default()
        };
        let sat = with(ErrorResponse::Saturating);
        assert_eq!((sat.signal(0.25), sat.signal(2.0)), (0.5, 1.0));
        let lin = with(ErrorResponse::Linear);
        assert_eq!((lin.signal(1.0), lin.signal(5.0)), (2.0, 4.0));
        let cp = with(ErrorResponse::ChallengePoint);
        // Below r it is nearly the saturating signal; at r, L(0)/L(−2) = 0.567667; at 1.5 r,
        // L(2.5)/L(−2) = 0.075858/0.880797 = 0.086124.
        assert!(
            (cp.signal(0.25) - 0.5 * 1.0 / (1.0 + (2.0f64 * (1.0 / 36.0 - 1.0)).exp()) / 0.880797)
                .abs()
                < 1e-6
        );
        assert!(
            (cp.signal(1.5) - 0.567667).abs() < 1e-6,
            "{}",
            cp.signal(1.5)
        );
        assert!(
            (cp.signal(2.25) - 0.086124).abs() < 1e-6,
            "{}",
            cp.signal(2.25)
        );
        assert!(cp.signal(6.0) < 1e-6);
    }

    #[test]
    fn a_response_setting_out_of_range_is_refused_with_its_key() {
        for (text, key) in [
            (
                "[patient.learning]\nlinear_cap = 0.5\n",
                "patient.learning.linear_cap",
            ),
            (
                "[patient.learning]\nrelevance_cm = -1\n",
                "patient.learning.relevance_cm",
            ),
            ("[patient.learning]\nresponse = \"sigmoid\"\n", "sigmoid"),
        ] {
            let e = crate::Config::from_toml_str(text, "t")
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{text}: {e}");
        }
        let c = crate::Config::from_toml_str(
            "[patient.learning]\nresponse = \"challenge-point\"\n",
            "t",
        )
        .unwrap();
        assert_eq!(c.patient.learning.response, ErrorResponse::ChallengePoint);
    }

    #[test]
    fn the_guidance_hypothesis_learns_less_under_help() {
        let l = LearningParams {
            model: LearningModel::OneState,
            ..LearningParams::default()
        };
        let own = LearningParams {
            signal: ErrorSignal::Own,
            ..l
        };
        let run = |p: &LearningParams| {
            let mut m = Learner::new(p, &SlackingParams::default(), 1000.0);
            for _ in 0..5000 {
                m.tick(0.1, 0.2);
            }
            m.skill()
        };
        assert!(run(&l) < run(&own) / 2.0, "{} vs {}", run(&l), run(&own));
    }

    #[test]
    fn effort_slacks_when_error_is_small_and_recovers() {
        let s = SlackingParams {
            model: SlackingModel::Emken,
            ..SlackingParams::default()
        };
        let mut m = Learner::new(&LearningParams::default(), &s, 1000.0);
        for _ in 0..600_000 {
            m.tick(0.0, 0.0);
        }
        assert!((m.effort() - 0.2).abs() < 1e-6, "{}", m.effort());
        // 1 − f = 0.05 per second: recovered 1 − 0.95^60 ≈ 95 % of the way in a minute.
        for _ in 0..60_000 {
            m.tick(1.0, 0.0);
        }
        assert!((m.effort() - (1.0 - 0.8 * 0.95f64.powi(60))).abs() < 1e-6);
    }

    #[test]
    fn subjects_differ_by_their_seed_only() {
        let l = LearningParams {
            spread: 0.5,
            ..two_state()
        };
        let s = SlackingParams {
            spread: 0.5,
            ..SlackingParams::default()
        };
        let a = for_subject(&l, &s, 1);
        assert_eq!(a, for_subject(&l, &s, 1));
        assert_ne!(a.0.rate, for_subject(&l, &s, 2).0.rate);
        assert_eq!((a.0.spread, a.1.spread), (0.0, 0.0));
        assert!(a.1.retention < 1.0);
        // No spread: the subject is the configuration.
        let z = for_subject(&two_state(), &SlackingParams::default(), 1);
        assert_eq!(z, (two_state(), SlackingParams::default()));
    }
}
