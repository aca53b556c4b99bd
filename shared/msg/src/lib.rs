//! Every message exchanged by the AR3n-rt processes, every service name, and one opener
//! per service with its QoS, so that every process opens every service identically.
//!
//! Messages are `#[repr(C)]`, hold no pointers, carry a stable `type_name`, a sequence
//! number and a CLOCK_MONOTONIC timestamp (ns), so every consumer can measure age and loss.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

pub use iceoryx2;

mod instance;
pub use instance::{Instance, InstanceError};

/// Most resampled points a trial's path may have (819 cm at the default 0.2 cm spacing).
pub const MAX_PATH_SAMPLES: usize = 4096;
/// Length of the error history: the paper's n.
pub const HISTORY_LEN: usize = 25;
/// Longest shape name carried in a trial, bytes.
pub const NAME_LEN: usize = 48;

pub type Svc = ipc::Service;
pub type Pub<T> = Publisher<Svc, T, ()>;
pub type Sub<T> = Subscriber<Svc, T, ()>;

/// Nanoseconds on CLOCK_MONOTONIC: the one clock of every timestamp and watchdog.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc_timespec();
    // SAFETY: clock_gettime writes a timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn libc_timespec() -> libc::timespec {
    libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    }
}

/// Bits of [`DeviceState::status`].
pub mod device_status {
    /// Force output is enabled.
    pub const ENABLED: u32 = 1;
    /// The device is in a fault state and applies no force.
    pub const FAULT: u32 = 2;
    pub const CALIBRATED: u32 = 4;
    /// The newest command had expired (or none was received): force zeroed.
    pub const COMMAND_EXPIRED: u32 = 8;
    /// The applied force was clamped to the device limit.
    pub const CLAMPED: u32 = 16;
    /// A (simulated) patient is tracing a trial.
    pub const PATIENT_ACTIVE: u32 = 32;
}

/// The device's state, published every device tick (1 kHz).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("ar3n::DeviceState")]
pub struct DeviceState {
    pub seq: u64,
    pub t_ns: u64,
    /// End-effector position, cm.
    pub position: [f64; 2],
    /// Velocity, cm/s.
    pub velocity: [f64; 2],
    /// The force the device applied during the tick that led here, N.
    pub force: [f64; 2],
    /// The trial the (simulated) patient is tracing, 0 when none.
    pub trial_id: u64,
    /// Device tick at which that trial started: ticks since are `seq - trial_start_seq`.
    pub trial_start_seq: u64,
    /// The command applied during this tick (0: none), and when the servo sent it.
    pub command_seq: u64,
    pub command_t_ns: u64,
    pub status: u32,
    pub _reserved: u32,
}

/// Bits of [`DeviceCommand::mode`].
pub mod command_mode {
    /// Apply no force.
    pub const ZERO: u32 = 0;
    /// Apply `force`.
    pub const FORCE: u32 = 1;
}

/// A force command from the servo (1 kHz).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("ar3n::DeviceCommand")]
pub struct DeviceCommand {
    pub seq: u64,
    /// When the servo computed it.
    pub t_ns: u64,
    /// The device state it answered.
    pub state_seq: u64,
    /// N.
    pub force: [f64; 2],
    /// The device zeroes force when the newest command is older than this, ns.
    pub expiry_ns: u64,
    pub mode: u32,
    pub _reserved: u32,
}

/// Trial phases.
pub mod phase {
    pub const IDLE: u32 = 0;
    pub const RUNNING: u32 = 1;
    pub const DONE: u32 = 2;
}

/// Assistance modes of a trial.
pub mod assist_mode {
    pub const NONE: u32 = 0;
    /// Error reduction with `er_zone_cm` and `er_gain_n_per_cm`.
    pub const ER: u32 = 1;
    /// Proportional with the constant `kappa`.
    pub const CONSTANT: u32 = 2;
    /// Proportional with the policy's gain.
    pub const POLICY: u32 = 3;
}

