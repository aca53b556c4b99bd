//! The gate refuses what is not better, and a personalisation from a recording to a decision
//! runs end to end, deterministically, keeping the generalist whenever it cannot do better.

use ar3n_core::{AssistLaw, Config, PatientParams, Shape, Split};
use ar3n_ident::{Profile, TrialInput, identify};
use ar3n_personal::{Decision, GateSettings, Patients, Settings, World, gate, personalise};
use ar3n_policy::writer::{Dense, Head, Mlp};
use ar3n_types::Sample;

fn generalist() -> Vec<u8> {
    std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../policies/ar3n-default.onnx"
    ))
    .unwrap()
}

/// κ = 1 whatever the error: full assistance, all the time.
fn always_full() -> Vec<u8> {
    Mlp {
        layers: vec![Dense {
            inputs: 25,
            outputs: 1,
            weight: vec![0.0; 25],
            bias: vec![10.0],
        }],
        head: Head::Kappa,
        metadata: vec![],
    }
    .to_onnx()
    .unwrap()
}

fn small_gate() -> GateSettings {
    GateSettings {
        fitted_episodes: 8,
        draws: 4,
        episodes_per_draw: 2,
        er_episodes: 8,
        resamples: 500,
        ..GateSettings::default()
    }
}

/// A weak patient in a strong wind, biased to one side.
fn atypical() -> PatientParams {
    PatientParams {
        lambda_n: 0.2,
        lambda_w_min: 2.4,
        lambda_w_max: 3.0,
        wind_angle_min_rad: -0.2,
        wind_angle_max_rad: 1.35,
        ..PatientParams::default()
    }
}

/// `episodes` unassisted tracings by `patient`, recorded tick by tick and fitted.
fn profile(patient: PatientParams, episodes: u64) -> (Config, Profile) {
    let cfg = Config {
        patient,
        ..Config::default()
    };
    let shapes = Shape::split(Split::Train, &cfg).unwrap();
    let mut env = ar3n_core::Env::new(&cfg, AssistLaw::proportional(&cfg.assist), &shapes[0], 0);
    env.set_tick_recording(true);
    let mut rec: Vec<(Shape, Vec<(u64, Sample)>)> = Vec::new();
    for e in 0..episodes {
        let shape = &shapes[e as usize % shapes.len()];
        env.reset(shape, 500 + e);
        while !env.done() {
            env.step(0.0);
        }
        let s = env.take_ticks();
        rec.push((shape.clone(), s));
    }
    let trials: Vec<TrialInput> = rec
        .iter()
        .map(|(shape, samples)| TrialInput { shape, samples })
        .collect();
    let base = Config::default();
    (base.clone(), identify(&trials, &base).unwrap())
}

#[test]
fn the_gate_refuses_a_worse_policy_and_says_why() {
    let cfg = Config::default();
    let test = Shape::split(Split::Test, &cfg).unwrap();
    // The paper's patient: the generalist assists it as needed, far less than always.
    let fitted = PatientParams::default();
    let draws = vec![PatientParams::default(); 4];
    let on = Patients {
        cfg: &cfg,
        fitted: &fitted,
        draws: &draws,
        standard: &cfg,
        shapes: &test,
    };
    let r = gate(&always_full(), &generalist(), &on, &small_gate(), 1).unwrap();
    assert!(!r.passed);
    assert!(r.fitted.ci.high < 0.0, "{:?}", r.fitted);
    assert!(
        r.reasons
            .iter()
            .any(|w| w.contains("not better than the generalist on the fitted patient")),
        "{:?}",
        r.reasons
    );
    // Full assistance all the time: more κ than the generalist's at every error, so it
    // "switches on" at the very start, at a smaller error.
    assert!(r.envelope.onset_error_cm.candidate < r.envelope.onset_error_cm.generalist);
    // A file the policy loader refuses is not gated: it is an error that names it.
    let e = gate(
        &ar3n_policy::writer::nan_bias_model(),
        &generalist(),
        &on,
        &small_gate(),
        1,
    )
    .unwrap_err();
    assert!(
        e.to_string()
            .contains("personalised policy fails the policy loader's checks"),
        "{e}"
    );
}

