//! The study end to end: `ar3n study` and `ar3n analyze` on real SQLite files, live runs
//! through the real daemons (the recorder among them), faults that kill the recorder and
//! the task mid-trial, a database that cannot be opened, blinding in every output, and the
//! report opened in a real browser.

use ar3n_system_tests::{Drained, Scratch, System, bin, figures_shown_in_a_browser, wait_for};
use std::path::Path;
use std::process::{Command, Output};

use ar3n_system_tests::ar3n_ok as ar3n;

/// Nothing an operator sees names an arm's assistance (the arms are `er` and `const:0.35`).
/// Embedded figures are skipped: their base64 can spell `+er/` by chance (a CI run's did).
fn assert_blind(what: &str, text: &str) {
    let mut visible = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(at) = rest.find(";base64,") {
        visible.push_str(&rest[..at]);
        rest = &rest[at..];
        rest = &rest[rest.find('"').unwrap_or(rest.len())..];
    }
    visible.push_str(rest);
    for word in visible.split(|c: char| !(c.is_ascii_alphanumeric() || c == ':' || c == '.')) {
        assert!(
            word != "er" && !word.contains("const:0.35"),
            "{what} names an arm's assistance (`{word}`):\n{visible}"
        );
    }
}

/// Every trial of the database: (study, subject, trial id, name, interrupted, samples,
/// gap ticks, ticks, summary JSON).
type Row = (String, String, i64, String, bool, i64, i64, i64, String);

fn trials(db: &Path) -> Vec<Row> {
    let c = rusqlite::Connection::open(db).unwrap();
    let mut q = c
        .prepare(
            "SELECT st.name, sub.code, t.trial_id, t.name, s.interrupted,
               (SELECT COUNT(*) FROM samples x WHERE x.trial = t.id AND x.tick < s.ticks),
               (SELECT COALESCE(SUM(MIN(g.ticks, s.ticks - g.first_tick)), 0) FROM gaps g
                  WHERE g.trial = t.id AND g.first_tick < s.ticks),
               s.ticks, s.summary_json
             FROM trials t JOIN summaries s ON s.trial = t.id JOIN runs r ON t.run = r.id
             JOIN subjects sub ON r.subject = sub.id JOIN studies st ON sub.study = st.id
             ORDER BY st.name, sub.code, t.trial_id, t.id",
        )
        .unwrap();
    q.query_map([], |r| {
        Ok((
            r.get(0)?,
            r.get(1)?,
            r.get(2)?,
            r.get(3)?,
            r.get(4)?,
            r.get(5)?,
            r.get(6)?,
            r.get(7)?,
            r.get(8)?,
        ))
    })
    .unwrap()
    .map(Result::unwrap)
    .collect()
}

