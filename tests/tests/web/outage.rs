//! The console's daemon stopped (SIGSTOP) and killed (-9) while a browser holds the console
//! and the patient display: the loops and the recording never notice, both pages go on
//! when it is back, and an operator stop answered just before the kill still reaches the
//! servo.

use super::{choose_subject, console_phase, stall_cut, trials, up_console};
use ar3n_session::OperatorAction::Stopped;
use ar3n_system_tests::browser::Browser;
use ar3n_system_tests::{Interruption, System, wait_for};
use std::time::Duration;

/// The pid of `instance`'s web daemon, from /proc.
pub(super) fn web_pid(instance: &str) -> Option<u32> {
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: u32 = e.file_name().to_str()?.parse().ok()?;
        let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
        let args: Vec<&[u8]> = cmd.split(|b| *b == 0).collect();
        let ours = args.first()?.ends_with(b"ar3n-web")
            && args
                .windows(2)
                .any(|w| w[0] == b"--instance" && w[1] == instance.as_bytes());
        ours.then_some(pid)
    })
}

pub(super) fn signal(pid: u32, sig: i32) {
    // SAFETY: signalling the web daemon of this test's own instance.
    assert_eq!(
        unsafe { libc::kill(pid as i32, sig) },
        0,
        "signal {sig} to {pid}"
    );
}

/// A free port for the console: the pages must find it again at the same address after
/// the daemon's restart.
pub(super) fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// States the patient display has drawn so far.
fn frames(b: &Browser) -> u64 {
    b.js("return window.ar3nLatency().count")
        .as_u64()
        .unwrap_or(0)
}

pub fn the_web_daemon_stopped_and_killed() {
    let _alone = ar3n_system_tests::machine_alone();
    let sys = System::new("web-outage");
    let db = super::study(sys.dir.path(), 1);
    let listen = format!("127.0.0.1:{}", free_port());
    let (up, addr) = up_console(&sys, &db, &listen, &[]);
    let name = sys.instance.name().to_owned();
    let b = Browser::new(1024, 700);
    let (console, patient) = super::console_and_display(&b, &addr);
    choose_subject(&b, "S01");
    b.click("#start");
    wait_for(60.0, "the first trial running", || {
        (console_phase(&b) == "running").then_some(())
    });

    // Stopped for 2.5 s (under the supervisor's watchdog of two 2 s intervals).
    let pid = wait_for(10.0, "the web daemon's pid", || web_pid(&name));
    b.switch(&patient);
    signal(pid, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(2500));
    signal(pid, libc::SIGCONT);
    let drawn = frames(&b);
    wait_for(20.0, "the patient display drawing new states again", || {
        (frames(&b) > drawn + 50).then_some(())
    });
    assert_eq!(web_pid(&name), Some(pid), "the stopped daemon was replaced");

    // A stop answered by the console's daemon, then the daemon killed at once.
    b.switch(&console);
    wait_for(60.0, "a trial running", || {
        (console_phase(&b) == "running").then_some(())
    });
    let answer = b.js("return post('/api/command/stop').then(r => JSON.stringify(r))");
    signal(pid, libc::SIGKILL);
    eprintln!("the stop's answer: {answer}");
    let back = wait_for(30.0, "the web daemon restarted", || {
        web_pid(&name).filter(|p| *p != pid)
    });
    // Both pages reconnect by themselves to the new daemon at the same address.
    wait_for(30.0, "the console reconnected, the session stopped", || {
        (b.js("return AR3N.connected") == true && console_phase(&b) == "idle").then_some(())
    });
    b.switch(&patient);
    let drawn = frames(&b);
    wait_for(30.0, "the patient display reconnected", || {
        (b.js("return AR3N.connected") == true && frames(&b) > drawn).then_some(())
    });
    eprintln!("web daemon {pid} stopped, continued and killed; {back} serves the pages");

    // The stop reached the servo: the trial it hit ended by it, none ran after it. Every
    // other trial, through the stop and the kill, was recorded whole and not interrupted
    // (unless a host stall cut it, which the task rightly does).
    let rows = wait_for(30.0, "the stopped trial recorded", || {
        let rows = trials(&db, "S01");
        rows.iter()
            .any(|r| r.2.as_ref().and_then(Interruption::operator) == Some(Stopped))
            .then_some(rows)
    });
    let stopped = rows
        .iter()
        .position(|r| r.2.as_ref().and_then(Interruption::operator) == Some(Stopped))
        .unwrap();
    assert_eq!(
        stopped,
        rows.len() - 1,
        "a trial ran after the stop: {rows:?}"
    );
    for r in &rows[..stopped] {
        assert!((!r.1 || stall_cut(r)) && r.3 == r.4, "{r:?}");
    }
    assert_eq!(rows[stopped].3, rows[stopped].4, "{rows:?}");
    super::stop(up);
    // Only the web daemon was restarted.
    let log = std::fs::read_to_string(sys.dir.path().join("up.log")).unwrap();
    let restarts: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("; restarting in"))
        .collect();
    assert!(
        restarts.len() == 1 && restarts[0].contains("web"),
        "{restarts:?}"
    );
}
