//! On real SQLite files in a scratch directory.

use super::*;
use ar3n_session::Interruption;

struct Dir(PathBuf);

impl Dir {
    fn new(tag: &str) -> Dir {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static N: AtomicUsize = AtomicUsize::new(0);
        let p = std::env::temp_dir().join(format!(
            "ar3n-store-{tag}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&p).unwrap();
        Dir(p)
    }
    fn db(&self) -> PathBuf {
        self.0.join("study.sqlite")
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn run() -> RunInfo {
    RunInfo {
        started_unix_ms: 1_765_000_000_000,
        software_version: "0.1.0 (test)".into(),
        instance: "main".into(),
        config_toml: "[device]\nforce_limit_n = 3.3\n".into(),
        uid: Some("main-1765000000000-42".into()),
        subject: None,
    }
}

fn trial(id: u64) -> TrialInfo {
    TrialInfo {
        session: 1,
        trial_id: id,
        name: "T1".into(),
        shape: "circle".into(),
        assistance: "none".into(),
        patient_seed: 7,
        blinded: false,
    }
}

fn sample(tick: u64) -> Sample {
    Sample {
        t_ns: tick * 1_000_000,
        position: [tick as f64 * 1e-3, 0.5],
        desired: [tick as f64 * 1e-3, 0.0],
        error_cm: 0.5,
        progress_cm: tick as f64 * 1e-3,
        kappa: 0.25,
        force: [0.0, -0.4],
        applied: [0.0, -0.39],
        flags: 0,
        fault: 0,
    }
}

fn summary(ticks: u64) -> Summary {
    Summary {
        interrupted: false,
        interruption: None,
        readable: true,
        ticks,
        json: "{}".into(),
        info: None,
    }
}

#[test]
fn a_new_file_is_at_the_current_version_in_wal_mode_and_a_newer_one_is_refused() {
    let d = Dir::new("version");
    let s = Store::open(&d.db()).unwrap();
    assert_eq!(s.version(), VERSION);
    let mode: String = s
        .conn
        .pragma_query_value(None, "journal_mode", |r| r.get(0))
        .unwrap();
    assert_eq!(mode, "wal");
    s.conn
        .pragma_update(None, "user_version", VERSION + 1)
        .unwrap();
    drop(s);
    let e = Store::open(&d.db()).err().expect("a newer file is refused");
    assert!(
        e.to_string().contains(&format!("version {}", VERSION + 1)),
        "{e}"
    );
    // Reopening a current file migrates nothing and keeps its rows.
    let d = Dir::new("reopen");
    let mut s = Store::open(&d.db()).unwrap();
    let r = s.begin_run(&run()).unwrap();
    drop(s);
    let s = Store::open(&d.db()).unwrap();
    let n: i64 = s
        .conn
        .query_row("SELECT COUNT(*) FROM runs WHERE id = ?1", [r.0], |r| {
            r.get(0)
        })
        .unwrap();
    assert_eq!(n, 1);
}

#[test]
fn every_tick_is_recorded_or_counted_as_a_gap_with_its_reason() {
    let d = Dir::new("gaps");
    let mut s = Store::open(&d.db()).unwrap();
    let r = s.begin_run(&run()).unwrap();
    let (t, before) = s.trial(r, &trial(1)).unwrap();
    assert_eq!(before, None);
    let mut rec = TrialRecorder::new(t, before);
    let mut b = Batch::default();
    // 0..100, then 100..120 lost, 120..200, a repeat of 150, and the last 10 never arrive.
    for tick in (0..100).chain(120..200).chain([150]) {
        rec.sample(&mut b, tick, sample(tick));
    }
    rec.finish(&mut b, 210);
    s.write(&mut b).unwrap();
    assert!(b.is_empty());
    s.finish(t, &summary(210)).unwrap();
    let c = s.completeness(t).unwrap();
    assert_eq!((c.samples, c.gap_ticks, c.ticks), (180, 30, Some(210)));
    assert!(c.accounted());
    let gaps: Vec<(i64, i64, String)> = s
        .conn
        .prepare("SELECT first_tick, ticks, reason_kind FROM gaps ORDER BY first_tick")
        .unwrap()
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(
        gaps,
        [
            (100, 20, GapReason::Lost.code().to_owned()),
            (200, 10, GapReason::End.code().to_owned())
        ]
    );
}

#[test]
fn a_restarted_recorder_resumes_its_trial_and_counts_what_it_missed() {
    let d = Dir::new("restart");
    let mut s = Store::open(&d.db()).unwrap();
    let r = s.begin_run(&run()).unwrap();
    let (t, _) = s.trial(r, &trial(3)).unwrap();
    let mut rec = TrialRecorder::new(t, None);
    let mut b = Batch::default();
    for tick in 0..500 {
        rec.sample(&mut b, tick, sample(tick));
    }
    s.write(&mut b).unwrap();
    // A batch that was never written: the recorder was killed with it in memory.
    for tick in 500..560 {
        rec.sample(&mut b, tick, sample(tick));
    }
    drop((s, b));
    // The new recorder process meets the same trial at tick 800.
    let mut s = Store::open(&d.db()).unwrap();
    let (again, through) = s.trial(r, &trial(3)).unwrap();
    assert_eq!((again, through), (t, Some(499)));
    let mut rec = TrialRecorder::new(again, through);
    let mut b = Batch::default();
    for tick in 800..1000 {
        rec.sample(&mut b, tick, sample(tick));
    }
    rec.finish(&mut b, 1000);
    s.write(&mut b).unwrap();
    s.finish(t, &summary(1000)).unwrap();
    let c = s.completeness(t).unwrap();
    assert_eq!((c.samples, c.gap_ticks), (700, 300));
    assert!(c.accounted());
    let why: String = s
        .conn
        .query_row("SELECT reason_kind FROM gaps", [], |r| r.get(0))
        .unwrap();
    assert_eq!(why, GapReason::RecorderDown.code());
}

#[test]
fn a_full_database_is_a_clear_error_and_the_batch_is_kept() {
    let d = Dir::new("full");
    let mut s = Store::open(&d.db()).unwrap();
    let r = s.begin_run(&run()).unwrap();
    let (t, _) = s.trial(r, &trial(1)).unwrap();
    // SQLite's own size limit: the same SQLITE_FULL a full disk gives.
    let pages: i64 = s
        .conn
        .pragma_query_value(None, "page_count", |r| r.get(0))
        .unwrap();
    s.conn
        .pragma_update(None, "max_page_count", pages + 2)
        .unwrap();
    let mut rec = TrialRecorder::new(t, None);
    let mut b = Batch::default();
    for tick in 0..20_000 {
        rec.sample(&mut b, tick, sample(tick));
    }
    let e = s.write(&mut b).unwrap_err();
    assert!(matches!(e, WriteError::Full { .. }), "{e:?}");
    assert!(
        e.to_string().contains("is full") && e.to_string().contains("free space"),
        "{e}"
    );
    assert_eq!(b.len(), 20_000, "the batch is kept");
    assert_eq!(
        s.completeness(t).unwrap().samples,
        0,
        "nothing half-written"
    );
}

#[test]
fn a_database_that_cannot_be_opened_says_where() {
    let e = Store::open(Path::new("/nonexistent-dir/ar3n/study.sqlite"))
        .err()
        .expect("no such directory");
    let m = e.to_string();
    assert!(
        m.contains("/nonexistent-dir/ar3n/study.sqlite") && m.contains("writable"),
        "{m}"
    );
}

#[test]
fn a_version_1_file_is_migrated_with_its_samples_and_a_run_is_found_by_its_uid() {
    let d = Dir::new("migrate");
    {
        let c = rusqlite::Connection::open(d.db()).unwrap();
        let crate::schema::Migration::Sql(v1) = crate::schema::MIGRATIONS[0] else {
            unreachable!("version 1 is SQL")
        };
        c.execute_batch(v1).unwrap();
        c.pragma_update(None, "user_version", 1).unwrap();
        c.execute_batch(
            "INSERT INTO runs VALUES (1, 0, 'v1', 'main', '');
             INSERT INTO trials VALUES (1, 1, 1, 'T1', 'circle', 'none', 7);
             INSERT INTO samples VALUES (1, 0, 0, 1, 2, 1, 2, 0, 0, 0, 0.5, 0, 0, 0);",
        )
        .unwrap();
    }
    let mut s = Store::open(&d.db()).unwrap();
    assert_eq!(s.version(), VERSION);
    let (x, applied): (f64, f64) = s
        .conn
        .query_row("SELECT x, applied_x FROM samples", [], |r| {
            Ok((r.get(0)?, r.get(1)?))
        })
        .unwrap();
    assert_eq!((x, applied), (1.0, 0.0));
    // A recorder restarted during a run gets the same run back, not a new one.
    let a = s.begin_run(&run()).unwrap();
    assert_eq!(s.begin_run(&run()).unwrap(), a);
    let other = RunInfo {
        uid: Some("main-2".into()),
        ..run()
    };
    assert_ne!(s.begin_run(&other).unwrap(), a);
}

/// A recorder killed after writing a trial's end gap but before its summary resumes after
/// the gap, not after its last sample: no tick is counted twice.
#[test]
fn a_resumed_trial_goes_on_after_its_last_gap_too() {
    let d = Dir::new("resume-gap");
    let mut s = Store::open(&d.db()).unwrap();
    let run = s.begin_run(&run()).unwrap();
    let (t, _) = s.trial(run, &trial(1)).unwrap();
    let mut rec = TrialRecorder::new(t, None);
    let mut b = Batch::default();
    for tick in 0..100 {
        rec.sample(&mut b, tick, sample(tick));
    }
    rec.finish(&mut b, 150);
    s.write(&mut b).unwrap();
    let (again, last) = s.trial(run, &trial(1)).unwrap();
    assert_eq!((again, last), (t, Some(149)));
    let mut rec = TrialRecorder::new(again, last);
    rec.finish(&mut b, 150);
    assert!(b.is_empty());
    s.finish(t, &summary(150)).unwrap();
    assert!(s.completeness(t).unwrap().accounted());
}

/// A trial kept at every 20th tick (an offline cohort) is complete with every 20th tick,
/// and not with one missing.
#[test]
fn a_decimated_trial_is_judged_against_its_kept_ticks() {
    let d = Dir::new("every");
    let mut s = Store::open(&d.db()).unwrap();
    let r = s.begin_run(&run()).unwrap();
    for (id, skip) in [(1, None), (2, Some(40))] {
        let (t, _) = s.trial(r, &trial(id)).unwrap();
        s.set_sample_every(t, 20).unwrap();
        let mut b = Batch::default();
        for tick in (0..1010).step_by(20).filter(|k| Some(*k) != skip) {
            b.sample(t, tick, sample(tick));
        }
        s.write(&mut b).unwrap();
        s.finish(t, &summary(1010)).unwrap();
        let c = s.completeness(t).unwrap();
        // Ticks 0, 20, …, 1000: 51 kept of 1010.
        assert_eq!((c.sample_every, c.ticks), (20, Some(1010)));
        assert_eq!(c.accounted(), skip.is_none(), "{c:?}");
    }
}

#[test]
fn a_sensitivity_grid_round_trips() {
    let d = Dir::new("grid");
    let mut s = Store::open(&d.db()).unwrap();
    let st = s
        .create_study(&crate::NewStudy {
            name: "g".into(),
            created_unix_ms: 0,
            protocol_toml: String::new(),
            allocation_seed: 1,
            block_size: 2,
            arms: vec![
                ("A".into(), "er".parse().unwrap()),
                ("B".into(), "none".parse().unwrap()),
            ],
        })
        .unwrap();
    s.put_sensitivity(st, (2.0, 0.5), "B", &[1.5, -2.0], 1)
        .unwrap();
    s.put_sensitivity(st, (0.5, 0.0), "A", &[3.0], 1).unwrap();
    // Written again: replaced, not doubled.
    s.put_sensitivity(st, (2.0, 0.5), "B", &[1.0, -2.5], 2)
        .unwrap();
    let g = s.sensitivity(st).unwrap();
    assert_eq!(
        g,
        vec![
            (0.5, 0.0, "A".to_string(), vec![3.0]),
            (2.0, 0.5, "B".to_string(), vec![1.0, -2.5]),
        ]
    );
    // A cell whose changes are not JSON is an error naming the column, not an empty cell.
    s.conn
        .execute(
            "UPDATE sensitivity SET changes_json = '[1.0,' WHERE arm = 'A'",
            [],
        )
        .unwrap();
    let e = s.sensitivity(st).unwrap_err().to_string();
    assert!(e.contains("sensitivity"), "{e}");
}

/// A blinded study: arm A assists with the policy, arm B with ER; each subject's trials are
/// interrupted in every kind there is (the policy arm's in every kind the policy can
/// cause), κ is a value no other column holds.
fn blinded_study(db: &Path) -> Store {
    let mut s = Store::open(db).unwrap();
    s.create_study(&NewStudy {
        name: "blind".into(),
        created_unix_ms: 1,
        protocol_toml: "# T0–T3\n".into(),
        allocation_seed: 3,
        block_size: 2,
        arms: vec![
            ("A".into(), "policy".parse().unwrap()),
            ("B".into(), "er".parse().unwrap()),
        ],
    })
    .unwrap();
    let study = s.study("blind").unwrap();
    for (code, arm, assistance) in [("S01", "A", "policy"), ("S02", "B", "er")] {
        let subject = s.enroll(&study, code, 2, |_| (arm.into(), 9)).unwrap();
        let run = s
            .begin_run(&RunInfo {
                uid: Some(format!("run-{code}")),
                subject: Some(subject.key),
                ..run()
            })
            .unwrap();
        for (i, why) in Interruption::examples().into_iter().enumerate() {
            let info = TrialInfo {
                trial_id: i as u64 + 1,
                name: "T2".into(),
                assistance: assistance.into(),
                blinded: true,
                ..trial(0)
            };
            let (key, _) = s.trial(run, &info).unwrap();
            let mut b = Batch::default();
            b.sample(
                key,
                0,
                Sample {
                    kappa: 0.8765,
                    ..sample(0)
                },
            );
            s.write(&mut b).unwrap();
            let json = serde_json::json!({
                "trial": "T2", "assistance": assistance, "blinded": true,
                "interrupted": true, "interruption": why,
                "metrics": { "mean_error_cm": 0.2, "mean_kappa": 0.8765, "mean_kappa_rate_sq": 0.8765 }
            });
            let summary = Summary {
                interrupted: true,
                interruption: Some(why),
                readable: true,
                ticks: 1,
                json: json.to_string(),
                info: Some(info),
            };
            s.finish(key, &summary).unwrap();
        }
    }
    s
}

/// Every exported file's text.
fn exported(s: &Store, dir: &Path, blinded: bool) -> Vec<(String, String)> {
    s.export_csv(dir, blinded)
        .unwrap()
        .into_iter()
        .map(|e| (e.table.to_owned(), std::fs::read_to_string(e.file).unwrap()))
        .collect()
}

#[test]
fn a_blinded_export_names_no_arm_whatever_interrupted_the_policy_arm() {
    let d = Dir::new("export");
    let s = blinded_study(&d.db());
    let files = exported(&s, &d.0.join("blinded"), true);
    assert!(files.iter().all(|(t, _)| t != "arms"));
    for (table, text) in &files {
        // The rows (the headers name columns such as `policy_id`, not an arm).
        let text = text.split_once('\n').map_or("", |(_, rows)| rows);
        for arm_word in ["policy", "0.8765", "kappa_rate", "mean_kappa"] {
            assert!(
                !text.contains(arm_word),
                "{table}.csv names `{arm_word}`:\n{text}"
            );
        }
        // `er` as a value of its own (a column, or a JSON string), not inside a word.
        for field in text.split([',', '\n', '"']) {
            assert_ne!(field.trim(), "er", "{table}.csv names `er`:\n{text}");
        }
    }
    let summaries = &files.iter().find(|(t, _)| t == "summaries").unwrap().1;
    let lines: Vec<&str> = summaries.lines().collect();
    assert_eq!(lines.len(), 1 + 2 * Interruption::examples().len());
    // What reveals nothing stays: each subject's stall and operator kinds are exported.
    for (kind, n) in [
        ("telemetry_gap", 2),
        ("servo_fault", 12),
        ("operator", 6),
        ("stale_device", 2),
    ] {
        assert_eq!(summaries.matches(&format!(",{kind},")).count(), n, "{kind}");
    }
    // Both arms' revealing kinds go out the same: a reader cannot tell the arms apart by
    // which rows are masked either.
    assert_eq!(summaries.matches(",blinded,").count(), 4, "{summaries}");
    assert_eq!(summaries.matches("interrupted (reason blinded)").count(), 4);
    // Unblinded, everything is there.
    let files = exported(&s, &d.0.join("open"), false);
    let all: String = files.iter().map(|(_, t)| t.as_str()).collect();
    assert!(all.contains("policy_outage") && all.contains("0.8765") && all.contains(",er"));
    assert!(files.iter().any(|(t, _)| t == "arms"));
}

/// `fixtures/v6-gaps.sqlite`: a study database at schema version 6 (written by ce6674f's
/// `ar3n study init`) with a trial whose gaps carry each sentence the recorder wrote, one of
/// them twice, and one sentence no version wrote.
#[test]
fn a_version_6_database_migrates_its_gap_reasons_to_their_kinds() {
    let d = Dir::new("v6");
    std::fs::write(d.db(), include_bytes!("../fixtures/v6-gaps.sqlite")).unwrap();
    let s = Store::open(&d.db()).unwrap();
    assert_eq!(s.version(), VERSION);
    let trials = s.recorded_trials(RunKey(1)).unwrap();
    assert_eq!(
        trials[0].gaps,
        [
            (GapReason::End, 8),
            (GapReason::Lost, 7),
            (GapReason::RecorderDown, 6),
            (GapReason::ServoSkipped, 7),
            (GapReason::Unknown, 3),
            (GapReason::Unwritable, 9),
        ]
    );
    // The words no version wrote are kept; the known ones are made on display.
    let kept: Vec<(String, Option<String>)> = s
        .conn
        .prepare("SELECT reason_kind, reason_text FROM gaps ORDER BY first_tick")
        .unwrap()
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(
        kept[5],
        ("unknown".into(), Some("a reason typed in by hand".into()))
    );
    assert!(
        kept.iter()
            .filter(|(k, _)| k != "unknown")
            .all(|(_, t)| t.is_none())
    );
    for r in GapReason::ALL {
        assert_eq!(GapReason::from_code(r.code()), Some(r));
    }
}

/// `fixtures/v7-arms.sqlite`: written at schema version 7 by 525e2e7's `ar3n study init
/// --arms none,er,const:0.25,policy,emken,personalised --seed 7` (two subjects enrolled)
/// and `ar3n patient add` with `const:0.4` and `emken`: one arm of every kind, in studies
/// and in courses.
#[test]
fn a_version_7_database_migrates_its_arms_to_their_kinds() {
    use ar3n_session::Arm;
    use ar3n_types::Assistance as A;
    let d = Dir::new("v7");
    std::fs::write(d.db(), include_bytes!("../fixtures/v7-arms.sqlite")).unwrap();
    let mut s = Store::open(&d.db()).unwrap();
    assert_eq!(s.version(), VERSION);
    let study = s.study("all-arms").unwrap();
    let subjects = s.subjects(&study).unwrap();
    // The runner's view, still blinded.
    assert_eq!(
        s.arm_assistance(&study, &subjects[0].arm).unwrap(),
        Arm::Assist(A::Constant(0.25))
    );
    assert_eq!(
        s.arm_assistance(&study, &subjects[1].arm).unwrap(),
        Arm::Personalised
    );
    assert!(matches!(s.arms(&study), Err(StudyError::Blinded(_))));
    let arms = s.unblind(&study, "the test", 1).unwrap();
    assert_eq!(
        arms,
        [
            ("A".into(), Arm::Personalised),
            ("B".into(), Arm::Assist(A::Policy)),
            ("C".into(), Arm::Assist(A::ErrorReduction)),
            ("D".into(), Arm::Assist(A::Emken)),
            ("E".into(), Arm::Assist(A::Constant(0.25))),
            ("F".into(), Arm::Assist(A::None)),
        ]
    );
    let courses: Vec<Arm> = s
        .patients()
        .unwrap()
        .into_iter()
        .map(|p| p.course.assistance)
        .collect();
    assert_eq!(
        courses,
        [Arm::Assist(A::Constant(0.4)), Arm::Assist(A::Emken)]
    );
}

/// An arm label no version wrote (the file changed by hand) stops the migration with the
/// label and what to do, and leaves the file at its version.
#[test]
fn an_arm_no_version_wrote_stops_the_migration_and_leaves_the_file() {
    let d = Dir::new("v7-hand");
    std::fs::write(d.db(), include_bytes!("../fixtures/v7-arms.sqlite")).unwrap();
    let raw = rusqlite::Connection::open(d.db()).unwrap();
    raw.execute("UPDATE arms SET assistance = 'pid' WHERE label = 'B'", [])
        .unwrap();
    drop(raw);
    let Err(e) = Store::open(&d.db()) else {
        panic!("the migration went through")
    };
    let e = format!(
        "{e}: {}",
        std::error::Error::source(&e)
            .map(|s| s.to_string())
            .unwrap_or_default()
    );
    assert!(
        e.contains("arm `B`") && e.contains("`pid`") && e.contains("sqlite3"),
        "{e}"
    );
    let raw = rusqlite::Connection::open(d.db()).unwrap();
    let v: i64 = raw
        .pragma_query_value(None, "user_version", |r| r.get(0))
        .unwrap();
    assert_eq!(v, 7);
}

/// `fixtures/v3-study.sqlite`: a blinded study written at schema version 3 by the code of
/// 99674c6 (its store and its session summaries), with a trial per sentence the task
/// wrote as an interruption then, and one no version wrote.
#[test]
fn a_version_3_study_migrates_its_interruptions_to_their_kinds() {
    let d = Dir::new("v3");
    std::fs::write(d.db(), include_bytes!("../fixtures/v3-study.sqlite")).unwrap();
    let s = Store::open(&d.db()).unwrap();
    assert_eq!(s.version(), VERSION);
    let expected: Vec<Option<Interruption>> = [
        None,
        Some(Interruption::Stopped),
        Some(Interruption::TaskStopped),
        Some(Interruption::TelemetryGap { ms: 150.0 }),
        Some(Interruption::NotRunning { ms: 520.0 }),
        Some(Interruption::DeviceRestarted),
        Some(Interruption::StaleDevice),
        Some(Interruption::ServoFault { code: 5 }),
        Some(Interruption::ServoFault { code: 2 }),
        Some(Interruption::PolicyOutage { ms: 200 }),
        Some(Interruption::Operator {
            action: ar3n_session::OperatorAction::Paused,
        }),
        Some(Interruption::Operator {
            action: ar3n_session::OperatorAction::Skipped,
        }),
        Some(Interruption::Operator {
            action: ar3n_session::OperatorAction::Stopped,
        }),
        Some(Interruption::Unrecognised {
            text: "a reason no version wrote".into(),
        }),
    ]
    .into();
    let keys: Vec<i64> = s
        .conn
        .prepare("SELECT id FROM trials ORDER BY run, trial_id")
        .unwrap()
        .query_map([], |r| r.get(0))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(keys.len(), 2 * expected.len());
    for (i, key) in keys.iter().enumerate() {
        let end = s.trial_end(TrialKey(*key)).unwrap().unwrap();
        let want = &expected[i % expected.len()];
        assert_eq!(&end.interruption, want, "trial {i}");
        assert_eq!(end.interrupted, want.is_some());
        assert!(end.readable);
        // The summary's JSON holds the kind too, and reads back as a summary would.
        let json: String = s
            .conn
            .query_row(
                "SELECT summary_json FROM summaries WHERE trial = ?1",
                [key],
                |r| r.get(0),
            )
            .unwrap();
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        match want {
            None => assert!(v.get("interruption").is_none()),
            Some(w) => {
                assert_eq!(v["interruption"]["kind"], w.kind(), "{json}");
                assert_eq!(
                    &serde_json::from_value::<Interruption>(v["interruption"].clone()).unwrap(),
                    w
                );
            }
        }
    }
    // The old column is gone; no reader can match its words any more.
    assert!(
        s.conn
            .prepare("SELECT interruption FROM summaries")
            .is_err()
    );
    // Its export, blinded, names no arm.
    for (table, text) in exported(&s, &d.0.join("out"), true) {
        let rows = text.split_once('\n').map_or("", |(_, rows)| rows);
        assert!(!rows.contains("policy"), "{table}.csv:\n{text}");
    }
}

#[test]
fn personalisations_round_trip_and_stay_out_of_a_blinded_export() {
    let d = Dir::new("personal");
    let mut s = blinded_study(&d.db());
    let study = s.study("blind").unwrap();
    let subject = s.subject(&study, "S01").unwrap();
    let row = |before_run, personalised| crate::Personalisation {
        subject: subject.key,
        created_unix_ms: 5,
        before_run,
        fitted_trials: vec![1, 2],
        data_sha256: "d".repeat(64),
        seed: u64::MAX,
        personalised,
        reason: (!personalised).then(|| "the gate refused it".to_string()),
        generalist_sha256: "g".repeat(64),
        policy_sha256: if personalised { "p" } else { "g" }.repeat(64),
        profile_json: Some("{}".into()),
        card_json: "{\"seed\":1}".into(),
        policy: personalised.then(|| vec![1, 2, 3]),
    };
    assert_eq!(s.personalisation_for(subject.key, 9).unwrap(), None);
    assert!(s.put_personalisation(&row(2, false)).unwrap());
    assert!(s.put_personalisation(&row(6, true)).unwrap());
    // Once per break: a second decision for the same run (a session's end racing its
    // resumption) is not recorded, and the first stands.
    assert!(!s.put_personalisation(&row(6, false)).unwrap());
    assert_eq!(
        s.personalisations(subject.key).unwrap(),
        vec![row(2, false), row(6, true)]
    );
    // In force: the latest decision made before the run.
    assert_eq!(s.personalisation_for(subject.key, 1).unwrap(), None);
    assert_eq!(
        s.personalisation_for(subject.key, 4).unwrap(),
        Some(row(2, false))
    );
    assert_eq!(
        s.personalisation_for(subject.key, 6).unwrap(),
        Some(row(6, true))
    );
    let blinded = exported(&s, &d.0.join("blinded"), true);
    assert!(
        blinded
            .iter()
            .all(|(t, _)| t != "personalisations" && t != "policy_swaps")
    );
    let open = exported(&s, &d.0.join("open"), false);
    let p = &open
        .iter()
        .find(|(t, _)| t == "personalisations")
        .unwrap()
        .1;
    assert_eq!(p.lines().count(), 3, "{p}");
    // Fitted trials that are not JSON: an error, not an empty list.
    s.conn
        .execute(
            "UPDATE personalisations SET fitted_trials_json = 'x' WHERE before_run = 2",
            [],
        )
        .unwrap();
    let e = s.personalisations(subject.key).unwrap_err().to_string();
    assert!(e.contains("personalisations"), "{e}");
    // A decision that is neither code: an error, not the generalist.
    s.conn
        .execute_batch(
            "UPDATE personalisations SET fitted_trials_json = '[1,2]';
             UPDATE personalisations SET decision = 'maybe' WHERE before_run = 6;",
        )
        .unwrap();
    let e = s.personalisations(subject.key).unwrap_err().to_string();
    assert!(e.contains("maybe"), "{e}");
}
