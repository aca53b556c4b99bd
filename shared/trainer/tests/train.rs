//! Short training runs that check the machinery: learning reduces the critic's loss,
//! the export computes what the trained actor computes, and a seed fixes the file.

use ar3n_core::shapes::Split;
use ar3n_core::{Config, Shape};
use ar3n_policy::{INPUT_LEN, Limits, Policy};
use ar3n_trainer::{SacParams, Trained, actor_kappa, train};
use rand::{Rng, SeedableRng};

fn run(steps: u64, seed: u64) -> Trained {
    let cfg = Config::default();
    let shapes = Shape::split(Split::Train, &cfg).unwrap();
    let params = SacParams {
        steps,
        ..SacParams::default()
    };
    train(&cfg, &params, &shapes, seed, |_| {}).unwrap()
}

#[test]
fn critic_loss_decreases_with_the_papers_settings() {
    let t = run(3000, 1);
    let b = &t.critic_loss_blocks;
    assert!(b.len() >= 5, "{b:?}");
    let first = b[0];
    let last = b[b.len() - 1];
    assert!(
        last < 0.8 * first,
        "critic loss per {} updates: {b:?}",
        ar3n_trainer::LOSS_BLOCK
    );
    assert_eq!(t.updates, 3000 - SacParams::default().learning_starts);
    assert!(t.curve.len() >= 2, "episodes finished: {}", t.curve.len());
    assert!(t.curve.iter().all(|c| c.mean_reward.is_finite()));
}

#[test]
fn export_matches_the_actor_through_writer_and_tract() {
    let t = run(1200, 7);
    let bytes = t.policy.to_onnx().unwrap();
    let mut policy = Policy::load_bytes(&bytes, "trained", &Limits::default()).unwrap();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
    let inputs: Vec<f32> = (0..500 * INPUT_LEN)
        .map(|_| rng.random_range(0.0..3.0))
        .collect();
    let want = actor_kappa(&t.actor, &inputs).unwrap();
    for (row, &k) in inputs.chunks_exact(INPUT_LEN).zip(&want) {
        assert!((t.policy.forward(row) - k).abs() <= 1e-5);
        let h: [f32; INPUT_LEN] = row.try_into().unwrap();
        let got = policy.gain(&h).unwrap();
        assert!((got - k).abs() <= 1e-5, "tract {got} vs candle {k}");
    }
    // Not a constant network: the inputs span different gains.
    let (lo, hi) = want
        .iter()
        .fold((f32::MAX, f32::MIN), |(lo, hi), &k| (lo.min(k), hi.max(k)));
    assert!(hi - lo > 1e-4, "κ range {lo}..{hi}");
}

#[test]
fn a_seed_fixes_the_file() {
    let a = run(800, 5).policy.to_onnx().unwrap();
    let b = run(800, 5).policy.to_onnx().unwrap();
    let c = run(800, 6).policy.to_onnx().unwrap();
    assert_eq!(a, b, "the same seed gave different files");
    assert_ne!(a, c, "different seeds gave the same file");
}

#[test]
fn bad_settings_are_refused_by_name() {
    let cfg = Config::default();
    let shapes = Shape::split(Split::Train, &cfg).unwrap();
    for (params, key) in [
        (
            SacParams {
                gamma: 1.0,
                ..Default::default()
            },
            "gamma",
        ),
        (
            SacParams {
                batch_size: 0,
                ..Default::default()
            },
            "batch_size",
        ),
        (
            SacParams {
                hidden: vec![],
                ..Default::default()
            },
            "hidden",
        ),
        (
            SacParams {
                learning_rate: -1.0,
                ..Default::default()
            },
            "learning_rate",
        ),
    ] {
        let e = train(&cfg, &params, &shapes, 1, |_| {})
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains(key), "{e}");
    }
    let e = train(&cfg, &SacParams::default(), &[], 1, |_| {})
        .err()
        .unwrap();
    assert!(matches!(e, ar3n_trainer::TrainError::NoShapes));
}

#[test]
fn keep_best_exports_the_best_validated_policy() {
    let cfg = Config::default();
    let shapes = Shape::split(Split::Train, &cfg).unwrap();
    let params = SacParams {
        steps: 1200,
        validate_every: 400,
        keep_best: true,
        ..SacParams::default()
    };
    let t = train(&cfg, &params, &shapes, 2, |_| {}).unwrap();
    let steps: Vec<u64> = t.validation.iter().map(|v| v.step).collect();
    assert_eq!(steps, vec![400, 800, 1200]);
    let best = t
        .validation
        .iter()
        .max_by(|a, b| a.mean_reward.total_cmp(&b.mean_reward))
        .unwrap();
    assert_eq!(t.exported_step, best.step);
    assert!(
        t.policy
            .metadata
            .contains(&("ar3n.steps".into(), best.step.to_string()))
    );
    // The exported network is the restored one.
    let x = [0.3f32; 25];
    let k = actor_kappa(&t.actor, &x).unwrap()[0];
    assert!((t.policy.forward(&x) - k).abs() <= 1e-5);
    let no_validation = SacParams {
        keep_best: true,
        ..SacParams::default()
    };
    let e = train(&cfg, &no_validation, &shapes, 1, |_| {})
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("keep_best"), "{e}");
}
