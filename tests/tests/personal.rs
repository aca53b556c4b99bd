//! A personalised arm live (issue 24): `ar3n study run` on the simulated device fits the
//! subject's patient from the T0–T1 recording in the break, fine-tunes and gates the
//! generalist on its own thread while the daemons run, and the policy daemon swaps to the
//! personalised file before T2; the decision is in the database with the file's hash, and
//! nothing printed (stdout or the logs) names the arm.

use ar3n_system_tests::ar3n_ok as ar3n;
use ar3n_system_tests::{Drained, System, bin};
use std::process::Command;

/// T0 and T1 long enough for a fit (about 40 s of tracing, some 35 wind draws), a break
/// after T1 long enough for the debug build's preparation (about 16 s), short T2 and T3.
const PROTOCOL: &str = r#"
name = "T0–T3 with a long break after T1"
countdown_s = 1
[[phase]]
name = "T0"
shapes = "circle,square"
assistance = "none"
time_limit_s = 15
break_s = 0.5
[[phase]]
name = "T1"
shapes = "triangle"
repetitions = 2
assistance = "none"
time_limit_s = 20
break_s = 30
[[phase]]
name = "T2"
shapes = "triangle"
assistance = "arm"
time_limit_s = 6
break_s = 0.5
[[phase]]
name = "T3"
shapes = "triangle"
assistance = "none"
time_limit_s = 4
"#;

/// Sized for a debug build in the break (the defaults are for a release build's 120 s).
/// The gate is permissive (α = 0.4): this test is of the break's swap and its record. With
/// the generalist shipped on 2026-12-22, 6000 fine-tuning steps gain +0.0002 per decision
/// [−0.0001, +0.0005] on this patient at α = 0.05, unresolved, so the gate kept the
/// generalist (offline, the same figures from the build before and after issue 34's
/// changes); the gate's statistics have their own tests (ar3n-personal, ar3n-study).
const SETTINGS: &str = r#"
train_draws = 4
[sac]
steps = 6000
learning_rate = 0.001
gamma = 0.98
entropy_temperature = 0.02
validate_every = 2000
validation_episodes = 4
keep_best = true
critic_previous_gain = true
exploration_correlation = 0.9
actor_delay = 2000
terminal_on_completion = false
[gate]
fitted_episodes = 12
draws = 6
episodes_per_draw = 2
er_episodes = 12
resamples = 1000
alpha = 0.4
"#;

