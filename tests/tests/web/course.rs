//! A course's session started from the console's start page (issue 25): the patient scheduled
//! today is listed with a start, the session runs live on the simulated device and is recorded
//! as the course's, and the patient's page shows it done with its figures. A personalised
//! course's session (issue 36) runs the policy chosen before it, recorded once and shown on
//! the patient's page, and leaves the generalist active — after a fault that keeps the
//! policy daemon from activating it, once it can again, with no session started meanwhile.

use super::{PROTOCOL, console_phase, stop, up_console};
use ar3n_system_tests::browser::Browser;
use ar3n_system_tests::{System, ar3n_ok, wait_for};

/// The trials recorded of session 1 of `code`'s course: whether each was interrupted, and why.
fn session_trials(
    db: &std::path::Path,
    code: &str,
) -> Vec<(bool, Option<ar3n_system_tests::Interruption>)> {
    let Ok(store) = ar3n_store::Store::open(db) else {
        return Vec::new();
    };
    let Ok(p) = store.patient(code) else {
        return Vec::new();
    };
    let Ok(sessions) = store.course_sessions(&p) else {
        return Vec::new();
    };
    sessions.first().map_or(Vec::new(), |s| {
        store.subject_trials(s.subject).map_or(Vec::new(), |t| {
            t.into_iter()
                .map(|t| (t.interrupted, t.interruption))
                .collect()
        })
    })
}

