//! The CI soak: `ar3n soak` for a few minutes with every fault, against the real daemons.

use ar3n_system_tests::{System, bin};
use serde_json::Value;
use std::process::Command;

#[test]
fn a_short_soak_with_every_fault_keeps_every_invariant() {
    // Its CPU load and kills must not reach other tests, nor theirs its timing bounds.
    // 100 s: the 11 kinds of fault, one 5 s after the last one's recovery, take about 70 s
    // (two of them under a 5 s load); 10 windows, 5 swaps. The long soaks run on demand
    // (docs/soak.md).
    let _alone = ar3n_system_tests::machine_alone();
    let sys = System::new("soak");
    let out_dir = sys.dir.path().join("report");
    let policy =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../policies/ar3n-default.onnx");
    let out = Command::new(bin("ar3n"))
        .args([
            "soak",
            "--duration",
            "100s",
            "--window",
            "10s",
            "--fault-every",
            "5s",
            "--swap-every",
            "20s",
            "--load-for",
            "5s",
            "--instance",
            sys.instance.name(),
            "--out",
        ])
        .arg(&out_dir)
        .arg("--policy")
        .arg(&policy)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "ar3n soak failed:\n{stdout}\n--- stderr (tail) ---\n{}",
        stderr
            .lines()
            .rev()
            .take(60)
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect::<Vec<_>>()
            .join("\n")
    );
    assert!(stdout.contains("SOAK PASSED"), "{stdout}");
    let report: Value =
        serde_json::from_slice(&std::fs::read(out_dir.join("soak.json")).unwrap()).unwrap();
    assert_eq!(report["ok"], true);
    for inv in report["invariants"].as_array().unwrap() {
        assert_eq!(inv["ok"], true, "{inv}");
    }
    check_faults(report["faults"].as_array().unwrap());
    // The daemons were restarted by the supervisor, sessions went on, swaps happened.
    for d in ["device", "servo", "task", "policy", "recorder", "web"] {
        assert!(
            report["restarts"][d].as_u64().unwrap() >= 1,
            "{d} never restarted"
        );
    }
    let sessions = report["sessions"].as_array().unwrap();
    assert!(
        sessions.iter().filter(|s| s["complete"] == true).count() >= 1,
        "{sessions:?}"
    );
    assert!(
        sessions
            .iter()
            .any(|s| s["interrupted"].as_u64().unwrap() > 0)
    );
    assert!(!report["swaps"].as_array().unwrap().is_empty());
    // Every completed trial was found in the recording (the invariant above), and there
    // were trials to find.
    let rec = &report["recording"];
    assert!(rec["trials_checked"].as_u64().unwrap() >= 3, "{rec}");
    assert!(rec["samples"].as_u64().unwrap() > 10_000, "{rec}");
    assert!(report["windows"].as_array().unwrap().len() >= 8);
    assert!(
        report["shm_files_after_shutdown"]
            .as_array()
            .unwrap()
            .is_empty()
    );
    assert!(
        sys.instance.shm_files().is_empty(),
        "{:?}",
        sys.instance.shm_files()
    );
}

/// Every kind of fault was injected, reached its safe state within its bound and recovered.
fn check_faults(faults: &[Value]) {
    for kind in [
        "kill-servo",
        "stop-policy",
        "kill-device",
        "bad-policy",
        "kill-task",
        "cpu-load",
        "kill-policy",
        "kill-recorder",
        "kill-recorder-loaded",
        "kill-web",
        "stop-web",
    ] {
        let of: Vec<&Value> = faults.iter().filter(|f| f["kind"] == kind).collect();
        assert!(!of.is_empty(), "no {kind} fault in {faults:?}");
        for f in of {
            assert_eq!(f["ok"], true, "{f}");
            assert!(f["time_to_recovery_ms"].is_number(), "{f}");
            if let (Some(safe), Some(limit)) =
                (f["time_to_safe_ms"].as_f64(), f["safe_limit_ms"].as_f64())
            {
                assert!(safe <= limit, "{f}");
            }
        }
    }
}

#[test]
fn bench_writes_its_tables_with_the_machine_and_every_measure() {
    let _alone = ar3n_system_tests::machine_alone();
    let sys = System::new("bench");
    let out_dir = sys.dir.path().join("bench");
    // The break's preparation at a debug build's size (the defaults take minutes here).
    let settings = sys.dir.path().join("personal.toml");
    std::fs::write(
        &settings,
        "train_draws = 2\n[sac]\nsteps = 600\nactor_delay = 200\nvalidate_every = 300\n\
         validation_episodes = 2\nkeep_best = true\n[gate]\nfitted_episodes = 4\ndraws = 2\n\
         er_episodes = 4\nresamples = 200\n",
    )
    .unwrap();
    let policy =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../policies/ar3n-default.onnx");
    let out = Command::new(bin("ar3n"))
        .args([
            "bench",
            "--rt-for",
            "4s",
            "--swaps",
            "2",
            "--inferences",
            "2000",
            "--env-for",
            "300ms",
            "--train-steps",
            "300",
            "--instance",
            sys.instance.name(),
            "--out",
        ])
        .arg(&out_dir)
        .arg("--policy")
        .arg(&policy)
        .arg("--personalisation")
        .arg(&settings)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "ar3n bench failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let md = std::fs::read_to_string(out_dir.join("bench.md")).unwrap();
    for needle in [
        "Machine: ",
        "kernel ",
        "PREEMPT_RT",
        "cyclictest",
        "servo period jitter",
        "state-to-command",
        "inference alone",
        "hot-swap, file renamed in → first gain from it",
        "environment steps/s",
        "training, paper settings: 300 steps",
        "The break's preparation",
        "fine-tune of 600 steps",
    ] {
        assert!(md.contains(needle), "`{needle}` missing from:\n{md}");
    }
    let report: Value =
        serde_json::from_slice(&std::fs::read(out_dir.join("bench.json")).unwrap()).unwrap();
    assert_eq!(
        report["rt"]["swaps_ms"].as_array().unwrap().len(),
        2,
        "{report}"
    );
    assert!(report["rt"]["swap_failures"].as_array().unwrap().is_empty());
    assert!(report["env_steps_per_s"].as_f64().unwrap() > 1000.0);
    assert!(report["inference_us"]["count"].as_u64().unwrap() == 2000);
    // Servo cycles were counted over the run (about 4 000 at 1 kHz).
    let servo = report["rt"]["rows"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r[0] == "servo period jitter")
        .unwrap();
    assert!(servo[1]["count"].as_u64().unwrap() > 2000, "{servo}");
}
