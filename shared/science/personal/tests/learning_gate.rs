//! The learning gate (issue 36): the learning-aware policy passes against the paper's policy
//! on the paper's patient (the frontier's finding, docs/teaching-frontier.md: it keeps more
//! under every learning model), and the same question asked the other way round fails, for
//! the reason that it leaves less learned.

use ar3n_core::{Config, PatientParams, Shape, Split};
use ar3n_personal::{LearningGateSettings, learning_gate};

fn policy(name: &str) -> Vec<u8> {
    std::fs::read(format!(
        "{}/../../../policies/{name}",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
}

fn small() -> LearningGateSettings {
    LearningGateSettings {
        sessions: 6,
        tracings: 6,
        resamples: 500,
        ..LearningGateSettings::default()
    }
}

#[test]
fn the_learning_aware_policy_passes_against_the_paper_policy_and_not_the_other_way_round() {
    let cfg = Config::default();
    let shapes = Shape::split(Split::Test, &cfg).unwrap();
    let (teach, paper) = (policy("ar3n-teach.onnx"), policy("ar3n-default.onnx"));
    let fitted = PatientParams::default();
    let r = learning_gate(&teach, &paper, &cfg, &fitted, &shapes, &small(), 7).unwrap();
    // `--nocapture` shows the figures.
    println!("{}", serde_json::to_string_pretty(&r).unwrap());
    assert!(r.passed, "{:?}", r.reasons);
    assert_eq!(r.models.len(), 3);
    for m in &r.models {
        assert!(m.learned.ci.low > 0.0, "{m:?}");
        // What each kept is a skill: a fraction of the impairment, in [0, 1].
        assert!(m.kept.iter().all(|k| (0.0..=1.0).contains(k)), "{m:?}");
        assert!(m.kept[0] > m.kept[1], "{m:?}");
    }
    let back = learning_gate(&paper, &teach, &cfg, &fitted, &shapes, &small(), 7).unwrap();
    assert!(!back.passed);
    assert!(
        back.reasons
            .iter()
            .any(|r| r.contains("does not leave more learned")),
        "{:?}",
        back.reasons
    );
}

#[test]
fn settings_out_of_range_say_which_key() {
    let bad = LearningGateSettings {
        sessions: 2,
        ..LearningGateSettings::default()
    };
    let e = bad.validate().unwrap_err().to_string();
    assert!(e.contains("learning.sessions"), "{e}");
    let none = LearningGateSettings {
        responses: vec![],
        ..LearningGateSettings::default()
    };
    assert!(
        none.validate()
            .unwrap_err()
            .to_string()
            .contains("learning.responses")
    );
}
