//! The policy daemon: one gain per error history, and hot-swap of policy files.
//!
//! The inference thread waits for each new history (event-driven), runs the active policy
//! and publishes the gain with the policy's id and the history it answered. A loader
//! thread watches the policy directory (the directory, not a file: editors replace files
//! by rename), and also takes requests from `ar3n policy activate` and SIGHUP. It loads and
//! validates a new file off the inference path and hands it over; the inference thread
//! swaps it in between two histories. On any failure the running policy stays, and the
//! reason is logged and reported.

use anyhow::Context;
use ar3n_config::SystemConfig;
use ar3n_msg::{
    ErrorHistory, Instance, PolicyGain, PolicyResponse, PolicyState, Text, monotonic_ns, names,
};
use ar3n_policy::{Limits, Policy, PolicyError};
use ar3n_rt::{Heartbeat, LoopStats, Signals, StatusReporter};
use notify::{EventKind, RecursiveMode, Watcher};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

#[derive(clap::Parser, Debug)]
#[command(
    name = "ar3n-policy",
    version,
    about = "Policy inference at 50 Hz with hot-swap"
)]
pub struct Args {
    /// The system instance to join.
    #[arg(long, default_value = "main")]
    pub instance: String,
    /// System configuration file (TOML).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Policy file to start with. Without one, no gain is published until a policy is
    /// activated (the servo ramps κ to zero meanwhile).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Directory to watch for policy files (overrides `policy.dir`).
    #[arg(long)]
    pub dir: Option<PathBuf>,
}

/// What the loader hands to the inference thread.
enum Swap {
    Activate(Box<Policy>, PathBuf),
    Refused(String),
}

/// Is `path` a policy file candidate (by name)? Hidden and temporary files are ignored.
fn candidate(path: &Path) -> bool {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    !name.starts_with('.') && name.ends_with(".onnx")
}

/// Loads `path`, explaining dangling links in words.
pub fn load(path: &Path, limits: &Limits) -> Result<Policy, PolicyError> {
    if let Ok(m) = std::fs::symlink_metadata(path)
        && m.file_type().is_symlink()
        && std::fs::metadata(path).is_err()
    {
        return Err(PolicyError::NotAFile {
            file: path.display().to_string(),
            what: "a symbolic link to a file that does not exist".into(),
        });
    }
    Policy::load_file(path, limits)
}

/// Records the active policy's path in the run directory (temporary file and rename).
fn remember(instance: &Instance, path: &Path) {
    let file = instance.run_dir().join(ar3n_msg::ACTIVE_POLICY_FILE);
    let tmp = file.with_extension("tmp");
    let abs = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    if let Err(e) =
        std::fs::write(&tmp, abs.display().to_string()).and_then(|_| std::fs::rename(&tmp, &file))
    {
        tracing::warn!(
            "cannot record the active policy in {}: {e}; a restart would start with --policy",
            file.display()
        );
    }
}

/// The policy to start with: the one active before a restart, then `--policy`.
fn initial_policies(instance: &Instance, arg: Option<&Path>) -> Vec<PathBuf> {
    let mut v = Vec::new();
    if let Ok(text) = std::fs::read_to_string(instance.run_dir().join(ar3n_msg::ACTIVE_POLICY_FILE))
        && !text.trim().is_empty()
    {
        tracing::info!(
            "carrying on with the policy active before the restart: {}",
            text.trim()
        );
        v.push(PathBuf::from(text.trim()));
    }
    v.extend(arg.map(Path::to_path_buf));
    v.dedup();
    v
}

fn limits(cfg: &SystemConfig) -> Limits {
    Limits {
        max_file_bytes: cfg.policy.max_file_bytes,
        max_inference_us: cfg.policy.max_inference_us,
    }
}

