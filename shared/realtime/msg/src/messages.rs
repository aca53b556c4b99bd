//! The messages: `#[repr(C)]`, no pointers, a stable `type_name`, a sequence number and a
//! CLOCK_MONOTONIC timestamp (ns) in each, so every consumer can measure age and loss.
//! Codes and bit sets are `u32` here and typed through the accessors.

use crate::{CommandMode, DeviceStatus, Fault, Phase, ServoFlags};
use ar3n_rt::monotonic_ns;
use ar3n_types::{Assistance, HISTORY_LEN, MAX_PATH_SAMPLES};
use iceoryx2::prelude::*;

/// Longest shape name carried in a trial, bytes.
pub const NAME_LEN: usize = 48;

/// A path with more points than a trial carries.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("shape `{shape}` has {samples} samples, more than a trial can carry ({MAX_PATH_SAMPLES})")]
pub struct PathTooLong {
    pub shape: String,
    pub samples: usize,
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
    /// Distance from the writing plane, cm (0 on a planar device such as the simulated one).
    pub depth_cm: f64,
    pub status: u32,
    /// The stylus buttons held, as the device reports them (bit 0: button 1).
    pub buttons: u32,
}

impl DeviceState {
    /// A state of all zeros (no trial, no status bits).
    pub fn zeroed() -> DeviceState {
        DeviceState {
            seq: 0,
            t_ns: 0,
            position: [0.0; 2],
            velocity: [0.0; 2],
            force: [0.0; 2],
            trial_id: 0,
            trial_start_seq: 0,
            command_seq: 0,
            command_t_ns: 0,
            depth_cm: 0.0,
            status: 0,
            buttons: 0,
        }
    }

