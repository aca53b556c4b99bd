//! Courses of therapy (issue 25) through `ar3n patient`: a course of 12 sessions (the `course`
//! plan, the shipped policy) of a virtual patient who learns shows a falling error and a
//! falling assistance, one who does not shows neither (seed 1 here; seeds 1–4 of the learner
//! and 1–3 of the non-learner gave the same verdicts when this was written, docs/courses.md); missed and interrupted sessions are shown as such; the report is HTML
//! with its figures shown in a browser and a PDF; bad schedules and colliding codes are
//! refused with a reason.

use ar3n_system_tests::{Scratch, ar3n_ok, bin, repo};
use serde_json::Value;
use std::process::Command;

fn ar3n_fails(args: &[&str]) -> String {
    let out = Command::new(bin("ar3n")).args(args).output().unwrap();
    assert!(!out.status.success(), "ar3n {args:?} should have failed");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The course-scale learner (docs/courses/course-learner.toml).
fn learning_config() -> String {
    repo()
        .join("docs/courses/course-learner.toml")
        .display()
        .to_string()
}

fn policy() -> String {
    repo()
        .join("policies/ar3n-default.onnx")
        .display()
        .to_string()
}

/// Runs every session of the course on its day, offline; the dates held.
fn run_course(db: &str, code: &str, config: Option<&str>) -> Vec<String> {
    let (out, _) = ar3n_ok(&["patient", "show", db, code, "--date", "2027-01-03"]);
    let dates: Vec<String> = out
        .lines()
        .skip(1)
        .map(|l| l.split_whitespace().nth(1).unwrap().to_owned())
        .collect();
    assert_eq!(dates.len(), 12, "{out}");
    for d in &dates {
        // Every 5th tick (200 Hz; the measures find the rate from the ticks): at 1 kHz a
        // course writes 5.8 M rows a patient, most of this test's time.
        let mut args = vec![
            "patient",
            "session",
            db,
            code,
            "--offline",
            "--date",
            d,
            "--sample-every",
            "5",
            "--policy",
        ];
        let p = policy();
        args.push(&p);
        if let Some(c) = config {
            args.extend(["--config", c]);
        }
        ar3n_ok(&args);
    }
    dates
}

fn trend(progress: &Value, key: &str) -> (f64, f64, f64) {
    let t = progress["trends"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["measure"]["key"] == key)
        .unwrap_or_else(|| panic!("no trend of {key}"));
    let w = &t["trend"]["Ok"];
    let ci = w["ci95_per_week"].as_array().unwrap();
    (
        w["per_week"].as_f64().unwrap(),
        ci[0].as_f64().unwrap(),
        ci[1].as_f64().unwrap(),
    )
}

#[test]
fn a_learning_patient_s_course_shows_error_and_assistance_falling_and_a_non_learner_s_neither() {
    let _machine = ar3n_system_tests::machine_shared();
    let dir = Scratch::new("course");
    let db = dir.path().join("clinic.db").display().to_string();
    let cfg = learning_config();
    for (code, config) in [("L01", Some(cfg.as_str())), ("N01", None)] {
        let mut args = vec![
            "patient",
            "add",
            &db,
            code,
            "--plan",
            "course",
            "--assistance",
            "policy",
            "--weekdays",
            "mon,wed,fri",
            "--weeks",
            "4",
            "--start",
            "2027-01-04",
            "--seed",
            "1",
        ];
        if let Some(c) = config {
            args.extend(["--config", c]);
        }
        let (out, _) = ar3n_ok(&args);
        assert!(
            out.contains("12 sessions, 2027-01-04 to 2027-01-29"),
            "{out}"
        );
    }
    run_course(&db, "L01", Some(&cfg));
    run_course(&db, "N01", None);
    let (out, _) = ar3n_ok(&["patient", "show", &db, "L01", "--date", "2027-02-01"]);
    assert!(out.contains("12 done"), "{out}");
    let mut progress = Vec::new();
    for code in ["L01", "N01"] {
        let out_dir = dir.path().join(format!("report-{code}"));
        let o = out_dir.display().to_string();
        let (text, _) = ar3n_ok(&[
            "patient",
            "report",
            &db,
            code,
            "--date",
            "2027-02-01",
            "--out",
            &o,
        ]);
        println!("{code}: {text}");
        let json: Value =
            serde_json::from_str(&std::fs::read_to_string(out_dir.join("progress.json")).unwrap())
                .unwrap();
        assert_eq!(json["sessions"].as_array().unwrap().len(), 12);
        let pdf = std::fs::read(out_dir.join("report.pdf")).unwrap();
        assert!(
            pdf.starts_with(b"%PDF") && pdf.len() > 20_000,
            "{} bytes",
            pdf.len()
        );
        assert_eq!(
            ar3n_system_tests::figures_shown_in_a_browser(&out_dir.join("report.html")),
            "3/3"
        );
        progress.push(json);
    }
    // The learner: the unassisted error and the force received both fall (the slope's
    // 95 % interval below zero).
    let (e, _, e_hi) = trend(&progress[0], "error_cm");
    let (f, _, f_hi) = trend(&progress[0], "force_impulse_ns");
    println!(
        "learner: error {e:+.4} cm/week (hi {e_hi:+.4}), impulse {f:+.4} N·s/week (hi {f_hi:+.4})"
    );
    assert!(
        e_hi < 0.0,
        "the learner's error does not fall: {e} (hi {e_hi})"
    );
    assert!(
        f_hi < 0.0,
        "the learner's assistance does not fall: {f} (hi {f_hi})"
    );
    // The non-learner: neither falls resolvably.
    let (e, _, e_hi) = trend(&progress[1], "error_cm");
    let (f, _, f_hi) = trend(&progress[1], "force_impulse_ns");
    println!("non-learner: error {e:+.4} (hi {e_hi:+.4}), impulse {f:+.4} (hi {f_hi:+.4})");
    assert!(
        e_hi >= 0.0,
        "the non-learner's error falls: {e} (hi {e_hi})"
    );
    assert!(
        f_hi >= 0.0,
        "the non-learner's assistance falls: {f} (hi {f_hi})"
    );
}

#[test]
fn missed_and_interrupted_sessions_are_shown_and_bad_requests_refused() {
    let dir = Scratch::new("course-states");
    let db = dir.path().join("clinic.db").display().to_string();
    ar3n_ok(&[
        "patient",
        "add",
        &db,
        "P01",
        "--plan",
        "paper-short",
        "--assistance",
        "er",
        "--weekdays",
        "tue,thu",
        "--weeks",
        "2",
        "--start",
        "2027-01-04",
    ]);
    // Codes collide whatever their case.
    let e = ar3n_fails(&["patient", "add", &db, "p01", "--start", "2027-01-04"]);
    assert!(e.contains("exists already") && e.contains("P01"), "{e}");
    // Impossible schedules.
    for (args, words) in [
        (vec!["--weeks", "0"], "1 to 104 weeks"),
        (
            vec!["--weekdays", "mon,funday"],
            "`funday` is not a weekday",
        ),
        (vec!["--weekdays", "mon,Monday"], "monday is given twice"),
        (vec!["--start", "2027-02-30"], "is not a date"),
    ] {
        let mut a = vec!["patient", "add", &db, "P02"];
        a.extend(args);
        let e = ar3n_fails(&a);
        assert!(e.contains(words), "{e}");
    }
    // Session 1 (Tue 5th) held; session 2 (Thu 7th) not; as of Fri 8th it is missed.
    ar3n_ok(&[
        "patient",
        "session",
        &db,
        "P01",
        "--offline",
        "--date",
        "2027-01-05",
    ]);
    let (out, _) = ar3n_ok(&["patient", "show", &db, "P01", "--date", "2027-01-08"]);
    assert!(out.contains("1 done, 1 missed, 2 planned"), "{out}");
    // No session on a Friday; a missed one can be made up by number.
    let e = ar3n_fails(&[
        "patient",
        "session",
        &db,
        "P01",
        "--offline",
        "--date",
        "2027-01-08",
    ]);
    assert!(
        e.contains("no session scheduled on 2027-01-08") && e.contains("session 3 on 2027-01-12"),
        "{e}"
    );
    let e = ar3n_fails(&[
        "patient",
        "session",
        &db,
        "P01",
        "--offline",
        "--date",
        "2027-01-08",
        "--slot",
        "1",
    ]);
    assert!(e.contains("done already"), "{e}");
    let e = ar3n_fails(&[
        "patient",
        "session",
        &db,
        "P01",
        "--offline",
        "--date",
        "2027-01-08",
        "--slot",
        "4",
    ]);
    assert!(e.contains("not yet"), "{e}");
    ar3n_ok(&[
        "patient",
        "session",
        &db,
        "P01",
        "--offline",
        "--date",
        "2027-01-08",
        "--slot",
        "2",
    ]);
    let (out, _) = ar3n_ok(&["patient", "show", &db, "P01", "--date", "2027-01-08"]);
    assert!(
        out.contains("2 done, 2 planned") && out.contains("held 2027-01-08"),
        "{out}"
    );
    // An interrupted session: a live session stopped by its trial's fault is covered by the
    // study runner's tests; here the recording of session 3 is cut to its first trial.
    ar3n_ok(&[
        "patient",
        "session",
        &db,
        "P01",
        "--offline",
        "--date",
        "2027-01-12",
    ]);
    assert!(cut_after_first_trial(&db, "P01-s03") > 0);
    let (out, _) = ar3n_ok(&["patient", "show", &db, "P01", "--date", "2027-01-13"]);
    assert!(out.contains("interrupted"), "{out}");
    // Today's patients.
    let (out, _) = ar3n_ok(&["patient", "list", &db, "--date", "2027-01-14"]);
    assert!(
        out.contains("P01") && out.contains("session  4 of 4: today"),
        "{out}"
    );
    // A course study is not a study.
    let e = ar3n_fails(&["study", "status", &db]);
    assert!(e.contains("holds no study"), "{e}");
}

/// Leaves only the first trial of a session's recording (as a session stopped after it):
/// the later trials' samples, summaries and rows removed. How many trials were removed.
fn cut_after_first_trial(db: &str, subject: &str) -> usize {
    let c = rusqlite::Connection::open(db).unwrap();
    let later = "(SELECT t.id FROM trials t JOIN runs r ON t.run = r.id JOIN subjects s ON r.subject = s.id \
                 WHERE s.code = ?1 AND t.trial_id > 1)";
    c.execute(
        &format!("DELETE FROM samples WHERE trial IN {later}"),
        [subject],
    )
    .unwrap();
    c.execute(
        &format!("DELETE FROM summaries WHERE trial IN {later}"),
        [subject],
    )
    .unwrap();
    c.execute(
        &format!("DELETE FROM gaps WHERE trial IN {later}"),
        [subject],
    )
    .unwrap();
    c.execute(
        &format!("DELETE FROM trials WHERE id IN {later}"),
        [subject],
    )
    .unwrap()
}

/// A `personalised` course (issue 36): before each session the patient is refitted from the
/// unassisted trials of the sessions before it and the generalist tuned and gated; the first
/// session, with nothing to fit, runs the generalist and says so; a resumed session runs the
/// decision it began with (one decision a session); the report shows each session's policy,
/// why, and the gate's figures.
#[test]
fn a_personalised_course_refits_before_each_session_and_a_resumed_session_keeps_its_decision() {
    let dir = Scratch::new("course-refit");
    let db = dir.path().join("c.sqlite");
    let db = db.to_str().unwrap();
    let settings = dir.path().join("small.toml");
    std::fs::write(
        &settings,
        "train_draws = 2\n[sac]\nsteps = 400\nactor_delay = 200\nvalidate_every = 200\n\
         validation_episodes = 2\n[gate]\nfitted_episodes = 4\ndraws = 2\ner_episodes = 4\n\
         resamples = 200\n[learning]\nsessions = 4\ntracings = 3\nresamples = 200\n",
    )
    .unwrap();
    let settings = settings.to_str().unwrap();
    // Short sessions whose assessments are long enough to fit (20 wind draws: about 20 s
    // of tracing; a circle takes about 10).
    let plan = dir.path().join("plan.toml");
    std::fs::write(
        &plan,
        "name = \"refit\"\n\
         [[phase]]\nname = \"A1\"\nshapes = \"circle\"\nassistance = \"none\"\nrepetitions = 2\n\
         [[phase]]\nname = \"P\"\nshapes = \"circle\"\nassistance = \"arm\"\n\
         [[phase]]\nname = \"A2\"\nshapes = \"circle\"\nassistance = \"none\"\nrepetitions = 2\n",
    )
    .unwrap();
    let plan = plan.to_str().unwrap();
    ar3n_ok(&[
        "patient",
        "add",
        db,
        "P01",
        "--assistance",
        "personalised",
        "--plan",
        plan,
        "--start",
        "2027-01-04",
        "--weeks",
        "1",
    ]);
    let p = policy();
    let teach = p.replace("ar3n-default.onnx", "ar3n-teach.onnx");
    let session = |date: &str, extra: &[&str]| {
        let mut args = vec![
            "patient",
            "session",
            db,
            "P01",
            "--offline",
            "--date",
            date,
            "--policy",
            &p,
            "--teach-policy",
            &teach,
            "--personalisation",
            settings,
        ];
        args.extend(extra);
        ar3n_ok(&args).0
    };
    let first = session("2027-01-04", &[]);
    assert!(
        first.contains("policy of this session: the generalist: the course's first session"),
        "{first}"
    );
    let second = session("2027-01-06", &[]);
    assert!(
        second.contains("policy of this session: ") && second.contains("(decided now"),
        "{second}"
    );
    // The second session stopped after its first trial, then resumed the next day.
    assert_eq!(cut_after_first_trial(db, "P01-s02"), 4);
    let resumed = session("2027-01-07", &["--slot", "2"]);
    assert!(
        resumed.contains("the decision recorded when the session began"),
        "{resumed}"
    );
    let c = rusqlite::Connection::open(db).unwrap();
    let decisions: Vec<(String, String)> = c
        .prepare(
            "SELECT s.code, p.fitted_trials_json FROM personalisations p
             JOIN subjects s ON p.subject = s.id ORDER BY s.code",
        )
        .unwrap()
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    // One decision a session; the second fitted the first session's unassisted trials (A1
    // and A2, numbered 1000 · session + trial).
    assert_eq!(
        decisions,
        [
            ("P01-s01".to_string(), "[]".to_string()),
            ("P01-s02".into(), "[1001,1002,1004,1005]".into())
        ]
    );
    let out = dir.path().join("report");
    ar3n_ok(&[
        "patient",
        "report",
        db,
        "P01",
        "--date",
        "2027-01-08",
        "--no-pdf",
        "--out",
        out.to_str().unwrap(),
    ]);
    let progress: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("progress.json")).unwrap()).unwrap();
    let policies: Vec<&Value> = progress["sessions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| &s["policy"])
        .collect();
    assert_eq!(policies.len(), 2);
    assert!(
        policies[0]["reason"]
            .as_str()
            .unwrap()
            .contains("first session")
    );
    assert_eq!(policies[1]["fitted_trials"], 4);
    assert!(policies[1]["over_generalist"].is_array(), "{}", policies[1]);
    assert!(
        policies[1]["generalist_over_er_fitted"].is_array(),
        "{}",
        policies[1]
    );
    // The learning gate was asked of the learning-aware policy under each learning model,
    // and on the paper's patient it leaves more learned than the reward's choice (the
    // frontier's finding): the second session ran it.
    let learning = policies[1]["learning"].as_array().unwrap();
    assert_eq!(learning.len(), 3, "{}", policies[1]);
    assert_eq!(policies[1]["chosen"], "learning-aware", "{}", policies[1]);
    assert_eq!(policies[0]["chosen"], "generalist");
    let teach_sha = ar3n_policy::sha256_hex(&std::fs::read(&teach).unwrap());
    assert!(teach_sha.starts_with(policies[1]["policy_sha256"].as_str().unwrap()));
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("Policy by session") && html.contains("learning-aware"));
}
