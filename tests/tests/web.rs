//! The patient display and the operator console over the real daemons (`ar3n up
//! --console`, the simulated device, real iceoryx2, a real SQLite study database), in a
//! real browser (chromium through chromedriver); and their access rules over plain HTTP.
//!
//! `AR3N_WEB_SCREENSHOTS=DIR` keeps the screenshots the checks are made on.

use ar3n_system_tests::browser::{Browser, Image};
use ar3n_system_tests::{Interruption, System, ar3n_ok, bin, wait_for};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

#[path = "web/course.rs"]
mod course;
#[path = "web/operator.rs"]
mod operator;
#[path = "web/outage.rs"]
mod outage;
#[path = "web/personal.rs"]
mod personal;
use operator::{pause_resume_skip_by_keys, stop_measured, unless_stall_cut};

/// A short protocol with a countdown and a break; arms that always push (so that a stop
/// in the training trial has force to take away).
const PROTOCOL: &str = r#"
name = "console test"
countdown_s = 2

[[phase]]
name = "T1"
instructions = "Trace the circle as accurately as you can."
shapes = "circle"
assistance = "none"
time_limit_s = 4
break_s = 3

[[phase]]
name = "T2"
instructions = "Trace the circle as accurately as you can."
shapes = "circle"
assistance = "arm"
time_limit_s = 6

[[phase]]
name = "T3"
instructions = "Trace the circle as accurately as you can."
shapes = "circle"
assistance = "none"
time_limit_s = 4
"#;

/// A study of `subjects` subjects in `dir`.
fn study(dir: &Path, subjects: usize) -> PathBuf {
    let db = dir.join("study.sqlite");
    let protocol = dir.join("protocol.toml");
    std::fs::write(&protocol, PROTOCOL).unwrap();
    let (db_s, p_s) = (db.to_str().unwrap(), protocol.to_str().unwrap());
    ar3n_ok(&[
        "study",
        "init",
        db_s,
        "--name",
        "pilot",
        "--protocol",
        p_s,
        "--arms",
        "const:0.5,const:0.3",
    ]);
    for i in 1..=subjects {
        ar3n_ok(&["study", "enroll", db_s, &format!("S{i:02}")]);
    }
    db
}

/// `ar3n up --console` on `sys`'s instance; its address once the console serves.
fn up_console(sys: &System, db: &Path, listen: &str, extra: &[&str]) -> (Child, String) {
    let log = std::fs::File::create(sys.dir.path().join("up.log")).unwrap();
    let child = Command::new(bin("ar3n"))
        .args(["up", "--console", "--headless", "--web-listen", listen])
        .args(["--instance", sys.instance.name(), "--db"])
        .arg(db)
        .args(extra)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap();
    let file = sys.instance.run_dir().join("web.addr");
    let addr = wait_for(90.0, "the console's address", || {
        let a = std::fs::read_to_string(&file).ok()?;
        a.trim()
            .parse::<std::net::SocketAddr>()
            .ok()
            .map(|a| a.to_string())
    });
    (child, addr)
}

fn stop(mut child: Child) {
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let _ = child.wait();
}

/// A trial: its id, whether interrupted and why, its samples and counted gaps, its ticks.
type Row = (i64, bool, Option<Interruption>, i64, i64);

/// Whether a host stall cut the trial (the task rightly interrupts it, docs/realtime.md).
fn stall_cut(r: &Row) -> bool {
    r.1 && ar3n_system_tests::is_stall(r.2.as_ref())
}

/// The recorded trials of subject `code`.
fn trials(db: &Path, code: &str) -> Vec<Row> {
    read_trials(db, code).unwrap()
}

/// Through the store, as `ar3n study status` reads them.
fn read_trials(db: &Path, code: &str) -> Result<Vec<Row>, Box<dyn std::error::Error>> {
    let store = ar3n_store::Store::open(db)?;
    let study = store.study("pilot")?;
    let Some(subject) = store.subjects(&study)?.into_iter().find(|s| s.code == code) else {
        return Ok(Vec::new());
    };
    Ok(store
        .subject_trials(subject.key)?
        .into_iter()
        .map(|t| {
            let c = t.completeness;
            (
                i64::from(t.index) + 1,
                t.interrupted,
                t.interruption,
                (c.samples + c.gap_ticks) as i64,
                c.ticks.map_or(-1, |t| t as i64),
            )
        })
        .collect())
}

