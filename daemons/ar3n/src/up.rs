//! `ar3n up`: the whole system as child processes on one isolated instance.
//!
//! Each daemon gets its own `$NOTIFY_SOCKET`, so readiness and the watchdog follow the
//! same sd_notify protocol as under systemd. The supervisor reaps its children; when one
//! dies or hangs, the system is already safe by its own rules (the device zeroes force
//! when commands expire, the servo zeroes force when device states stop), and `ar3n up`
//! reports it, stops the rest and exits non-zero.

use anyhow::{Context, bail};
use ar3n_config::SystemConfig;
use ar3n_msg::Instance;
use ar3n_task::TrialSummary;
use ar3n_task::session::Session;
use std::os::unix::net::UnixDatagram;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct Args {
    /// Session file (TOML); a short built-in session when absent.
    #[arg(long)]
    session: Option<PathBuf>,
    /// System configuration file (TOML), given to every daemon.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Stop after this long even if the session has not finished (e.g. `30s`, `10m`).
    #[arg(long, value_parser = humantime::parse_duration)]
    duration: Option<Duration>,
    /// No live status line; only logs and the final report.
    #[arg(long)]
    headless: bool,
    /// The instance name: its iceoryx2 services and run directory are its own.
    #[arg(long, default_value = "main")]
    instance: String,
    /// A policy file for the policy daemon to start with; without `--session`, a trial with
    /// `assistance = "policy"` is added to the default session. Default: the shipped
    /// `policies/ar3n-default.onnx` when it exists under the working directory.
    #[arg(long)]
    policy: Option<PathBuf>,
    /// Start the policy daemon without a policy (κ stays at zero in policy trials).
    #[arg(long, conflicts_with = "policy")]
    no_policy: bool,
    /// Where the daemon binaries are; default: beside this `ar3n`.
    #[arg(long)]
    bin_dir: Option<PathBuf>,
}

/// Watchdog interval given to every daemon.
const WATCHDOG: Duration = Duration::from_secs(2);
const READY_TIMEOUT: Duration = Duration::from_secs(15);

struct Daemon {
    name: &'static str,
    child: Child,
    socket: UnixDatagram,
    last_ping: Instant,
    exited: Option<ExitStatus>,
}

