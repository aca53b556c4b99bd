//! The launch: a plan checked whole before anything starts (configuration, session, the
//! start-up policy with the policy daemon's own checks), the instance locked and its run
//! directory cleared, the daemons' command lines, and the daemons started in order, each
//! ready before the next.

mod args;

pub use args::{Common, DaemonArgs, Launch, TaskSource};

use crate::lock::{InstanceLock, LockError, lock_instance};
use crate::supervise::{Poll, Spec, StartError, Supervisor};
use ar3n_config::SystemConfig;
use ar3n_msg::{Daemon, Instance, LoopStatus};
use ar3n_session::{PolicyKind, Session};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Why a plan could not be prepared. Nothing was started; the instance is not locked by a
/// plan that failed before [`PrepareError::Lock`].
#[derive(Debug, thiserror::Error)]
pub enum PrepareError {
    #[error(transparent)]
    Config(#[from] ar3n_core::config::ConfigError),
    #[error(transparent)]
    Session(#[from] ar3n_session::SessionError),
    #[error(transparent)]
    Policy(#[from] ar3n_policy::PolicyError),
    #[error(transparent)]
    Instance(#[from] ar3n_msg::InstanceError),
    #[error(transparent)]
    Lock(#[from] LockError),
    #[error(transparent)]
    BinDir(#[from] StartError),
    #[error("cannot write {}: {source}", file.display())]
    Write {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "no {} at {}; run from the repository (it ships {}) or pass {}",
        match kind { PolicyKind::Generalist => "policy", PolicyKind::Teach => "learning-aware policy" },
        file.display(),
        shipped_policy(*kind),
        match kind { PolicyKind::Generalist => "--policy", PolicyKind::Teach => "--teach-policy" },
    )]
    NoPolicy { kind: PolicyKind, file: PathBuf },
}

/// The daemons did not all start; those that did were stopped.
#[derive(Debug, thiserror::Error)]
#[error("the system did not start: {0}")]
pub struct NotStarted(pub StartError);

/// The policies shipped with the system, relative to the working directory (the
/// repository, or the installed data directory): owned by `ar3n_session::PolicyKind`.
pub use ar3n_session::{DEFAULT_POLICY, DEFAULT_TEACH_POLICY};

/// The shipped file of a kind of policy.
pub fn shipped_policy(kind: PolicyKind) -> &'static str {
    kind.shipped()
}

/// The console on any free port (headless tools; the address is in `<run dir>/web.addr`).
pub const ANY_PORT: &str = "127.0.0.1:0";

/// What every command that starts the system takes (`ar3n up`, `soak`, `bench`, `study
/// run`): the configuration, the policy the policy daemon starts with, where the daemons
/// are, the device and the console's address.
#[derive(Debug, Clone, Default)]
pub struct SystemOptions {
    pub config: Option<PathBuf>,
    pub policy: Option<PathBuf>,
    /// The learning-aware policy a study's `teach` arm runs (default: the shipped one).
    pub teach_policy: Option<PathBuf>,
    pub bin_dir: Option<PathBuf>,
    pub device: Option<ar3n_config::DeviceKind>,
    pub web_listen: Option<String>,
}

impl SystemOptions {
    /// What to start on `instance`: these options, with `session` and `policy` (each
    /// command chooses its own).
    pub fn plan<'a>(
        &'a self,
        instance: &'a str,
        session: Option<&'a Path>,
        policy: Option<&'a Path>,
    ) -> Plan<'a> {
        Plan {
            config: self.config.as_deref(),
            session,
            policy,
            instance,
            bin_dir: self.bin_dir.as_deref(),
            device: self.device,
            db: None,
            subject: None,
            start_at: None,
            web_listen: self.web_listen.as_deref(),
            console: false,
        }
    }

    /// The policy, or the shipped one; an error naming both when it is not a file.
    pub fn policy_or_shipped(&self) -> Result<PathBuf, PrepareError> {
        policy_or_shipped(self.policy.as_deref())
    }

    /// The file of a kind of policy: the one given, or the shipped one; an error naming
    /// both when it is not a file.
    pub fn policy_file(&self, kind: PolicyKind) -> Result<PathBuf, PrepareError> {
        let given = match kind {
            PolicyKind::Generalist => self.policy.as_deref(),
            PolicyKind::Teach => self.teach_policy.as_deref(),
        };
        given_or_shipped(kind, given)
    }
}

/// `policy`, or the shipped policy; an error naming both when it is not a file.
pub fn policy_or_shipped(policy: Option<&Path>) -> Result<PathBuf, PrepareError> {
    given_or_shipped(PolicyKind::Generalist, policy)
}

/// `given`, or the shipped policy of `kind`; an error naming both when it is not a file.
pub fn given_or_shipped(kind: PolicyKind, given: Option<&Path>) -> Result<PathBuf, PrepareError> {
    let file = given.map_or_else(|| PathBuf::from(shipped_policy(kind)), Path::to_path_buf);
    if !file.is_file() {
        return Err(PrepareError::NoPolicy { kind, file });
    }
    Ok(file)
}

/// An instance made ready to start: checked inputs, locked run directory, daemon specs.
pub struct Prepared {
    pub cfg: SystemConfig,
    pub session: Session,
    pub instance: Instance,
    pub _lock: InstanceLock,
    pub summaries: PathBuf,
    /// Every daemon's command line, in start order.
    pub launches: Vec<Launch>,
    /// What the supervisor starts: the launches written out.
    pub specs: Vec<Spec>,
    pub bin_dir: PathBuf,
    /// The recorder's database, and this run's id in it.
    pub db: PathBuf,
    pub run_uid: String,
}

/// What to start: the pieces of `ar3n up`'s command line that `ar3n soak` shares.
pub struct Plan<'a> {
    pub config: Option<&'a Path>,
    pub session: Option<&'a Path>,
    pub policy: Option<&'a Path>,
    pub instance: &'a str,
    pub bin_dir: Option<&'a Path>,
    pub device: Option<ar3n_config::DeviceKind>,
    /// The recorder's database (default: as the recorder's own).
    pub db: Option<&'a Path>,
    /// The study subject whose session this is (its row in `db`).
    pub subject: Option<i64>,
    /// The run of the session to start at (a study session going on).
    pub start_at: Option<usize>,
    pub web_listen: Option<&'a str>,
    /// The task runs the sessions the console starts, not `session`.
    pub console: bool,
}

/// The statistics file a daemon writes at exit into the run directory.
pub fn stats_file(run_dir: &Path, daemon: Daemon) -> PathBuf {
    run_dir.join(format!("{daemon}-stats.json"))
}

/// A daemon's loop statistics as it wrote them at exit, if it did.
pub fn read_stats(run_dir: &Path, daemon: Daemon) -> Option<LoopStatus> {
    let text = std::fs::read_to_string(stats_file(run_dir, daemon)).ok()?;
    serde_json::from_str(&text).ok()
}

/// Validates everything before anything starts, so a bad file costs nothing; locks the
/// instance and clears what a previous run of it left in its run directory.
pub fn prepare(plan: &Plan) -> Result<Prepared, PrepareError> {
    let cfg = SystemConfig::load_or_default(plan.config)?;
    let session = load_session(plan, &cfg)?;
    let instance = Instance::new(plan.instance)?;
    instance.create_dirs()?;
    let lock = lock_instance(&instance)?;
    let run_dir = instance.run_dir().to_path_buf();
    let summaries = run_dir.join("summaries.jsonl");
    std::fs::write(&summaries, "").map_err(|source| PrepareError::Write {
        file: summaries.clone(),
        source,
    })?;
    let _ = std::fs::remove_file(ar3n_session::partial_file(&summaries));
    let _ = std::fs::remove_file(run_dir.join(ar3n_msg::ACTIVE_POLICY_FILE));
    for d in Daemon::ALL {
        let _ = std::fs::remove_file(stats_file(&run_dir, d));
    }
    let bin_dir = crate::supervise::bin_dir(plan.bin_dir)?;
    let device = plan.device.unwrap_or(cfg.device.kind);
    // The simulated device's patient is the configured one: a ceiling it cannot be held
    // under is refused. A person holds a hardware device, whom the configured patient only
    // stands for: it is said, not refused.
    match device {
        ar3n_config::DeviceKind::Sim => cfg.refuse_unheld_ceiling(&plan.config.map_or_else(
            || "the default configuration".to_owned(),
            |p| p.display().to_string(),
        ))?,
        _ => {
            if let Err(why) = cfg.ceiling_held() {
                tracing::warn!(
                    "assist.ceiling_cm = {} {why} (for the configured [patient]; the person at the device may differ)",
                    cfg.assist.ceiling_cm
                );
            }
        }
    }
    let db = match (plan.db, cfg.recorder.db.as_str()) {
        (Some(d), _) => d.to_path_buf(),
        (None, "") => run_dir.join("recording.sqlite"),
        (None, d) => PathBuf::from(d),
    };
    let run_uid = format!(
        "{}-{}-{}",
        instance.name(),
        ar3n_rt::unix_ms(),
        std::process::id()
    );
    let abs_db = std::path::absolute(&db).unwrap_or_else(|_| db.clone());
    let launches = launches(
        plan,
        device,
        instance.name(),
        &run_dir,
        &summaries,
        &abs_db,
        &run_uid,
    )?;
    let specs = launches
        .iter()
        .map(|l| Spec {
            daemon: l.daemon(),
            binary: l.binary(),
            args: l.argv(),
            restart_args: l.restart_argv(),
            // Calibration may wait for the operator at the inkwell, and a Force Dimension
            // device for its enable button.
            ready_timeout_s: match l.args {
                DaemonArgs::Device { kind } => kind.ready_timeout_s(&cfg),
                _ => None,
            },
        })
        .collect();
    Ok(Prepared {
        cfg,
        session,
        instance,
        _lock: lock,
        summaries,
        launches,
        specs,
        bin_dir,
        db: abs_db,
        run_uid,
    })
}

/// The session to run, checked; and the start-up policy, refused with the daemon's own
/// checks if it is bad.
fn load_session(plan: &Plan, cfg: &SystemConfig) -> Result<Session, PrepareError> {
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
        ar3n_policy::Policy::load_file(
            p,
            &ar3n_policy::Limits {
                max_file_bytes: cfg.policy.max_file_bytes,
                max_inference_us: cfg.policy.max_inference_us,
            },
        )?;
    }
    Ok(session)
}

