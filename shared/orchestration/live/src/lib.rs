//! A study subject's or a course patient's session, live through the daemons: `ar3n up`
//! with the subject's session (from the next trial not done), the recorder writing into the
//! study database, the simulated device's patient the subject's own, the device mirrored as
//! the protocol asks, and a `personalised` arm's break prepared while the daemons run.
//!
//! The caller (`ar3n study run`, `ar3n patient session`, later the console) gives what it
//! parsed and prints what it likes from an [`Observer`] and the [`Ran`] it gets back; this
//! crate prints nothing, and nothing it logs names a blinded arm.

use ar3n_config::SystemConfig;
use ar3n_personal::Settings;
use ar3n_store::Store;
use ar3n_study::SubjectSession;
use ar3n_study::personal::{BreakError, BreakEvent, LiveBreak, Personaliser};
use std::path::{Path, PathBuf};

/// What a live session runs with.
pub struct LiveSession<'a> {
    /// The study database the recorder writes into.
    pub db: &'a Path,
    /// The instance the daemons run on.
    pub instance: &'a str,
    /// The launcher's options (configuration file, policy, binaries, device, web address).
    pub system: &'a ar3n_system::SystemOptions,
    /// How a `personalised` arm's policy is fine-tuned and gated (read by the caller for
    /// every subject, so that a bad file cannot stop only that arm's).
    pub settings: &'a Settings,
    /// The simulated device's virtual patient (`PatientParams::for_subject`).
    pub model_seed: u64,
}

/// What the caller may want to show while the session runs.
pub trait Observer {
    /// The daemons were started (or failed to: the failure is in [`Ran::failure`]).
    fn started(&mut self, _prepared: &ar3n_system::Prepared) {}
    /// The break's preparation moved on. The same events come in every arm's break (the
    /// console shows each as "preparing the next phase"), so showing them tells nothing.
    fn break_event(&mut self, _event: &BreakEvent) {}
}

/// An observer that shows nothing.
pub struct Quiet;
impl Observer for Quiet {}

/// How a live session ended.
#[derive(Debug)]
pub struct Ran {
    /// The task's summaries file and the recording's database and run id, to print.
    pub summaries: PathBuf,
    pub db: PathBuf,
    pub run_uid: String,
    /// Why the session stopped before its end (a daemon that failed, a signal), if it did.
    pub failure: Option<String>,
    /// The break's preparation could not be recorded (the generalist stayed).
    pub break_failed: Option<String>,
}