#[test]
fn today_s_patient_is_started_from_the_console_and_their_page_shows_the_session() {
    let _alone = ar3n_system_tests::machine_alone();
    let sys = System::new("web-course");
    let dir = sys.dir.path();
    let (db, plan) = (dir.join("clinic.sqlite"), dir.join("plan.toml"));
    std::fs::write(&plan, PROTOCOL).unwrap();
    let today = ar3n_study::course::today();
    let weekday = today.format("%a").to_string();
    ar3n_ok(&[
        "patient",
        "add",
        db.to_str().unwrap(),
        "P01",
        "--plan",
        plan.to_str().unwrap(),
        "--assistance",
        "const:0.5",
        "--weekdays",
        &weekday,
        "--weeks",
        "2",
        "--start",
        &today.to_string(),
    ]);
    // A second patient on a personalised course: its session's policy chosen before it.
    ar3n_ok(&[
        "patient",
        "add",
        db.to_str().unwrap(),
        "P02",
        "--plan",
        plan.to_str().unwrap(),
        "--assistance",
        "personalised",
        "--weekdays",
        &weekday,
        "--weeks",
        "2",
        "--start",
        &today.to_string(),
    ]);
    // The generalist a copy of the shipped policy, so that it can be taken away (below).
    let shipped = dir.join("generalist.onnx");
    std::fs::copy(
        concat!(env!("CARGO_MANIFEST_DIR"), "/../policies/ar3n-default.onnx"),
        &shipped,
    )
    .unwrap();
    let shipped = shipped.to_str().unwrap();
    let (up, addr) = up_console(&sys, &db, "127.0.0.1:0", &["--policy", shipped]);
    let b = Browser::new(1280, 800);
    b.goto(&format!("http://{addr}/console"));
    // Listed today, with its start once the task is idle and operated.
    wait_for(30.0, "P01 on the console's start page, startable", || {
        let v = b.js(
            "const x = document.querySelector('#patients button[data-patient=\"P01\"]'); \
             return !!x && !x.disabled && document.getElementById('patients').textContent.includes('session 1 of 2: today')",
        );
        (v == true).then_some(())
    });
    b.click("#patients button[data-patient=\"P01\"]");
    wait_for(60.0, "the course's session to end in the console", || {
        (console_phase(&b) == "done").then_some(())
    });
    // Recorded as session 1 of the course (3 trials), each whole unless a host stall cut it
    // (the task rightly interrupts a trial the VM stalled, docs/realtime.md).
    let rows = ar3n_system_tests::poll(30.0, std::time::Duration::from_millis(200), || {
        let t = session_trials(&db, "P01");
        (t.len() >= 3).then_some(t)
    })
    .unwrap_or_else(|| {
        panic!(
            "the course's 3 trials were not recorded: {:?}",
            session_trials(&db, "P01")
        )
    });
    let stalled = rows
        .iter()
        .filter(|(i, why)| *i && ar3n_system_tests::is_stall(why.as_ref()))
        .count();
    assert!(
        rows.iter()
            .all(|(i, why)| !i || ar3n_system_tests::is_stall(why.as_ref())),
        "a trial of the course's session was interrupted, not by a stall: {rows:?}"
    );
    let done = if stalled == 0 {
        "Sessions: 1 done"
    } else {
        "1 interrupted"
    };
    // The patient's page: the session done, the figures shown.
    b.goto(&format!("http://{addr}/patients/P01"));
    let text = b
        .js("return document.body.textContent")
        .as_str()
        .unwrap()
        .to_owned();
    assert!(text.contains(done), "{}", &text[..text.len().min(600)]);
    if stalled == 0 {
        assert!(
            text.contains("Today's session is done."),
            "{}",
            &text[..text.len().min(600)]
        );
    }
    let shown = wait_for(10.0, "the patient page's figures", || {
        b.js("return document.body.dataset.figuresShown || null")
            .as_str()
            .map(str::to_owned)
    });
    let (have, all) = shown.split_once('/').unwrap();
    assert!(have == all && all != "0", "figures shown: {shown}");
    if let Ok(d) = std::env::var("AR3N_WEB_SCREENSHOTS") {
        std::fs::create_dir_all(&d).unwrap();
        b.screenshot()
            .save(&std::path::Path::new(&d).join("patient-page.png"));
    }
    // Back on the console, the day's session is done (or shown interrupted, after a stall).
    b.goto(&format!("http://{addr}/console"));
    let shown = if stalled == 0 {
        "session 1 of 2: done"
    } else {
        "session 1 of 2: interrupted"
    };
    wait_for(10.0, "today's session shown as it ended", || {
        let t = b.js("return document.getElementById('patients').textContent");
        t.as_str().is_some_and(|t| t.contains(shown)).then_some(())
    });

    // The personalised course's first session: nothing earlier to fit, so the generalist,
    // recorded once and run as the session's own file; the generalist active again after.
    let run_dir = sys.instance.run_dir().to_path_buf();
    let active = || {
        std::fs::read_to_string(run_dir.join(ar3n_msg::ACTIVE_POLICY_FILE))
            .ok()
            .map(|t| t.trim().to_owned())
    };
    let generalist = std::fs::canonicalize(shipped).unwrap();
    wait_for(10.0, "P02 startable", || {
        let v = b.js(
            "const x = document.querySelector('#patients button[data-patient=\"P02\"]'); \
             return !!x && !x.disabled",
        );
        (v == true).then_some(())
    });
    b.click("#patients button[data-patient=\"P02\"]");
    wait_for(30.0, "P02's session policy active", || {
        active()
            .is_some_and(|a| a.ends_with("course-P02-s01.onnx"))
            .then_some(())
    });
    // Fault: the generalist taken away during the session, so that the policy daemon refuses
    // it at the session's end. The session's own file stays active: the console must start
    // nothing on it until the generalist is active again.
    let away = dir.join("generalist.away");
    std::fs::rename(shipped, &away).unwrap();
    wait_for(60.0, "P02's session to end in the console", || {
        (console_phase(&b) == "done").then_some(())
    });
    let pending = run_dir.join("console-restore-pending.json");
    wait_for(60.0, "the restore noted pending", || {
        pending.exists().then_some(())
    });
    assert!(run_dir.join("course-P02-s01.onnx").exists());
    let (code, body) = super::http(
        "POST",
        &format!("http://{addr}/api/patients/P01/start"),
        &[("Origin", &format!("http://{addr}"))],
        "",
    );
    assert!(
        code == 409 && body.contains("is not active again"),
        "{code} {body}"
    );
    // Back: the keeper's next retry makes it active and clears the note.
    std::fs::rename(&away, shipped).unwrap();
    wait_for(20.0, "the pending restore cleared", || {
        (!pending.exists()).then_some(())
    });
    wait_for(
        30.0,
        "the generalist active again after P02's session",
        || (active().map(std::path::PathBuf::from) == Some(generalist.clone())).then_some(()),
    );
    // Removed after the generalist's activation returns (the order the keeper takes).
    wait_for(10.0, "the session's policy file removed", || {
        (!run_dir.join("course-P02-s01.onnx").exists()).then_some(())
    });
    let store = ar3n_store::Store::open(&db).unwrap();
    let p2 = store.patient("P02").unwrap();
    let sessions = store.course_sessions(&p2).unwrap();
    assert_eq!(sessions.len(), 1);
    let d = store
        .personalisation_for(sessions[0].subject, 0)
        .unwrap()
        .expect("the session's decision recorded");
    assert!(!d.personalised);
    assert_eq!(
        d.reason.as_deref(),
        Some("the course's first session: no earlier session to fit")
    );
    b.goto(&format!("http://{addr}/patients/P02"));
    let page = b
        .js("return document.body.textContent")
        .as_str()
        .unwrap()
        .to_owned();
    assert!(
        page.contains("Policy by session") && page.contains("no earlier session to fit"),
        "{}",
        &page[..page.len().min(800)]
    );
    stop(up);
}