/// The current trial: what to trace and how to assist. Published on change, kept as
/// history so a late joiner gets it.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("ar3n::Trial")]
pub struct Trial {
    pub seq: u64,
    pub t_ns: u64,
    /// Unique within a session, from 1; 0 means no trial.
    pub trial_id: u64,
    /// Seed of the simulated patient for this trial.
    pub patient_seed: u64,
    pub phase: u32,
    pub mode: u32,
    pub kappa: f64,
    pub er_zone_cm: f64,
    pub er_gain_n_per_cm: f64,
    /// Arc length of the path, cm (the resampled points alone lose the exact length).
    pub length_cm: f64,
    /// Time limit of the trial, s.
    pub time_limit_s: f64,
    pub n_samples: u32,
    pub name_len: u32,
    pub name: [u8; NAME_LEN],
    /// The path as resampled by the core (`Path::points`), cm.
    pub samples: [[f64; 2]; MAX_PATH_SAMPLES],
}

impl Trial {
    /// An idle trial (no path): the state before a session starts and after it ends.
    pub fn idle(seq: u64) -> Trial {
        Trial {
            seq,
            t_ns: monotonic_ns(),
            trial_id: 0,
            patient_seed: 0,
            phase: phase::IDLE,
            mode: assist_mode::NONE,
            kappa: 0.0,
            er_zone_cm: 0.0,
            er_gain_n_per_cm: 0.0,
            length_cm: 0.0,
            time_limit_s: 0.0,
            n_samples: 0,
            name_len: 0,
            name: [0; NAME_LEN],
            samples: [[0.0; 2]; MAX_PATH_SAMPLES],
        }
    }

    /// Fills name and path from a core shape; fails if the path has too many samples.
    pub fn set_shape(&mut self, shape: &ar3n_core::Shape) -> Result<(), MsgError> {
        let pts = shape.path.points();
        if pts.len() > MAX_PATH_SAMPLES {
            return Err(MsgError::PathTooLong {
                shape: shape.name.clone(),
                samples: pts.len(),
            });
        }
        for (dst, p) in self.samples.iter_mut().zip(pts) {
            *dst = [p.x, p.y];
        }
        self.n_samples = pts.len() as u32;
        self.length_cm = shape.path.length();
        let name = shape.name.as_bytes();
        let n = name.len().min(NAME_LEN);
        self.name = [0; NAME_LEN];
        self.name[..n].copy_from_slice(&name[..n]);
        self.name_len = n as u32;
        Ok(())
    }

    pub fn name(&self) -> &str {
        let n = (self.name_len as usize).min(NAME_LEN);
        std::str::from_utf8(&self.name[..n]).unwrap_or("?")
    }

    /// The path's samples (clamped to capacity, so a corrupt count cannot overrun).
    pub fn samples(&self) -> &[[f64; 2]] {
        &self.samples[..(self.n_samples as usize).min(MAX_PATH_SAMPLES)]
    }
}

/// Bits of [`ServoTelemetry::flags`].
pub mod servo_flags {
    /// The force was saturated or rate-limited.
    pub const CLAMPED: u32 = 1;
    /// No fresh policy gain: κ is ramping to zero.
    pub const STALE_GAIN: u32 = 2;
    /// No fresh device state: force zero.
    pub const STALE_DEVICE: u32 = 4;
    /// A fault holds the force at zero (see `fault`).
    pub const FAULT: u32 = 8;
    /// No running trial: force zero.
    pub const NO_TRIAL: u32 = 16;
    /// The task stopped publishing error histories during a trial: force zero.
    pub const STALE_TASK: u32 = 32;
}

/// Why the servo is in fault.
pub mod fault {
    pub const NONE: u32 = 0;
    pub const NON_FINITE_STATE: u32 = 1;
    pub const NON_FINITE_GAIN: u32 = 2;
    pub const BAD_TRIAL: u32 = 3;
    pub const STALE_DEVICE: u32 = 4;
    pub const OVERRUNS: u32 = 5;
    pub const DEVICE_FAULT: u32 = 6;