/// A live session that could not be run.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error(transparent)]
    Instance(#[from] ar3n_msg::InstanceError),
    #[error("cannot {what} {path}: {source}")]
    Io {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Prepare(#[from] ar3n_system::PrepareError),
    #[error(transparent)]
    Study(#[from] ar3n_study::admin::AdminError),
    #[error("the personalisation break: {0}")]
    Break(#[from] BreakError),
    #[error("cannot install the signal handlers: {0}")]
    Signals(#[source] std::io::Error),
}

fn io(what: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> LiveError {
    let path = path.to_owned();
    move |source| LiveError::Io { what, path, source }
}

impl LiveSession<'_> {
    /// Runs `p` (from its first trial not done) under `sys_cfg` until the session ends, is
    /// stopped, or a daemon fails for good.
    pub fn run(
        &self,
        p: &SubjectSession,
        sys_cfg: SystemConfig,
        observer: &mut dyn Observer,
    ) -> Result<Ran, LiveError> {
        let instance = ar3n_msg::Instance::new(self.instance)?;
        instance.create_dirs()?;
        let session_file = instance.run_dir().join("study-session.toml");
        std::fs::write(&session_file, &p.session_text)
            .map_err(io("write the session file", &session_file))?;
        let sys_cfg = self.subject_config(p, sys_cfg);
        let config_file = instance.run_dir().join("study-config.toml");
        std::fs::write(&config_file, sys_cfg.to_toml())
            .map_err(io("write the configuration", &config_file))?;
        let (policy, mut brk) = self.policy_and_break(p, &instance, &sys_cfg)?;
        let db = std::path::absolute(self.db).map_err(io("resolve", self.db))?;
        let mut plan = self
            .system
            .plan(self.instance, Some(&session_file), policy.as_deref());
        plan.config = Some(&config_file);
        plan.db = Some(&db);
        plan.subject = Some(p.subject.key.0);
        plan.start_at = Some(p.first);
        let prepared = ar3n_system::prepare(&plan)?;
        let stop = ar3n_system::stop_on_signals().map_err(LiveError::Signals)?;
        let (mut sup, failure) = ar3n_system::start_all(&prepared, &stop);
        observer.started(&prepared);
        let mut store = match brk {
            Some(_) => Some(ar3n_study::admin::open_existing(self.db)?),
            None => None,
        };
        let mut break_failed = None;
        let failure = failure.map(|e| e.to_string()).or_else(|| {
            ar3n_system::supervise_until_done(None, &mut sup, &stop, || {
                let (Some(b), Some(store)) = (brk.as_mut(), store.as_mut()) else {
                    return;
                };
                match b.poll(store) {
                    Ok(Some(e)) => observer.break_event(&e),
                    Ok(None) => {}
                    Err(e) => {
                        tracing::error!("the break's preparation: {e}; the generalist stays");
                        break_failed = Some(e.to_string());
                        brk = None;
                    }
                }
            })
        });
        sup.stop_all();
        if let (Some(b), Some(store)) = (brk, store.as_mut())
            && let Err(e) = b.finish(store)
        {
            break_failed = Some(e.to_string());
        }
        Ok(Ran {
            summaries: prepared.summaries.clone(),
            db: prepared.db.clone(),
            run_uid: prepared.run_uid.clone(),
            failure,
            break_failed,
        })
    }

    /// The configuration the daemons run under: the subject's own virtual patient (a
    /// hardware device has a person holding it and ignores these keys), every device
    /// mirrored if the protocol asks.
    fn subject_config(&self, p: &SubjectSession, mut sys_cfg: SystemConfig) -> SystemConfig {
        sys_cfg.patient = sys_cfg.patient.for_subject(self.model_seed);
        if p.first > 0 && sys_cfg.patient.learns() {
            tracing::warn!(
                "the simulated device's patient starts trial {} without what it learned in the \
                 earlier trials (an offline run replays them)",
                p.first + 1
            );
        }
        if p.protocol.mirror {
            // The paper's mapping: the hand's x and depth reversed on the screen. A virtual
            // patient sees the task's own coordinates: it has nothing to mirror.
            for d in ar3n_config::DEVICES {
                d.kind.set_mirrored(&mut sys_cfg, true);
            }
        }
        sys_cfg
    }

    /// The policy the daemons start with, and the break to prepare while they run: none
    /// for a subject who is not in a `personalised` arm or whose break is past (its
    /// decision, recorded then or made now, is the policy they start with).
    fn policy_and_break(
        &self,
        p: &SubjectSession,
        instance: &ar3n_msg::Instance,
        sys_cfg: &SystemConfig,
    ) -> Result<(Option<PathBuf>, Option<LiveBreak>), LiveError> {
        let policy = match p.policy_file(|k| self.system.policy_file(k))? {
            // Under one name for every subject: the daemon logs and publishes the path, and
            // `policies/ar3n-teach.onnx` would name a `teach` subject's arm.
            Some(f) if p.uses_teach => {
                let file = instance.run_dir().join("study-policy.onnx");
                let bytes = std::fs::read(&f).map_err(io("read the policy", &f))?;
                ar3n_policy::write_file(&file, &bytes).map_err(io("write", &file))?;
                Some(file)
            }
            Some(f) => Some(f),
            None => self.system.policy.clone(),
        };
        let (true, Some(generalist), Some(k)) = (p.personalised, &policy, p.personalise_before())
        else {
            return Ok((policy, None));
        };
        let generalist_bytes =
            std::fs::read(generalist).map_err(io("read the generalist policy", generalist))?;
        let policy_dir = instance.policy_dir(&sys_cfg.policy.dir);
        let b = LiveBreak::new(
            &std::path::absolute(self.db).map_err(io("resolve", self.db))?,
            p.study.clone(),
            p.subject.clone(),
            k,
            sys_cfg
                .task
                .pause_after_s(p.session.runs[k.saturating_sub(1)].break_after_s),
            &policy_dir,
            ar3n_policy::Limits {
                max_file_bytes: sys_cfg.policy.max_file_bytes,
                max_inference_us: sys_cfg.policy.max_inference_us,
            },
            generalist_bytes.clone(),
            self.settings.clone(),
            sys_cfg.model(),
        );
        if p.first < k {
            return Ok((policy, Some(b)));
        }
        // Resumed at or after the break: the decision made then stands, or (resumed at the
        // arm's first trial, the break gone) is made now, before the daemons start.
        let mut store: Store = ar3n_study::admin::open_existing(self.db)?;
        let model = sys_cfg.model();
        let personaliser = Personaliser {
            generalist: &generalist_bytes,
            settings: self.settings,
            cfg: &model,
        };
        let (file, _) = ar3n_study::personal::at_break(
            &mut store,
            &p.study,
            &p.subject,
            k,
            &personaliser,
            ar3n_rt::unix_ms(),
        )?;
        std::fs::create_dir_all(&policy_dir).map_err(io("create", &policy_dir))?;
        ar3n_policy::write_file(&b.file(), &file).map_err(io("write", &b.file()))?;
        Ok((Some(b.file()), None))
    }
}
