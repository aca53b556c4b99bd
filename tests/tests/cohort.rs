//! Virtual cohorts: `ar3n study run --offline --cohort N` on a real SQLite file, the same
//! patients in every arm, the result independent of the threads that computed it and of
//! being run in parts; `ar3n study sensitivity` and the report's power and grid opened in a
//! real browser; and cohort subjects run live through the daemons on the simulated device
//! agreeing with their offline runs, learning included.

use ar3n_system_tests::{Scratch, System};
use serde_json::Value;
use std::path::Path;

use ar3n_system_tests::ar3n_ok as ar3n;

/// (subject, phase, shape, summary) of every trial of `study`, by subject and trial.
fn summaries(db: &Path, study: &str) -> Vec<Trial> {
    let c = rusqlite::Connection::open(db).unwrap();
    let mut q = c
        .prepare(
            "SELECT sub.code, t.name, t.shape, s.summary_json
             FROM trials t JOIN summaries s ON s.trial = t.id JOIN runs r ON t.run = r.id
             JOIN subjects sub ON r.subject = sub.id JOIN studies st ON sub.study = st.id
             WHERE st.name = ?1 ORDER BY sub.code, t.trial_id",
        )
        .unwrap();
    q.query_map([study], |r| {
        let json: String = r.get(3)?;
        Ok((
            r.get(0)?,
            r.get(1)?,
            r.get(2)?,
            serde_json::from_str(&json).unwrap(),
        ))
    })
    .unwrap()
    .map(Result::unwrap)
    .collect()
}

fn init(db: &str, name: &str, protocol: &str, arms: &str) {
    ar3n(&[
        "study",
        "init",
        db,
        "--name",
        name,
        "--protocol",
        protocol,
        "--arms",
        arms,
        "--seed",
        "3",
    ]);
}

fn policy() -> String {
    ar3n_system_tests::repo()
        .join("policies/ar3n-default.onnx")
        .display()
        .to_string()
}

/// The cohort's learning and slacking (docs/cohort/learn-slack.toml).
fn cohort_config() -> String {
    ar3n_system_tests::repo()
        .join("docs/cohort/learn-slack.toml")
        .display()
        .to_string()
}

fn mean_error(v: &Value) -> f64 {
    v["metrics"]["mean_error_cm"].as_f64().unwrap()
}

#[test]
fn a_cohort_faces_every_arm_with_the_same_patients_whatever_the_threads() {
    let _machine = ar3n_system_tests::machine_shared();
    let dir = Scratch::new("cohort");
    let cfg = cohort_config();
    let pol = policy();
    let dbs: Vec<String> = ["one", "two"]
        .iter()
        .map(|n| dir.path().join(format!("{n}.sqlite")).display().to_string())
        .collect();
    for db in &dbs {
        init(db, "c", "paper", "er,policy,none,const:0.5");
    }
    // One thread, 12 per arm at once; two threads, 5 then the other 7 (the first 5 are
    // found done and not run again).
    let (o, _) = ar3n(&[
        "study",
        "run",
        &dbs[0],
        "--offline",
        "--cohort",
        "12",
        "--threads",
        "1",
        "--config",
        &cfg,
        "--policy",
        &pol,
    ]);
    assert!(o.contains("48 sessions to run"), "{o}");
    ar3n(&[
        "study",
        "run",
        &dbs[1],
        "--offline",
        "--cohort",
        "5",
        "--threads",
        "2",
        "--config",
        &cfg,
        "--policy",
        &pol,
    ]);
    let (o, _) = ar3n(&[
        "study",
        "run",
        &dbs[1],
        "--offline",
        "--cohort",
        "12",
        "--threads",
        "2",
        "--config",
        &cfg,
        "--policy",
        &pol,
    ]);
    assert!(o.contains("28 sessions to run"), "{o}");
    let (a, b) = (
        summaries(Path::new(&dbs[0]), "c"),
        summaries(Path::new(&dbs[1]), "c"),
    );
    assert_eq!(a.len(), 48 * 14);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!((&x.0, &x.1, &x.2), (&y.0, &y.1, &y.2));
        assert_eq!(x.3["metrics"], y.3["metrics"], "{} {}", x.0, x.1);
    }
    // The same patient in every arm: T0 and T1 (no assistance) are the same tracings; T2
    // differs by arm, and so, through what the patient learned and slacked, does T3.
    let of = |code: &str, phase: &str| -> Vec<f64> {
        a.iter()
            .filter(|r| r.0 == code && r.1 == phase)
            .map(|r| mean_error(&r.3))
            .collect()
    };
    for arm in ["B", "C", "D"] {
        let other = format!("V001-{arm}");
        assert_eq!(of("V001-A", "T1"), of(&other, "T1"), "{other}");
        assert_ne!(of("V001-A", "T3"), of(&other, "T3"), "{other}");
    }
    measures(dir.path(), &dbs[0]);
    report(dir.path(), &dbs[0]);
}