/// The loader thread: directory events, control requests and SIGHUP → validated policies.
fn loader(
    instance: Instance,
    dir: PathBuf,
    limits: Limits,
    signals: Signals,
    initial: Vec<PathBuf>,
    tx: mpsc::Sender<Swap>,
    trash: mpsc::Receiver<Box<Policy>>,
) -> anyhow::Result<()> {
    let (ev_tx, ev_rx) = mpsc::channel();
    let mut watcher = notify::recommended_watcher(move |res: notify::Result<notify::Event>| {
        if let Ok(e) = res {
            let _ = ev_tx.send(e);
        }
    })
    .context("cannot watch the policy directory")?;
    watcher
        .watch(&dir, RecursiveMode::NonRecursive)
        .with_context(|| format!("cannot watch {}", dir.display()))?;
    let node = ar3n_msg::node(&instance, "policy-loader")?;
    let server = ar3n_msg::retry(ar3n_msg::OPEN_TIMEOUT, || {
        ar3n_msg::policy_control(&node)?
            .server_builder()
            .create()
            .map_err(|e| ar3n_msg::MsgError::Port {
                service: names::POLICY_CONTROL,
                reason: format!("{e:?}"),
            })
    })?;
    let mut current: Option<PathBuf> = None;
    let attempt = |path: &Path, current: &mut Option<PathBuf>| -> Result<u64, String> {
        let started = Instant::now();
        match load(path, &limits) {
            Ok(p) => {
                let id = p.id();
                tracing::info!(
                    "policy {} ({:016x}) validated in {:.1} ms (inference p99 {:.1} µs); activating",
                    path.display(),
                    id,
                    started.elapsed().as_secs_f64() * 1e3,
                    p.validation_p99_us()
                );
                *current = Some(path.to_path_buf());
                remember(&instance, path);
                let _ = tx.send(Swap::Activate(Box::new(p), path.to_path_buf()));
                Ok(id)
            }
            Err(e) => {
                let msg = format!("refused: {e}; the running policy stays");
                tracing::error!("{msg}");
                let _ = tx.send(Swap::Refused(msg.clone()));
                Err(msg)
            }
        }
    };
    // The first that loads: the policy active before a restart, then the start-up one.
    for p in &initial {
        if attempt(p, &mut current).is_ok() {
            break;
        }
    }
    // Created files wait for quiet (a symlink has no close-write); complete ones load at once.
    let mut pending: Vec<(PathBuf, Instant)> = Vec::new();
    while !signals.stop_requested() {
        while let Ok(old) = trash.try_recv() {
            drop(old); // freeing a plan here keeps the inference thread's tick short
        }
        while let Ok(e) = ev_rx.try_recv() {
            use notify::event::{AccessKind, AccessMode, CreateKind, ModifyKind, RenameMode};
            for path in e.paths.iter().filter(|p| candidate(p)) {
                match e.kind {
                    EventKind::Access(AccessKind::Close(AccessMode::Write))
                    | EventKind::Modify(ModifyKind::Name(RenameMode::To | RenameMode::Both)) => {
                        pending.retain(|(p, _)| p != path);
                        let _ = attempt(path, &mut current);
                    }
                    EventKind::Create(
                        CreateKind::File | CreateKind::Folder | CreateKind::Any | CreateKind::Other,
                    )
                    | EventKind::Modify(_) => {
                        pending.retain(|(p, _)| p != path);
                        pending.push((path.clone(), Instant::now()));
                    }
                    _ => {}
                }
            }
        }
        let now = Instant::now();
        let (ready, waiting): (Vec<_>, Vec<_>) = pending
            .drain(..)
            .partition(|(_, t)| now.duration_since(*t) > Duration::from_millis(100));
        pending = waiting;
        for (path, _) in ready {
            let _ = attempt(&path, &mut current);
        }
        if signals.take_reload() {
            match current.clone() {
                Some(p) => {
                    tracing::info!("SIGHUP: reloading {}", p.display());
                    let _ = attempt(&p, &mut current);
                }
                None => tracing::warn!("SIGHUP: no policy file to reload"),
            }
        }
        while let Ok(Some(req)) = server.receive() {
            let path = PathBuf::from(req.payload().path.as_str());
            let (ok, id, message) = match attempt(&path, &mut current) {
                Ok(id) => (1, id, format!("activated {} ({id:016x})", path.display())),
                Err(m) => (0, 0, m),
            };
            let _ = req.send_copy(PolicyResponse {
                seq: req.payload().seq,
                t_ns: monotonic_ns(),
                ok,
                _reserved: 0,
                policy_id: id,
                message: Text::new(&message),
            });
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(())
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = SystemConfig::load_or_default(args.config.as_deref())?;
    let instance = Instance::new(&args.instance)?;
    instance.create_dirs()?;
    let dir = match (&args.dir, cfg.policy.dir.as_str()) {
        (Some(d), _) => d.clone(),
        (None, "") => instance.run_dir().join("policies"),
        (None, d) => PathBuf::from(d),
    };
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("cannot create the policy directory {}", dir.display()))?;
    let signals = Signals::install().context("cannot install signal handlers")?;
    let limits = limits(&cfg);

    let node = ar3n_msg::node(&instance, "policy")?;
    let (listener, hist_sub, gain_pub, state_pub, status_pub) =
        ar3n_msg::retry(ar3n_msg::OPEN_TIMEOUT, || {
            Ok((
                ar3n_msg::listener(&ar3n_msg::error_history_event(&node)?, names::ERROR_HISTORY)?,
                ar3n_msg::subscriber(&ar3n_msg::error_history(&node)?, names::ERROR_HISTORY)?,
                ar3n_msg::publisher(&ar3n_msg::gain(&node)?, names::GAIN)?,
                ar3n_msg::publisher(&ar3n_msg::policy_state(&node)?, names::POLICY_STATE)?,
                ar3n_msg::publisher(&ar3n_msg::status(&node, "policy")?, "ar3n/policy/status")?,
            ))
        })?;

    let (tx, rx) = mpsc::channel::<Swap>();
    let (trash_tx, trash_rx) = mpsc::channel::<Box<Policy>>();
    let loader_thread = {
        let (instance, dir, signals, initial) = (
            instance.clone(),
            dir.clone(),
            signals.clone(),
            initial_policies(&instance, args.policy.as_deref()),
        );
        std::thread::Builder::new()
            .name("policy-loader".into())
            .spawn(move || {
                if let Err(e) = loader(
                    instance,
                    dir,
                    limits,
                    signals.clone(),
                    initial,
                    tx,
                    trash_rx,
                ) {
                    tracing::error!("policy loader stopped: {e:#}");
                    signals.request_stop();
                }
            })?
    };

    let mut status = StatusReporter::new(status_pub, ar3n_rt::RtGranted::default());
    let mut stats = LoopStats::default();
    let heartbeat = Heartbeat::default();
    let _watchdog = ar3n_rt::spawn_watchdog(heartbeat.clone(), signals.clone());
    let mut active: Option<Box<Policy>> = None;
    let mut state = PolicyState {
        seq: 0,
        t_ns: monotonic_ns(),
        active_id: 0,
        swaps: 0,
        rejected: 0,
        active_path: Text::new(""),
        last_error: Text::new(""),
    };
    let _ = state_pub.send_copy(state);
    let mut gain_seq = 0u64;
    let mut last_kappa = 0.0f64;
    let mut last_refresh = Instant::now();
    ar3n_rt::notify_ready("policy ready");
    tracing::info!(
        "policy daemon on instance `{}`, watching {}",
        instance.name(),
        dir.display()
    );
    while !signals.stop_requested() {
        let _ = listener.timed_wait(|_| {}, Duration::from_millis(50));
        heartbeat.beat();
        // Swaps happen here, between two histories.
        while let Ok(s) = rx.try_recv() {
            state.seq += 1;
            state.t_ns = monotonic_ns();
            match s {
                Swap::Activate(p, path) => {
                    state.active_id = p.id();
                    state.active_path = Text::new(&path.display().to_string());
                    state.swaps += 1;
                    if let Some(old) = active.replace(p) {
                        let _ = trash_tx.send(old);
                    }
                }
                Swap::Refused(msg) => {
                    state.rejected += 1;
                    state.last_error = Text::new(&msg);
                }
            }
            let _ = state_pub.send_copy(state);
        }
        while let Ok(Some(sample)) = hist_sub.receive() {
            let h: ErrorHistory = *sample.payload();
            let woke = monotonic_ns();
            let Some(p) = active.as_mut() else { continue };
            let t0 = monotonic_ns();
            let kappa = match p.gain(&h.errors) {
                Ok(k) => k as f64,
                Err(e) => {
                    // Validated files should not get here; keep the previous gain, no gap.
                    stats.faults += 1;
                    tracing::error!("{e}; repeating the previous gain");
                    last_kappa
                }
            };
            let t1 = monotonic_ns();
            last_kappa = kappa;
            gain_seq += 1;
            let _ = gain_pub.send_copy(PolicyGain {
                seq: gain_seq,
                t_ns: monotonic_ns(),
                history_seq: h.seq,
                history_t_ns: h.t_ns,
                kappa,
                policy_id: p.id(),
            });
            stats.cycles += 1;
            stats.wake_latency.record(woke.saturating_sub(h.t_ns));
            stats.compute.record(t1 - t0);
            stats.latency.record(monotonic_ns().saturating_sub(h.t_ns));
        }
        if last_refresh.elapsed() > Duration::from_millis(100) {
            ar3n_msg::refresh(&state_pub);
            last_refresh = Instant::now();
        }
        status.maybe_publish(monotonic_ns(), &stats);
    }
    ar3n_rt::notify_stopping();
    let _ = loader_thread.join();
    status.write_final(instance.run_dir(), "policy", &stats);
    tracing::info!(
        "policy daemon stopped after {} gains; inference {}; history-to-gain {}",
        stats.cycles,
        ar3n_rt::describe(&stats.compute.percentiles()),
        ar3n_rt::describe(&stats.latency.percentiles())
    );
    Ok(())
}