/// The patient whose wind pushes mostly from one side: the generalist loses to ER on it
/// (issue 36 measured −0.0104 per decision), and the gate says so of it and of a candidate;
/// on the paper's patient, where the generalist beats ER, it says nothing.
#[test]
fn the_gate_says_when_a_policy_is_worse_than_er_on_the_fitted_patient() {
    let cfg = Config::default();
    let test = Shape::split(Split::Test, &cfg).unwrap();
    let settings = GateSettings {
        fitted_episodes: 24,
        ..small_gate()
    };
    let run = |fitted: PatientParams| {
        let draws = vec![fitted; 4];
        let on = Patients {
            cfg: &cfg,
            fitted: &fitted,
            draws: &draws,
            standard: &cfg,
            shapes: &test,
        };
        gate(&always_full(), &generalist(), &on, &settings, 1).unwrap()
    };
    // The paper's patient with its wind always to one side of the path (0.6–1.3 rad):
    // measured here −0.016 per decision [−0.017, −0.015] against ER.
    let one_sided = PatientParams {
        wind_angle_min_rad: 0.6,
        wind_angle_max_rad: 1.3,
        ..PatientParams::default()
    };
    let r = run(one_sided);
    let g = &r.generalist_fitted_against_er;
    assert_eq!(g.n, 24);
    assert!(g.ci.high < 0.0, "the generalist against ER: {g:?}");
    assert!(
        r.warnings
            .iter()
            .any(|w| w.starts_with("the generalist is worse than ER on the fitted patient")),
        "{:?}",
        r.warnings
    );
    let full = &r.fitted_against_er;
    assert_eq!(
        full.ci.high < 0.0,
        r.warnings.iter().any(|w| w.starts_with("the personalised")),
        "{full:?} {:?}",
        r.warnings
    );
    let typical = run(PatientParams::default());
    assert!(
        typical.generalist_fitted_against_er.ci.low > 0.0,
        "{:?}",
        typical.generalist_fitted_against_er
    );
    assert!(
        !typical
            .warnings
            .iter()
            .any(|w| w.starts_with("the generalist")),
        "{:?}",
        typical.warnings
    );
}

#[test]
fn a_personalisation_runs_from_a_recording_to_a_recorded_decision() {
    let (cfg, p) = profile(atypical(), 6);
    let train = Shape::split(Split::Train, &cfg).unwrap();
    let test = Shape::split(Split::Test, &cfg).unwrap();
    let world = World {
        cfg: &cfg,
        standard: &cfg,
        train_shapes: &train,
        test_shapes: &test,
    };
    let mut s = Settings {
        train_draws: 3,
        gate: small_gate(),
        ..Settings::default()
    };
    s.sac.steps = 800;
    s.sac.actor_delay = 200;
    s.sac.validate_every = 400;
    s.sac.validation_episodes = 4;
    s.sac.learning_rate = 1e-3;
    s.validate().unwrap();
    let g = generalist();
    let a = personalise(&g, &p, &world, &s, 5);
    let b = personalise(&g, &p, &world, &s, 5);
    assert_eq!(
        a.card.candidate_sha256, b.card.candidate_sha256,
        "a seed fixes the file"
    );
    assert_eq!(a.decision, b.decision);
    assert_eq!(a.card.generalist_sha256, ar3n_policy::sha256_hex(&g));
    assert_eq!(a.card.train_patients, 4);
    match &a.decision {
        Decision::Personalised => {
            assert!(a.card.gate.as_ref().unwrap().passed);
            assert_ne!(a.policy(&g), &g[..]);
        }
        Decision::Generalist { reason } => {
            assert!(!reason.is_empty());
            assert_eq!(a.policy(&g), &g[..]);
        }
    }
    eprintln!(
        "decision: {:?}; fine-tune {:.1} s",
        a.decision, a.card.fine_tune_s
    );
}

