//! Supervision of the daemons of one instance, as systemd would: readiness and watchdog
//! over each daemon's own `$NOTIFY_SOCKET`, and restarts of a daemon that dies or hangs,
//! with back-off and a limit per window (`Restart=on-failure`, `StartLimitBurst`).
//!
//! Safety does not depend on the supervisor: while a daemon is down the others hold the
//! safe state by their own rules (the device zeroes force when commands expire, the servo
//! zeroes force without device states or a live task and ramps κ to zero without fresh
//! gains, the task marks the trial interrupted). The supervisor only brings the daemon
//! back; the task restarts with `--resume`, so the session goes on where it stopped.

use anyhow::{Context, bail};
use ar3n_config::SupervisorParams;
use std::collections::VecDeque;
use std::os::unix::net::UnixDatagram;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How to start one daemon.
#[derive(Debug, Clone)]
pub struct Spec {
    pub name: &'static str,
    pub binary: &'static str,
    pub args: Vec<String>,
    /// Added to `args` when the daemon is restarted after a failure.
    pub restart_args: Vec<String>,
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
    pub daemon: &'static str,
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
    /// Restarts within the window.
    recent: VecDeque<Instant>,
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

    fn spawn(&self, spec: &Spec, restart: bool) -> anyhow::Result<(Child, UnixDatagram)> {
        let path = self.bin_dir.join(spec.binary);
        if !path.exists() {
            bail!(
                "{} not found; build the workspace (`cargo build --release --workspace`) or pass --bin-dir",
                path.display()
            );
        }
        let sock_path = self.run_dir.join(format!("{}.notify", spec.name));
        let _ = std::fs::remove_file(&sock_path);
        let socket = UnixDatagram::bind(&sock_path)
            .with_context(|| format!("cannot create the notify socket {}", sock_path.display()))?;
        socket.set_nonblocking(true)?;
        let mut cmd = Command::new(&path);
        cmd.args(&spec.args);
        if restart {
            cmd.args(&spec.restart_args);
        }
        let child = cmd
            .env("NOTIFY_SOCKET", &sock_path)
            .env("WATCHDOG_USEC", self.watchdog().as_micros().to_string())
            .stdin(Stdio::null())
            .spawn()
            .with_context(|| format!("cannot start {}", path.display()))?;
        Ok((child, socket))
    }