    pub fn describe(code: u32) -> &'static str {
        match code {
            NONE => "none",
            NON_FINITE_STATE => "non-finite or out-of-range device state",
            NON_FINITE_GAIN => "non-finite or out-of-range gain",
            BAD_TRIAL => "the trial is not usable (its path or assistance parameters)",
            STALE_DEVICE => "no fresh device state",
            OVERRUNS => "too many consecutive overruns",
            DEVICE_FAULT => "the device reports a fault",
            _ => "unknown",
        }
    }
}

/// What the servo did in one cycle (1 kHz).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("ar3n::ServoTelemetry")]
pub struct ServoTelemetry {
    pub seq: u64,
    pub t_ns: u64,
    /// The device state acted on.
    pub state_seq: u64,
    pub state_t_ns: u64,
    pub trial_id: u64,
    /// Device tick at which the trial started (copied from the state).
    pub trial_start_seq: u64,
    pub position: [f64; 2],
    /// x_d.
    pub target: [f64; 2],
    pub error_cm: f64,
    pub progress_cm: f64,
    /// The κ requested (constant or policy, after the stale-gain ramp).
    pub kappa: f64,
    /// The law's gain this cycle, N/cm.
    pub gain_n_per_cm: f64,
    /// The command's force, N.
    pub force: [f64; 2],
    /// Distance the pen moved since the previous state, cm.
    pub moved_cm: f64,
    pub flags: u32,
    pub fault: u32,
    /// The policy that produced the gain (0: none).
    pub policy_id: u64,
    pub wake_latency_ns: u64,
    pub compute_ns: u64,
    /// Age of the device state when the command was sent.
    pub state_to_command_ns: u64,
    pub gain_age_ns: u64,
    /// Device states skipped since start (seq gaps).
    pub missed_states: u64,
    pub overruns: u64,
}

/// The last 25 tracking errors sampled at 50 Hz, newest first (the policy's input).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("ar3n::ErrorHistory")]
pub struct ErrorHistory {
    pub seq: u64,
    pub t_ns: u64,
    pub trial_id: u64,
    /// Decision index within the trial.
    pub block: u64,
    /// cm, newest first.
    pub errors: [f32; HISTORY_LEN],
    pub _reserved: u32,
}

/// A gain from the policy, answering one error history.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("ar3n::PolicyGain")]
pub struct PolicyGain {
    pub seq: u64,
    pub t_ns: u64,
    pub history_seq: u64,
    pub history_t_ns: u64,
    pub kappa: f64,
    pub policy_id: u64,
}

/// Longest path or message text carried by the policy control messages, bytes.
pub const TEXT_LEN: usize = 512;

/// Fixed-capacity UTF-8 text for messages.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("ar3n::Text")]
pub struct Text {
    pub len: u32,
    pub bytes: [u8; TEXT_LEN],
}

impl Text {
    /// `s`, cut at a character boundary to fit.
    pub fn new(s: &str) -> Text {
        let mut n = s.len().min(TEXT_LEN);
        while !s.is_char_boundary(n) {
            n -= 1;
        }
        let mut bytes = [0u8; TEXT_LEN];
        bytes[..n].copy_from_slice(&s.as_bytes()[..n]);
        Text {
            len: n as u32,
            bytes,
        }
    }

    pub fn as_str(&self) -> &str {
        let n = (self.len as usize).min(TEXT_LEN);
        std::str::from_utf8(&self.bytes[..n]).unwrap_or("?")
    }
}

/// A request to the policy daemon: activate the policy file at `path`.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("ar3n::PolicyRequest")]
pub struct PolicyRequest {
    pub seq: u64,
    pub t_ns: u64,
    pub path: Text,
}

