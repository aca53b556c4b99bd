//! What every daemon process does the same way, so that each daemon's `main` is one line
//! and its `run` holds only its own job:
//!
//! - [`CommonArgs`]: `--instance` and `--config`, flattened into each daemon's arguments;
//! - [`main`]: logging, argument parsing, and the error report and exit code;
//! - [`Started`]: the configuration, the instance and its run directory, the signal flags,
//!   the heartbeat and the supervisor's watchdog;
//! - [`make_realtime`]: the configuration's `rt` section applied to the calling thread;
//! - [`StatusReporter`]: the loop's status, published once a second by a thread of its own.

mod control;
mod status;

pub use control::{ActivationError, request_activation};
pub use status::{StatusError, StatusReporter};

/// Opening a realtime loop's ports, status thread and log thread failed.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(transparent)]
    Node(#[from] ar3n_msg::NodeError),
    #[error(transparent)]
    Port(#[from] ar3n_msg::PortError),
    #[error(transparent)]
    Status(#[from] StatusError),
    #[error("cannot start the {0} log thread")]
    Log(&'static str, #[source] std::io::Error),
}

use ar3n_config::{RtParams, SystemConfig};
use ar3n_msg::Instance;
use ar3n_rt::{Heartbeat, RtGranted, RtRequest, Signals};
use std::path::PathBuf;
use std::process::ExitCode;

/// The arguments every daemon takes.
#[derive(clap::Args, Debug, Clone)]
pub struct CommonArgs {
    /// The system instance to join.
    #[arg(long, default_value = "main")]
    pub instance: String,
    /// System configuration file (TOML).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// The exit code of a daemon that stopped for a reason a restart must not clear (a
/// hardware fault the operator has to look at): `ar3n up` does not restart it, and its unit
/// says `RestartPreventExitStatus=3`.
pub const EXIT_NEEDS_OPERATOR: u8 = 3;

/// An error that ends a daemon with [`EXIT_NEEDS_OPERATOR`] (wrap the cause in it).
#[derive(Debug, thiserror::Error)]
#[error("{0}; not restarted automatically: clear the cause, then start it again")]
pub struct NeedsOperator(pub String);

/// A daemon's `main`: logs to stderr, parses `A`, runs, and reports an error as one log
/// line with its causes and a failure exit code (systemd and `ar3n up` restart on it), or
/// [`EXIT_NEEDS_OPERATOR`] when a [`NeedsOperator`] is among the causes. Any error that
/// shows itself as a standard error fits: a daemon's `anyhow::Error`, a boxed error.
pub fn main<A, E>(run: impl FnOnce(A) -> Result<(), E>) -> ExitCode
where
    A: clap::Parser,
    E: AsRef<dyn std::error::Error + Send + Sync + 'static>,
{
    init_logging();
    match run(A::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let (line, code) = report(e.as_ref());
            tracing::error!("{line}");
            code
        }
    }
}

/// The error with its causes on one line, and the exit code it calls for.
fn report(e: &(dyn std::error::Error + 'static)) -> (String, ExitCode) {
    let mut line = e.to_string();
    let mut needs_operator = e.is::<NeedsOperator>();
    let mut cause = e.source();
    while let Some(c) = cause {
        line.push_str(": ");
        line.push_str(&c.to_string());
        needs_operator |= c.is::<NeedsOperator>();
        cause = c.source();
    }
    let code = if needs_operator {
        ExitCode::from(EXIT_NEEDS_OPERATOR)
    } else {
        ExitCode::FAILURE
    };
    (line, code)
}

/// A daemon could not start: its configuration, its instance or its signal handlers.
#[derive(Debug, thiserror::Error)]
pub enum StartupError {
    #[error(transparent)]
    Config(#[from] ar3n_core::config::ConfigError),
    #[error(transparent)]
    Instance(#[from] ar3n_msg::InstanceError),
    #[error("cannot install signal handlers")]
    Signals(#[source] std::io::Error),
}

/// Logs to stderr through `tracing`, filtered by `RUST_LOG` (default `info`).
pub fn init_logging() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .try_init();
    // iceoryx2 logs on its own; IOX2_LOG_LEVEL (e.g. `debug`) raises it when diagnosing.
    ar3n_msg::iceoryx2::prelude::set_log_level_from_env_or(
        ar3n_msg::iceoryx2::prelude::LogLevel::Warn,
    );
}

/// A daemon that has started: everything it needs before opening its ports.
pub struct Started {
    pub cfg: SystemConfig,
    pub instance: Instance,
    pub signals: Signals,
    /// Bumped by the loop; the watchdog feeds the supervisor only while it advances.
    pub heartbeat: Heartbeat,
    _watchdog: Option<std::thread::JoinHandle<()>>,
}

impl Started {
    /// Loads the configuration, opens the instance (creating its run directory), installs
    /// the signal handlers and starts the watchdog if the supervisor asked for one.
    pub fn new(args: &CommonArgs) -> Result<Started, StartupError> {
        let cfg = SystemConfig::load_or_default(args.config.as_deref())?;
        let instance = Instance::new(&args.instance)?;
        instance.create_dirs()?;
        let signals = Signals::install().map_err(StartupError::Signals)?;
        let heartbeat = Heartbeat::default();
        let watchdog = ar3n_rt::spawn_watchdog(heartbeat.clone(), signals.clone());
        Ok(Started {
            cfg,
            instance,
            signals,
            heartbeat,
            _watchdog: watchdog,
        })
    }
}

/// Applies the configuration's `rt` section to the calling thread, as far as permitted.
pub fn make_realtime(what: &str, p: &RtParams) -> RtGranted {
    ar3n_rt::make_realtime(what, &request(p))
}

/// The configuration's realtime section as the request `ar3n-rt` takes.
pub fn request(p: &RtParams) -> RtRequest {
    RtRequest {
        fifo_priority: p.fifo_priority,
        cpu: usize::try_from(p.cpu).ok(),
        lock_memory: p.lock_memory,
    }
}

/// A watcher's niceness (the recorder, the web console): below the task and the policy
/// daemon, which share its cores and are on the control path; as their units' `Nice=10`.
pub const WATCHER_NICE: i32 = 10;

/// Lowers this process's priority to [`WATCHER_NICE`] (always permitted).
pub fn be_nice(what: &str) {
    // SAFETY: setpriority on this process.
    let r = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, WATCHER_NICE) };
    if r != 0 {
        tracing::warn!(
            "cannot lower the {what}'s priority: {}",
            std::io::Error::last_os_error()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The daemons' `run` return `anyhow::Error`; what `main` reports of one.
    fn reported(e: anyhow::Error) -> (String, ExitCode) {
        report(AsRef::<dyn std::error::Error + Send + Sync>::as_ref(&e))
    }

    #[test]
    fn an_operator_fault_under_context_still_ends_with_its_own_exit_code() {
        let e = anyhow::Error::new(NeedsOperator("the arm's motor is too hot".into()))
            .context("the device loop stopped");
        let (line, code) = reported(e);
        assert_eq!(
            line,
            "the device loop stopped: the arm's motor is too hot; not restarted automatically: \
             clear the cause, then start it again"
        );
        assert_eq!(code, ExitCode::from(EXIT_NEEDS_OPERATOR));
        let plain = std::io::Error::other("the bus is gone");
        let (line, code) = reported(anyhow::Error::new(plain).context("reading the device"));
        assert_eq!(line, "reading the device: the bus is gone");
        assert_eq!(code, ExitCode::FAILURE);
    }
}