    pub fn status(&self) -> DeviceStatus {
        DeviceStatus::from_bits_retain(self.status)
    }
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

impl DeviceCommand {
    pub fn mode(&self) -> Option<CommandMode> {
        CommandMode::from_code(self.mode)
    }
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
    /// The session's id: the same across a crashed task's resumption, new for every
    /// session (trial ids start again at 1 in each).
    pub session_id: u64,
    /// Seed of the simulated patient for this trial.
    pub patient_seed: u64,
    /// The study subject (its key in the study database; 0: none), for the recorder.
    pub subject: u64,
    pub phase: u32,
    pub mode: u32,
    /// 1: the assistance is a study arm's; tools show `blinded`, never the mode.
    pub blinded: u32,
    /// The tick law the servo runs, with its parameters: `ar3n_core::AssistLaw::to_wire`
    /// of the task's configuration, so that the servo takes a law's parameters from the
    /// same place as the offline environment.
    pub law: u32,
    /// κ of a mode that sets it per trial (a constant, Emken's rule); the policy's comes
    /// on its own topic.
    pub kappa: f64,
    pub law_params: [f64; 2],
    /// The mode's own parameters (`Assistance::wire_params`: `er:Z`'s band, a schedule's
    /// start and ratio), so that every reader names the mode as the session did.
    pub mode_params: [f64; 2],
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
            session_id: 0,
            patient_seed: 0,
            subject: 0,
            phase: Phase::Idle as u32,
            mode: Assistance::None.wire_code(),
            blinded: 0,
            law: 0,
            kappa: 0.0,
            law_params: [0.0; 2],
            mode_params: [0.0; 2],
            length_cm: 0.0,
            time_limit_s: 0.0,
            n_samples: 0,
            name_len: 0,
            name: [0; NAME_LEN],
            samples: [[0.0; 2]; MAX_PATH_SAMPLES],
        }
    }

    /// Fills name and path; fails, leaving the trial unchanged, if the path has more
    /// points than a trial carries.
    pub fn set_path(
        &mut self,
        name: &str,
        points: &[[f64; 2]],
        length_cm: f64,
    ) -> Result<(), PathTooLong> {
        if points.len() > MAX_PATH_SAMPLES {
            return Err(PathTooLong {
                shape: name.to_owned(),
                samples: points.len(),
            });
        }
        self.samples[..points.len()].copy_from_slice(points);
        self.n_samples = points.len() as u32;
        self.length_cm = length_cm;
        let bytes = name.as_bytes();
        let mut n = bytes.len().min(NAME_LEN);
        while !name.is_char_boundary(n) {
            n -= 1;
        }
        self.name = [0; NAME_LEN];
        self.name[..n].copy_from_slice(&bytes[..n]);
        self.name_len = n as u32;
        Ok(())
    }

    pub fn phase(&self) -> Option<Phase> {
        Phase::from_code(self.phase)
    }

    /// The assistance mode, `None` for a code or constant κ no task sends.
    pub fn assistance(&self) -> Option<Assistance> {
        Assistance::from_wire(self.mode, self.kappa, self.mode_params)
    }

    pub fn set_assistance(&mut self, a: Assistance) {
        self.mode = a.wire_code();
        self.kappa = a.kappa();
        self.mode_params = a.wire_params();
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

/// What the servo did in one cycle (1 kHz).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("ar3n::ServoTelemetry")]
pub struct ServoTelemetry {
    pub seq: u64,
    pub t_ns: u64,
    /// The device state acted on.
    pub state_seq: u64,
    /// That state's time; 0 in a cycle that had no device state (its position is then [0, 0]).
    pub state_t_ns: u64,
    pub trial_id: u64,
    /// The trial's session (its [`Trial::session_id`]; 0 with no trial).
    pub session_id: u64,
    /// Device tick at which the trial started (copied from the state).
    pub trial_start_seq: u64,
    pub position: [f64; 2],
    /// x_d, the path's point the assistance pulls towards (`Sample::desired`).
    pub desired: [f64; 2],
    pub error_cm: f64,
    pub progress_cm: f64,
    /// The κ requested (constant or policy, after the stale-gain ramp).
    pub kappa: f64,
    /// The law's gain this cycle, N/cm.
    pub gain_n_per_cm: f64,
    /// The command's force, N.
    pub force: [f64; 2],
    /// The force the device reports it applied during the tick that led to the state acted
    /// on, N (after the device's own clamp and expiry: what the patient felt).
    pub applied: [f64; 2],
    /// Distance the pen moved since the previous state, cm.
    pub moved_cm: f64,
    pub flags: u32,
    pub fault: u32,
    /// The policy that produced the gain (0: none).
    pub policy_id: u64,
    /// After a state: from the device's publish to this wake-up. With no state (the
    /// device stale): from the state timeout's deadline to this wake-up, the host's delay.
    pub wake_latency_ns: u64,
    pub compute_ns: u64,
    /// Age of the device state when the command was sent.
    pub state_to_command_ns: u64,
    pub gain_age_ns: u64,
    /// Device states skipped since start (seq gaps).
    pub missed_states: u64,
    pub overruns: u64,
}

impl ServoTelemetry {
    /// The cycle as recorded: the state's time, the servo's position, desired point, gain and
    /// forces, its flags and fault.
    pub fn sample(&self) -> ar3n_types::Sample {
        ar3n_types::Sample {
            t_ns: self.state_t_ns,
            position: self.position,
            desired: self.desired,
            error_cm: self.error_cm,
            progress_cm: self.progress_cm,
            kappa: self.kappa,
            force: self.force,
            applied: self.applied,
            flags: self.flags,
            fault: self.fault,
        }
    }

    pub fn flags(&self) -> ServoFlags {
        ServoFlags::from_bits_retain(self.flags)
    }

    /// The fault held, `Err(code)` for a code no servo sends.
    pub fn fault(&self) -> Result<Option<Fault>, u32> {
        Fault::from_code(self.fault)
    }

    /// Whether the cycle acted on a device state (one a host stall left without has none,
    /// and no position to show).
    pub fn has_device_state(&self) -> bool {
        self.state_t_ns != 0
    }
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
    /// 1: the trial runs the policy (the online layer learns only from such trials).
    pub policy_trial: u32,
    /// The reward of the decision that ended with this history (the paper's eq. 5 over its
    /// window, as `Env::step` returns it): the online layer's outcome.
    pub reward: f64,
    /// The online layer's seed for the session: its first run's seed, as offline.
    pub layer_seed: u64,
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
    /// The gain to run: the policy's, times `scale`, within [0, 1].
    pub kappa: f64,
    pub policy_id: u64,
    /// The online layer's factor on the policy's gain (1: the layer is off).
    pub scale: f64,
}

/// Longest trial summary a [`TrialEnd`] carries, bytes of JSON (a summary with its
/// metrics is about 5.4 kB).
pub const SUMMARY_LEN: usize = 16384;

/// A trial has ended: published once by the task when it has written the trial's summary,
/// kept as history so a recorder that was down when it came still records the end.
///
/// What the recorder needs travels as typed fields; the summary's JSON carries the rest
/// (the metrics), free-form, and a recorder that cannot read it still records the end.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("ar3n::TrialEnd")]
pub struct TrialEnd {
    pub seq: u64,
    pub t_ns: u64,
    pub trial_id: u64,
    /// The session's id, as in [`Trial::session_id`].
    pub session_id: u64,
    /// The ticks the trial ran (from its first state), counting those the task lost.
    pub ticks: u64,
    pub interrupted: u32,
    /// Why, as `ar3n_session::Interruption::to_wire` encodes it: its kind (0: not
    /// interrupted) and its one parameter.
    pub interruption_kind: u32,
    pub interruption_value: f64,
    /// The protocol's name for the trial (the trial message carries its shape).
    pub name: Text,
    /// 0 when the JSON did not fit (the summaries file still has it).
    pub summary_len: u32,
    /// The trial's summary as the task appended it to the summaries file (JSON).
    pub summary: [u8; SUMMARY_LEN],
}

/// The typed part of a trial's end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndFields<'a> {
    pub session_id: u64,
    pub trial_id: u64,
    pub ticks: u64,
    pub interrupted: bool,
    /// `(kind, value)` of `ar3n_session::Interruption::to_wire`.
    pub interruption: (u32, f64),
    pub name: &'a str,
}