/// The policy daemon's answer: activated, or why not (in words for the user).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("ar3n::PolicyResponse")]
pub struct PolicyResponse {
    pub seq: u64,
    pub t_ns: u64,
    /// 1: activated; 0: refused, the running policy stays.
    pub ok: u32,
    pub _reserved: u32,
    pub policy_id: u64,
    pub message: Text,
}

/// The policy daemon's state, published on every change (kept as history).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("ar3n::PolicyState")]
pub struct PolicyState {
    pub seq: u64,
    pub t_ns: u64,
    /// 0: no policy loaded.
    pub active_id: u64,
    pub swaps: u64,
    pub rejected: u64,
    pub active_path: Text,
    /// The last refusal, in words (empty if none).
    pub last_error: Text,
}

/// Percentiles of a timing distribution, ns.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[repr(C)]
#[type_name("ar3n::Percentiles")]
pub struct Percentiles {
    pub count: u64,
    pub p50: u64,
    pub p99: u64,
    pub p999: u64,
    pub max: u64,
}

/// A daemon's loop health, published once a second and kept as history for `ar3n status`.
#[derive(Debug, Clone, Copy, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[repr(C)]
#[type_name("ar3n::LoopStatus")]
pub struct LoopStatus {
    pub seq: u64,
    pub t_ns: u64,
    pub pid: u32,
    /// SCHED_FIFO priority in effect (0: not realtime).
    pub fifo_priority: u32,
    pub cycles: u64,
    /// Cycles per second over the last report interval.
    pub rate_hz: f64,
    pub overruns: u64,
    pub faults: u64,
    pub memory_locked: u32,
    /// Pinned CPU + 1 (0: not pinned).
    pub cpu_plus_one: u32,
    pub wake_latency: Percentiles,
    pub period_jitter: Percentiles,
    pub compute: Percentiles,
    /// Servo: device state to command. Policy: history to gain.
    pub latency: Percentiles,
}

#[derive(Debug, thiserror::Error)]
pub enum MsgError {
    #[error("cannot create the iceoryx2 node `{node}`: {reason}")]
    Node { node: String, reason: String },
    #[error(
        "cannot open the service `{service}`: {reason} (is another AR3n-rt version running on \
         this instance? Stop it, or use another --instance)"
    )]
    Service {
        service: &'static str,
        reason: String,
    },
    #[error("cannot create a port on `{service}`: {reason}")]
    Port {
        service: &'static str,
        reason: String,
    },
    #[error(
        "shape `{shape}` has {samples} samples, more than a trial can carry ({MAX_PATH_SAMPLES})"
    )]
    PathTooLong { shape: String, samples: usize },
}

/// Service names.
pub mod names {
    pub const DEVICE_STATE: &str = "ar3n/device/state";
    pub const DEVICE_COMMAND: &str = "ar3n/device/command";
    pub const TRIAL: &str = "ar3n/task/trial";
    pub const TELEMETRY: &str = "ar3n/servo/telemetry";
    pub const ERROR_HISTORY: &str = "ar3n/task/error_history";
    pub const GAIN: &str = "ar3n/policy/gain";
    pub const POLICY_CONTROL: &str = "ar3n/policy/control";
    pub const POLICY_STATE: &str = "ar3n/policy/state";
    /// `ar3n/<daemon>/status`.
    pub fn status(daemon: &str) -> String {
        format!("ar3n/{daemon}/status")
    }
}

/// In the run directory: the path of the policy the policy daemon activated last, so a
/// restarted daemon carries on with it rather than with its start-up policy.
pub const ACTIVE_POLICY_FILE: &str = "policy-active";

/// The daemons, by the names their status services and nodes use.
pub const DAEMONS: [&str; 4] = ["device", "servo", "task", "policy"];

/// Creates this process's node on `instance`, with iceoryx2's own signal handling off
/// (the daemons handle signals with signal-hook).
pub fn node(instance: &Instance, name: &str) -> Result<Node<Svc>, MsgError> {
    let err = |reason: String| MsgError::Node {
        node: name.to_owned(),
        reason,
    };
    let node_name = NodeName::new(name).map_err(|e| err(format!("{e:?}")))?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .config(instance.iceoryx_config())
        .create::<Svc>()
        .map_err(|e| err(format!("{e:?}")))
}

