//! A study with a `personalised` arm run from the console (issue 36), in a real browser over
//! the real daemons: every subject's break reads "break · preparing the next phase" with the
//! time left and offers to end it; the operator ends one subject's break early (recorded in
//! the study's log); the personalised subject's break is prepared by the web daemon's own
//! thread while the session runs — the web daemon killed in the break and the break taken up
//! again by its restart —, its decision recorded once, and the generalist is active again
//! when the session ends.

use super::{choose_subject, console_phase, stop, up_console};
use ar3n_system_tests::browser::Browser;
use ar3n_system_tests::{System, ar3n_ok, poll, wait_for};
use std::path::Path;

/// T0 and T1 long enough for a fit, a break after T1 (trial 4) long enough for the debug
/// build's preparation (the personal.rs live test's protocol), short T2 and T3.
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

/// Sized for a debug build in the break, as tests/tests/personal.rs's.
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

fn text(b: &Browser, id: &str) -> String {
    b.js(&format!(
        "return document.getElementById('{id}').textContent"
    ))
    .as_str()
    .unwrap_or("")
    .to_owned()
}

/// In the break after T1 (trial 4), the one that prepares the arm's phase; the console
/// shows every break alike (T0's half second too).
fn in_the_break(b: &Browser) -> bool {
    console_phase(b) == "break · preparing the next phase"
        && text(b, "trialinfo").starts_with("trial 4 of 6")
}