#[test]
fn a_live_session_swaps_to_the_personalised_policy_in_the_break_and_records_it() {
    let _alone = ar3n_system_tests::machine_alone();
    let sys = System::new("personal-live");
    let dir = sys.dir.path();
    // A skilled patient (strong correction, a weak wind): the generalist helps it more than
    // it needs, which a personalised policy can learn in the break.
    let (text, _) = ar3n(&["config"]);
    let skilled = text
        .replacen("lambda_n = 0.4\n", "lambda_n = 0.8\n", 1)
        .replacen("lambda_w_min = 1.8\n", "lambda_w_min = 0.8\n", 1)
        .replacen("lambda_w_max = 2.2\n", "lambda_w_max = 1.2\n", 1);
    assert_eq!(
        skilled.matches("0.8\n").count(),
        2,
        "the patient's keys moved:\n{text}"
    );
    let (config, protocol, settings) = (
        dir.join("skilled.toml"),
        dir.join("protocol.toml"),
        dir.join("personal.toml"),
    );
    std::fs::write(&config, skilled).unwrap();
    std::fs::write(&protocol, PROTOCOL).unwrap();
    std::fs::write(&settings, SETTINGS).unwrap();
    let db = dir.join("study.sqlite");
    let db_s = db.to_str().unwrap();
    let p = protocol.to_str().unwrap();
    ar3n(&[
        "study",
        "init",
        db_s,
        "--name",
        "p",
        "--protocol",
        p,
        "--arms",
        "personalised,er",
        "--seed",
        "2",
        "--block-size",
        "2",
    ]);
    ar3n(&["study", "enroll", db_s, "S01"]);
    ar3n(&["study", "enroll", db_s, "S02"]);
    let c = rusqlite::Connection::open(&db).unwrap();
    let code: String = c
        .query_row(
            "SELECT s.code FROM subjects s JOIN arms a ON a.label = s.arm AND a.study = s.study
             WHERE a.kind = 'personalised'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    drop(c);
    let mut child = Drained::spawn(Command::new(bin("ar3n")).args([
        "study",
        "run",
        db_s,
        &code,
        "--config",
        config.to_str().unwrap(),
        "--personalisation",
        settings.to_str().unwrap(),
        "--policy",
        concat!(env!("CARGO_MANIFEST_DIR"), "/../policies/ar3n-default.onnx"),
        "--web-listen",
        "127.0.0.1:0",
        "--instance",
        sys.instance.name(),
    ]));
    let decided = || {
        let c = rusqlite::Connection::open(&db).ok()?;
        c.query_row("SELECT COUNT(*) FROM personalisations", [], |r| {
            r.get::<_, i64>(0)
        })
        .ok()
        .filter(|n| *n > 0)
    };
    child.wait_for(240.0, "the break's decision recorded", decided);
    let out = child.wait();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stdout}\n{stderr}");
    // What the operator's terminal shows reads as any arm's would.
    for word in ["personalis", "generalist", "gate", "fine-tun", "break:"] {
        assert!(
            !stdout.contains(word) && !stderr.contains(word),
            "the run's output names `{word}`:\n{stdout}\n{stderr}"
        );
    }
    let c = rusqlite::Connection::open(&db).unwrap();
    let (decision, reason, before_run, sha, file): (
        String,
        Option<String>,
        i64,
        String,
        Option<Vec<u8>>,
    ) = c
        .query_row(
            "SELECT decision, reason, before_run, policy_sha256, policy FROM personalisations",
            [],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?)),
        )
        .unwrap();
    assert_eq!(before_run, 4, "the break after T1");
    assert_eq!(
        decision, "personalised",
        "the generalist stayed: {reason:?}"
    );
    let file = file.unwrap();
    assert_eq!(ar3n_policy::sha256_hex(&file), sha);
    // The policy daemon swapped to it before T2 began, and T2's gains came from it.
    let id = ar3n_policy::policy_id(&file) as i64;
    let swapped: i64 = c
        .query_row(
            "SELECT MIN(t_ns) FROM policy_swaps WHERE policy_id = ?1",
            [id],
            |r| r.get(0),
        )
        .unwrap_or_else(|e| panic!("no swap to the personalised policy {id:x}: {e}"));
    let t2_start: i64 = c
        .query_row(
            "SELECT MIN(x.t_ns) FROM samples x JOIN trials t ON x.trial = t.id WHERE t.name = 'T2'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert!(
        swapped < t2_start,
        "swapped at {swapped} ns, T2 began at {t2_start} ns"
    );
    let t2_ids: Vec<i64> = c
        .prepare(
            "SELECT DISTINCT g.policy_id FROM gains g WHERE g.t_ns >= ?1 AND g.t_ns <= (
               SELECT MAX(x.t_ns) FROM samples x JOIN trials t ON x.trial = t.id WHERE t.name = 'T2')",
        )
        .unwrap()
        .query_map([t2_start], |r| r.get(0))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert_eq!(t2_ids, [id], "T2's gains came from other policies too");
    let trials: i64 = c
        .query_row("SELECT COUNT(*) FROM summaries", [], |r| r.get(0))
        .unwrap();
    assert_eq!(trials, 6, "every trial ran");
}

#[test]
fn the_report_shows_the_decisions_once_unblinded_and_never_before() {
    let sys = ar3n_system_tests::Scratch::new("personal-report");
    let db = sys.path().join("study.sqlite");
    let db_s = db.to_str().unwrap();
    let out = sys.path().join("report");
    let out_s = out.to_str().unwrap();
    ar3n(&[
        "study",
        "init",
        db_s,
        "--name",
        "r",
        "--protocol",
        "paper-short",
        "--arms",
        "personalised,er",
        "--seed",
        "2",
        "--block-size",
        "2",
    ]);
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/../policies/ar3n-default.onnx");
    for code in ["S01", "S02"] {
        ar3n(&["study", "enroll", db_s, code]);
        ar3n(&["study", "run", db_s, code, "--offline", "--policy", shipped]);
    }
    let html = || std::fs::read_to_string(out.join("report.html")).unwrap();
    ar3n(&["analyze", db_s, "--out", out_s]);
    assert!(
        !html().contains("Personalised policies"),
        "a blinded report shows the decisions"
    );
    ar3n(&["study", "unblind", db_s, "--by", "the statistician"]);
    ar3n(&["analyze", db_s, "--out", out_s]);
    let h = html();
    // The shortened protocol's T0–T1 are too short to fit: the generalist stayed, and why.
    assert!(h.contains("Personalised policies"), "{h}");
    assert!(
        h.contains("0 of 1 decisions ran a personalised policy"),
        "{h}"
    );
    assert!(h.contains("could not be fitted"), "{h}");
}