fn service_name(name: &'static str) -> Result<ServiceName, MsgError> {
    ServiceName::new(name).map_err(|e| MsgError::Service {
        service: name,
        reason: format!("{e:?}"),
    })
}

/// QoS of a publish-subscribe service.
struct Qos {
    publishers: usize,
    subscribers: usize,
    history: usize,
    buffer: usize,
}

fn open_pubsub<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    name: &'static str,
    q: Qos,
) -> Result<PubSubFactory<Svc, T, ()>, MsgError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .max_publishers(q.publishers)
        .max_subscribers(q.subscribers)
        .max_nodes(16)
        .history_size(q.history)
        .subscriber_max_buffer_size(q.buffer)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| MsgError::Service {
            service: name,
            reason: format!("{e:?}"),
        })
}

fn open_event(node: &Node<Svc>, name: &'static str) -> Result<EventFactory<Svc>, MsgError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(4)
        .max_listeners(4)
        .max_nodes(16)
        .open_or_create()
        .map_err(|e| MsgError::Service {
            service: name,
            reason: format!("{e:?}"),
        })
}

/// Device state: one publisher (the device; a restarted device takes the port back),
/// latest value wins, one sample of history so a new servo starts from the current state.
pub fn device_state(node: &Node<Svc>) -> Result<PubSubFactory<Svc, DeviceState, ()>, MsgError> {
    open_pubsub(
        node,
        names::DEVICE_STATE,
        Qos {
            publishers: 2,
            subscribers: 8,
            history: 1,
            buffer: 8,
        },
    )
}

/// Wakes the servo when a new device state is published.
pub fn device_state_event(node: &Node<Svc>) -> Result<EventFactory<Svc>, MsgError> {
    open_event(node, names::DEVICE_STATE)
}

/// Force commands: no history (a stale command must never reach a restarted device).
pub fn device_command(node: &Node<Svc>) -> Result<PubSubFactory<Svc, DeviceCommand, ()>, MsgError> {
    open_pubsub(
        node,
        names::DEVICE_COMMAND,
        Qos {
            publishers: 2,
            subscribers: 4,
            history: 0,
            buffer: 8,
        },
    )
}

/// The trial, with history so a late or restarted joiner gets the current one. Two
/// publishers: the task, and a restarted task (or an operator tool) taking over.
pub fn trial(node: &Node<Svc>) -> Result<PubSubFactory<Svc, Trial, ()>, MsgError> {
    open_pubsub(
        node,
        names::TRIAL,
        Qos {
            publishers: 2,
            subscribers: 8,
            history: 1,
            buffer: 2,
        },
    )
}

/// Servo telemetry, every cycle. The task drains it at 50 Hz, so its buffer holds a few
/// control periods.
pub fn telemetry(node: &Node<Svc>) -> Result<PubSubFactory<Svc, ServoTelemetry, ()>, MsgError> {
    open_pubsub(
        node,
        names::TELEMETRY,
        Qos {
            publishers: 2,
            subscribers: 8,
            history: 1,
            buffer: 256,
        },
    )
}

pub fn error_history(node: &Node<Svc>) -> Result<PubSubFactory<Svc, ErrorHistory, ()>, MsgError> {
    open_pubsub(
        node,
        names::ERROR_HISTORY,
        Qos {
            publishers: 2,
            subscribers: 4,
            history: 1,
            buffer: 4,
        },
    )
}

/// Wakes the policy when a new error history is published.
pub fn error_history_event(node: &Node<Svc>) -> Result<EventFactory<Svc>, MsgError> {
    open_event(node, names::ERROR_HISTORY)
}