/// The recorded trials of `code` once the recorder has written the summaries of the
/// `ended` trials the task ended; `None` if it has not within `secs`. The recorder commits
/// every `recorder.commit_ms` (100 ms), later under a host stall, so a session the console
/// shows ended may not be all written yet (CI read a stopped trial before its summary was).
fn try_recorded(db: &Path, code: &str, ended: usize, secs: f64) -> Option<Vec<Row>> {
    // Every 100 ms, not faster: each read competes with the recorder (nice 10) for the cores.
    let every = std::time::Duration::from_millis(100);
    ar3n_system_tests::poll(secs, every, || {
        // (A read can find the database busy while the recorder commits: read again.)
        match read_trials(db, code) {
            Ok(rows) => (rows.len() >= ended).then_some(rows),
            Err(e) => {
                eprintln!("reading {code}'s trials: {e}");
                None
            }
        }
    })
}

/// As [`try_recorded`], within 30 s or failing.
fn recorded(db: &Path, code: &str, ended: usize) -> Vec<Row> {
    try_recorded(db, code, ended, 30.0).unwrap_or_else(|| {
        panic!(
            "the recorder did not write {ended} trials of {code} in 30 s: {:?}",
            trials(db, code)
        )
    })
}

/// How many trials of the console's session the task has ended ("N of M trials ended").
fn ended_in_console(b: &Browser) -> usize {
    let text = b
        .js("return document.getElementById('progress').textContent")
        .as_str()
        .unwrap_or("")
        .to_owned();
    text.split(" of ")
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or(0)
}

const PEN: [u8; 3] = [0xe8, 0x73, 0x0c];
const INK: [u8; 3] = [0x1d, 0x3f, 0x8f];
const PATH: [u8; 3] = [0x9a, 0xa7, 0xb8];
const BIG_TEXT: [u8; 3] = [0x26, 0x45, 0x6e];

fn keep(img: &Image, name: &str) {
    if let Ok(dir) = std::env::var("AR3N_WEB_SCREENSHOTS") {
        std::fs::create_dir_all(&dir).unwrap();
        img.save(&Path::new(&dir).join(name));
    }
}

/// The console's header phase.
fn console_phase(b: &Browser) -> String {
    b.js("return document.getElementById('phase').textContent")
        .as_str()
        .unwrap_or("")
        .to_owned()
}

/// The console in one window and the patient display in a second, the console in front.
type Windows = (fantoccini::wd::WindowHandle, fantoccini::wd::WindowHandle);

fn console_and_display(b: &Browser, addr: &str) -> Windows {
    b.goto(&format!("http://{addr}/console"));
    let (console, patient) = b.second_window();
    b.switch(&patient);
    b.goto(&format!("http://{addr}/patient"));
    b.switch(&console);
    (console, patient)
}

fn choose_subject(b: &Browser, code: &str) {
    wait_for(20.0, "the subject in the console's list", || {
        let v = b.js(&format!(
            "const s = document.getElementById('subject'); s.value = '{code}'; \
             s.dispatchEvent(new Event('change')); \
             return s.value === '{code}' && !document.getElementById('start').disabled"
        ));
        (v == true).then_some(())
    });
}

/// The patient display through a session, until it is done: the phases it showed, two
/// screenshots while running (1 s apart, in one trial: a host stall may cut a trial
/// between them, and then the next trial is shot), and the overlay's words in each other
/// phase (each screenshot checked for its big text).
type Followed = (
    Vec<String>,
    Vec<(Image, u64)>,
    std::collections::BTreeMap<String, String>,
);

