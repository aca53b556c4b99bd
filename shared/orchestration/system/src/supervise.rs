//! Supervision of the daemons of one instance, as systemd would: readiness and watchdog
//! over each daemon's own `$NOTIFY_SOCKET`, and restarts of a daemon that dies or hangs,
//! with back-off and a limit per window (`Restart=on-failure`, `StartLimitBurst`).
//!
//! Safety does not depend on the supervisor: while a daemon is down the others hold the
//! safe state by their own rules (the device zeroes force when commands expire, the servo
//! zeroes force without device states or a live task and ramps κ to zero without fresh
//! gains, the task marks the trial interrupted). The supervisor only brings the daemon
//! back; the task restarts with `--resume`, so the session goes on where it stopped.

use ar3n_config::SupervisorParams;
use ar3n_msg::Daemon;
use std::os::unix::net::UnixDatagram;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

mod restart;

pub use restart::{RestartPolicy, RestartSchedule};

/// How to start one daemon.
/// Why a daemon could not be started.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(
        "{} not found; build the workspace (`cargo build --release --workspace`) or pass --bin-dir",
        .0.display()
    )]
    NotFound(PathBuf),
    #[error("cannot create the notify socket {}: {source}", path.display())]
    Socket {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot start {}: {source}", path.display())]
    Spawn {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{daemon} exited during start-up ({status})")]
    Exited { daemon: Daemon, status: String },
    #[error("{daemon} did not become ready within {timeout:?}")]
    NotReady { daemon: Daemon, timeout: Duration },
    #[error("waiting for {daemon}: {source}")]
    Wait {
        daemon: Daemon,
        source: std::io::Error,
    },
    #[error("no daemon {0} is supervised")]
    Unknown(Daemon),
    #[error("the directory of the ar3n executable: {0}; pass --bin-dir")]
    BinDir(String),
}

#[derive(Debug, Clone)]
pub struct Spec {
    pub daemon: Daemon,
    pub binary: &'static str,
    pub args: Vec<String>,
    /// Added to `args` when the daemon is restarted after a failure.
    pub restart_args: Vec<String>,
    /// How long it may take to become ready, when longer than `supervisor.ready_timeout_s`
    /// (the Touch waits for calibration).
    pub ready_timeout_s: Option<f64>,
}

pub fn describe_exit(s: ExitStatus) -> String {
    match (s.code(), s.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(sig)) => format!("signal {sig} ({})", signal_name(sig)),
        _ => "unknown status".into(),
    }
}

fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGKILL => "SIGKILL",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        _ => "signal",
    }
}

/// What happened to a daemon, for the log and the soak report.
#[derive(Debug, Clone)]
pub struct Event {
    pub at: Instant,
    pub daemon: Daemon,
    pub kind: EventKind,
}

#[derive(Debug, Clone, PartialEq)]
pub enum EventKind {
    /// Exited with a failure (or was killed); a restart follows after `restart_in`.
    Died { how: String, restart_in: Duration },
    /// No watchdog ping for two intervals: killed; a restart follows.
    Hung {
        silent: Duration,
        restart_in: Duration,
    },
    /// Restarted and ready again, `down` after it went away.
    Ready { down: Duration },
    /// Too many restarts in the window: the system stops.
    GaveUp { restarts: usize },
}

enum Phase {
    Running,
    Starting { since: Instant },
    Waiting { until: Instant },
    Done(ExitStatus),
}

struct Slot {
    spec: Spec,
    child: Option<Child>,
    socket: Option<UnixDatagram>,
    last_ping: Instant,
    phase: Phase,
    /// When it went away (for the down time of its next `Ready`).
    down_since: Option<Instant>,
    schedule: RestartSchedule,
    restarts: u32,
}

/// What `poll` saw.
pub enum Poll {
    /// Everything running, or coming back.
    Ok,
    /// The task finished its session (exit code 0).
    SessionComplete,
    /// A daemon cannot be brought back: the reason.
    Failed(String),
}

pub struct Supervisor {
    params: SupervisorParams,
    bin_dir: PathBuf,
    run_dir: PathBuf,
    slots: Vec<Slot>,
    pub events: Vec<Event>,
}

impl Supervisor {
    pub fn new(params: SupervisorParams, bin_dir: PathBuf, run_dir: PathBuf) -> Supervisor {
        Supervisor {
            params,
            bin_dir,
            run_dir,
            slots: Vec::new(),
            events: Vec::new(),
        }
    }

    fn watchdog(&self) -> Duration {
        Duration::from_secs_f64(self.params.watchdog_s)
    }