pub fn gain(node: &Node<Svc>) -> Result<PubSubFactory<Svc, PolicyGain, ()>, MsgError> {
    open_pubsub(
        node,
        names::GAIN,
        Qos {
            publishers: 2,
            subscribers: 4,
            history: 1,
            buffer: 4,
        },
    )
}

/// The policy daemon's state, with history for late joiners (`ar3n policy list`).
pub fn policy_state(node: &Node<Svc>) -> Result<PubSubFactory<Svc, PolicyState, ()>, MsgError> {
    open_pubsub(
        node,
        names::POLICY_STATE,
        Qos {
            publishers: 2,
            subscribers: 8,
            history: 1,
            buffer: 4,
        },
    )
}

pub type ControlFactory = iceoryx2::service::port_factory::request_response::PortFactory<
    Svc,
    PolicyRequest,
    (),
    PolicyResponse,
    (),
>;

/// Requests to the policy daemon (`ar3n policy activate`).
pub fn policy_control(node: &Node<Svc>) -> Result<ControlFactory, MsgError> {
    node.service_builder(&service_name(names::POLICY_CONTROL)?)
        .request_response::<PolicyRequest, PolicyResponse>()
        .max_nodes(16)
        .open_or_create()
        .map_err(|e| MsgError::Service {
            service: names::POLICY_CONTROL,
            reason: format!("{e:?}"),
        })
}

/// A daemon's status (`daemon` is one of [`DAEMONS`]).
pub fn status(
    node: &Node<Svc>,
    daemon: &str,
) -> Result<PubSubFactory<Svc, LoopStatus, ()>, MsgError> {
    let name: &'static str = match daemon {
        "device" => "ar3n/device/status",
        "servo" => "ar3n/servo/status",
        "task" => "ar3n/task/status",
        "policy" => "ar3n/policy/status",
        _ => {
            return Err(MsgError::Service {
                service: "ar3n/?/status",
                reason: format!("unknown daemon `{daemon}`"),
            });
        }
    };
    open_pubsub(
        node,
        name,
        Qos {
            publishers: 2,
            subscribers: 8,
            history: 1,
            buffer: 2,
        },
    )
}

/// Creates a publisher and connects it, so history reaches subscribers before the loop.
pub fn publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(
    f: &PubSubFactory<Svc, T, ()>,
    service: &'static str,
) -> Result<Pub<T>, MsgError> {
    let p = f.publisher_builder().create().map_err(|e| MsgError::Port {
        service,
        reason: format!("{e:?}"),
    })?;
    let _ = p.update_connections();
    Ok(p)
}

/// Runs `open` until it succeeds or `timeout` passes: processes of one system start in
/// any order, and two of them creating the same service at the same instant can make one
/// attempt fail transiently.
pub fn retry<T>(
    timeout: std::time::Duration,
    mut open: impl FnMut() -> Result<T, MsgError>,
) -> Result<T, MsgError> {
    let start = std::time::Instant::now();
    loop {
        match open() {
            Ok(v) => return Ok(v),
            Err(e) if start.elapsed() >= timeout => return Err(e),
            Err(_) => std::thread::sleep(std::time::Duration::from_millis(20)),
        }
    }
}

/// How long daemons retry opening their services at start-up.
pub const OPEN_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(5);

/// Connects subscribers that joined since the last send and delivers the history to them;
/// publishers that rarely send (the trial) call it periodically.
pub fn refresh<T: std::fmt::Debug + ZeroCopySend + 'static>(p: &Pub<T>) {
    let _ = p.update_connections();
}

/// Creates a subscriber that asks for the service's history.
pub fn subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
    f: &PubSubFactory<Svc, T, ()>,
    service: &'static str,
) -> Result<Sub<T>, MsgError> {
    f.subscriber_builder().create().map_err(|e| MsgError::Port {
        service,
        reason: format!("{e:?}"),
    })
}

pub fn notifier(f: &EventFactory<Svc>, service: &'static str) -> Result<Notifier<Svc>, MsgError> {
    f.notifier_builder().create().map_err(|e| MsgError::Port {
        service,
        reason: format!("{e:?}"),
    })
}