/// Every daemon's command line, in start order.
fn launches(
    plan: &Plan,
    device: ar3n_config::DeviceKind,
    instance: &str,
    run_dir: &Path,
    summaries: &Path,
    db: &Path,
    run_uid: &str,
) -> Result<Vec<Launch>, PrepareError> {
    let abs = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    let common = Common {
        instance: instance.to_owned(),
        config: plan.config.map(abs),
    };
    let source = match (plan.session, plan.console) {
        (_, true) => TaskSource::Operated,
        (Some(s), false) => TaskSource::Session(abs(s)),
        (None, false) if plan.policy.is_some() => {
            // The task must run the same session as validated here.
            let file = run_dir.join("session.toml");
            std::fs::write(&file, ar3n_session::default_session_with_policy()).map_err(
                |source| PrepareError::Write {
                    file: file.clone(),
                    source,
                },
            )?;
            TaskSource::Session(file)
        }
        (None, false) => TaskSource::BuiltIn,
    };
    let launch = |args| Launch {
        common: common.clone(),
        args,
    };
    Ok(vec![
        launch(DaemonArgs::Device { kind: device }),
        launch(DaemonArgs::Servo),
        launch(DaemonArgs::Policy {
            policy: plan.policy.map(abs),
        }),
        // Before the task, so that it sees the first trial start.
        launch(DaemonArgs::Recorder {
            db: db.to_owned(),
            run_uid: run_uid.to_owned(),
            subject: plan.subject,
        }),
        launch(DaemonArgs::Task {
            source,
            summaries: summaries.to_owned(),
            start_at: plan.start_at,
        }),
        // A watcher, last: the screens join a running system.
        launch(DaemonArgs::Web {
            listen: plan.web_listen.map(str::to_owned),
            db: db.to_owned(),
        }),
    ])
}

