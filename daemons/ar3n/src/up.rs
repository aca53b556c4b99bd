//! `ar3n up`: the whole system as child processes on one isolated instance, supervised
//! (`ar3n_system`): a daemon that dies or hangs is restarted with back-off, and past the
//! restart limit the rest are stopped and `ar3n up` exits non-zero.

mod report;

use anyhow::bail;
use ar3n_msg::Daemon;
use ar3n_system::{DEFAULT_POLICY, describe_exit, prepare, start_all, stop_on_signals};
pub use report::{print_summaries, print_timing, print_web_addresses};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// What `ar3n up`, `ar3n soak` and `ar3n bench` all take: the configuration, the policy
/// the policy daemon starts with, and where the daemons are.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct SystemArgs {
    /// System configuration file (TOML), given to every daemon.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The policy file the policy daemon starts with; default: the shipped
    /// `policies/ar3n-default.onnx` under the working directory.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// The learning-aware policy a study's or a course's `teach` arm runs; default: the
    /// shipped `policies/ar3n-teach.onnx` under the working directory.
    #[arg(long, value_name = "FILE")]
    pub teach_policy: Option<PathBuf>,
    /// Where the daemon binaries are; default: beside this `ar3n`.
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// The device to drive: `sim` (the simulated device), `touch` (a Geomagic Touch
    /// through OpenHaptics) or `dhd` (a Force Dimension device through its SDK); default: the
    /// configuration's `device.kind`.
    #[arg(long)]
    pub device: Option<ar3n_config::DeviceKind>,
    /// Where `ar3n-web` serves the patient display and the console (default: the
    /// configuration's `web.listen`, 127.0.0.1:8350); port 0 picks a free one.
    #[arg(long)]
    pub web_listen: Option<String>,
}

impl SystemArgs {
    /// The options as the launcher takes them.
    pub fn options(&self) -> ar3n_system::SystemOptions {
        ar3n_system::SystemOptions {
            config: self.config.clone(),
            policy: self.policy.clone(),
            teach_policy: self.teach_policy.clone(),
            bin_dir: self.bin_dir.clone(),
            device: self.device,
            web_listen: self.web_listen.clone(),
        }
    }

    /// `--policy`, or the shipped policy; an error naming both when it is not a file.
    pub fn policy_or_shipped(&self) -> anyhow::Result<PathBuf> {
        Ok(ar3n_system::policy_or_shipped(self.policy.as_deref())?)
    }

    /// The learning-aware policy's bytes where it exists (a course's refit asks it the
    /// learning gate): `--teach-policy`, which must be readable, or the shipped file if it is
    /// there.
    pub fn teach_if_any(&self) -> anyhow::Result<Option<Vec<u8>>> {
        use anyhow::Context;
        match &self.teach_policy {
            Some(f) => std::fs::read(f)
                .map(Some)
                .with_context(|| format!("--teach-policy {}: cannot read it", f.display())),
            None => Ok(
                std::fs::read(ar3n_system::shipped_policy(ar3n_session::PolicyKind::Teach)).ok(),
            ),
        }
    }

    /// The policy file a study subject's or a course session's runs start with, if any
    /// (`SubjectSession::policy_file`).
    pub fn subject_policy(
        &self,
        s: &ar3n_study::SubjectSession,
    ) -> anyhow::Result<Option<PathBuf>> {
        let o = self.options();
        Ok(s.policy_file(|k| o.policy_file(k))?)
    }
}

/// `--policy` as `ar3n up` uses it.
const POLICY_HELP: &str = "A policy file for the policy daemon to start with; without `--session`, \
    a trial with `assistance = \"policy\"` is added to the default session. Default: the shipped \
    `policies/ar3n-default.onnx` when it exists under the working directory";