fn describe_exit(s: ExitStatus) -> String {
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

/// Holds an exclusive lock on the instance's run directory for as long as it lives.
struct InstanceLock(#[allow(dead_code)] std::fs::File);

fn lock_instance(instance: &Instance) -> anyhow::Result<InstanceLock> {
    use std::os::fd::AsRawFd;
    let path = instance.run_dir().join("up.lock");
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    // SAFETY: flock on an open descriptor.
    if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        bail!(
            "instance `{}` is already running (its lock {} is held); stop it or choose another --instance",
            instance.name(),
            path.display()
        );
    }
    Ok(InstanceLock(f))
}

fn spawn(
    bin_dir: &Path,
    name: &'static str,
    binary: &str,
    args: &[String],
    run_dir: &Path,
) -> anyhow::Result<Daemon> {
    let path = bin_dir.join(binary);
    if !path.exists() {
        bail!(
            "{} not found; build the workspace (`cargo build --release --workspace`) or pass --bin-dir",
            path.display()
        );
    }
    let sock_path = run_dir.join(format!("{name}.notify"));
    let _ = std::fs::remove_file(&sock_path);
    let socket = UnixDatagram::bind(&sock_path)
        .with_context(|| format!("cannot create the notify socket {}", sock_path.display()))?;
    socket.set_nonblocking(true)?;
    let child = Command::new(&path)
        .args(args)
        .env("NOTIFY_SOCKET", &sock_path)
        .env("WATCHDOG_USEC", WATCHDOG.as_micros().to_string())
        .stdin(Stdio::null())
        .spawn()
        .with_context(|| format!("cannot start {}", path.display()))?;
    Ok(Daemon {
        name,
        child,
        socket,
        last_ping: Instant::now(),
        exited: None,
    })
}

impl Daemon {
    /// Reads pending notifications; returns true if READY=1 was among them.
    fn poll_notify(&mut self) -> bool {
        let mut buf = [0u8; 4096];
        let mut ready = false;
        while let Ok(n) = self.socket.recv(&mut buf) {
            let text = String::from_utf8_lossy(&buf[..n]);
            for line in text.lines() {
                match line {
                    "READY=1" => ready = true,
                    "WATCHDOG=1" => self.last_ping = Instant::now(),
                    _ => {}
                }
            }
        }
        if ready {
            self.last_ping = Instant::now();
        }
        ready
    }

    fn wait_ready(&mut self, stop: &AtomicBool) -> anyhow::Result<()> {
        let start = Instant::now();
        loop {
            if self.poll_notify() {
                return Ok(());
            }
            if let Some(s) = self.child.try_wait()? {
                self.exited = Some(s);
                bail!(
                    "{} exited during start-up ({})",
                    self.name,
                    describe_exit(s)
                );
            }
            if start.elapsed() > READY_TIMEOUT || stop.load(Ordering::Relaxed) {
                bail!(
                    "{} did not become ready within {:?}",
                    self.name,
                    READY_TIMEOUT
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// SIGTERM, then SIGKILL after a grace period; reaps the child.
    fn stop(&mut self) {
        if self.exited.is_some() {
            return;
        }
        // SAFETY: sending a signal to our own child.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(5) {
            if let Ok(Some(s)) = self.child.try_wait() {
                self.exited = Some(s);
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        tracing::warn!("{} did not stop within 5 s; killing it", self.name);
        let _ = self.child.kill();
        self.exited = self.child.wait().ok();
    }
}

pub fn run(mut args: Args) -> anyhow::Result<()> {
    let cfg = SystemConfig::load_or_default(args.config.as_deref())?;
    if args.policy.is_none() && !args.no_policy {
        let shipped = Path::new(crate::DEFAULT_POLICY);
        if shipped.is_file() {
            tracing::info!("using the shipped policy {}", shipped.display());
            args.policy = Some(shipped.to_path_buf());
        } else {
            tracing::info!(
                "no --policy and no {} here: running without a policy",
                crate::DEFAULT_POLICY
            );
        }
    }
    let model = cfg.model();
    // Validate the session before anything starts, so a bad file costs nothing.
    let session = match (&args.session, &args.policy) {
        (Some(f), _) => Session::load(f, &model)?,
        (None, None) => Session::default_session(&model),
        (None, Some(_)) => Session::parse(
            &ar3n_task::session::default_session_with_policy(),
            "(built-in default with a policy trial)",
            None,
            &model,
        )?,
    };
    if let Some(p) = &args.policy {
        // Refuse a bad policy before anything starts, with the daemon's own checks.
        ar3n_policy::Policy::load_file(
            p,
            &ar3n_policy::Limits {
                max_file_bytes: cfg.policy.max_file_bytes,
                max_inference_us: cfg.policy.max_inference_us,
            },
        )?;
    }
    let instance = Instance::new(&args.instance)?;
    instance.create_dirs()?;
    let _lock = lock_instance(&instance)?;
    let run_dir = instance.run_dir().to_path_buf();
    let summaries = run_dir.join("summaries.jsonl");
    std::fs::write(&summaries, "")
        .with_context(|| format!("cannot write {}", summaries.display()))?;
    for d in ar3n_msg::DAEMONS {
        let _ = std::fs::remove_file(run_dir.join(format!("{d}-stats.json")));
    }
    let bin_dir = match &args.bin_dir {
        Some(d) => d.clone(),
        None => std::env::current_exe()?
            .parent()
            .context("the ar3n executable has no directory")?
            .to_path_buf(),
    };
    let abs = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    let mut common = vec!["--instance".to_string(), instance.name().to_string()];
    if let Some(c) = &args.config {
        common.extend(["--config".into(), abs(c).display().to_string()]);
    }
    let mut task_args = common.clone();
    if let Some(s) = &args.session {
        task_args.extend(["--session".into(), abs(s).display().to_string()]);
    }
    task_args.extend(["--summaries".into(), summaries.display().to_string()]);
    let mut policy_args = common.clone();
    if let Some(p) = &args.policy {
        policy_args.extend(["--policy".into(), abs(p).display().to_string()]);
    }
    if args.session.is_none() && args.policy.is_some() {
        // The task must run the same session as validated here.
        let file = run_dir.join("session.toml");
        std::fs::write(&file, ar3n_task::session::default_session_with_policy())?;
        task_args.extend(["--session".into(), file.display().to_string()]);
    }

    let stop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, stop.clone())?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, stop.clone())?;

    tracing::info!(
        "starting instance `{}` ({}), session {} with {} trials",
        instance.name(),
        run_dir.display(),
        session.origin,
        session.runs.len()
    );
    let mut daemons: Vec<Daemon> = Vec::new();
    let plan: [(&'static str, &str, &Vec<String>); 4] = [
        ("device", "ar3n-device-sim", &common),
        ("servo", "ar3n-servo", &common),
        ("policy", "ar3n-policy", &policy_args),
        ("task", "ar3n-task", &task_args),
    ];
    let mut failure: Option<String> = None;
    for (name, binary, a) in plan {
        match spawn(&bin_dir, name, binary, a, &run_dir).and_then(|mut d| {
            let r = d.wait_ready(&stop);
            daemons.push(d);
            r
        }) {
            Ok(()) => tracing::info!("{name} ready"),
            Err(e) => {
                failure = Some(format!("{e:#}"));
                break;
            }
        }
    }

    let started = Instant::now();
    let mut live = (!args.headless && failure.is_none())
        .then(|| crate::status::Watcher::new(&instance).ok())
        .flatten();
    let mut last_line = Instant::now();
    let mut completed = false;
    while failure.is_none() {
        if stop.load(Ordering::Relaxed) {
            tracing::info!("stopping on request");
            break;
        }
        if args.duration.is_some_and(|d| started.elapsed() >= d) {
            tracing::info!("duration reached; stopping");
            break;
        }
        for d in daemons.iter_mut() {
            d.poll_notify();
            if let Ok(Some(s)) = d.child.try_wait() {
                d.exited = Some(s);
                if d.name == "task" && s.success() {
                    completed = true;
                } else {
                    failure = Some(format!(
                        "{} died ({}); the device zeroes force once commands expire and the servo \
                         holds zero force without device states",
                        d.name,
                        describe_exit(s)
                    ));
                }
            } else if d.last_ping.elapsed() > 2 * WATCHDOG {
                failure = Some(format!(
                    "{} hung: no watchdog ping for {:.1} s",
                    d.name,
                    d.last_ping.elapsed().as_secs_f64()
                ));
            }
        }
        if completed {
            tracing::info!("session complete");
            break;
        }
        if let Some(w) = live.as_mut()
            && last_line.elapsed() >= Duration::from_secs(1)
        {
            eprintln!("{}", w.line());
            last_line = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    if let Some(f) = &failure {
        tracing::error!("{f}");
    }
    drop(live);
    // Stop in reverse order: the task marks an unfinished trial interrupted, the servo
    // stops commanding, the device stops last.
    for d in daemons.iter_mut().rev() {
        d.stop();
        if let Some(s) = d.exited
            && !s.success()
            && failure.is_none()
            && !(s.signal() == Some(libc::SIGTERM))
        {
            tracing::warn!("{} stopped with {}", d.name, describe_exit(s));
        }
    }
    print_report(&summaries, &run_dir);
    if let Some(f) = failure {
        bail!("{f}");
    }
    Ok(())
}

fn print_report(summaries: &Path, run_dir: &Path) {
    let text = std::fs::read_to_string(summaries).unwrap_or_default();
    let rows: Vec<TrialSummary> = text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    println!("\nTrial summaries ({}):", summaries.display());
    println!(
        "{:>3} {:<18} {:<13} {:<11} {:>6} {:>9} {:>9} {:>9} {:>11} {:>12} {:>6}",
        "#",
        "trial",
        "shape",
        "assistance",
        "done",
        "mean e cm",
        "rms e cm",
        "max e cm",
        "mean |u| N",
        "reward/step",
        "lost"
    );
    for s in &rows {
        let m = &s.metrics;
        println!(
            "{:>3} {:<18} {:<13} {:<11} {:>6} {:>9.4} {:>9.4} {:>9.4} {:>11.4} {:>12.4} {:>6}",
            s.index + 1,
            s.trial.chars().take(18).collect::<String>(),
            s.shape.chars().take(13).collect::<String>(),
            s.assistance,
            if s.interrupted {
                "intr"
            } else if m.completed {
                "yes"
            } else {
                "time"
            },
            m.mean_error_cm,
            m.rms_error_cm,
            m.max_error_cm,
            m.mean_force_n,
            m.mean_reward,
            s.lost_ticks
        );
    }
    if rows.is_empty() {
        println!("    (no trial finished)");
    }
    println!("\nLoop timing (µs: p50 / p99 / p99.9 / max):");
    for d in ar3n_msg::DAEMONS {
        let file = run_dir.join(format!("{d}-stats.json"));
        let Ok(text) = std::fs::read_to_string(&file) else {
            continue;
        };
        let Ok(s) = serde_json::from_str::<ar3n_msg::LoopStatus>(&text) else {
            continue;
        };
        let p = |x: &ar3n_msg::Percentiles| {
            format!(
                "{:.0} / {:.0} / {:.0} / {:.0}",
                x.p50 as f64 / 1e3,
                x.p99 as f64 / 1e3,
                x.p999 as f64 / 1e3,
                x.max as f64 / 1e3
            )
        };
        println!(
            "  {d:<7} {} cycles, {} overruns, {} faults, fifo {}, cpu {}, memory locked {}",
            s.cycles,
            s.overruns,
            s.faults,
            s.fifo_priority,
            if s.cpu_plus_one == 0 {
                "any".to_string()
            } else {
                (s.cpu_plus_one - 1).to_string()
            },
            s.memory_locked == 1
        );
        if d == "policy" {
            // Event-driven, not periodic: no period jitter; its latency is history to gain.
            println!(
                "          wake latency {}; inference {}",
                p(&s.wake_latency),
                p(&s.compute)
            );
            println!("          history-to-gain {}", p(&s.latency));
            continue;
        }
        println!(
            "          wake latency {}; period jitter {}; compute {}",
            p(&s.wake_latency),
            p(&s.period_jitter),
            p(&s.compute)
        );
        if s.latency.count > 0 {
            println!("          state-to-command {}", p(&s.latency));
        }
    }
}