    /// Starts `spec` and waits until it is ready (start-up: no restarts yet).
    pub fn start(&mut self, spec: Spec, stop: &AtomicBool) -> anyhow::Result<()> {
        let (child, socket) = self.spawn(&spec, false)?;
        self.slots.push(Slot {
            spec,
            child: Some(child),
            socket: Some(socket),
            last_ping: Instant::now(),
            phase: Phase::Starting {
                since: Instant::now(),
            },
            down_since: None,
            recent: VecDeque::new(),
            restarts: 0,
        });
        let timeout = Duration::from_secs_f64(self.params.ready_timeout_s);
        let slot = self.slots.last_mut().expect("just pushed");
        let start = Instant::now();
        loop {
            if poll_notify(slot) {
                slot.phase = Phase::Running;
                return Ok(());
            }
            let child = slot.child.as_mut().expect("spawned");
            if let Some(s) = child.try_wait()? {
                slot.phase = Phase::Done(s);
                slot.child = None;
                bail!(
                    "{} exited during start-up ({})",
                    slot.spec.name,
                    describe_exit(s)
                );
            }
            if start.elapsed() > timeout || stop.load(Ordering::Relaxed) {
                bail!("{} did not become ready within {timeout:?}", slot.spec.name);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Process ids of the daemons now running (or starting), by name.
    pub fn pids(&self) -> Vec<(&'static str, u32)> {
        self.slots
            .iter()
            .filter_map(|s| s.child.as_ref().map(|c| (s.spec.name, c.id())))
            .collect()
    }

    pub fn pid(&self, name: &str) -> Option<u32> {
        self.pids()
            .into_iter()
            .find(|(n, _)| *n == name)
            .map(|(_, p)| p)
    }

    /// Is `name` running and ready?
    pub fn is_ready(&self, name: &str) -> bool {
        self.slots
            .iter()
            .any(|s| s.spec.name == name && matches!(s.phase, Phase::Running))
    }

    pub fn restarts(&self, name: &str) -> u32 {
        self.slots
            .iter()
            .find(|s| s.spec.name == name)
            .map_or(0, |s| s.restarts)
    }

    /// Schedules a restart of a slot that went away, or gives up past the limit.
    fn schedule(&mut self, i: usize, now: Instant) -> Result<Duration, usize> {
        let p = self.params;
        let window = Duration::from_secs_f64(p.restart_window_s);
        let slot = &mut self.slots[i];
        while slot
            .recent
            .front()
            .is_some_and(|t| now.duration_since(*t) > window)
        {
            slot.recent.pop_front();
        }
        if slot.recent.len() >= p.restart_limit as usize {
            return Err(slot.recent.len());
        }
        let delay_ms =
            (p.restart_delay_ms * 2f64.powi(slot.recent.len() as i32)).min(p.restart_delay_max_ms);
        let delay = Duration::from_secs_f64(delay_ms / 1e3);
        slot.recent.push_back(now);
        slot.phase = Phase::Waiting { until: now + delay };
        slot.down_since.get_or_insert(now);
        Ok(delay)
    }

    /// A slot's daemon is gone (`how`): schedule its restart and record it.
    fn went_away(&mut self, i: usize, now: Instant, hung: Option<Duration>, how: String) -> Poll {
        let name = self.slots[i].spec.name;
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
                    "{name} {}; restarting in {:.0} ms",
                    if hung.is_some() {
                        "hung and was killed"
                    } else {
                        "died"
                    },
                    restart_in.as_secs_f64() * 1e3
                );
                tracing::warn!("{name}: {how}");
                self.events.push(Event {
                    at: now,
                    daemon: name,
                    kind,
                });
                Poll::Ok
            }
            Err(restarts) => {
                self.events.push(Event {
                    at: now,
                    daemon: name,
                    kind: EventKind::GaveUp { restarts },
                });
                Poll::Failed(format!(
                    "{name}: {how}; it was restarted {restarts} times within {} s, so it is not \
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
        let watchdog = self.watchdog();
        let ready_timeout = Duration::from_secs_f64(self.params.ready_timeout_s);
        for i in 0..self.slots.len() {
            let slot = &mut self.slots[i];
            let name = slot.spec.name;
            let ready = poll_notify(slot);
            match slot.phase {
                Phase::Done(_) => continue,
                Phase::Waiting { until } => {
                    if now < until {
                        continue;
                    }
                    let spec = slot.spec.clone();
                    match self.spawn(&spec, true) {
                        Ok((child, socket)) => {
                            let slot = &mut self.slots[i];
                            slot.child = Some(child);
                            slot.socket = Some(socket);
                            slot.phase = Phase::Starting { since: now };
                            slot.last_ping = now;
                            slot.restarts += 1;
                            tracing::info!("{name}: restarted");
                        }
                        Err(e) => {
                            let p = self.went_away(i, now, None, format!("{e:#}"));
                            if let Poll::Failed(_) = p {
                                return p;
                            }
                        }
                    }
                    continue;
                }
                Phase::Starting { .. } | Phase::Running => {}
            }
            let slot = &mut self.slots[i];
            let exited = slot
                .child
                .as_mut()
                .and_then(|c| c.try_wait().ok().flatten());
            if let Some(s) = exited {
                slot.child = None;
                slot.socket = None;
                if name == "task" && s.success() {
                    slot.phase = Phase::Done(s);
                    return Poll::SessionComplete;
                }
                let how = format!("exited with {}", describe_exit(s));
                if let Poll::Failed(f) = self.went_away(i, now, None, how) {
                    return Poll::Failed(f);
                }
                continue;
            }
            match slot.phase {
                Phase::Starting { since } => {
                    if ready {
                        slot.phase = Phase::Running;
                        // A planned start (`restart_fresh`) has nothing to report.
                        if let Some(t) = slot.down_since.take() {
                            let down = now - t;
                            tracing::info!(
                                "{name} ready again, {:.0} ms after it went away",
                                down.as_secs_f64() * 1e3
                            );
                            self.events.push(Event {
                                at: now,
                                daemon: name,
                                kind: EventKind::Ready { down },
                            });
                        }
                    } else if now.duration_since(since) > ready_timeout {
                        kill_and_reap(slot);
                        let how = format!("did not become ready within {ready_timeout:?}");
                        if let Poll::Failed(f) = self.went_away(i, now, None, how) {
                            return Poll::Failed(f);
                        }
                    }
                }
                Phase::Running => {
                    let silent = now.duration_since(slot.last_ping);
                    if silent > 2 * watchdog {
                        kill_and_reap(slot);
                        let how = format!(
                            "no watchdog ping for {:.1} s (stopped or stuck)",
                            silent.as_secs_f64()
                        );
                        if let Poll::Failed(f) = self.went_away(i, now, Some(silent), how) {
                            return Poll::Failed(f);
                        }
                    }
                }
                _ => {}
            }
        }
        Poll::Ok
    }

    /// Starts the task afresh (a new session) after it completed one.
    pub fn restart_fresh(&mut self, name: &str) -> anyhow::Result<()> {
        let i = self
            .slots
            .iter()
            .position(|s| s.spec.name == name)
            .with_context(|| format!("no daemon {name}"))?;
        if let Some(c) = self.slots[i].child.as_mut() {
            stop_child(name, c);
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
    pub fn stop_all(&mut self) -> Vec<(&'static str, Option<ExitStatus>)> {
        let mut out = Vec::new();
        for slot in self.slots.iter_mut().rev() {
            let status = match (slot.child.as_mut(), &slot.phase) {
                (Some(c), _) => stop_child(slot.spec.name, c),
                (None, Phase::Done(s)) => Some(*s),
                (None, _) => None,
            };
            slot.child = None;
            if let Some(s) = status {
                slot.phase = Phase::Done(s);
            }
            out.push((slot.spec.name, status));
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

fn stop_child(name: &str, c: &mut Child) -> Option<ExitStatus> {
    if let Ok(Some(s)) = c.try_wait() {
        return Some(s);
    }
    // SAFETY: sending a signal to our own child; SIGCONT first, in case it was stopped.
    unsafe {
        libc::kill(c.id() as i32, libc::SIGCONT);
        libc::kill(c.id() as i32, libc::SIGTERM);
    }
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(5) {
        if let Ok(Some(s)) = c.try_wait() {
            return Some(s);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    tracing::warn!("{name} did not stop within 5 s; killing it");
    let _ = c.kill();
    c.wait().ok()
}

/// Where the daemon binaries are: `--bin-dir`, or beside this executable.
pub fn bin_dir(arg: Option<&Path>) -> anyhow::Result<PathBuf> {
    match arg {
        Some(d) => Ok(d.to_path_buf()),
        None => Ok(std::env::current_exe()?
            .parent()
            .context("the ar3n executable has no directory")?
            .to_path_buf()),
    }
}