fn follow_patient_display(b: &Browser) -> Followed {
    let mut seen: Vec<String> = Vec::new();
    let mut running: Vec<(Image, u64)> = Vec::new();
    let mut running_trial = 0;
    let mut shots = std::collections::BTreeMap::new();
    wait_for(
        120.0,
        "the session to be done on the patient display",
        || {
            let phase = b
                .js("return document.body.dataset.phase || ''")
                .as_str()
                .unwrap()
                .to_owned();
            if seen.last() != Some(&phase) {
                seen.push(phase.clone());
            }
            let want = match phase.as_str() {
                "running" => {
                    running.len() < 2
                        && running
                            .last()
                            .is_none_or(|(_, at)| ar3n_rt::monotonic_ns() - at > 1_000_000_000)
                }
                "countdown" | "break" | "done" => !shots.contains_key(&phase),
                _ => false,
            };
            if want {
                let trial = || b.js("return window.ar3nTrial()").as_u64().unwrap();
                let before = trial();
                std::thread::sleep(std::time::Duration::from_millis(300));
                let img = b.screenshot();
                let ink = b.js("return window.ar3nInk()").as_u64().unwrap();
                if phase == "running" {
                    // A shot of a trial a stall cut meanwhile is of whatever came after it.
                    let now = b.js("return document.body.dataset.phase");
                    if now.as_str() != Some("running") || trial() != before {
                        return None;
                    }
                    if before != running_trial {
                        running.clear();
                        running_trial = before;
                    }
                    keep(&img, &format!("patient-running-{}.png", running.len() + 1));
                    running.push((img, ar3n_rt::monotonic_ns()));
                    shots.insert(format!("ink-{}", running.len()), ink.to_string());
                } else {
                    keep(&img, &format!("patient-{phase}.png"));
                    let text = b
                        .js("return document.getElementById('overlay').innerText")
                        .to_string();
                    shots.insert(phase.clone(), text);
                    let (big, _) = img.find(BIG_TEXT, 30);
                    assert!(
                        big > 300,
                        "{phase}: the screen's big text is missing ({big} px)"
                    );
                }
            }
            (phase == "done").then_some(())
        },
    );
    (seen, running, shots)
}

