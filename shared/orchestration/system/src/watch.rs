//! What an instance is doing, read from its status and telemetry topics: the newest report
//! of every daemon (with whether it is still running), the trial, the servo's telemetry and
//! the device's state. `ar3n status` and `ar3n up`'s live line print it.

use ar3n_msg::{
    Daemon, DeviceState, Instance, LoopStatus, ServoTelemetry, Sub, Trial, monotonic_ns, services,
};

/// A status report older than this means the daemon is not running.
pub const STALE_NS: u64 = 3_000_000_000;

/// One daemon as the watcher last saw it.
#[derive(Debug, Clone, Copy)]
pub enum DaemonState {
    /// It reported within [`STALE_NS`] and its process exists.
    Running(LoopStatus),
    /// Its last report, `age_s` ago, or its process is gone.
    Gone { last: LoopStatus, age_s: f64 },
    /// No report was ever seen.
    Unseen,
}

pub struct Watcher {
    _node: ar3n_msg::iceoryx2::node::Node<ar3n_msg::Svc>,
    status: Vec<(Daemon, Sub<LoopStatus>, Option<LoopStatus>)>,
    trial: Sub<Trial>,
    telemetry: Sub<ServoTelemetry>,
    device: Sub<DeviceState>,
    last_trial: Option<Box<Trial>>,
    last_tel: Option<ServoTelemetry>,
    last_state: Option<DeviceState>,
}

/// The topics could not be opened to watch.
#[derive(Debug, thiserror::Error)]
pub enum WatchError {
    #[error(transparent)]
    Node(#[from] ar3n_msg::NodeError),
    #[error(transparent)]
    Port(#[from] ar3n_msg::PortError),
}

fn alive(pid: u32) -> bool {
    // SAFETY: signal 0 only checks that the process exists.
    pid > 0 && unsafe { libc::kill(pid as i32, 0) } == 0
}

impl Watcher {
    /// Subscribes to `instance`'s topics. History arrives on the publishers' next send
    /// (within about a second for the status topics).
    pub fn new(instance: &Instance) -> Result<Watcher, WatchError> {
        let node = ar3n_msg::node(instance, &format!("status-{}", std::process::id()))?;
        let mut status = Vec::new();
        for d in Daemon::ALL {
            status.push((d, services::status(d).subscriber(&node)?, None));
        }
        let trial = services::TRIAL.subscriber(&node)?;
        let telemetry = services::TELEMETRY.subscriber(&node)?;
        let device = services::DEVICE_STATE.subscriber(&node)?;
        Ok(Watcher {
            _node: node,
            status,
            trial,
            telemetry,
            device,
            last_trial: None,
            last_tel: None,
            last_state: None,
        })
    }

    /// Takes in what arrived since the last call.
    pub fn refresh(&mut self) {
        for (_, sub, last) in self.status.iter_mut() {
            if let Some(s) = ar3n_msg::newest(sub) {
                *last = Some(s);
            }
        }
        while let Ok(Some(t)) = self.trial.receive() {
            self.last_trial = Some(Box::new(*t.payload()));
        }
        if let Some(t) = ar3n_msg::newest(&self.telemetry) {
            self.last_tel = Some(t);
        }
        if let Some(s) = ar3n_msg::newest(&self.device) {
            self.last_state = Some(s);
        }
    }

    /// Every daemon, in `Daemon::ALL`'s order.
    pub fn daemons(&self) -> impl Iterator<Item = (Daemon, DaemonState)> + '_ {
        let now = monotonic_ns();
        self.status.iter().map(move |(d, _, last)| {
            let state = match last {
                None => DaemonState::Unseen,
                Some(s) if now.saturating_sub(s.t_ns) < STALE_NS && alive(s.pid) => {
                    DaemonState::Running(*s)
                }
                Some(s) => DaemonState::Gone {
                    last: *s,
                    age_s: now.saturating_sub(s.t_ns) as f64 / 1e9,
                },
            };
            (*d, state)
        })
    }

    /// The newest report of `daemon`, running or not.
    pub fn last_status(&self, daemon: Daemon) -> Option<LoopStatus> {
        self.status.iter().find(|s| s.0 == daemon).and_then(|s| s.2)
    }

    pub fn trial(&self) -> Option<&Trial> {
        self.last_trial.as_deref()
    }

    pub fn telemetry(&self) -> Option<ServoTelemetry> {
        self.last_tel
    }

    pub fn device(&self) -> Option<DeviceState> {
        self.last_state
    }
}