/// With several pulls to choose from, each is fine-tuned on the same seed and budget and
/// the one whose kept step validated best is gated; one pull alone is the single fine-tune.
#[test]
fn the_pull_toward_the_generalist_is_chosen_on_validation() {
    let (cfg, p) = profile(atypical(), 6);
    let train = Shape::split(Split::Train, &cfg).unwrap();
    let test = Shape::split(Split::Test, &cfg).unwrap();
    let world = World {
        cfg: &cfg,
        standard: &cfg,
        train_shapes: &train,
        test_shapes: &test,
    };
    let mut s = Settings {
        train_draws: 2,
        gate: small_gate(),
        anchor_choices: vec![5.0, 0.0],
        ..Settings::default()
    };
    s.sac.steps = 600;
    s.sac.actor_delay = 200;
    s.sac.validate_every = 200;
    s.sac.validation_episodes = 4;
    s.sac.learning_rate = 1e-3;
    s.validate().unwrap();
    let g = generalist();
    let both = personalise(&g, &p, &world, &s, 5);
    let tried = &both.card.anchors_tried;
    assert_eq!(tried.iter().map(|t| t.0).collect::<Vec<_>>(), [5.0, 0.0]);
    let best = tried
        .iter()
        .cloned()
        .fold(tried[0], |b, t| if t.1 > b.1 { t } else { b });
    assert_eq!(both.card.anchor, best.0, "{tried:?}");
    // The pull kept, alone, gives the same candidate (the same seed and budget).
    let alone = personalise(
        &g,
        &p,
        &world,
        &Settings {
            anchor: best.0,
            anchor_choices: Vec::new(),
            ..s.clone()
        },
        5,
    );
    assert_eq!(alone.card.anchors_tried, [best]);
    assert_eq!(alone.card.candidate_sha256, both.card.candidate_sha256);
    let bad = Settings {
        anchor_choices: vec![5.0, -1.0],
        ..s
    };
    assert!(bad.validate().is_err());
}

#[test]
fn what_cannot_be_personalised_keeps_the_generalist_with_the_reason() {
    let (cfg, p) = profile(PatientParams::default(), 4);
    let shapes = Shape::split(Split::Train, &cfg).unwrap();
    let world = World {
        cfg: &cfg,
        standard: &cfg,
        train_shapes: &shapes,
        test_shapes: &shapes,
    };
    let s = Settings::default();
    let o = personalise(b"not a policy", &p, &world, &s, 1);
    match o.decision {
        Decision::Generalist { reason } => {
            assert!(reason.contains("cannot be fine-tuned"), "{reason}")
        }
        d => panic!("{d:?}"),
    }
    assert!(o.candidate.is_none());
    let mut bad = Settings::default();
    bad.sac.warm_start = Some(Default::default());
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("warm_start")
    );
}

#[test]
fn the_patients_tuned_and_gated_on_learn_no_further_than_the_fit_saw() {
    let mut learner = PatientParams::default();
    learner.learning.model = ar3n_core::learning::LearningModel::TwoState;
    learner.slacking.model = ar3n_core::learning::SlackingModel::Emken;
    assert!(learner.learns());
    let now = ar3n_personal::as_fitted(learner);
    assert!(!now.learns());
    assert_eq!(
        (now.lambda_n, now.lambda_w_max),
        (learner.lambda_n, learner.lambda_w_max)
    );
    let cfg = Config {
        patient: learner,
        ..Config::default()
    };
    let (_, p) = profile(atypical(), 6);
    let p = Profile {
        patient: learner,
        ..p
    };
    assert!(
        ar3n_personal::train_patients(&p, &cfg, 3, 1)
            .iter()
            .all(|q| !q.learns())
    );
}
