//! The study soak (issue 36): a study with a `personalised` arm and a personalised course run
//! live on the simulated device, over and over, with faults where the decisions are made —
//! in a subject's break (the runner killed -9, the policy daemon killed, the recorder killed,
//! the preparation's thread dying) and in a course session's refit (the runner killed -9
//! before its daemons start). After every session, every decision is recorded exactly once,
//! the session (resumed where it was cut) ran the recorded decision, and every trial of the
//! protocol is recorded, accounted tick by tick, and marked if interrupted.
//!
//! The short form (CI) runs one personalised subject of a short protocol whose runner is
//! killed in its break, after the decision, and resumed.
//! `AR3N_SOAK_STUDY_MINUTES=60` runs the long form; `AR3N_SOAK_STUDY_REPORT=FILE` writes
//! what it ran and saw (`.ci/soak-study`).

use ar3n_system_tests::ar3n_ok as ar3n;
use ar3n_system_tests::{Drained, System, bin, poll};
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

/// tests/tests/personal.rs's protocol: T0–T1 long enough for a fit, a 30 s break.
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

/// The short form's (CI's) protocol: too little tracing to fit (the decision, the generalist
/// kept, comes at once), so that the runner is killed in the break after its decision and the
/// resumed session must run it. (Killed while the preparation runs: the long form.)
const SHORT: &str = r#"
name = "T0–T3, short, with a break after T1"
countdown_s = 1
[[phase]]
name = "T0"
shapes = "circle"
assistance = "none"
time_limit_s = 5
break_s = 0.5
[[phase]]
name = "T1"
shapes = "triangle"
assistance = "none"
time_limit_s = 5
break_s = 12
[[phase]]
name = "T2"
shapes = "triangle"
assistance = "arm"
time_limit_s = 4
break_s = 0.5
[[phase]]
name = "T3"
shapes = "triangle"
assistance = "none"
time_limit_s = 4
"#;

/// A course's session: the same assessments, no long break (a course refits before it).
const PLAN: &str = r#"
name = "course session"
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
break_s = 0.5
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

/// Sized for a debug build in the break (as tests/tests/personal.rs's).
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
[learning]
sessions = 4
tracings = 3
resamples = 200
"#;

/// A fault, and where it falls.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    /// In a subject's break, two seconds into the preparation.
    KillRunner,
    KillPolicy,
    KillRecorder,
    /// The preparation's thread panics as it starts.
    PreparationDies,
    /// None: the break as it should go.
    Clean,
    /// In a course session's refit, before its daemons start.
    KillRunnerInRefit,
}

const SUBJECT_FAULTS: [Fault; 5] = [
    Fault::KillRunner,
    Fault::KillPolicy,
    Fault::KillRecorder,
    Fault::PreparationDies,
    Fault::Clean,
];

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
    let p = poll(10.0, Duration::from_millis(50), || {
        pids(binary, instance).first().copied()
    })
    .unwrap_or_else(|| panic!("no {binary} on {instance}"));
    // SAFETY: a daemon of this test's own instance.
    unsafe { libc::kill(p, libc::SIGKILL) };
}

struct Soak<'a> {
    sys: &'a System,
    /// The protocol's trials, and the run (0-based) its break comes before.
    trials: i64,
    arm_from: i64,
    db: &'a Path,
    settings: &'a Path,
    policy: &'a str,
    /// The learning-aware policy a course's refit asks the learning gate.
    teach: &'a str,
    log: Vec<String>,
}

/// One recorded trial: trial id, interrupted, interruption kind, samples + gap ticks before
/// its last tick (as tests/tests/study.rs counts them: the recorder may keep a tick past
/// the end), ticks.
type Row = (i64, bool, Option<String>, i64, i64);

