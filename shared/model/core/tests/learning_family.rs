//! The learning models' family, each checked against the published finding it encodes, in
//! closed loop: a virtual patient practises the circle for a while under a constant gain
//! κ (the proportional law), and what it keeps is its skill c at the end (the fraction of
//! its impairment it learned to cancel), carried from one tracing to the next as in a
//! session. Patients: typical (the paper's), weak (a weak correction in a strong wind, the
//! atypical-weak cohort's) and skilled (a strong correction in a weak wind).

use ar3n_core::assist::AssistLaw;
use ar3n_core::learning::{ErrorResponse, LearningModel};
use ar3n_core::{Assistance, Config, Env, Shape};

#[derive(Clone, Copy, Debug)]
enum Patient {
    Typical,
    Weak,
    Skilled,
}

fn config(patient: Patient, response: ErrorResponse) -> Config {
    let mut c = Config::default();
    match patient {
        Patient::Typical => {}
        Patient::Weak => {
            c.patient.lambda_n = 0.2;
            (c.patient.lambda_w_min, c.patient.lambda_w_max) = (2.4, 3.0);
        }
        Patient::Skilled => {
            c.patient.lambda_n = 0.8;
            (c.patient.lambda_w_min, c.patient.lambda_w_max) = (0.8, 1.2);
        }
    }
    c.patient.learning.model = LearningModel::TwoState;
    c.patient.learning.response = response;
    c.validate("test").unwrap();
    c
}

/// The skill kept after eight tracings of the circle at κ, and the mean error practised at.
fn practise(cfg: &Config, kappa: f64) -> (f64, f64) {
    let shape = Shape::builtin("circle", cfg).unwrap();
    let law = AssistLaw::for_assistance(Assistance::Constant(kappa), &cfg.assist);
    let mut env = Env::new(cfg, law, &shape, 1);
    let (mut error, mut n) = (0.0, 0.0);
    for seed in 1..=8 {
        let carried = env.learner_state();
        env.reset(&shape, seed);
        env.set_learner_state(carried);
        while !env.done() {
            env.step(kappa);
        }
        let m = env.metrics();
        error += m.mean_error_cm;
        n += 1.0;
    }
    let s = env.learner_state();
    (s.fast + s.slow, error / n)
}

/// κ: none, moderate guidance, full guidance.
const NONE: f64 = 0.0;
const MODERATE: f64 = 0.25;
const FULL: f64 = 1.0;

fn kept(patient: Patient, response: ErrorResponse) -> [(f64, f64); 3] {
    let cfg = config(patient, response);
    let r = [NONE, MODERATE, FULL].map(|k| practise(&cfg, k));
    // `--nocapture` shows each (skill kept, mean error).
    println!("{patient:?} {response:?}: {r:?}");
    r
}

/// The guidance hypothesis (Salmoni, Schmidt & Walter 1984; Winstein et al. 1994): the more
/// the robot removes, the less is learned, whoever the patient.
#[test]
fn saturating_every_patient_learns_less_the_more_they_are_guided() {
    for p in [Patient::Typical, Patient::Weak, Patient::Skilled] {
        let [none, moderate, full] = kept(p, ErrorResponse::Saturating);
        assert!(
            none.0 > moderate.0 && moderate.0 > full.0,
            "{p:?}: {none:?} {moderate:?} {full:?}"
        );
    }
}

/// Every millimetre teaches: guidance costs more than where large errors saturate.
#[test]
fn linear_guidance_costs_more_learning_than_where_errors_saturate() {
    let [sn, sm, _] = kept(Patient::Typical, ErrorResponse::Saturating);
    let [ln, lm, lf] = kept(Patient::Typical, ErrorResponse::Linear);
    assert!(ln.0 > lm.0 && lm.0 > lf.0, "{ln:?} {lm:?} {lf:?}");
    assert!(
        lm.0 / ln.0 < sm.0 / sn.0,
        "linear keeps {:.3} of unguided learning, saturating {:.3}",
        lm.0 / ln.0,
        sm.0 / sn.0
    );
}

/// The challenge point (Guadagnoli & Lee 2004) through the relevance of error (Wei &
/// Körding 2009): the weak patient's large errors teach little, so moderate guidance
/// teaches it more than none (Marchal-Crespo et al. 2010: guidance helped the less
/// skilled); the skilled patient learns most alone (Milot et al. 2010).
#[test]
fn challenge_point_guidance_helps_the_weak_and_not_the_skilled() {
    let [wn, wm, _] = kept(Patient::Weak, ErrorResponse::ChallengePoint);
    assert!(wm.0 > wn.0, "weak: none {wn:?}, moderate {wm:?}");
    let [sn, sm, _] = kept(Patient::Skilled, ErrorResponse::ChallengePoint);
    assert!(sn.0 > sm.0, "skilled: none {sn:?}, moderate {sm:?}");
}

/// Constant full guidance teaches least under every model and for every patient.
#[test]
fn full_guidance_learns_least_under_every_model() {
    for r in [
        ErrorResponse::Saturating,
        ErrorResponse::Linear,
        ErrorResponse::ChallengePoint,
    ] {
        for p in [Patient::Typical, Patient::Weak, Patient::Skilled] {
            let [none, moderate, full] = kept(p, r);
            assert!(
                full.0 < none.0 && full.0 < moderate.0,
                "{r:?} {p:?}: {none:?} {moderate:?} {full:?}"
            );
        }
    }
}