pub fn listener(f: &EventFactory<Svc>, service: &'static str) -> Result<Listener<Svc>, MsgError> {
    f.listener_builder().create().map_err(|e| MsgError::Port {
        service,
        reason: format!("{e:?}"),
    })
}

/// Waits for a notification on `listener` for at most `timeout`, then drains it.
///
/// `Listener::timed_wait` times out through `SO_RCVTIMEO`, which the kernel rounds up to
/// whole jiffies (4 ms at HZ=250): a 5 ms timeout took 8 to 12 ms. `ppoll` on the
/// listener's socket uses a high-resolution timer. Allocation-free.
pub fn wait_event(listener: &Listener<Svc>, timeout: std::time::Duration) {
    use iceoryx2::prelude::FileDescriptorBased;
    // SAFETY: the descriptor stays owned by the listener, which outlives this call.
    let fd = unsafe { listener.file_descriptor().native_handle() };
    let mut p = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs() as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd and a valid timespec; no signal mask is changed.
    unsafe { libc::ppoll(&mut p, 1, &ts, std::ptr::null()) };
    let _ = listener.try_wait(|_| {});
}

/// The newest sample of a subscriber, draining the older ones; `None` if nothing new.
/// Allocation-free: samples are copied out of shared memory.
#[inline]
pub fn newest<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(sub: &Sub<T>) -> Option<T> {
    let mut last = None;
    while let Ok(Some(s)) = sub.receive() {
        last = Some(*s.payload());
    }
    last
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_round_trip_between_two_nodes_of_one_isolated_instance() {
        let inst = Instance::isolated("msg-test").unwrap();
        let a = node(&inst, "a").unwrap();
        let b = node(&inst, "b").unwrap();
        let pubf = device_state(&a).unwrap();
        let subf = device_state(&b).unwrap();
        let p = publisher(&pubf, names::DEVICE_STATE).unwrap();
        let s = subscriber(&subf, names::DEVICE_STATE).unwrap();
        let _ = p.update_connections();
        for seq in 1..=3 {
            p.send_copy(DeviceState {
                seq,
                t_ns: monotonic_ns(),
                position: [1.0, 2.0],
                velocity: [0.0; 2],
                force: [0.0; 2],
                trial_id: 0,
                trial_start_seq: 0,
                command_seq: 0,
                command_t_ns: 0,
                status: device_status::ENABLED,
                _reserved: 0,
            })
            .unwrap();
        }
        let got = newest(&s).unwrap();
        assert_eq!(got.seq, 3);
        assert_eq!(got.position, [1.0, 2.0]);
        drop((p, s, pubf, subf, a, b));
        // Another instance sees nothing of this one.
        let other = Instance::isolated("msg-test").unwrap();
        let c = node(&other, "c").unwrap();
        let s2 = subscriber(&device_state(&c).unwrap(), names::DEVICE_STATE).unwrap();
        assert!(newest(&s2).is_none());
        drop((s2, c));
        inst.remove_resources();
        other.remove_resources();
        assert!(!inst.run_dir().exists());
    }

    #[test]
    fn a_trial_carries_a_shape_exactly() {
        let cfg = ar3n_core::Config::default();
        let shape = ar3n_core::Shape::builtin("lissajous", &cfg).unwrap();
        let mut t = Trial::idle(1);
        t.set_shape(&shape).unwrap();
        assert_eq!(t.name(), "lissajous");
        let pts: Vec<_> = t
            .samples()
            .iter()
            .map(|p| ar3n_core::Vec2::new(p[0], p[1]))
            .collect();
        let mut path = ar3n_core::Path::with_capacity(MAX_PATH_SAMPLES);
        path.assign_samples(&pts, t.length_cm).unwrap();
        assert_eq!(path.points(), shape.path.points());
        assert_eq!(path.length().to_bits(), shape.path.length().to_bits());
    }
}
