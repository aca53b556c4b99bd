//! `ar3n up`: the whole system as child processes on one isolated instance, supervised
//! (`crate::supervise`): a daemon that dies or hangs is restarted with back-off, and past
//! the restart limit the rest are stopped and `ar3n up` exits non-zero.

use crate::supervise::{Poll, Spec, Supervisor, describe_exit};
use anyhow::{Context, bail};
use ar3n_config::SystemConfig;
use ar3n_msg::{Daemon, Instance};
use ar3n_session::Session;
use ar3n_session::TrialSummary;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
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

/// Holds an exclusive lock on the instance's run directory for as long as it lives.
pub struct InstanceLock(#[allow(dead_code)] std::fs::File);

pub fn lock_instance(instance: &Instance) -> anyhow::Result<InstanceLock> {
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

/// An instance made ready to start: checked inputs, locked run directory, daemon specs.
pub struct Prepared {
    pub cfg: SystemConfig,
    pub session: Session,
    pub instance: Instance,
    pub _lock: InstanceLock,
    pub summaries: PathBuf,
    pub specs: Vec<Spec>,
    pub bin_dir: PathBuf,
}

/// What to start: the pieces of `ar3n up`'s command line that `ar3n soak` shares.
pub struct Plan<'a> {
    pub config: Option<&'a Path>,
    pub session: Option<&'a Path>,
    pub policy: Option<&'a Path>,
    pub instance: &'a str,
    pub bin_dir: Option<&'a Path>,
}

/// Validates everything before anything starts, so a bad file costs nothing; locks the
/// instance and clears what a previous run of it left in its run directory.
pub fn prepare(plan: &Plan) -> anyhow::Result<Prepared> {
    let cfg = SystemConfig::load_or_default(plan.config)?;
    let model = cfg.model();
    let session = match (plan.session, plan.policy) {
        (Some(f), _) => Session::load(f, &model)?,
        (None, None) => Session::default_session(&model),
        (None, Some(_)) => Session::parse(
            &ar3n_session::default_session_with_policy(),
            "(built-in default with a policy trial)",
            None,
            &model,
        )?,
    };
    if let Some(p) = plan.policy {
        // Refuse a bad policy before anything starts, with the daemon's own checks.
        ar3n_policy::Policy::load_file(
            p,
            &ar3n_policy::Limits {
                max_file_bytes: cfg.policy.max_file_bytes,
                max_inference_us: cfg.policy.max_inference_us,
            },
        )?;
    }
    let instance = Instance::new(plan.instance)?;
    instance.create_dirs()?;
    let lock = lock_instance(&instance)?;
    let run_dir = instance.run_dir().to_path_buf();
    let summaries = run_dir.join("summaries.jsonl");
    std::fs::write(&summaries, "")
        .with_context(|| format!("cannot write {}", summaries.display()))?;
    let _ = std::fs::remove_file(ar3n_session::partial_file(&summaries));
    let _ = std::fs::remove_file(run_dir.join(ar3n_msg::ACTIVE_POLICY_FILE));
    for d in Daemon::ALL {
        let _ = std::fs::remove_file(run_dir.join(format!("{d}-stats.json")));
    }
    let bin_dir = crate::supervise::bin_dir(plan.bin_dir)?;
    let abs = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    let mut common = vec!["--instance".to_string(), instance.name().to_string()];
    if let Some(c) = plan.config {
        common.extend(["--config".into(), abs(c).display().to_string()]);
    }
    let mut task_args = common.clone();
    if let Some(s) = plan.session {
        task_args.extend(["--session".into(), abs(s).display().to_string()]);
    }
    task_args.extend(["--summaries".into(), summaries.display().to_string()]);
    let mut policy_args = common.clone();
    if let Some(p) = plan.policy {
        policy_args.extend(["--policy".into(), abs(p).display().to_string()]);
    }
    if plan.session.is_none() && plan.policy.is_some() {
        // The task must run the same session as validated here.
        let file = run_dir.join("session.toml");
        std::fs::write(&file, ar3n_session::default_session_with_policy())?;
        task_args.extend(["--session".into(), file.display().to_string()]);
    }
    let spec = |daemon, binary, args: &Vec<String>, restart: &[&str]| Spec {
        daemon,
        binary,
        args: args.clone(),
        restart_args: restart.iter().map(|s| s.to_string()).collect(),
    };
    let specs = vec![
        spec(Daemon::Device, "ar3n-device-sim", &common, &[]),
        spec(Daemon::Servo, "ar3n-servo", &common, &[]),
        spec(Daemon::Policy, "ar3n-policy", &policy_args, &[]),
        spec(Daemon::Task, "ar3n-task", &task_args, &["--resume"]),
    ];
    Ok(Prepared {
        cfg,
        session,
        instance,
        _lock: lock,
        summaries,
        specs,
        bin_dir,
    })
}

/// Starts the daemons in order, each ready before the next.
pub fn start_all(p: &Prepared, stop: &AtomicBool) -> (Supervisor, Option<String>) {
    let mut sup = Supervisor::new(
        p.cfg.supervisor,
        p.bin_dir.clone(),
        p.instance.run_dir().to_path_buf(),
    );
    for spec in p.specs.iter().cloned() {
        let daemon = spec.daemon;
        match sup.start(spec, stop) {
            Ok(()) => tracing::info!("{daemon} ready"),
            Err(e) => return (sup, Some(format!("{e:#}"))),
        }
    }
    (sup, None)
}

pub fn run(mut args: Args) -> anyhow::Result<()> {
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
    let prepared = prepare(&Plan {
        config: args.config.as_deref(),
        session: args.session.as_deref(),
        policy: args.policy.as_deref(),
        instance: &args.instance,
        bin_dir: args.bin_dir.as_deref(),
    })?;
    let run_dir = prepared.instance.run_dir().to_path_buf();

    let stop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, stop.clone())?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, stop.clone())?;

    tracing::info!(
        "starting instance `{}` ({}), session {} with {} trials",
        prepared.instance.name(),
        run_dir.display(),
        prepared.session.origin,
        prepared.session.runs.len()
    );
    let (mut sup, mut failure) = start_all(&prepared, &stop);

    let started = Instant::now();
    let mut live = (!args.headless && failure.is_none())
        .then(|| crate::status::Watcher::new(&prepared.instance).ok())
        .flatten();
    let mut last_line = Instant::now();
    while failure.is_none() {
        if stop.load(Ordering::Relaxed) {
            tracing::info!("stopping on request");
            break;
        }
        if args.duration.is_some_and(|d| started.elapsed() >= d) {
            tracing::info!("duration reached; stopping");
            break;
        }
        match sup.poll() {
            Poll::Ok => {}
            Poll::SessionComplete => {
                tracing::info!("session complete");
                break;
            }
            Poll::Failed(f) => failure = Some(f),
        }
        if let Some(w) = live.as_mut()
            && last_line.elapsed() >= Duration::from_secs(1)
        {
            eprintln!("{}", w.line());
            last_line = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    if let Some(f) = &failure {
        tracing::error!("{f}");
    }
    drop(live);
    for (name, s) in sup.stop_all() {
        if let Some(s) = s
            && !s.success()
            && failure.is_none()
            && s.signal() != Some(libc::SIGTERM)
        {
            tracing::warn!("{name} stopped with {}", describe_exit(s));
        }
    }
    let restarts: Vec<String> = Daemon::ALL
        .iter()
        .filter(|d| sup.restarts(**d) > 0)
        .map(|d| format!("{d} {}", sup.restarts(*d)))
        .collect();
    print_report(&prepared.summaries, &run_dir);
    if !restarts.is_empty() {
        println!("\nRestarts: {}", restarts.join(", "));
    }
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
    for d in Daemon::ALL {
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
        if d == Daemon::Policy {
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