impl Soak<'_> {
    /// A session that held every invariant, as it happens (a long soak shows its progress).
    fn note(&mut self, line: String) {
        eprintln!("{line}");
        self.log.push(line);
    }

    fn conn(&self) -> rusqlite::Connection {
        rusqlite::Connection::open(self.db).unwrap()
    }

    fn trials(&self, code: &str) -> Vec<Row> {
        let c = self.conn();
        let mut q = c
            .prepare(
                "SELECT t.trial_id, COALESCE(s.interrupted, 0), s.interruption_kind,
                        (SELECT COUNT(*) FROM samples x WHERE x.trial = t.id AND x.tick < s.ticks)
                        + (SELECT COALESCE(SUM(MIN(g.ticks, s.ticks - g.first_tick)), 0)
                           FROM gaps g WHERE g.trial = t.id AND g.first_tick < s.ticks),
                        COALESCE(s.ticks, -1)
                 FROM trials t JOIN runs r ON t.run = r.id JOIN subjects sub ON r.subject = sub.id
                 LEFT JOIN summaries s ON s.trial = t.id WHERE sub.code = ?1 ORDER BY t.trial_id",
            )
            .unwrap();
        q.query_map([code], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?))
        })
        .unwrap()
        .map(Result::unwrap)
        .collect()
    }

    /// The decisions recorded for `code`: (before_run, policy's SHA-256).
    fn decisions(&self, code: &str) -> Vec<(i64, String)> {
        let c = self.conn();
        let mut q = c
            .prepare(
                "SELECT p.before_run, p.policy_sha256 FROM personalisations p
                 JOIN subjects s ON s.id = p.subject WHERE s.code = ?1",
            )
            .unwrap();
        q.query_map([code], |r| Ok((r.get(0)?, r.get(1)?)))
            .unwrap()
            .map(Result::unwrap)
            .collect()
    }

    /// The policy id of the last gain the subject's last run recorded.
    fn last_gain_policy(&self, code: &str) -> Option<u64> {
        self.conn()
            .query_row(
                "SELECT g.policy_id FROM gains g JOIN runs r ON g.run = r.id
                 JOIN subjects s ON r.subject = s.id WHERE s.code = ?1
                 ORDER BY r.id DESC, g.seq DESC LIMIT 1",
                [code],
                |r| r.get::<_, i64>(0),
            )
            .ok()
            .map(|v| v as u64)
    }

    fn runner(&self, args: &[&str], panic_preparation: bool) -> Drained {
        let mut c = Command::new(bin("ar3n"));
        c.args(args).args([
            "--policy",
            self.policy,
            "--teach-policy",
            self.teach,
            "--personalisation",
            self.settings.to_str().unwrap(),
            "--web-listen",
            "127.0.0.1:0",
            "--instance",
            self.sys.instance.name(),
        ]);
        if panic_preparation {
            c.env("AR3N_INJECT_PREPARATION_PANIC", "1");
        }
        Drained::spawn(&mut c)
    }

    fn ran(&self, d: Drained, what: &str) {
        let out = d.wait();
        assert!(
            out.status.success(),
            "{what}: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// The instance's daemons gone (after their launcher was killed).
    fn daemons_gone(&self) {
        let inst = self.sys.instance.name();
        poll(20.0, Duration::from_millis(100), || {
            [
                "ar3n-servo",
                "ar3n-policy",
                "ar3n-task",
                "ar3n-recorder",
                "ar3n-device-sim",
                "ar3n-web",
            ]
            .iter()
            .all(|b| pids(b, inst).is_empty())
            .then_some(())
        })
        .unwrap_or_else(|| panic!("daemons left after their launcher was killed"));
    }

    /// A study subject's session with `fault` in its break; then the invariants.
    fn subject(&mut self, code: &str, personalised: bool, fault: Fault) {
        let t0 = Instant::now();
        let db = self.db.to_str().unwrap().to_owned();
        let args = ["study", "run", &db, code];
        let mut d = self.runner(&args, fault == Fault::PreparationDies);
        // The break has begun once T1's two trials are recorded with their ends.
        let k = self.arm_from;
        d.wait_for(240.0, "T1 recorded", || {
            let t = self.trials(code);
            (t.iter().filter(|r| r.0 <= k && r.4 >= 0).count() as i64 >= k).then_some(())
        });
        std::thread::sleep(Duration::from_secs(2));
        let inst = self.sys.instance.name().to_owned();
        match fault {
            Fault::KillRunner => {
                let _ = d.kill9();
                self.daemons_gone();
                // Resumed: the next trial not done, with the decision recorded or made now.
                let again = self.runner(&args, false);
                self.ran(again, "the resumed session");
            }
            Fault::KillPolicy | Fault::KillRecorder => {
                kill9(
                    if fault == Fault::KillPolicy {
                        "ar3n-policy"
                    } else {
                        "ar3n-recorder"
                    },
                    &inst,
                );
                self.ran(d, "the session");
            }
            Fault::PreparationDies | Fault::Clean => self.ran(d, "the session"),
            Fault::KillRunnerInRefit => unreachable!("a course's fault"),
        }
        self.check_subject(code, personalised, fault, self.arm_from);
        self.note(format!(
            "{code} ({}): {fault:?}, {:.0} s",
            if personalised {
                "personalised"
            } else {
                "other arm"
            },
            t0.elapsed().as_secs_f64()
        ));
    }

    fn check_subject(&self, code: &str, personalised: bool, fault: Fault, k: i64) {
        let rows = self.trials(code);
        let ids: std::collections::BTreeSet<i64> = rows.iter().map(|r| r.0).collect();
        assert_eq!(
            ids,
            (1..=self.trials).collect(),
            "{code} ({fault:?}): a trial not recorded: {rows:?}"
        );
        for r in &rows {
            assert!(
                r.4 >= 0,
                "{code} ({fault:?}): trial {} has no summary: {rows:?}",
                r.0
            );
            assert_eq!(
                r.3, r.4,
                "{code} ({fault:?}): trial {} not accounted: {rows:?}",
                r.0
            );
            assert!(
                !r.1 || r.2.is_some(),
                "{code} ({fault:?}): trial {} interrupted, unmarked",
                r.0
            );
        }
        let d = self.decisions(code);
        if !personalised {
            assert!(d.is_empty(), "{code}: a decision for the other arm: {d:?}");
            return;
        }
        assert_eq!(d.len(), 1, "{code} ({fault:?}): decisions {d:?}");
        assert_eq!(d[0].0, k, "{code} ({fault:?}): {d:?}");
        // The session ran what was recorded: the policy daemon's last answers came from it.
        let id = u64::from_str_radix(&d[0].1[..16], 16).unwrap();
        assert_eq!(
            self.last_gain_policy(code),
            Some(id),
            "{code} ({fault:?}): the session's last gains are not the recorded decision's"
        );
    }

    /// The course's session on `date` with `fault` in its refit.
    fn course_session(&mut self, date: &str, fault: Fault) {
        let t0 = Instant::now();
        let db = self.db.to_str().unwrap().to_owned();
        let args = ["patient", "session", &db, "P01", "--date", date];
        let mut d = self.runner(&args, false);
        let inst = self.sys.instance.name().to_owned();
        if fault == Fault::KillRunnerInRefit {
            // Killed while the refit runs: the session begun, no decision yet, no daemon.
            let begun = |s: &Self| -> usize {
                s.conn()
                    .query_row(
                        "SELECT COUNT(*) FROM course_sessions WHERE held_date = ?1",
                        [date],
                        |r| r.get::<_, i64>(0),
                    )
                    .unwrap_or(0) as usize
            };
            d.wait_for(60.0, "the session begun", || {
                (begun(self) == 1).then_some(())
            });
            std::thread::sleep(Duration::from_secs(2));
            assert!(
                pids("ar3n-servo", &inst).is_empty(),
                "the refit is over already"
            );
            let _ = d.kill9();
            self.daemons_gone();
            d = self.runner(&args, false);
        }
        self.ran(d, "the course's session");
        // What the refit chose (the card's `chosen`; none in the first session).
        let chosen: String = self
            .conn()
            .query_row(
                "SELECT p.card_json FROM personalisations p JOIN course_sessions c
                 ON c.subject = p.subject WHERE c.held_date = ?1 AND p.before_run = 0",
                [date],
                |r| r.get::<_, String>(0),
            )
            .ok()
            .and_then(|j| serde_json::from_str::<serde_json::Value>(&j).ok())
            .and_then(|v| v["chosen"].as_str().map(str::to_owned))
            .unwrap_or_else(|| "generalist".into());
        self.note(format!(
            "P01 {date}: {fault:?}, ran {chosen}, {:.0} s",
            t0.elapsed().as_secs_f64()
        ));
    }

    fn check_course(&self) {
        let c = self.conn();
        let mut q = c
            .prepare(
                "SELECT s.code, (SELECT COUNT(*) FROM personalisations p WHERE p.subject = s.id
                 AND p.before_run = 0) FROM subjects s WHERE s.code LIKE 'P01-s%'",
            )
            .unwrap();
        let rows: Vec<(String, i64)> = q
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
            .unwrap()
            .map(Result::unwrap)
            .collect();
        for (code, n) in &rows {
            assert_eq!(*n, 1, "{code}: {n} decisions before the session");
            // The session ran what was decided (the generalist, a fine-tune or the
            // learning-aware policy): its last gains came from that file.
            let d = self.decisions(code);
            let id = u64::from_str_radix(&d[0].1[..16], 16).unwrap();
            assert_eq!(
                self.last_gain_policy(code),
                Some(id),
                "{code}: the session's last gains are not the recorded decision's"
            );
            let t = self.trials(code);
            assert_eq!(t.len(), 6, "{code}: {t:?}");
            for r in &t {
                assert!(r.4 >= 0 && r.3 == r.4, "{code}: trial {} {r:?}", r.0);
                assert!(!r.1 || r.2.is_some(), "{code}: trial {} unmarked", r.0);
            }
        }
    }
}