#[test]
fn eight_virtual_subjects_run_the_papers_protocol_offline_blinded_and_reported() {
    // Offline runs use both cores as fast as they can: not beside the live session's test,
    // whose normal-priority task daemon they starved (CI: no second of T1 within 60 s).
    let _machine = ar3n_system_tests::machine_shared();
    let dir = Scratch::new("study-offline");
    let db = dir.path().join("study.sqlite");
    let db_s = db.to_str().unwrap();
    let mut seen = Vec::new();
    let (o, _) = ar3n(&[
        "study",
        "init",
        db_s,
        "--name",
        "pilot",
        "--protocol",
        "paper",
        "--arms",
        "er,const:0.35",
        "--seed",
        "11",
    ]);
    seen.push(o);
    // A name is refused as a subject code; nothing is stored.
    let out = Command::new(bin("ar3n"))
        .args(["study", "enroll", db_s, "Jane Doe"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("pseudonymous"));
    for i in 1..=8 {
        seen.push(ar3n(&["study", "enroll", db_s, &format!("S{i:02}")]).0);
    }
    // Balanced blocks of four: two of each arm in S01–S04 and in S05–S08.
    let arms: Vec<char> = seen[1..]
        .iter()
        .map(|l| l.trim_end().chars().last().unwrap())
        .collect();
    for block in arms.chunks(4) {
        assert_eq!(block.iter().filter(|a| **a == 'A').count(), 2, "{arms:?}");
    }
    for i in 1..=8 {
        let (o, e) = ar3n(&["study", "run", db_s, &format!("S{i:02}"), "--offline"]);
        seen.push(o + &e);
    }
    // Run again: the subject has done its protocol, nothing is added.
    assert!(
        ar3n(&["study", "run", db_s, "S01", "--offline"])
            .0
            .contains("has done all 14 trials")
    );
    let (status, _) = ar3n(&["study", "status", db_s]);
    assert_eq!(
        status
            .matches("14/14 trials, 0 interrupted, 0 recorded incompletely")
            .count(),
        8,
        "{status}"
    );
    seen.push(status);
    let out_dir = dir.path().join("report");
    let (report, _) = ar3n(&["analyze", db_s, "--out", out_dir.to_str().unwrap()]);
    seen.push(report.clone());
    let export = dir.path().join("export");
    seen.push(ar3n(&["study", "export", db_s, "--out", export.to_str().unwrap()]).0);
    let trials_csv = std::fs::read_to_string(export.join("trials.csv")).unwrap();
    seen.push(trials_csv.clone());
    seen.push(std::fs::read_to_string(export.join("summaries.csv")).unwrap());
    assert!(!export.join("arms.csv").exists());
    seen.push(std::fs::read_to_string(out_dir.join("report.html")).unwrap());
    for (i, s) in seen.iter().enumerate() {
        assert_blind(&format!("output {i}"), s);
    }
    // Every sample of every trial: 8 subjects × 14 trials, each tick recorded.
    let rows = trials(&db);
    assert_eq!(rows.len(), 8 * 14);
    for r in &rows {
        assert_eq!((r.5, r.6), (r.7, 0), "{r:?}");
    }
    // The report: every subject, both arms, the between-arm test; it opens in a browser
    // with all five figures decoded.
    for i in 1..=8 {
        assert!(report.contains(&format!("S{i:02}")), "{report}");
    }
    assert!(report.contains("between A and B"), "{report}");
    assert_eq!(
        figures_shown_in_a_browser(&out_dir.join("report.html")),
        "5/5"
    );
    for f in ["subjects.csv", "arms.csv", "between.csv", "analysis.json"] {
        assert!(out_dir.join(f).exists(), "{f}");
    }
    check_unblinding(db_s, &db, &out_dir);
}

/// Unblinding is recorded and only then are the arms named.
fn check_unblinding(db_s: &str, db: &Path, out_dir: &Path) {
    let (o, _) = ar3n(&["study", "unblind", db_s, "--by", "the statistician"]);
    assert!(o.contains("const:0.35") && o.contains(": er"), "{o}");
    let (report, _) = ar3n(&["analyze", db_s, "--out", out_dir.to_str().unwrap()]);
    assert!(
        report.contains("(er)") && report.contains("(const:0.35)"),
        "{report}"
    );
    let c = rusqlite::Connection::open(db).unwrap();
    let events: Vec<String> = c
        .prepare("SELECT event FROM study_events")
        .unwrap()
        .query_map([], |r| r.get(0))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert!(
        events.iter().any(|e| e == "unblinded by the statistician"),
        "{events:?}"
    );
    let out = Command::new(bin("ar3n"))
        .args(["study", "unblind", db_s, "--by", "x"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("unblinded already"));
}

/// The pids of `binary` processes of `instance` (from /proc).
fn pids(binary: &str, instance: &str) -> Vec<i32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmd
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        if args.first().is_some_and(|a| a.ends_with(binary))
            && args
                .windows(2)
                .any(|w| w[0] == "--instance" && w[1] == instance)
        {
            out.push(pid);
        }
    }
    out
}

fn kill9(binary: &str, instance: &str) {
    let p = wait_for(10.0, binary, || pids(binary, instance).first().copied());
    // SAFETY: a child of this test's `ar3n study run`.
    unsafe { libc::kill(p, libc::SIGKILL) };
}