    fn ready_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.params.ready_timeout_s)
    }

    fn spawn(&self, spec: &Spec, restart: bool) -> Result<(Child, UnixDatagram), StartError> {
        let path = self.bin_dir.join(spec.binary);
        if !path.exists() {
            return Err(StartError::NotFound(path));
        }
        let sock_path = self.run_dir.join(format!("{}.notify", spec.daemon));
        let _ = std::fs::remove_file(&sock_path);
        let socket = UnixDatagram::bind(&sock_path)
            .and_then(|s| s.set_nonblocking(true).map(|()| s))
            .map_err(|source| StartError::Socket {
                path: sock_path.clone(),
                source,
            })?;
        let mut cmd = Command::new(&path);
        cmd.args(&spec.args);
        if restart {
            cmd.args(&spec.restart_args);
        }
        // A launcher killed (-9, or its terminal gone) takes its daemons with it: each gets
        // SIGTERM and stops as it would on a stop (the servo ramps the force to zero), and
        // no orphan runs on beside the next launch on the instance. The signal follows the
        // thread that spawned: the supervisor spawns from the launcher's main thread, which
        // lives as long as it does.
        let parent = std::process::id() as libc::pid_t;
        // SAFETY: between fork and exec only async-signal-safe calls (prctl, getppid, raise).
        unsafe {
            use std::os::unix::process::CommandExt;
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The launcher died before the prctl: no signal would come.
                if libc::getppid() != parent {
                    libc::raise(libc::SIGTERM);
                }
                Ok(())
            });
        }
        let child = cmd
            .env("NOTIFY_SOCKET", &sock_path)
            .env("WATCHDOG_USEC", self.watchdog().as_micros().to_string())
            .stdin(Stdio::null())
            .spawn()
            .map_err(|source| StartError::Spawn {
                path: path.clone(),
                source,
            })?;
        Ok((child, socket))
    }

    /// Starts `spec` and waits until it is ready (start-up: no restarts yet).
    pub fn start(&mut self, spec: Spec, stop: &AtomicBool) -> Result<(), StartError> {
        let (child, socket) = self.spawn(&spec, false)?;
        let spec_timeout = spec.ready_timeout_s;
        self.slots.push(Slot {
            spec,
            child: Some(child),
            socket: Some(socket),
            last_ping: Instant::now(),
            phase: Phase::Starting {
                since: Instant::now(),
            },
            down_since: None,
            schedule: RestartSchedule::new(RestartPolicy::from_params(&self.params)),
            restarts: 0,
        });
        let timeout = spec_timeout.map_or(self.ready_timeout(), Duration::from_secs_f64);
        let slot = self.slots.last_mut().expect("just pushed");
        let start = Instant::now();
        loop {
            if poll_notify(slot) {
                slot.phase = Phase::Running;
                return Ok(());
            }
            let child = slot.child.as_mut().expect("spawned");
            let daemon = slot.spec.daemon;
            let exited = child
                .try_wait()
                .map_err(|source| StartError::Wait { daemon, source })?;
            if let Some(s) = exited {
                slot.phase = Phase::Done(s);
                slot.child = None;
                return Err(StartError::Exited {
                    daemon,
                    status: describe_exit(s),
                });
            }
            if start.elapsed() > timeout || stop.load(Ordering::Relaxed) {
                return Err(StartError::NotReady { daemon, timeout });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Process ids of the daemons now running (or starting).
    pub fn pids(&self) -> Vec<(Daemon, u32)> {
        self.slots
            .iter()
            .filter_map(|s| s.child.as_ref().map(|c| (s.spec.daemon, c.id())))
            .collect()
    }

    pub fn pid(&self, daemon: Daemon) -> Option<u32> {
        self.pids()
            .into_iter()
            .find(|(d, _)| *d == daemon)
            .map(|(_, p)| p)
    }

    /// Is `daemon` running and ready?
    pub fn is_ready(&self, daemon: Daemon) -> bool {
        self.slots
            .iter()
            .any(|s| s.spec.daemon == daemon && matches!(s.phase, Phase::Running))
    }

    /// Are all of `daemons` running and ready?
    pub fn all_ready(&self, daemons: &[Daemon]) -> bool {
        daemons.iter().all(|d| self.is_ready(*d))
    }

    pub fn restarts(&self, daemon: Daemon) -> u32 {
        self.slots
            .iter()
            .find(|s| s.spec.daemon == daemon)
            .map_or(0, |s| s.restarts)
    }

    /// Schedules a restart of a slot that went away, or gives up past the limit.
    fn schedule(&mut self, i: usize, now: Instant) -> Result<Duration, usize> {
        let slot = &mut self.slots[i];
        let delay = slot.schedule.next(now)?;
        slot.phase = Phase::Waiting { until: now + delay };
        slot.down_since.get_or_insert(now);
        Ok(delay)
    }

    /// A slot's daemon is gone (`how`): schedule its restart and record it.
    fn went_away(&mut self, i: usize, now: Instant, hung: Option<Duration>, how: String) -> Poll {
        let daemon = self.slots[i].spec.daemon;
        match self.schedule(i, now) {
            Ok(restart_in) => {
                let kind = match hung {
                    Some(silent) => EventKind::Hung { silent, restart_in },
                    None => EventKind::Died {
                        how: how.clone(),
                        restart_in,
                    },
                };
                tracing::warn!(
                    "{daemon} {}; restarting in {:.0} ms",
                    if hung.is_some() {
                        "hung and was killed"
                    } else {
                        "died"
                    },
                    restart_in.as_secs_f64() * 1e3
                );
                tracing::warn!("{daemon}: {how}");
                self.events.push(Event {
                    at: now,
                    daemon,
                    kind,
                });
                Poll::Ok
            }
            Err(restarts) => {
                self.events.push(Event {
                    at: now,
                    daemon,
                    kind: EventKind::GaveUp { restarts },
                });
                Poll::Failed(format!(
                    "{daemon}: {how}; it was restarted {restarts} times within {} s, so it is not \
                     restarted again (supervisor.restart_limit). The device zeroes force once \
                     commands expire and the servo holds zero force without device states",
                    self.params.restart_window_s
                ))
            }
        }
    }

    /// One supervision step: notifications, exits, watchdogs and due restarts.
    pub fn poll(&mut self) -> Poll {
        let now = Instant::now();
        for i in 0..self.slots.len() {
            let ready = poll_notify(&mut self.slots[i]);
            let step = match self.slots[i].phase {
                Phase::Done(_) => None,
                Phase::Waiting { until } if now < until => None,
                Phase::Waiting { .. } => self.restart_due(i, now),
                Phase::Starting { .. } | Phase::Running => self.check(i, now, ready),
            };
            if let Some(p) = step {
                return p;
            }
        }
        Poll::Ok
    }

    /// Starts the daemon of a slot whose restart delay is over; `Some` ends the poll.
    fn restart_due(&mut self, i: usize, now: Instant) -> Option<Poll> {
        let spec = self.slots[i].spec.clone();
        match self.spawn(&spec, true) {
            Ok((child, socket)) => {
                let slot = &mut self.slots[i];
                slot.child = Some(child);
                slot.socket = Some(socket);
                slot.phase = Phase::Starting { since: now };
                slot.last_ping = now;
                slot.restarts += 1;
                tracing::info!("{}: restarted", spec.daemon);
                None
            }
            Err(e) => self.failed(i, now, None, format!("{e:#}")),
        }
    }

    /// `went_away`, as the answer of a poll step: `Some` only when supervision gives up.
    fn failed(
        &mut self,
        i: usize,
        now: Instant,
        hung: Option<Duration>,
        how: String,
    ) -> Option<Poll> {
        match self.went_away(i, now, hung, how) {
            Poll::Failed(f) => Some(Poll::Failed(f)),
            _ => None,
        }
    }

    /// A starting or running slot: its exit, its readiness, its watchdog.
    fn check(&mut self, i: usize, now: Instant, ready: bool) -> Option<Poll> {
        let watchdog = self.watchdog();
        let ready_timeout = self.ready_timeout();
        let slot = &mut self.slots[i];
        let daemon = slot.spec.daemon;
        let exited = slot
            .child
            .as_mut()
            .and_then(|c| c.try_wait().ok().flatten());
        if let Some(s) = exited {
            slot.child = None;
            slot.socket = None;
            if daemon == Daemon::Task && s.success() {
                slot.phase = Phase::Done(s);
                return Some(Poll::SessionComplete);
            }
            if s.code() == Some(i32::from(ar3n_daemon::EXIT_NEEDS_OPERATOR)) {
                slot.phase = Phase::Done(s);
                return Some(Poll::Failed(format!(
                    "{daemon} stopped on a fault that needs the operator (exit code {}): not \
                     restarted; its log says why",
                    ar3n_daemon::EXIT_NEEDS_OPERATOR
                )));
            }
            return self.failed(i, now, None, format!("exited with {}", describe_exit(s)));
        }
        let ready_timeout = slot
            .spec
            .ready_timeout_s
            .map_or(ready_timeout, Duration::from_secs_f64);
        match slot.phase {
            Phase::Starting { .. } if ready => {
                slot.phase = Phase::Running;
                // A planned start (`restart_fresh`) has nothing to report.
                if let Some(t) = slot.down_since.take() {
                    let down = now - t;
                    tracing::info!(
                        "{daemon} ready again, {:.0} ms after it went away",
                        down.as_secs_f64() * 1e3
                    );
                    self.events.push(Event {
                        at: now,
                        daemon,
                        kind: EventKind::Ready { down },
                    });
                }
                None
            }
            Phase::Starting { since } if now.duration_since(since) > ready_timeout => {
                kill_and_reap(slot);
                let how = format!("did not become ready within {ready_timeout:?}");
                self.failed(i, now, None, how)
            }
            Phase::Running if now.duration_since(slot.last_ping) > 2 * watchdog => {
                let silent = now.duration_since(slot.last_ping);
                kill_and_reap(slot);
                let how = format!(
                    "no watchdog ping for {:.1} s (stopped or stuck)",
                    silent.as_secs_f64()
                );
                self.failed(i, now, Some(silent), how)
            }
            _ => None,
        }
    }

    /// Starts the daemon afresh (the task: a new session) after it completed.
    pub fn restart_fresh(&mut self, daemon: Daemon) -> Result<(), StartError> {
        let i = self
            .slots
            .iter()
            .position(|s| s.spec.daemon == daemon)
            .ok_or(StartError::Unknown(daemon))?;
        if let Some(c) = self.slots[i].child.as_mut() {
            stop_child(daemon, c);
        }
        let spec = self.slots[i].spec.clone();
        let (child, socket) = self.spawn(&spec, false)?;
        let slot = &mut self.slots[i];
        slot.child = Some(child);
        slot.socket = Some(socket);
        slot.phase = Phase::Starting {
            since: Instant::now(),
        };
        slot.last_ping = Instant::now();
        Ok(())
    }

    /// Stops every daemon in reverse start order (SIGTERM, then SIGKILL after 5 s): the task
    /// marks an unfinished trial interrupted, the servo stops commanding, the device stops
    /// last. Returns how each ended.
    pub fn stop_all(&mut self) -> Vec<(Daemon, Option<ExitStatus>)> {
        let mut out = Vec::new();
        for slot in self.slots.iter_mut().rev() {
            let status = match (slot.child.as_mut(), &slot.phase) {
                (Some(c), _) => stop_child(slot.spec.daemon, c),
                (None, Phase::Done(s)) => Some(*s),
                (None, _) => None,
            };
            slot.child = None;
            if let Some(s) = status {
                slot.phase = Phase::Done(s);
            }
            out.push((slot.spec.daemon, status));
        }
        out
    }
}

/// Reads pending notifications; returns true if READY=1 was among them.
fn poll_notify(slot: &mut Slot) -> bool {
    let Some(socket) = slot.socket.as_ref() else {
        return false;
    };
    let mut buf = [0u8; 4096];
    let mut ready = false;
    while let Ok(n) = socket.recv(&mut buf) {
        let text = String::from_utf8_lossy(&buf[..n]);
        for line in text.lines() {
            match line {
                "READY=1" => ready = true,
                "WATCHDOG=1" => slot.last_ping = Instant::now(),
                _ => {}
            }
        }
    }
    if ready {
        slot.last_ping = Instant::now();
    }
    ready
}

fn kill_and_reap(slot: &mut Slot) {
    if let Some(mut c) = slot.child.take() {
        let _ = c.kill();
        let _ = c.wait();
    }
    slot.socket = None;
}

fn stop_child(daemon: Daemon, c: &mut Child) -> Option<ExitStatus> {
    crate::process::stop(daemon.name(), c, Duration::from_secs(5))
}

/// Where the daemon binaries are: `--bin-dir`, or beside this executable.
pub fn bin_dir(arg: Option<&Path>) -> Result<PathBuf, StartError> {
    match arg {
        Some(d) => Ok(d.to_path_buf()),
        None => {
            let exe = std::env::current_exe().map_err(|e| StartError::BinDir(e.to_string()))?;
            exe.parent()
                .map(Path::to_path_buf)
                .ok_or_else(|| StartError::BinDir(format!("{} has none", exe.display())))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::net::UnixDatagram;

    const FAKE: &str = "supervise::tests::fake_daemon";

    /// Not a test of its own: the daemon the supervisor tests start (this test binary, run
    /// with this test's name and `--ignored`). It reports ready on its `$NOTIFY_SOCKET`;
    /// first started, it dies with exit code 1 after 200 ms; restarted (its restart
    /// argument), it pings the watchdog until it is killed.
    #[test]
    #[ignore = "the fake daemon of the supervisor tests, which start it"]
    fn fake_daemon() {
        let Some(socket) = std::env::var_os("NOTIFY_SOCKET") else {
            return;
        };
        let tx = UnixDatagram::unbound().unwrap();
        tx.send_to(b"READY=1", &socket).unwrap();
        if std::env::args().any(|a| a == "restarted") {
            loop {
                let _ = tx.send_to(b"WATCHDOG=1", &socket);
                std::thread::sleep(Duration::from_millis(100));
            }
        }
        std::thread::sleep(Duration::from_millis(200));
        std::process::exit(1);
    }

    /// Supervision steps until `until` says what it waited for; panics after 20 s.
    fn poll_until<T>(
        sup: &mut Supervisor,
        what: &str,
        mut until: impl FnMut(&Supervisor, &Poll) -> Option<T>,
    ) -> T {
        let start = Instant::now();
        loop {
            let p = sup.poll();
            if let Some(t) = until(sup, &p) {
                return t;
            }
            if let Poll::Failed(f) = &p {
                panic!("supervision failed while waiting for {what}: {f}");
            }
            assert!(
                start.elapsed() < Duration::from_secs(20),
                "no {what} in 20 s: {:?}",
                sup.events
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    #[test]
    fn a_daemon_that_dies_is_restarted_after_its_delay_and_past_the_limit_supervision_gives_up() {
        let exe = std::env::current_exe().unwrap();
        let run_dir = std::env::temp_dir().join(format!("ar3n-supervise-{}", std::process::id()));
        std::fs::create_dir_all(&run_dir).unwrap();
        let params = SupervisorParams {
            restart_limit: 1,
            restart_window_s: 60.0,
            restart_delay_ms: 50.0,
            restart_delay_max_ms: 200.0,
            watchdog_s: 2.0,
            ready_timeout_s: 10.0,
        };
        let mut sup = Supervisor::new(params, exe.parent().unwrap().to_path_buf(), run_dir.clone());
        let name: &'static str = Box::leak(
            exe.file_name()
                .unwrap()
                .to_string_lossy()
                .into_owned()
                .into_boxed_str(),
        );
        let spec = Spec {
            daemon: Daemon::Servo,
            binary: name,
            args: ["--exact", FAKE, "--ignored", "--nocapture", "--quiet"]
                .map(String::from)
                .to_vec(),
            restart_args: vec!["restarted".into()],
            ready_timeout_s: None,
        };
        sup.start(spec, &AtomicBool::new(false))
            .expect("the fake reports ready");
        assert!(sup.is_ready(Daemon::Servo));
        // It dies: recorded with how, and restarted after the first delay.
        let how = poll_until(&mut sup, "its death", |s, _| {
            s.events.iter().find_map(|e| match &e.kind {
                EventKind::Died { how, restart_in } => Some((how.clone(), *restart_in)),
                _ => None,
            })
        });
        assert_eq!(
            how,
            ("exited with exit code 1".into(), Duration::from_millis(50))
        );
        let down = poll_until(&mut sup, "its restart", |s, _| {
            s.events.iter().find_map(|e| match e.kind {
                EventKind::Ready { down } => Some(down),
                _ => None,
            })
        });
        assert!(
            down >= Duration::from_millis(50),
            "ready again after {down:?}"
        );
        assert_eq!(sup.restarts(Daemon::Servo), 1);
        assert!(sup.is_ready(Daemon::Servo));
        // Killed again within the window: one restart is the limit, so supervision gives up.
        let pid = sup.pid(Daemon::Servo).unwrap();
        // SAFETY: our own child.
        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
        let failed = poll_until(&mut sup, "giving up", |_, p| match p {
            Poll::Failed(f) => Some(f.clone()),
            _ => None,
        });
        assert!(
            failed.contains("signal 9 (SIGKILL)") && failed.contains("not restarted again"),
            "{failed}"
        );
        assert!(matches!(
            sup.events.last().unwrap().kind,
            EventKind::GaveUp { restarts: 1 }
        ));
        let _ = sup.stop_all();
        let _ = std::fs::remove_dir_all(run_dir);
    }
}