/// `ar3n study measures` on the blinded cohort: a row per trial, strokes found, the blinded
/// trials' κ left out and the others' kept; an unwritable place refused with a message.
fn measures(dir: &Path, db: &str) {
    let out = dir.join("measures");
    let (o, _) = ar3n(&["study", "measures", db, "--out", out.to_str().unwrap()]);
    assert!(o.contains("672 trials"), "{o}");
    assert!(o.contains("(blinded"), "{o}");
    let text = std::fs::read_to_string(out.join("trial_measures.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 672);
    for r in &rows {
        assert_eq!(r.len(), header.len(), "{r:?}");
        assert_eq!(r[col("problem")], "", "{r:?}");
        // Kept every 20th tick: 50 Hz.
        assert_eq!(r[col("sample_rate_hz")], "50");
        let sparc: f64 = r[col("sparc")].parse().unwrap();
        assert!((-20.0..0.0).contains(&sparc), "{r:?}");
        let blinded = r[col("phase")] == "\"T2\"";
        assert_eq!(r[col("mean_kappa")].is_empty(), blinded, "{r:?}");
    }
    let strokes = std::fs::read_to_string(out.join("stroke_measures.csv")).unwrap();
    assert!(strokes.lines().count() > 672, "at least a stroke a trial");
    // Nothing half-written is left behind.
    let names: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
    let file = dir.join("a-file");
    std::fs::write(&file, "").unwrap();
    let bad = std::process::Command::new(ar3n_system_tests::bin("ar3n"))
        .args([
            "study",
            "measures",
            db,
            "--out",
            file.join("x").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("could not write the measures") && err.contains("--out"),
        "{err}"
    );
}

/// The sensitivity grid and the report: power (12 per arm) and the grid for every pair of
/// the four arms, every figure decoded in a browser.
fn report(dir: &Path, db: &str) {
    let cfg = cohort_config();
    let pol = policy();
    let (o, _) = ar3n(&[
        "study",
        "sensitivity",
        db,
        "--learning",
        "0.5,2",
        "--slacking",
        "0,1",
        "--subjects",
        "3",
        "--config",
        &cfg,
        "--policy",
        &pol,
    ]);
    assert!(
        o.contains("4 cells × 4 arms × 3 subjects = 48 sessions"),
        "{o}"
    );
    let out = dir.join("report");
    let (text, _) = ar3n(&["analyze", db, "--out", out.to_str().unwrap()]);
    assert_eq!(text.matches("\npower ").count(), 6, "{text}");
    assert!(text.contains("Holm"), "{text}");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("The simulation beside the paper"));
    assert_eq!(html.matches("<h2>Sensitivity: ").count(), 6);
    let j: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("analysis.json")).unwrap()).unwrap();
    assert_eq!(j["cohort"]["grid"].as_array().unwrap().len(), 4 * 6);
    assert_eq!(j["between"].as_array().unwrap().len(), 6);
    // 5 study figures, the power curves and six grids.
    assert_eq!(
        ar3n_system_tests::figures_shown_in_a_browser(&out.join("report.html")),
        "12/12"
    );
}

