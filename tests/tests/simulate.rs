//! `ar3n simulate` end to end: the real binary, its JSON, its plots, its errors.

use ar3n_system_tests::{Scratch, bin};
use serde_json::Value;
use std::process::{Command, Output};

fn ar3n(args: &[&str]) -> Output {
    Command::new(bin("ar3n"))
        .args(args)
        .output()
        .expect("ar3n runs")
}

fn simulate_json(dir: &Scratch, name: &str, extra: &[&str]) -> (Value, Vec<u8>) {
    let json = dir.path().join(name);
    let mut args = vec![
        "simulate",
        "--controller",
        "none",
        "--controller",
        "er",
        "--controller",
        "const:0.5",
        "--episodes",
        "8",
        "--seed",
        "1",
        "--json",
        json.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let out = ar3n(&args);
    assert!(
        out.status.success(),
        "simulate failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&json).unwrap();
    (serde_json::from_slice(&bytes).unwrap(), bytes)
}

fn mean(report: &Value, controller: &str, metric: &str) -> f64 {
    let c = report["controllers"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == controller)
        .unwrap_or_else(|| panic!("no entry named {controller}"));
    c["summary"][metric]["mean"].as_f64().unwrap()
}

#[test]
fn er_reduces_error_at_the_cost_of_force_and_runs_repeat_exactly() {
    let dir = Scratch::new("sim");
    for shapes in ["train", "test"] {
        let plots = dir.path().join(format!("plots-{shapes}"));
        let (r, bytes) = simulate_json(
            &dir,
            &format!("{shapes}.json"),
            &["--shapes", shapes, "--plot", plots.to_str().unwrap()],
        );
        let names: Vec<_> = r["controllers"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["name"].as_str().unwrap().to_owned())
            .collect();
        assert_eq!(names, ["none", "er", "const:0.5"]);
        for c in r["controllers"].as_array().unwrap() {
            let eps = c["episodes"].as_array().unwrap();
            assert_eq!(eps.len(), 8);
            for key in [
                "total_reward",
                "mean_reward",
                "rms_error_cm",
                "mean_error_cm",
                "max_error_cm",
                "path_length_ratio",
                "mean_force_n",
                "rms_force_n",
                "impulse_n_s",
                "mean_kappa",
                "mean_kappa_rate_sq",
                "assisted_fraction",
                "assist_on_errors_cm",
            ] {
                assert!(eps[0].get(key).is_some(), "episode lacks {key}");
            }
            assert!(c["summary"]["mean_error_cm"]["mean"].is_f64());
        }
        let (none_e, er_e) = (
            mean(&r, "none", "mean_error_cm"),
            mean(&r, "er", "mean_error_cm"),
        );
        assert!(er_e < 0.7 * none_e, "{shapes}: ER {er_e} vs none {none_e}");
        assert_eq!(mean(&r, "none", "mean_force_n"), 0.0);
        assert!(mean(&r, "er", "mean_force_n") > 0.1);
        // Every ER switch-on happens above its 0.3 cm zone.
        let er = &r["controllers"][1]["episodes"];
        for ep in er.as_array().unwrap() {
            for e in ep["assist_on_errors_cm"].as_array().unwrap() {
                assert!(e.as_f64().unwrap() > 0.3);
            }
        }
        // Same seed, same bytes.
        let (_, again) =
            simulate_json(&dir, &format!("{shapes}-again.json"), &["--shapes", shapes]);
        assert_eq!(bytes, again, "{shapes}: two runs with the same seed differ");
        // Plots: two per shape and the switch-on distribution, all PNG.
        let pngs: Vec<_> = std::fs::read_dir(&plots)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        assert_eq!(pngs.len(), 9, "{pngs:?}");
        for p in pngs {
            let b = std::fs::read(&p).unwrap();
            assert!(
                b.len() > 10_000 && b.starts_with(b"\x89PNG"),
                "{}",
                p.display()
            );
        }
    }
}

#[test]
fn a_users_csv_shape_runs() {
    let dir = Scratch::new("sim-csv");
    let csv = dir.path().join("zigzag.csv");
    std::fs::write(&csv, "x,y\n0,0\n3,2\n6,0\n9,2\n").unwrap();
    let (r, _) = simulate_json(&dir, "csv.json", &["--shapes", csv.to_str().unwrap()]);
    assert_eq!(r["shapes"][0], "zigzag");
    assert_eq!(r["controllers"][0]["episodes"][0]["completed"], true);
}

fn fails_with(args: &[&str], needle: &str) {
    let out = ar3n(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{args:?} should fail");
    assert!(err.contains(needle), "{args:?}: `{needle}` not in: {err}");
}

#[test]
fn bad_input_is_refused_with_a_reason() {
    let dir = Scratch::new("sim-bad");
    fails_with(
        &["simulate", "--controller", "pid"],
        "unknown controller `pid`",
    );
    fails_with(&["simulate", "--controller", "const:2"], "between 0 and 1");
    fails_with(
        &["simulate", "--controller", "er", "--controller", "er"],
        "given twice",
    );
    fails_with(
        &["simulate", "--shapes", "hexagon"],
        "neither `train`, `test`",
    );
    fails_with(&["simulate", "--episodes", "0"], "at least 1");
    let missing = dir.path().join("missing.csv");
    fails_with(
        &["simulate", "--shapes", missing.to_str().unwrap()],
        "cannot read shape file",
    );
    let nan = dir.path().join("nan.csv");
    std::fs::write(&nan, "0,0\n1,NaN\n").unwrap();
    fails_with(&["simulate", "--shapes", nan.to_str().unwrap()], "line 2");
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[reward]\nbetta = 0.4\n").unwrap();
    fails_with(&["simulate", "--config", cfg.to_str().unwrap()], "betta");
    std::fs::write(&cfg, "[assist]\nrho_n_per_cm = -3\n").unwrap();
    fails_with(
        &["simulate", "--config", cfg.to_str().unwrap()],
        "assist.rho_n_per_cm",
    );
}

#[test]
fn config_prints_a_file_that_loads_back() {
    let dir = Scratch::new("cfg");
    let out = ar3n(&["config"]);
    assert!(out.status.success());
    let file = dir.path().join("defaults.toml");
    std::fs::write(&file, &out.stdout).unwrap();
    let again = ar3n(&["config", "--config", file.to_str().unwrap()]);
    assert!(again.status.success());
    assert_eq!(out.stdout, again.stdout);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("lambda_n = 0.4") && text.contains("beta = 0.45"),
        "{text}"
    );
}
