//! The loader thread: directory events, control requests and SIGHUP → validated
//! policies handed to the inference thread. Loading and validating happen here, off the
//! inference path; the inference thread only swaps.

use crate::{Swap, candidate, load, remember};
use anyhow::Context;
use ar3n_msg::services::ControlServer;
use ar3n_msg::{Instance, PolicyResponse, Text, monotonic_ns, services};
use ar3n_policy::{Limits, Policy, PolicyError};
use ar3n_rt::Signals;
use notify::{EventKind, RecursiveMode, Watcher};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Created files wait this long for quiet (a symlink has no close-write).
const SETTLE: Duration = Duration::from_millis(100);

pub struct Loader {
    pub instance: Instance,
    pub dir: PathBuf,
    pub limits: Limits,
    pub signals: Signals,
    pub initial: Vec<PathBuf>,
    pub tx: mpsc::Sender<Swap>,
    pub trash: mpsc::Receiver<Box<Policy>>,
}

/// The loader's state between two polls.
struct State {
    current: Option<PathBuf>,
    pending: Vec<(PathBuf, Instant)>,
}

impl Loader {
    pub fn run(self) -> anyhow::Result<()> {
        let (ev_tx, ev_rx) = mpsc::channel();
        let mut watcher = notify::recommended_watcher(move |res: notify::Result<notify::Event>| {
            if let Ok(e) = res {
                let _ = ev_tx.send(e);
            }
        })
        .context("cannot watch the policy directory")?;
        watcher
            .watch(&self.dir, RecursiveMode::NonRecursive)
            .with_context(|| format!("cannot watch {}", self.dir.display()))?;
        let node = ar3n_msg::node(&self.instance, "policy-loader")?;
        let server = ar3n_msg::retry(ar3n_msg::OPEN_TIMEOUT, || {
            services::policy_control_server(&node)
        })?;
        let mut st = State {
            current: None,
            pending: Vec::new(),
        };
        // The first that loads: the policy active before a restart, then the start-up one.
        for p in &self.initial {
            if self.attempt(p, &mut st.current).is_ok() {
                break;
            }
        }
        while !self.signals.stop_requested() {
            while let Ok(old) = self.trash.try_recv() {
                drop(old); // freeing a plan here keeps the inference thread's tick short
            }
            while let Ok(e) = ev_rx.try_recv() {
                self.on_event(&e, &mut st);
            }
            self.load_settled(&mut st);
            if self.signals.take_reload() {
                self.reload(&mut st);
            }
            self.answer_requests(&server, &mut st);
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(())
    }

    /// Loads and validates `path`, and hands it over; why it was refused otherwise (logged
    /// and published as [`refusal`] words).
    fn attempt(&self, path: &Path, current: &mut Option<PathBuf>) -> Result<u64, PolicyError> {
        let started = Instant::now();
        match load(path, &self.limits) {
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
                remember(&self.instance, path);
                let _ = self
                    .tx
                    .send(Swap::Activate(Box::new(p), path.to_path_buf()));
                Ok(id)
            }
            Err(e) => {
                let msg = refusal(&e);
                tracing::error!("{msg}");
                let _ = self.tx.send(Swap::Refused(msg));
                Err(e)
            }
        }
    }

    /// A directory event: complete files load at once, created ones wait to settle.
    fn on_event(&self, e: &notify::Event, st: &mut State) {
        use notify::event::{AccessKind, AccessMode, CreateKind, ModifyKind, RenameMode};
        for path in e.paths.iter().filter(|p| candidate(p)) {
            match e.kind {
                EventKind::Access(AccessKind::Close(AccessMode::Write))
                | EventKind::Modify(ModifyKind::Name(RenameMode::To | RenameMode::Both)) => {
                    st.pending.retain(|(p, _)| p != path);
                    let _ = self.attempt(path, &mut st.current);
                }
                EventKind::Create(
                    CreateKind::File | CreateKind::Folder | CreateKind::Any | CreateKind::Other,
                )
                | EventKind::Modify(_) => {
                    st.pending.retain(|(p, _)| p != path);
                    st.pending.push((path.clone(), Instant::now()));
                }
                _ => {}
            }
        }
    }

    fn load_settled(&self, st: &mut State) {
        let now = Instant::now();
        let (ready, waiting): (Vec<_>, Vec<_>) = st
            .pending
            .drain(..)
            .partition(|(_, t)| now.duration_since(*t) > SETTLE);
        st.pending = waiting;
        for (path, _) in ready {
            let _ = self.attempt(&path, &mut st.current);
        }
    }

    fn reload(&self, st: &mut State) {
        match st.current.clone() {
            Some(p) => {
                tracing::info!("SIGHUP: reloading {}", p.display());
                let _ = self.attempt(&p, &mut st.current);
            }
            None => tracing::warn!("SIGHUP: no policy file to reload"),
        }
    }

    fn answer_requests(&self, server: &ControlServer, st: &mut State) {
        while let Ok(Some(req)) = server.receive() {
            let path = PathBuf::from(req.payload().path.as_str());
            let (ok, id, message) = match self.attempt(&path, &mut st.current) {
                Ok(id) => (1, id, format!("activated {} ({id:016x})", path.display())),
                Err(e) => (0, 0, refusal(&e)),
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
    }
}

/// A refusal as the log, the policy state and the requester see it.
fn refusal(e: &PolicyError) -> String {
    format!("refused: {e}; the running policy stays")
}