/// Two subjects of a cohort (an ER and a policy arm) through the live daemons on the
/// simulated device: each trial's error agrees with the same subject's offline run, and
/// so does what the patient learned — with a trial counted as 0.1 s (ten times the model's
/// rates), so that the short protocol's tracings change the patient measurably.
#[test]
fn cohort_subjects_live_agree_with_their_offline_runs() {
    let _alone = ar3n_system_tests::machine_alone();
    let sys = System::new("cohort-live");
    let db = sys.dir.path().join("c.sqlite");
    let db_s = db.to_str().unwrap();
    let cfg = sys.dir.path().join("fast.toml");
    std::fs::write(
        &cfg,
        "[patient.learning]\nmodel = \"two-state\"\nspread = 0.3\ntrial_s = 0.1\n\
         [patient.slacking]\nmodel = \"emken\"\nspread = 0.3\n",
    )
    .unwrap();
    let cfg_s = cfg.to_str().unwrap();
    let pol = policy();
    for study in ["offline", "fixed"] {
        init(db_s, study, "paper-short", "er,policy");
    }
    // The same subjects as the paper's patient, who neither learns nor slacks.
    ar3n(&[
        "study",
        "run",
        db_s,
        "--study",
        "fixed",
        "--offline",
        "--cohort",
        "1",
        "--policy",
        &pol,
    ]);
    ar3n(&[
        "study",
        "run",
        db_s,
        "--study",
        "offline",
        "--offline",
        "--cohort",
        "1",
        "--config",
        cfg_s,
        "--policy",
        &pol,
    ]);
    let live = live_until_interrupted(&sys, db_s, cfg_s, &pol);
    let off = summaries(&db, "offline");
    let fixed = summaries(&db, "fixed");
    let mut compared = 0;
    for l in &live {
        let at = |all: &[Trial]| -> Value {
            let o = all.iter().find(|o| (&o.0, &o.1) == (&l.0, &l.1)).unwrap();
            assert_eq!(o.2, l.2, "{} {}: another shape", l.0, l.1);
            o.3.clone()
        };
        let (a, b) = (mean_error(&l.3), mean_error(&at(&off)));
        assert!(
            (a - b).abs() <= 0.10 * b,
            "{} {}: live {a} vs offline {b}",
            l.0,
            l.1
        );
        compared += 1;
        // The live patient learned (and slacked) as the offline one did: unassisted after
        // T0 (T1, T3), its errors are far from the fixed patient's, farther than the
        // live–offline tolerance. (Under assistance, T2, the robot's correction dominates.)
        if l.1 == "T1" || l.1 == "T3" {
            let f = mean_error(&at(&fixed));
            assert!(
                (a - f).abs() > 0.25 * f,
                "{} {}: live {a} vs the fixed patient's {f}",
                l.0,
                l.1
            );
        }
    }
    assert!(compared >= 6, "{live:?}");
}

type Trial = (String, String, String, Value);

/// Both subjects run live, each trial up to the subject's first interrupted one: a host
/// stall (docs/realtime.md) rightly interrupts a trial, and every later trial then starts
/// from what that cut tracing taught, which is not the offline patient's state. Up to three
/// studies of the same seed (the same subjects), each subject's longest clean run kept.
fn live_until_interrupted(sys: &System, db_s: &str, cfg_s: &str, pol: &str) -> Vec<Trial> {
    let codes = ["V001-A", "V001-B"];
    let mut best: Vec<Vec<Trial>> = vec![Vec::new(); codes.len()];
    for attempt in 1..=3 {
        let study = format!("live{attempt}");
        init(db_s, &study, "paper-short", "er,policy");
        ar3n(&["study", "enroll", db_s, "--study", &study, "--cohort", "1"]);
        for (code, kept) in codes.iter().zip(&mut best) {
            if kept.len() == 4 {
                continue;
            }
            ar3n(&[
                "study",
                "run",
                db_s,
                "--study",
                &study,
                code,
                "--config",
                cfg_s,
                "--policy",
                pol,
                "--web-listen",
                "127.0.0.1:0",
                "--instance",
                sys.instance.name(),
            ]);
            let db = Path::new(db_s);
            let trials: Vec<Trial> = summaries(db, &study)
                .into_iter()
                .filter(|t| t.0 == *code)
                .collect();
            assert_eq!(trials.len(), 4, "{trials:?}");
            let clean: Vec<Trial> = trials
                .iter()
                .take_while(|t| t.3["interrupted"] != true)
                .cloned()
                .collect();
            if let Some(cut) = trials.get(clean.len()) {
                let why = ar3n_system_tests::interruption(&cut.3);
                assert!(
                    ar3n_system_tests::is_stall(why.as_ref()),
                    "{code} {}: {why:?}",
                    cut.1
                );
                eprintln!(
                    "attempt {attempt}, {code} {}: interrupted live ({why:?})",
                    cut.1
                );
            }
            if clean.len() > kept.len() {
                *kept = clean;
            }
        }
        if best.iter().all(|k| k.len() == 4) {
            break;
        }
    }
    best.concat()
}