/// The personalisation decisions recorded for `code`: (before_run, decision, reason).
fn decisions(db: &Path, code: &str) -> Vec<(i64, String, Option<String>)> {
    let c = rusqlite::Connection::open(db).unwrap();
    let mut q = c
        .prepare(
            "SELECT p.before_run, p.decision, p.reason FROM personalisations p
             JOIN subjects s ON s.id = p.subject WHERE s.code = ?1",
        )
        .unwrap();
    q.query_map([code], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
        .unwrap()
        .map(Result::unwrap)
        .collect()
}

fn events(db: &Path) -> Vec<String> {
    let c = rusqlite::Connection::open(db).unwrap();
    let mut q = c.prepare("SELECT event FROM study_events").unwrap();
    q.query_map([], |r| r.get(0))
        .unwrap()
        .map(Result::unwrap)
        .collect()
}

#[test]
fn a_personalised_study_runs_from_the_console_with_its_break_prepared_and_ended_early() {
    let _alone = ar3n_system_tests::machine_alone();
    let sys = System::new("web-personal");
    let dir = sys.dir.path();
    let (db, protocol, settings, config) = (
        dir.join("study.sqlite"),
        dir.join("protocol.toml"),
        dir.join("personal.toml"),
        dir.join("config.toml"),
    );
    std::fs::write(&protocol, PROTOCOL).unwrap();
    std::fs::write(&settings, SETTINGS).unwrap();
    let (dump, _) = ar3n_ok(&["config"]);
    let with = dump.replacen(
        "personalisation = \"\"\n",
        &format!("personalisation = \"{}\"\n", settings.display()),
        1,
    );
    assert_ne!(with, dump, "no web.personalisation key in `ar3n config`");
    std::fs::write(&config, with).unwrap();
    let db_s = db.to_str().unwrap();
    ar3n_ok(&[
        "study",
        "init",
        db_s,
        "--name",
        "pilot",
        "--protocol",
        protocol.to_str().unwrap(),
        "--arms",
        "personalised,er",
        "--seed",
        "2",
        "--block-size",
        "2",
    ]);
    ar3n_ok(&["study", "enroll", db_s, "S01"]);
    ar3n_ok(&["study", "enroll", db_s, "S02"]);
    let arm_of = |kind: &str| -> String {
        rusqlite::Connection::open(&db)
            .unwrap()
            .query_row(
                "SELECT s.code FROM subjects s JOIN arms a ON a.label = s.arm AND a.study = s.study
                 WHERE a.kind = ?1",
                [kind],
                |r| r.get(0),
            )
            .unwrap()
    };
    let (personalised, other) = (arm_of("personalised"), arm_of("er"));
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/../policies/ar3n-default.onnx");
    // A fixed port: the console is found again at the same address after its restart.
    let listen = format!("127.0.0.1:{}", super::outage::free_port());
    let (up, addr) = up_console(
        &sys,
        &db,
        &listen,
        &["--config", config.to_str().unwrap(), "--policy", shipped],
    );
    let run_dir = sys.instance.run_dir().to_path_buf();
    let active = || {
        std::fs::read_to_string(run_dir.join(ar3n_msg::ACTIVE_POLICY_FILE))
            .ok()
            .and_then(|t| std::fs::canonicalize(t.trim()).ok())
    };
    let generalist = wait_for(30.0, "the policy daemon's active policy", active);
    let b = Browser::new(1280, 900);
    b.goto(&format!("http://{addr}/console"));

    // The other arm's subject: the same break, ended early by the operator.
    choose_subject(&b, &other);
    b.click("#start");
    wait_for(150.0, "the break after T1 in the console", || {
        in_the_break(&b).then_some(())
    });
    let skip = text(&b, "skip");
    assert_eq!(skip, "End the break");
    let progress = text(&b, "progress");
    assert!(progress.contains("s left"), "{progress}");
    if let Ok(d) = std::env::var("AR3N_WEB_SCREENSHOTS") {
        std::fs::create_dir_all(&d).unwrap();
        b.screenshot()
            .save(&Path::new(&d).join("console-break.png"));
    }
    b.click("#skip");
    wait_for(20.0, "T2 after the break ended early", || {
        text(&b, "trialinfo")
            .starts_with("trial 5 of 6")
            .then_some(())
    });
    b.click("#stop");
    wait_for(20.0, "the stopped session", || {
        matches!(console_phase(&b).as_str(), "idle" | "done").then_some(())
    });
    let early = format!("{other}: the break after trial 4 ended early by the operator (console)");
    poll(10.0, std::time::Duration::from_millis(200), || {
        events(&db).contains(&early).then_some(())
    })
    .unwrap_or_else(|| panic!("`{early}` not in the study's log: {:?}", events(&db)));
    assert!(
        decisions(&db, &other).is_empty(),
        "the er arm has no decision"
    );

    // The personalised subject: the break prepared while the session runs, to its end,
    // with the web daemon (which prepares it) killed two seconds into the break. The
    // restarted daemon takes the session up again and prepares the break in what is left.
    choose_subject(&b, &personalised);
    b.click("#start");
    wait_for(150.0, "the personalised subject's break", || {
        in_the_break(&b).then_some(())
    });
    assert_eq!(text(&b, "skip"), "End the break");
    std::thread::sleep(std::time::Duration::from_secs(2));
    let name = sys.instance.name().to_owned();
    let pid = wait_for(10.0, "the web daemon's pid", || {
        super::outage::web_pid(&name)
    });
    super::outage::signal(pid, libc::SIGKILL);
    wait_for(30.0, "the web daemon restarted", || {
        super::outage::web_pid(&name).filter(|p| *p != pid)
    });
    wait_for(30.0, "the console reconnected", || {
        (b.js("return AR3N.connected") == true).then_some(())
    });
    wait_for(120.0, "the personalised subject's session to end", || {
        (console_phase(&b) == "done").then_some(())
    });
    // Recorded once, before T2 (run 4): personalised or not, as the gate decided (the
    // statistics have their own tests), in time or not (the restart took some of the break).
    let d = poll(30.0, std::time::Duration::from_millis(200), || {
        let d = decisions(&db, &personalised);
        (!d.is_empty()).then_some(d)
    })
    .unwrap_or_else(|| panic!("no decision recorded for {personalised}"));
    assert_eq!(d.len(), 1, "{d:?}");
    assert_eq!(d[0].0, 4, "{d:?}");
    let reason = d[0].2.clone().unwrap_or_default();
    eprintln!("the decision: {} ({reason})", d[0].1);
    assert!(!reason.contains("ended early"), "{reason}");
    // Every trial of the session recorded, none lost to the restart.
    let trials: i64 = rusqlite::Connection::open(&db)
        .unwrap()
        .query_row(
            "SELECT COUNT(*) FROM trials t JOIN runs r ON t.run = r.id JOIN subjects s
             ON r.subject = s.id WHERE s.code = ?1",
            [&personalised],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(trials, 6);
    // The generalist active again for the next subject, and the break's file removed.
    wait_for(30.0, "the generalist active again", || {
        (active() == Some(generalist.clone())).then_some(())
    });
    let policy_dir = sys
        .instance
        .policy_dir(&ar3n_config::SystemConfig::default().policy.dir);
    let left: Vec<_> = std::fs::read_dir(&policy_dir)
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with("study-"))
                .collect()
        })
        .unwrap_or_default();
    assert!(left.is_empty(), "left in the policy directory: {left:?}");
    // Nothing the console or the daemons wrote names the arm; the restarted web daemon
    // took the session up again.
    let log = std::fs::read_to_string(dir.join("up.log")).unwrap_or_default();
    assert!(
        log.contains(&format!(
            "taking up the console's session of {personalised} again (still running)"
        )),
        "the restarted web daemon did not take the session up"
    );
    for word in ["personalis", "Personalis"] {
        assert!(
            !log.lines()
                .any(|l| l.contains(word) && !l.contains("personalisation = ")),
            "the system's log names the arm: {}",
            log.lines().find(|l| l.contains(word)).unwrap()
        );
    }
    stop(up);
}
