//! The policy daemon: one gain per error history, and hot-swap of policy files.
//!
//! The inference thread waits for each new history (event-driven), runs the active policy
//! and publishes the gain with the policy's id and the history it answered. A loader
//! thread watches the policy directory (the directory, not a file: editors replace files
//! by rename), and also takes requests from `ar3n policy activate` and SIGHUP. It loads and
//! validates a new file off the inference path and hands it over; the inference thread
//! swaps it in between two histories. On any failure the running policy stays, and the
//! reason is logged and reported.

mod infer;
mod loader;

use anyhow::Context;
use ar3n_config::SystemConfig;
use ar3n_daemon::{CommonArgs, Started, StatusReporter};
use ar3n_msg::{Daemon, Instance, services};
use ar3n_policy::{Limits, Policy, PolicyError};
use ar3n_rt::RtGranted;
use std::path::{Path, PathBuf};
use std::sync::mpsc;

#[derive(clap::Parser, Debug)]
#[command(
    name = "ar3n-policy",
    version,
    about = "Policy inference at 50 Hz with hot-swap"
)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Policy file to start with. Without one, no gain is published until a policy is
    /// activated (the servo ramps κ to zero meanwhile).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Directory to watch for policy files (overrides `policy.dir`).
    #[arg(long)]
    pub dir: Option<PathBuf>,
}

/// What the loader hands to the inference thread.
pub(crate) enum Swap {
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

/// The newest `.onnx` file in the watched directory: what the watch would have activated
/// last (a systemd unit starts the daemon on the directory alone, without `--policy`).
fn newest_in(dir: &Path) -> Option<PathBuf> {
    std::fs::read_dir(dir)
        .ok()?
        .filter_map(Result::ok)
        .filter(|e| e.path().extension().is_some_and(|x| x == "onnx"))
        .filter_map(|e| Some((e.metadata().ok()?.modified().ok()?, e.path())))
        .max()
        .map(|(_, p)| p)
}

/// The policy to start with: the one active before a restart, then `--policy`, then the
/// newest policy file in the watched directory.
fn initial_policies(instance: &Instance, arg: Option<&Path>, dir: &Path) -> Vec<PathBuf> {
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
    v.extend(newest_in(dir));
    v.dedup();
    v
}

fn limits(cfg: &SystemConfig) -> Limits {
    Limits {
        max_file_bytes: cfg.policy.max_file_bytes,
        max_inference_us: cfg.policy.max_inference_us,
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let s = Started::new(&args.common)?;
    let (cfg, instance) = (&s.cfg, &s.instance);
    let dir = match &args.dir {
        Some(d) => d.clone(),
        None => instance.policy_dir(&cfg.policy.dir),
    };
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("cannot create the policy directory {}", dir.display()))?;
    let node = ar3n_msg::node(instance, Daemon::Policy.name())?;
    let (listener, hist_sub, gain_pub, state_pub) =
        ar3n_msg::retry(ar3n_msg::OPEN_TIMEOUT, || {
            Ok::<_, ar3n_msg::PortError>((
                services::ERROR_HISTORY_EVENT.listener(&node)?,
                services::ERROR_HISTORY.subscriber(&node)?,
                services::GAIN.publisher(&node)?,
                services::POLICY_STATE.publisher(&node)?,
            ))
        })?;
    let (tx, rx) = mpsc::channel::<Swap>();
    let (trash_tx, trash_rx) = mpsc::channel::<Box<Policy>>();
    let loader = loader::Loader {
        instance: instance.clone(),
        dir: dir.clone(),
        limits: limits(cfg),
        signals: s.signals.clone(),
        initial: initial_policies(instance, args.policy.as_deref(), &dir),
        tx,
        trash: trash_rx,
    };
    let loader_thread = std::thread::Builder::new()
        .name("policy-loader".into())
        .spawn(move || {
            let signals = loader.signals.clone();
            if let Err(e) = loader.run() {
                tracing::error!("policy loader stopped: {e:#}");
                signals.request_stop();
            }
        })?;
    let status = StatusReporter::spawn(instance, Daemon::Policy, RtGranted::default())?;
    let prewarm = infer::Prewarm::new(
        (cfg.policy.prewarm_us * 1e3) as u64,
        1_000_000_000 / u64::from(cfg.env.control_hz),
    );
    let mut inference = infer::Inference::new(
        listener, hist_sub, gain_pub, state_pub, status, rx, trash_tx, prewarm,
    );
    if let Some(online) = cfg.online_layer() {
        tracing::info!(
            "the online layer scales the policy's gains (policy.online_scale): scales {:?}, \
             blocks of {} decisions",
            online.scales,
            online.block_decisions
        );
        inference.online = Some(infer::OnlineLayer::new(online));
    }
    ar3n_rt::notify_ready("policy ready");
    tracing::info!(
        "policy daemon on instance `{}`, watching {}",
        instance.name(),
        dir.display()
    );
    let (status, warmed) = inference.run(&s.signals, &s.heartbeat);
    ar3n_rt::notify_stopping();
    let _ = loader_thread.join();
    tracing::info!(
        "policy daemon stopped after {} gains ({warmed} warm-up inferences); inference {}; \
         history-to-gain {}",
        status.cycles,
        status.compute.describe(),
        status.latency.describe()
    );
    Ok(())
}