#[test]
fn decisions_are_recorded_once_and_run_through_faults_in_the_break_and_the_refit() {
    let _alone = ar3n_system_tests::machine_alone();
    let minutes: f64 = std::env::var("AR3N_SOAK_STUDY_MINUTES")
        .ok()
        .and_then(|m| m.parse().ok())
        .unwrap_or(0.0);
    let sys = System::new("soak-study");
    let dir = sys.dir.path();
    let (db, protocol, plan, settings) = (
        dir.join("study.sqlite"),
        dir.join("protocol.toml"),
        dir.join("plan.toml"),
        dir.join("personal.toml"),
    );
    let short = minutes <= 0.0;
    std::fs::write(&protocol, if short { SHORT } else { PROTOCOL }).unwrap();
    std::fs::write(&plan, PLAN).unwrap();
    std::fs::write(&settings, SETTINGS).unwrap();
    let policy = ar3n_system_tests::repo()
        .join("policies/ar3n-default.onnx")
        .display()
        .to_string();
    let teach = policy.replace("ar3n-default.onnx", "ar3n-teach.onnx");
    let db_s = db.to_str().unwrap();
    ar3n(&[
        "study",
        "init",
        db_s,
        "--name",
        "soak",
        "--protocol",
        protocol.to_str().unwrap(),
        "--arms",
        "personalised,er",
        "--seed",
        "8",
        "--block-size",
        "2",
    ]);
    let mut soak = Soak {
        sys: &sys,
        trials: if short { 4 } else { 6 },
        arm_from: if short { 2 } else { 4 },
        db: &db,
        settings: &settings,
        policy: &policy,
        teach: &teach,
        log: Vec::new(),
    };
    let arm_of = |code: &str| -> String {
        rusqlite::Connection::open(&db)
            .unwrap()
            .query_row(
                "SELECT a.kind FROM subjects s JOIN arms a ON a.label = s.arm AND a.study = s.study
                 WHERE s.code = ?1",
                [code],
                |r| r.get(0),
            )
            .unwrap()
    };
    let started = Instant::now();
    if short {
        // The short form: the personalised subject of the first block, its runner killed in
        // the break (after its decision) and the session resumed.
        for code in ["S001", "S002"] {
            ar3n(&["study", "enroll", db_s, code]);
        }
        let code = ["S001", "S002"]
            .into_iter()
            .find(|c| arm_of(c) == "personalised")
            .unwrap();
        soak.subject(code, true, Fault::KillRunner);
        return;
    }
    ar3n(&[
        "patient",
        "add",
        db_s,
        "P01",
        "--plan",
        plan.to_str().unwrap(),
        "--assistance",
        "personalised",
        "--weekdays",
        "mon,tue,wed,thu,fri,sat,sun",
        "--weeks",
        "52",
        "--start",
        "2027-01-01",
    ]);
    let deadline = Duration::from_secs_f64(minutes * 60.0);
    let (mut n, mut fault, mut day) = (0usize, 0usize, 0u32);
    while started.elapsed() < deadline {
        // A block of two subjects, then a course session (every other one's refit killed).
        n += 2;
        let codes = [format!("S{:03}", n - 1), format!("S{n:03}")];
        for c in &codes {
            ar3n(&["study", "enroll", db_s, c]);
        }
        for c in &codes {
            let personalised = arm_of(c) == "personalised";
            let f = if personalised {
                fault += 1;
                SUBJECT_FAULTS[(fault - 1) % SUBJECT_FAULTS.len()]
            } else {
                Fault::KillRecorder
            };
            soak.subject(c, personalised, f);
        }
        let date = (chrono::NaiveDate::from_ymd_opt(2027, 1, 1).unwrap()
            + chrono::Days::new(u64::from(day)))
        .to_string();
        let f = if day % 2 == 1 {
            Fault::KillRunnerInRefit
        } else {
            Fault::Clean
        };
        soak.course_session(&date, f);
        day += 1;
        soak.check_course();
    }
    let summary = format!(
        "{} sessions in {:.1} min ({} study subjects, {} course sessions); every invariant held\n{}\n",
        soak.log.len(),
        started.elapsed().as_secs_f64() / 60.0,
        n,
        day,
        soak.log.join("\n")
    );
    eprintln!("{summary}");
    if let Ok(f) = std::env::var("AR3N_SOAK_STUDY_REPORT") {
        std::fs::write(f, summary).unwrap();
    }
}