/// Starts the daemons in order, each ready before the next.
pub fn start_all(p: &Prepared, stop: &AtomicBool) -> (Supervisor, Option<StartError>) {
    let mut sup = Supervisor::new(
        p.cfg.supervisor,
        p.bin_dir.clone(),
        p.instance.run_dir().to_path_buf(),
    );
    for spec in p.specs.iter().cloned() {
        let daemon = spec.daemon;
        match sup.start(spec, stop) {
            Ok(()) => tracing::info!("{daemon} ready"),
            Err(e) => return (sup, Some(e)),
        }
    }
    (sup, None)
}

/// `start_all`, or an error after stopping what did start.
pub fn start_system(p: &Prepared, stop: &AtomicBool) -> Result<Supervisor, NotStarted> {
    let (mut sup, failure) = start_all(p, stop);
    if let Some(f) = failure {
        sup.stop_all();
        return Err(NotStarted(f));
    }
    Ok(sup)
}

/// A flag that SIGINT and SIGTERM set: the run stops cleanly at its next step.
pub fn stop_on_signals() -> std::io::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, stop.clone())?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, stop.clone())?;
    Ok(stop)
}

/// Supervises until the session completes, `duration` passes or `stop` is set, calling
/// `each_second` once a second (a live status line); the failure, if supervision gave up.
pub fn supervise_until_done(
    duration: Option<Duration>,
    sup: &mut Supervisor,
    stop: &AtomicBool,
    mut each_second: impl FnMut(),
) -> Option<String> {
    let started = Instant::now();
    let mut last_line = Instant::now();
    loop {
        if stop.load(Ordering::Relaxed) {
            tracing::info!("stopping on request");
            return None;
        }
        if duration.is_some_and(|d| started.elapsed() >= d) {
            tracing::info!("duration reached; stopping");
            return None;
        }
        match sup.poll() {
            Poll::Ok => {}
            Poll::SessionComplete => {
                tracing::info!("session complete");
                return None;
            }
            Poll::Failed(f) => return Some(f),
        }
        if last_line.elapsed() >= Duration::from_secs(1) {
            each_second();
            last_line = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo(p: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../..")
            .join(p)
    }

    /// A plan on an instance of this test's own.
    fn plan<'a>(instance: &'a str, db: &'a Path) -> Plan<'a> {
        Plan {
            config: None,
            session: None,
            policy: None,
            instance,
            bin_dir: Some(Path::new("/nonexistent/bin")),
            device: None,
            db: Some(db),
            subject: None,
            start_at: None,
            web_listen: None,
            console: false,
        }
    }

    fn args_of(p: &Prepared, d: Daemon) -> &Spec {
        p.specs.iter().find(|s| s.daemon == d).unwrap()
    }

    fn has(args: &[String], pair: &[&str]) -> bool {
        args.windows(pair.len()).any(|w| w == pair)
    }

    #[test]
    fn a_plan_is_prepared_into_every_daemon_s_command_line_in_start_order() {
        let name = format!("launch-a-{}", std::process::id());
        let db = std::env::temp_dir().join(format!("{name}.sqlite"));
        let mut pl = plan(&name, &db);
        pl.subject = Some(3);
        pl.start_at = Some(2);
        pl.web_listen = Some(ANY_PORT);
        let p = prepare(&pl).unwrap();
        let order: Vec<Daemon> = p.specs.iter().map(|s| s.daemon).collect();
        use Daemon::*;
        assert_eq!(order, [Device, Servo, Policy, Recorder, Task, Web]);
        assert_eq!(args_of(&p, Device).binary, "ar3n-device-sim");
        for s in &p.specs {
            assert!(has(&s.args, &["--instance", &name]), "{s:?}");
        }
        let task = args_of(&p, Task);
        let summaries = p.summaries.display().to_string();
        assert!(has(&task.args, &["--summaries", &summaries]), "{task:?}");
        assert!(has(&task.args, &["--start-at", "2"]), "{task:?}");
        assert_eq!(task.restart_args, ["--resume"]);
        let rec = args_of(&p, Recorder);
        let db_abs = p.db.display().to_string();
        assert!(p.db.is_absolute());
        assert!(
            has(&rec.args, &["--db", &db_abs, "--run-uid", &p.run_uid]),
            "{rec:?}"
        );
        assert!(has(&rec.args, &["--subject", "3"]), "{rec:?}");
        assert!(p.run_uid.starts_with(&format!("{name}-")));
        let web = args_of(&p, Web);
        assert!(has(&web.args, &["--listen", ANY_PORT]) && has(&web.args, &["--db", &db_abs]));
        // A fresh, empty summaries file; the instance is held until `p` goes.
        assert_eq!(std::fs::read_to_string(&p.summaries).unwrap(), "");
        let e = prepare(&pl).err().expect("the instance is locked");
        assert!(format!("{e:#}").contains("already running"), "{e:#}");
        drop(p);
        prepare(&pl).expect("free again");
    }

    #[test]
    fn a_bad_policy_is_refused_before_anything_is_locked_and_a_good_one_adds_its_trial() {
        let name = format!("launch-b-{}", std::process::id());
        let db = std::env::temp_dir().join(format!("{name}.sqlite"));
        let bad = std::env::temp_dir().join(format!("{name}-bad.onnx"));
        std::fs::write(&bad, b"not a model").unwrap();
        let mut pl = plan(&name, &db);
        pl.policy = Some(&bad);
        assert!(prepare(&pl).is_err());
        let shipped = repo(DEFAULT_POLICY);
        pl.policy = Some(&shipped);
        let p = prepare(&pl).expect("nothing was locked by the refused plan");
        let policy = args_of(&p, Daemon::Policy);
        let abs = std::fs::canonicalize(&shipped)
            .unwrap()
            .display()
            .to_string();
        assert!(has(&policy.args, &["--policy", &abs]), "{policy:?}");
        // The task runs the default session with the policy trial, as validated here.
        let task = args_of(&p, Daemon::Task);
        let i = task.args.iter().position(|a| a == "--session").unwrap();
        let session = std::fs::read_to_string(&task.args[i + 1]).unwrap();
        assert_eq!(session, ar3n_session::default_session_with_policy());
        assert_eq!(p.session.runs.len(), 4);
        let _ = std::fs::remove_file(bad);
    }

    #[test]
    fn the_console_s_task_runs_what_the_console_starts_and_a_touch_may_wait_for_calibration() {
        let name = format!("launch-c-{}", std::process::id());
        let db = std::env::temp_dir().join(format!("{name}.sqlite"));
        let mut pl = plan(&name, &db);
        pl.console = true;
        pl.device = Some(ar3n_config::DeviceKind::Touch);
        let p = prepare(&pl).unwrap();
        let task = args_of(&p, Daemon::Task);
        assert!(task.args.contains(&"--operated".to_string()));
        assert!(!task.args.contains(&"--session".to_string()), "{task:?}");
        let device = args_of(&p, Daemon::Device);
        assert_eq!(device.binary, "ar3n-device-touch");
        let wait = p.cfg.touch.calibration_timeout_s + 10.0;
        assert_eq!(device.ready_timeout_s, Some(wait));
    }

    #[test]
    fn supervision_ends_on_stop_or_duration_with_no_failure() {
        let mut sup = Supervisor::new(
            ar3n_config::SystemConfig::default().supervisor,
            PathBuf::from("/nonexistent"),
            std::env::temp_dir(),
        );
        let stop = AtomicBool::new(false);
        let mut ticks = 0;
        let r = supervise_until_done(Some(Duration::from_millis(1100)), &mut sup, &stop, || {
            ticks += 1
        });
        assert_eq!((r, ticks), (None, 1));
        stop.store(true, Ordering::Relaxed);
        assert_eq!(supervise_until_done(None, &mut sup, &stop, || {}), None);
    }
}