#[test]
fn a_live_session_survives_killing_the_recorder_and_the_task_and_matches_offline() {
    let _alone = ar3n_system_tests::machine_alone();
    let sys = System::new("study-live");
    let db = sys.dir.path().join("study.sqlite");
    let db_s = db.to_str().unwrap();
    for study in ["live", "offline"] {
        ar3n(&[
            "study",
            "init",
            db_s,
            "--name",
            study,
            "--protocol",
            "paper-short",
            "--arms",
            "er,const:0.35",
            "--seed",
            "5",
        ]);
        ar3n(&["study", "enroll", db_s, "--study", study, "S01"]);
    }
    let run = |study: &str| {
        Drained::spawn(Command::new(bin("ar3n")).args([
            "study",
            "run",
            db_s,
            "--study",
            study,
            "S01",
            "--web-listen",
            "127.0.0.1:0",
            "--instance",
            sys.instance.name(),
        ]))
    };
    // A first live session, killed in its way: the recorder a second into T1, the task a
    // second into a later trial (as the recording shows them, whatever the machine's load;
    // a host stall may interrupt T2 before its second, and then the kill falls in T3).
    let mut child = run("live");
    let inst = sys.instance.name().to_owned();
    // The first trial from `from` on with a second of samples recorded.
    let recorded = |from: i64| {
        let c = rusqlite::Connection::open(&db).ok()?;
        c.query_row(
            "SELECT t.trial_id FROM samples s JOIN trials t ON s.trial = t.id
             WHERE t.trial_id >= ?1 GROUP BY t.id HAVING COUNT(*) >= 1000
             ORDER BY t.trial_id LIMIT 1",
            [from],
            |r| r.get::<_, i64>(0),
        )
        .ok()
    };
    let t1 = child.wait_for(60.0, "a second of T1 (or a later trial) recorded", || {
        recorded(2)
    });
    kill9("ar3n-recorder", &inst);
    child.wait_for(60.0, "a second of a trial after T1 recorded", || {
        recorded(t1 + 1)
    });
    kill9("ar3n-task", &inst);
    let out: Output = child.wait();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert_blind("the live run", &format!("{stdout}{stderr}"));
    // Every trial ended is recorded with each tick a sample or a counted gap; the kills
    // show as gaps with their reasons, the task's as an interrupted trial.
    let rows: Vec<Row> = trials(&db).into_iter().filter(|r| r.0 == "live").collect();
    assert_eq!(
        rows.iter().map(|r| r.2).collect::<Vec<_>>(),
        [1, 2, 3, 4],
        "{rows:?}"
    );
    for r in &rows {
        assert_eq!(r.5 + r.6, r.7, "trial {} not accounted: {r:?}", r.2);
    }
    let task_stopped = |r: &Row| {
        let v: serde_json::Value = serde_json::from_str(&r.8).unwrap();
        ar3n_system_tests::interruption(&v) == Some(ar3n_system_tests::Interruption::TaskStopped)
    };
    assert!(
        rows.iter().any(|r| r.4 && task_stopped(r)),
        "the task's kill interrupted no trial: {rows:?}"
    );
    let c = rusqlite::Connection::open(&db).unwrap();
    let restarted: i64 = c
        .query_row(
            "SELECT COUNT(*) FROM gaps WHERE reason_kind = ?1",
            [ar3n_store::GapReason::RecorderDown.code()],
            |r| r.get(0),
        )
        .unwrap();
    assert!(restarted >= 1, "no gap for the recorder's restart");
    assert_agrees_with_offline(db_s, &db, &rows);
}

/// The same subject offline: the trials the faults did not touch (not interrupted, at
/// most 1 % of their ticks missing) agree as `ar3n up` and `ar3n simulate` do.
fn assert_agrees_with_offline(db_s: &str, db: &Path, rows: &[Row]) {
    ar3n(&[
        "study",
        "run",
        db_s,
        "--study",
        "offline",
        "S01",
        "--offline",
    ]);
    let off: Vec<Row> = trials(db)
        .into_iter()
        .filter(|r| r.0 == "offline")
        .collect();
    let mean_error = |r: &Row| {
        serde_json::from_str::<serde_json::Value>(&r.8).unwrap()["metrics"]["mean_error_cm"]
            .as_f64()
            .unwrap()
    };
    let mut compared = 0;
    for (l, o) in rows.iter().zip(&off) {
        if l.4 || l.6 * 100 > l.7 {
            continue;
        }
        let (a, b) = (mean_error(l), mean_error(o));
        assert!(
            (a - b).abs() <= 0.10 * b,
            "trial {}: live {a} vs offline {b}",
            l.2
        );
        compared += 1;
    }
    assert!(compared >= 1, "no trial ran whole live: {rows:?}");
}