/// The online layer live (issue 36): with `policy.online_scale` on, the policy daemon scales
/// the policy's gains by the bandit's choice, every gain's factor is recorded, and a policy
/// subject's live trials agree with the same subject's offline run under the same
/// configuration (mean error within 10 %, as the other arms; mean κ of the policy trial
/// within 15 %), while the same subject offline without the layer runs a gain a quarter or more
/// above both.
#[test]
fn the_online_layer_runs_live_and_agrees_with_the_offline_run() {
    let _alone = ar3n_system_tests::machine_alone();
    let sys = System::new("online-live");
    let db = sys.dir.path().join("o.sqlite");
    let db_s = db.to_str().unwrap();
    let cfg = sys.dir.path().join("online.toml");
    // Scales well below 1 and short blocks: the layer's effect is plain in one trial, and
    // the choice between the two scales it may make changes the gain by a sixth at most.
    std::fs::write(
        &cfg,
        "[policy]\nonline_scale = true\n[online]\nscales = [0.5, 0.6]\nblock_decisions = 50\n",
    )
    .unwrap();
    let cfg_s = cfg.to_str().unwrap();
    let pol = policy();
    for study in ["offline", "plain", "live"] {
        init(db_s, study, "paper-short", "policy");
    }
    for (study, config) in [("offline", Some(cfg_s)), ("plain", None)] {
        let mut args = vec![
            "study",
            "run",
            db_s,
            "--study",
            study,
            "--offline",
            "--cohort",
            "1",
            "--policy",
            &pol,
        ];
        if let Some(c) = config {
            args.extend(["--config", c]);
        }
        ar3n(&args);
    }
    ar3n(&["study", "enroll", db_s, "--study", "live", "--cohort", "1"]);
    ar3n(&[
        "study",
        "run",
        db_s,
        "--study",
        "live",
        "V001-A",
        "--config",
        cfg_s,
        "--policy",
        &pol,
        "--web-listen",
        "127.0.0.1:0",
        "--instance",
        sys.instance.name(),
    ]);
    let (live, off, plain) = (
        summaries(&db, "live"),
        summaries(&db, "offline"),
        summaries(&db, "plain"),
    );
    assert_eq!(live.len(), 4, "{live:?}");
    let kappa = |v: &Value| v["metrics"]["mean_kappa"].as_f64().unwrap();
    for (l, (o, p)) in live.iter().zip(off.iter().zip(&plain)) {
        assert_eq!((&l.1, &l.2), (&o.1, &o.2), "the same trials");
        if l.3["interrupted"] == true {
            // A host stall cut it (docs/realtime.md): nothing to compare.
            assert!(ar3n_system_tests::is_stall(
                ar3n_system_tests::interruption(&l.3).as_ref()
            ));
            continue;
        }
        let (a, b) = (mean_error(&l.3), mean_error(&o.3));
        assert!(
            (a - b).abs() <= 0.10 * b,
            "{}: live {a} vs offline {b}",
            l.1
        );
        if l.1 == "T2" {
            let (kl, ko, kp) = (kappa(&l.3), kappa(&o.3), kappa(&p.3));
            assert!(
                (kl - ko).abs() <= 0.15 * ko,
                "T2 κ: live {kl} vs offline {ko}"
            );
            // (Less help, more error, a higher proposed gain: the layer's 0.5–0.6 ends as
            // a third less κ, 0.23 against 0.31 on 2026-12-24, not half.)
            assert!(kp > 1.25 * ko, "T2 κ without the layer {kp} vs with {ko}");
        }
    }
    // Every gain of the live run carries its factor: 1 outside the policy's trial, one of
    // the scales in it, and the bandit's choice recorded as it changed.
    let c = rusqlite::Connection::open(&db).unwrap();
    let scales: Vec<f64> = c
        .prepare(
            "SELECT g.scale FROM gains g JOIN runs r ON g.run = r.id JOIN subjects s ON r.subject = s.id
             JOIN studies st ON s.study = st.id WHERE st.name = 'live' ORDER BY g.run, g.seq",
        )
        .unwrap()
        .query_map([], |r| r.get(0))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert!(!scales.is_empty());
    assert!(
        scales.iter().all(|s| [0.5, 0.6, 1.0].contains(s)),
        "{:?}",
        scales
            .iter()
            .filter(|s| ![0.5, 0.6, 1.0].contains(*s))
            .collect::<Vec<_>>()
    );
    assert!(scales.iter().any(|s| *s < 1.0), "no gain scaled");
}