impl TrialEnd {
    /// The end, with `json` if it fits (see [`TrialEnd::carries_summary`]).
    pub fn new(f: EndFields, json: &str) -> TrialEnd {
        let fits = json.len() <= SUMMARY_LEN;
        let json = if fits { json } else { "" };
        let mut summary = [0u8; SUMMARY_LEN];
        summary[..json.len()].copy_from_slice(json.as_bytes());
        TrialEnd {
            seq: 0,
            t_ns: monotonic_ns(),
            trial_id: f.trial_id,
            session_id: f.session_id,
            ticks: f.ticks,
            interrupted: f.interrupted as u32,
            interruption_kind: f.interruption.0,
            interruption_value: f.interruption.1,
            name: Text::new(f.name),
            summary_len: json.len() as u32,
            summary,
        }
    }

    /// Whether the summary's JSON came with it.
    pub fn carries_summary(&self) -> bool {
        self.summary_len > 0
    }

    /// The summary's JSON; `Err` with its length when it is not UTF-8.
    pub fn summary_json(&self) -> Result<&str, usize> {
        let n = (self.summary_len as usize).min(SUMMARY_LEN);
        std::str::from_utf8(&self.summary[..n]).map_err(|_| n)
    }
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

pub use ar3n_rt::Percentiles;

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
    /// Servo: device state to command. Policy: history to gain. Recorder: sample to commit.
    pub latency: Percentiles,
    /// CPU time of the whole process so far, and the time since its status began, ns.
    pub cpu_ns: u64,
    pub uptime_ns: u64,
}