/// A study of `teach` and `policy` arms live: the subject's daemons run its arm's policy
/// file (the learning-aware one for `teach`), every trial is recorded, and a missing
/// learning-aware file stops a subject of either arm before anything starts (it must not
/// tell the arm).
#[test]
fn a_teach_arm_runs_the_learning_aware_policy_live() {
    let sys = System::new("study-lessons");
    let db = sys.dir.path().join("study.sqlite");
    let db_s = db.to_str().unwrap();
    ar3n(&[
        "study",
        "init",
        db_s,
        "--name",
        "lessons",
        "--protocol",
        "paper-short",
        "--arms",
        "teach,policy",
        "--seed",
        "5",
    ]);
    for code in ["S01", "S02", "S03", "S04"] {
        ar3n(&["study", "enroll", db_s, code]);
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    // A missing learning-aware file stops every subject (a block of four: two of each arm)
    // before anything starts.
    for code in ["S01", "S02", "S03", "S04"] {
        let out = Command::new(bin("ar3n"))
            .current_dir(&root)
            .args(["study", "run", db_s, code, "--teach-policy", "nowhere.onnx"])
            .args(["--instance", sys.instance.name()])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{code}");
        assert!(
            stderr.contains("nowhere.onnx") && stderr.contains("--teach-policy"),
            "{code}: {stderr}"
        );
    }
    let out = Command::new(bin("ar3n"))
        .current_dir(&root)
        .args(["study", "run", db_s, "S01", "--web-listen", "127.0.0.1:0"])
        .args(["--instance", sys.instance.name()])
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stdout}\n{stderr}");
    // The daemons' logs (the policy's path among them) name no arm's policy.
    assert!(
        !format!("{stdout}{stderr}").contains("teach"),
        "the live run names the arm:\n{stdout}\n{stderr}"
    );
    let rows = trials(&db);
    assert_eq!(
        rows.iter().map(|r| r.2).collect::<Vec<_>>(),
        [1, 2, 3, 4],
        "{rows:?}"
    );
    let c = rusqlite::Connection::open(&db).unwrap();
    let kind: String = c
        .query_row(
            "SELECT a.kind FROM subjects s JOIN arms a ON a.study = s.study AND a.label = s.arm
             WHERE s.code = 'S01'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    let file = match kind.as_str() {
        "teach" => "policies/ar3n-teach.onnx",
        "policy" => "policies/ar3n-default.onnx",
        k => panic!("arm kind {k}"),
    };
    let expected = ar3n_policy::policy_id(&std::fs::read(root.join(file)).unwrap()) as i64;
    let ids: Vec<i64> = c
        .prepare("SELECT DISTINCT policy_id FROM gains")
        .unwrap()
        .query_map([], |r| r.get(0))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert_eq!(ids, [expected], "arm {kind}");
}

#[test]
fn a_database_that_cannot_be_opened_is_said_and_the_session_goes_on() {
    let sys = System::new("rec-unwritable");
    let out = sys
        .up(
            "seed = 2\n[[trial]]\nshapes = \"circle\"\nassistance = \"er\"\ntime_limit_s = 3\n",
            &[
                "--db",
                "/nonexistent-ar3n/dir/recording.sqlite",
                "--no-policy",
            ],
        )
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stdout}\n{stderr}");
    // The trial ran and was summarised; the recorder said why it could not record.
    assert_eq!(sys.summaries().len(), 1);
    assert!(
        stderr.contains("ar3n_recorder")
            && stderr.contains("/nonexistent-ar3n/dir/recording.sqlite"),
        "{stderr}"
    );
    assert!(stdout.contains("cannot read it"), "{stdout}");
}
