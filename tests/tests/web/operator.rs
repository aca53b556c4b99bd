//! The operator's buttons and keys in the console, checked on a subject's session; again on
//! a spare subject when a host stall cut a trial before the check could see it.

use super::{
    choose_subject, console_phase, ended_in_console, recorded, stall_cut, trials, try_recorded,
};
use ar3n_session::OperatorAction::{self, Paused, Skipped, Stopped};
use ar3n_system_tests::browser::Browser;
use ar3n_system_tests::{Interruption, wait_for};
use std::path::Path;

/// `check` on the first of `subjects` whose session no host stall cut: a check of what an
/// operator's click does to a trial fails when a stall ended that trial first (the task
/// rightly interrupts it), and then it is made again on the next subject.
/// A failure with no stall-cut trial is the check's own.
pub fn unless_stall_cut(
    b: &Browser,
    db: &Path,
    subjects: [&str; 2],
    what: &str,
    check: fn(&Browser, &Path, &str),
) {
    let mut last = None;
    for code in subjects {
        let tried = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| check(b, db, code)));
        let Err(failure) = tried else { return };
        // The session ended first, so that every trial it ran is in the recording.
        if !matches!(console_phase(b).as_str(), "idle" | "done") {
            b.click("#stop");
        }
        wait_for(30.0, "the failed check's session to end", || {
            matches!(console_phase(b).as_str(), "idle" | "done").then_some(())
        });
        // Every trial the task ended, once written. (A console still showing the session
        // before claims more trials than this one's: then what is written is judged.)
        let rows =
            try_recorded(db, code, ended_in_console(b), 30.0).unwrap_or_else(|| trials(db, code));
        if !rows.iter().any(stall_cut) {
            std::panic::resume_unwind(failure);
        }
        eprintln!("{what} on {code}: a host stall cut a trial ({rows:?}); again on the next");
        last = Some(failure);
    }
    eprintln!("{what}: a host stall cut a trial of each of {subjects:?}; the last failure:");
    std::panic::resume_unwind(last.expect("a subject tried"));
}

/// Stop during the assisted trial, with the force on: the click's time to zero force.
pub fn stop_measured(b: &Browser, db: &Path, code: &str) {
    choose_subject(b, code);
    b.click("#start");
    wait_for(60.0, "the assisted trial pushing", || {
        let info = b
            .js("return document.getElementById('trialinfo').textContent")
            .to_string();
        // (The words stay from the session before until this one's first trial.)
        let ended = || trials(db, code).iter().any(|r| r.0 == 2);
        assert!(
            !(info.contains("trial 3 of 3") && ended()),
            "the assisted trial ended before it was seen pushing"
        );
        let f = b.js("return window.ar3nForce()").as_f64().unwrap_or(0.0);
        (console_phase(b) == "running" && info.contains("trial 2 of 3") && f > 0.05).then_some(())
    });
    b.click("#stop");
    let timing = wait_for(10.0, "the stop's zero force", || {
        let v = b.js("return window.ar3nStop");
        v["click_to_zero_ms"]
            .as_f64()
            .map(|c| (c, v["arrival_to_zero_ms"].as_f64().unwrap()))
    });
    eprintln!(
        "stop: click to zero force {:.1} ms, arrival at the server to zero {:.1} ms",
        timing.0, timing.1
    );
    assert!(timing.1 >= 0.0 && timing.0 >= timing.1, "{timing:?}");
    wait_for(10.0, "the session stopped", || {
        (console_phase(b) == "idle").then_some(())
    });
    // Trial 1 ended whole, trial 2 by the stop.
    let ended = ended_in_console(b);
    assert_eq!(ended, 2, "the console's count of ended trials");
    let rows = recorded(db, code, ended);
    let t2 = rows
        .iter()
        .find(|r| r.0 == 2)
        .unwrap_or_else(|| panic!("{rows:?}"));
    assert_eq!(
        t2.2.as_ref().and_then(Interruption::operator),
        Some(Stopped),
        "{rows:?}"
    );
    assert!(
        rows.iter().all(|r| r.0 != 3),
        "a stopped session ran on: {rows:?}"
    );
}

/// P pauses the first trial, Resume goes on with the next, Skip skips it, Escape stops.
pub fn pause_resume_skip_by_keys(b: &Browser, db: &Path, code: &str) {
    choose_subject(b, code);
    b.click("#start");
    wait_for(30.0, "the first trial running", || {
        (console_phase(b) == "running").then_some(())
    });
    b.keys("body", "p");
    wait_for(10.0, "paused", || {
        (console_phase(b) == "paused").then_some(())
    });
    b.click("#resume");
    wait_for(30.0, "the second trial running", || {
        let info = b
            .js("return document.getElementById('trialinfo').textContent")
            .to_string();
        (console_phase(b) == "running" && info.contains("trial 2 of 3")).then_some(())
    });
    b.click("#skip");
    wait_for(30.0, "the third trial", || {
        let info = b
            .js("return document.getElementById('trialinfo').textContent")
            .to_string();
        info.contains("trial 3 of 3").then_some(())
    });
    b.keys("body", "\u{E00C}");
    wait_for(10.0, "stopped by Escape", || {
        (console_phase(b) == "idle").then_some(())
    });
    // Trial 1 paused, trial 2 skipped, trial 3 stopped if it had begun.
    let ended = ended_in_console(b);
    assert!(ended >= 2, "the console counts {ended} trials ended");
    let why: Vec<Option<OperatorAction>> = recorded(db, code, ended)
        .into_iter()
        .map(|r| r.2.as_ref().and_then(Interruption::operator))
        .collect();
    assert_eq!(why[0], Some(Paused), "{why:?}");
    assert_eq!(why[1], Some(Skipped), "{why:?}");
    if let Some(third) = why.get(2) {
        assert_eq!(*third, Some(Stopped), "{why:?}");
    }
}