#[test]
fn a_study_session_runs_from_the_console_with_the_patient_display_following_and_stop_zeroes_the_force()
 {
    // Chromium drawing at 60 Hz takes much of two cores: no other system beside it.
    let _alone = ar3n_system_tests::machine_alone();
    let sys = System::new("web");
    let db = study(sys.dir.path(), 5);
    let (up, addr) = up_console(&sys, &db, "127.0.0.1:0", &[]);
    let b = Browser::new(1280, 800);
    let (console, patient) = console_and_display(&b, &addr);
    choose_subject(&b, "S01");
    b.click("#start");
    b.switch(&patient);
    let (seen, running, shots) = follow_patient_display(&b);
    eprintln!("patient display phases: {seen:?}; overlays {shots:?}");
    for p in ["countdown", "running", "break", "done"] {
        assert!(
            seen.iter().any(|s| s == p),
            "the patient display never showed {p}: {seen:?}"
        );
    }
    assert!(
        shots["countdown"].contains("Get ready") && shots["countdown"].contains("Trace the circle"),
        "{shots:?}"
    );
    assert!(
        shots["break"].contains("Break") && shots["break"].contains("left"),
        "{shots:?}"
    );
    // The pen moves along the shape and the ink grows.
    let [(a, _), (b2, _)] = &running[..] else {
        panic!("two running screenshots: {}", running.len())
    };
    let (pen_a, pen_b) = (a.find(PEN, 40).1.unwrap(), b2.find(PEN, 40).1.unwrap());
    let moved = (pen_a.0 - pen_b.0).hypot(pen_a.1 - pen_b.1);
    assert!(moved > 10.0, "the pen did not move: {pen_a:?} → {pen_b:?}");
    let (ink_a, ink_b) = (a.find(INK, 40).0, b2.find(INK, 40).0);
    assert!(
        ink_b > ink_a && ink_a > 0,
        "the ink did not grow: {ink_a} → {ink_b} px"
    );
    assert!(a.find(PATH, 20).0 > 1000, "no reference path drawn");
    let latency = b.js("return window.ar3nLatency()");
    eprintln!("state-to-frame latency, ms: {latency}");
    assert!(latency["count"].as_u64().unwrap() > 100, "{latency}");
    // A tripwire, not a timing bound (over the page's last 2000 frames): a state hours old
    // is one without a time, as a stalled cycle's was once.
    assert!(latency["max"].as_f64().unwrap() < 60_000.0, "{latency}");
    // The console plotted the session; every trial is in the study database, whole.
    b.switch(&console);
    keep(&b.screenshot(), "console.png");
    assert!(b.js("return window.ar3nPlotted()").as_u64().unwrap() > 100);
    let health = b.js("return document.getElementById('health').innerText");
    eprintln!(
        "the console's health table after the session:\n{}",
        health.as_str().unwrap_or("")
    );
    let rows = recorded(&db, "S01", 3);
    assert_eq!(
        rows.iter().map(|r| r.0).collect::<Vec<_>>(),
        [1, 2, 3],
        "{rows:?}"
    );
    // Every tick a sample or a counted gap. Chromium drawing at 60 Hz on the same two
    // cores can stall the host past the servo's state timeout: such a trial is rightly
    // interrupted (perhaps within its first second), and still recorded whole.
    for r in &rows {
        let ok = if r.1 { stall_cut(r) } else { r.4 > 1000 };
        assert!(ok && r.3 == r.4, "{r:?}");
    }
    assert!(
        rows.iter().any(|r| !r.1),
        "stalls cut every trial: {rows:?}"
    );
    let c = rusqlite::Connection::open(&db).unwrap();
    let gaps: Vec<(i64, i64, String)> = c
        .prepare("SELECT first_tick, ticks, reason_kind FROM gaps")
        .unwrap()
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    eprintln!("gaps in S01's recording: {gaps:?}");
    unless_stall_cut(&b, &db, ["S02", "S03"], "the stop", stop_measured);
    unless_stall_cut(
        &b,
        &db,
        ["S04", "S05"],
        "the keys",
        pause_resume_skip_by_keys,
    );
    stop(up);
    // A crashed daemon's restart cuts a trial with the words a stall's does: none happened.
    let log = std::fs::read_to_string(sys.dir.path().join("up.log")).unwrap();
    assert!(!log.contains("; restarting in"), "{log}");
}

fn http(method: &str, url: &str, headers: &[(&str, &str)], body: &str) -> (u16, String) {
    let mut r = ureq::request(method, url);
    for (k, v) in headers {
        r = r.set(k, v);
    }
    match r.send_string(body) {
        Ok(resp) => (resp.status(), resp.into_string().unwrap_or_default()),
        Err(ureq::Error::Status(code, resp)) => (code, resp.into_string().unwrap_or_default()),
        Err(e) => panic!("{method} {url}: {e}"),
    }
}

/// Without the token, from another origin or none, with malformed bodies: refused.
fn refusals(addr: &str, token: &str) {
    let url = |p: &str| format!("http://{addr}{p}");
    let origin = format!("http://{addr}");
    let bearer = format!("Bearer {token}");
    let json = ("Content-Type", "application/json");
    let start = START;
    // No token: refused, pages send the operator to the login form.
    assert_eq!(http("GET", &url("/api/studies"), &[], "").0, 401);
    assert_eq!(
        http(
            "POST",
            &url("/api/start"),
            &[("Origin", &origin), json],
            start
        )
        .0,
        401
    );
    let (code, page) = http("GET", &url("/console"), &[], "");
    assert!(
        code == 200 && page.contains("access token"),
        "{code} {page}"
    );
    // The token, from another origin or none: refused.
    for o in [Some("http://evil.example"), None] {
        let mut h = vec![("Authorization", bearer.as_str()), json];
        if let Some(o) = o {
            h.push(("Origin", o));
        }
        let (code, body) = http("POST", &url("/api/command/stop"), &h, "{}");
        assert_eq!(code, 403, "{o:?}: {body}");
        assert!(body.contains("Origin"), "{body}");
        assert_eq!(http("POST", &url("/api/start"), &h, start).0, 403);
    }
    // Malformed bodies: refused.
    let ok = [
        ("Authorization", bearer.as_str()),
        ("Origin", origin.as_str()),
        json,
    ];
    for body in [
        "not json",
        r#"{"study": 5}"#,
        r#"{"study": "pilot", "subject": "S01", "x": 1}"#,
    ] {
        let (code, text) = http("POST", &url("/api/start"), &ok, body);
        assert!((400..500).contains(&code), "{body}: {code} {text}");
    }
    assert_eq!(http("POST", &url("/api/command/launch"), &ok, "{}").0, 404);
}