#[derive(clap::Args)]
#[command(mut_arg("policy", |a| a.help(POLICY_HELP)))]
pub struct Args {
    #[command(flatten)]
    system: SystemArgs,
    /// Session file (TOML); a short built-in session when absent.
    #[arg(long)]
    session: Option<PathBuf>,
    /// Stop after this long even if the session has not finished (e.g. `30s`, `10m`).
    #[arg(long, value_parser = humantime::parse_duration)]
    duration: Option<Duration>,
    /// No live status line; only logs and the final report.
    #[arg(long)]
    headless: bool,
    /// The database the recorder writes; default: the configuration's `recorder.db`, else
    /// `<run dir>/recording.sqlite`.
    #[arg(long)]
    db: Option<PathBuf>,
    /// The instance name: its iceoryx2 services and run directory are its own.
    #[arg(long, default_value = "main")]
    instance: String,
    /// Start the policy daemon without a policy (κ stays at zero in policy trials).
    #[arg(long, conflicts_with = "policy")]
    no_policy: bool,
    /// Run the sessions started from the operator console (study subjects' protocols),
    /// until stopped, instead of one session file.
    #[arg(long, conflicts_with = "session")]
    console: bool,
}

/// `--policy`, or the shipped policy when it is here, unless `--no-policy`.
fn startup_policy(args: &Args) -> Option<PathBuf> {
    if args.system.policy.is_some() || args.no_policy {
        return args.system.policy.clone();
    }
    let shipped = Path::new(DEFAULT_POLICY);
    if shipped.is_file() {
        tracing::info!("using the shipped policy {}", shipped.display());
        Some(shipped.to_path_buf())
    } else {
        tracing::info!(
            "no --policy and no {} here: running without a policy",
            DEFAULT_POLICY
        );
        None
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let policy = startup_policy(&args);
    let options = args.system.options();
    let mut plan = options.plan(&args.instance, args.session.as_deref(), policy.as_deref());
    plan.db = args.db.as_deref();
    plan.console = args.console;
    let prepared = prepare(&plan)?;
    let run_dir = prepared.instance.run_dir().to_path_buf();
    let stop = stop_on_signals()?;
    match args.console {
        true => tracing::info!(
            "starting instance `{}` ({}): sessions from the console, studies in {}",
            prepared.instance.name(),
            run_dir.display(),
            prepared.db.display()
        ),
        false => tracing::info!(
            "starting instance `{}` ({}), session {} with {} trials",
            prepared.instance.name(),
            run_dir.display(),
            prepared.session.origin,
            prepared.session.runs.len()
        ),
    }
    let (mut sup, failure) = start_all(&prepared, &stop);
    if failure.is_none() {
        print_web_addresses(&run_dir);
    }
    let failure = match failure {
        Some(f) => Some(f.to_string()),
        None => {
            let mut live = (!args.headless)
                .then(|| ar3n_system::watch::Watcher::new(&prepared.instance).ok())
                .flatten();
            ar3n_system::supervise_until_done(args.duration, &mut sup, &stop, || {
                if let Some(w) = live.as_mut() {
                    w.refresh();
                    eprintln!("{}", crate::status::Report(w).line());
                }
            })
        }
    };
    if let Some(f) = &failure {
        tracing::error!("{f}");
    }
    for (daemon, s) in sup.stop_all() {
        if let Some(s) = s
            && !s.success()
            && failure.is_none()
            && s.signal() != Some(libc::SIGTERM)
        {
            tracing::warn!("{daemon} stopped with {}", describe_exit(s));
        }
    }
    let restarts: Vec<String> = Daemon::ALL
        .iter()
        .filter(|d| sup.restarts(**d) > 0)
        .map(|d| format!("{d} {}", sup.restarts(*d)))
        .collect();
    print_summaries(&prepared.summaries);
    crate::recording::print(&prepared.db, &prepared.run_uid);
    print_timing(&run_dir);
    if !restarts.is_empty() {
        println!("\nRestarts: {}", restarts.join(", "));
    }
    if let Some(f) = failure {
        bail!("{f}");
    }
    Ok(())
}