#[test]
fn the_web_daemon_stopped_and_killed_under_a_browser_the_loops_never_notice_and_the_pages_reconnect()
 {
    outage::the_web_daemon_stopped_and_killed();
}

const START: &str = r#"{"study": "pilot", "subject": "S01"}"#;

#[test]
fn requests_without_the_token_from_another_origin_or_malformed_are_refused_and_change_nothing() {
    // Another address without a token: refused at start, naming the key.
    let out = Command::new(bin("ar3n-web"))
        .args(["--instance", "web-refused", "--listen", "0.0.0.0:0"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("web.token"), "{err}");
    let sys = System::new("web-access");
    let db = study(sys.dir.path(), 1);
    let token = "a-long-operator-token-7781";
    let config = sys.dir.path().join("ar3n.toml");
    let policies = Path::new(env!("CARGO_MANIFEST_DIR")).join("../policies");
    let policies = policies.canonicalize().unwrap();
    std::fs::write(
        &config,
        format!(
            "[web]\ntoken = \"{token}\"\npolicies_dir = \"{}\"\n",
            policies.display()
        ),
    )
    .unwrap();
    let (up, addr) = up_console(
        &sys,
        &db,
        "127.0.0.1:0",
        &["--config", config.to_str().unwrap()],
    );
    let url = |p: &str| format!("http://{addr}{p}");
    let origin = format!("http://{addr}");
    let bearer = format!("Bearer {token}");
    let json = ("Content-Type", "application/json");
    let ok = [
        ("Authorization", bearer.as_str()),
        ("Origin", origin.as_str()),
        json,
    ];
    refusals(&addr, token);
    // Nothing changed: no session was written or started, no command reached the system.
    let log = || std::fs::read_to_string(sys.dir.path().join("up.log")).unwrap();
    let sessions = || {
        std::fs::read_dir(sys.instance.run_dir())
            .unwrap()
            .flatten()
            .filter(|e| {
                e.file_name()
                    .to_string_lossy()
                    .starts_with("console-session")
            })
            .count()
    };
    assert_eq!(sessions(), 0);
    assert!(!log().contains("operator:"), "{}", log());
    // The login form's cookie works; a wrong token does not.
    let (code, _) = http(
        "POST",
        &url("/login"),
        &[
            ("Origin", &origin),
            ("Content-Type", "application/x-www-form-urlencoded"),
        ],
        "token=wrong",
    );
    assert_eq!(code, 401);
    let cookie = format!("ar3n_token={token}");
    assert_eq!(
        http("GET", &url("/api/studies"), &[("Cookie", &cookie)], "").0,
        200
    );
    // And a request that is right does reach the system (the checks above could fail).
    let (code, body) = wait_for(20.0, "the task's state at the console", || {
        let (code, body) = http("POST", &url("/api/start"), &ok, START);
        (!body.contains("no task daemon")).then_some((code, body))
    });
    assert_eq!(code, 200, "{body}");
    wait_for(20.0, "the start in the task's log", || {
        log().contains("operator: start").then_some(())
    });
    assert_eq!(sessions(), 1);
    // The policy directory's files, and activation: a name, never a path.
    let (code, list) = http(
        "GET",
        &url("/api/policies"),
        &[("Authorization", &bearer)],
        "",
    );
    assert!(
        code == 200 && list.contains("ar3n-default.onnx"),
        "{code} {list}"
    );
    // Each kind of failure its status: a path is a bad request, a missing file not found.
    let (code, body) = http("POST", &url("/api/policy"), &ok, r#"{"file": "../x.onnx"}"#);
    assert!(
        code == 400 && body.contains("name a .onnx file"),
        "{code} {body}"
    );
    let (code, body) = http("POST", &url("/api/policy"), &ok, r#"{"file": "nope.onnx"}"#);
    assert!(
        code == 404 && body.contains("no policy nope.onnx"),
        "{code} {body}"
    );
    let (code, body) = http(
        "POST",
        &url("/api/policy"),
        &ok,
        r#"{"file": "ar3n-default.onnx"}"#,
    );
    assert_eq!(code, 200, "{body}");
    assert!(!log().contains(token), "the token is in the log");
    stop(up);
}

/// Two starts at once (two operators, or a double click): one session and one clear refusal.
/// Then the other subject started in the pause after that session's last trial (the console
/// shows the session done; the task still waits out `task.inter_trial_s`): the start is not
/// dropped, the pause ends and the next session runs.
#[test]
fn two_starts_at_once_give_one_session_and_a_start_in_the_last_pause_runs_the_next() {
    let sys = System::new("web-next");
    let db = study(sys.dir.path(), 2);
    let token = "a-long-operator-token-7782";
    let config = sys.dir.path().join("ar3n.toml");
    // A 6 s pause after every trial, the last one's included: the window the start lands in.
    std::fs::write(
        &config,
        format!("[web]\ntoken = \"{token}\"\n[task]\ninter_trial_s = 6.0\n"),
    )
    .unwrap();
    let (up, addr) = up_console(
        &sys,
        &db,
        "127.0.0.1:0",
        &["--config", config.to_str().unwrap()],
    );
    let url = format!("http://{addr}/api/start");
    let origin = format!("http://{addr}");
    let bearer = format!("Bearer {token}");
    let start = |code: &str| {
        let h = [
            ("Authorization", bearer.as_str()),
            ("Origin", origin.as_str()),
            ("Content-Type", "application/json"),
        ];
        http(
            "POST",
            &url,
            &h,
            &format!(r#"{{"study": "pilot", "subject": "{code}"}}"#),
        )
    };
    // The console sees the task once a start's refusal no longer names a missing one (asked
    // of a subject the study does not have, so that nothing starts).
    wait_for(30.0, "the console to see the task", || {
        (!start("S99").1.contains("no task daemon")).then_some(())
    });
    let (a, b) = std::thread::scope(|s| {
        let a = s.spawn(|| start("S01"));
        let b = s.spawn(|| start("S02"));
        (a.join().unwrap(), b.join().unwrap())
    });
    let (first, other) = match (a.0, b.0) {
        (200, 409) => ("S01", "S02"),
        (409, 200) => ("S02", "S01"),
        _ => panic!("two starts at once: {a:?} {b:?}"),
    };
    let refusal = if a.0 == 409 { &a.1 } else { &b.1 };
    assert!(
        refusal.contains("another session is being started")
            || refusal.contains("a session is running"),
        "{refusal}"
    );
    // The first's last trial recorded: the task is in the pause after it.
    // (About 40 s: three trials, each with its countdown and a 6 s pause.)
    let ran = try_recorded(&db, first, 3, 120.0)
        .unwrap_or_else(|| panic!("{first}'s session did not end: {:?}", trials(&db, first)));
    assert_eq!(trials(&db, other).len(), 0, "the refused start ran");
    let (status, body) = start(other);
    assert_eq!(status, 200, "{body}");
    let log = || std::fs::read_to_string(sys.dir.path().join("up.log")).unwrap();
    // A start the task dropped would leave the other with no trial, ever.
    let next = try_recorded(&db, other, 3, 120.0)
        .unwrap_or_else(|| panic!("{other}'s session did not run: {}", log()));
    assert_eq!((ran.len(), next.len()), (3, 3));
    assert!(!log().contains("start: nothing to do"), "{}", log());
    stop(up);
}
