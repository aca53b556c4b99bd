//! The monitor: a node of its own that reads every device state, servo cycle, gain and
//! policy state at 1 ms, accumulates the window's timing, timestamps the watched fault's
//! safe state and recovery by the samples' own clocks, and records what breaks an invariant.

use super::invariants::{NonFinite, PolicyViolation, Violation, Violations};
use crate::types::{BAD_FILES, FaultKind};
use ar3n_msg::{
    Assistance, Daemon, DeviceState, Instance, LoopStatus, Phase, PolicyState, ServoFlags,
    ServoTelemetry, Trial, monotonic_ns, services,
};
use hdrhistogram::Histogram;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds")
}

/// What the monitor accumulates for one window.
pub struct WindowAcc {
    pub wake: Histogram<u64>,
    pub s2c: Histogram<u64>,
    pub cycles: u64,
    pub missed_states: u64,
    pub max_force: f64,
    pub stale_gain_cycles: u64,
}

impl WindowAcc {
    pub fn new() -> WindowAcc {
        WindowAcc {
            wake: histogram(),
            s2c: histogram(),
            cycles: 0,
            missed_states: 0,
            max_force: 0.0,
            stale_gain_cycles: 0,
        }
    }

    fn record(&mut self, t: &ServoTelemetry, prev: Option<&ServoTelemetry>) {
        self.cycles += 1;
        let _ = self.wake.record(t.wake_latency_ns.max(1));
        if t.state_to_command_ns > 0 {
            let _ = self.s2c.record(t.state_to_command_ns);
        }
        self.missed_states += missed_states(prev, t);
        self.max_force = self.max_force.max(force(&t.force));
        if t.flags().contains(ServoFlags::STALE_GAIN) {
            self.stale_gain_cycles += 1;
        }
    }
}

/// A fault being followed: set by the main loop, timestamped by the monitor.
#[derive(Debug, Clone, Copy)]
pub struct Watch {
    pub kind: FaultKind,
    pub since_ns: u64,
    /// The newest sample the killed device or servo published after `since_ns` (its own
    /// clock): the fault struck after it. The main thread takes `since_ns` before it sends
    /// the signal and is not realtime: CI stalled 4.5 ms between the two once, and a device
    /// kill timed from `since_ns` read 16.5 ms against its 12 ms bound.
    pub last_alive_ns: u64,
    /// That sample's sequence number.
    pub last_alive_seq: Option<u64>,
    /// Samples from this time on count for recovery (0: not yet: the daemon is still down).
    pub resume_ns: u64,
    pub safe_ns: Option<u64>,
    /// The safe sample's wake latency (a stale servo's: its delay past its own deadline).
    pub safe_wake_ns: u64,
    pub recovered_ns: Option<u64>,
    pub rejected_before: u64,
    pub active_before: u64,
}

impl Watch {
    /// How long after the arming a sample can still be the struck daemon's: the soak's
    /// thread stalls milliseconds, a restart takes `supervisor.restart_delay_ms` (100 ms).
    const ALIVE_WINDOW_NS: u64 = 50_000_000;

    /// A sample of the struck daemon (sequence number `seq`) at `t_ns`, before its safe
    /// state and its restart. A restarted process counts its samples from 1 again, so a
    /// sample that does not continue the sequence is not the struck process's.
    fn alive_at(&mut self, t_ns: u64, seq: u64) {
        let continues = self.last_alive_seq.is_none_or(|last| seq > last);
        if self.safe_ns.is_none()
            && self.resume_ns == 0
            && continues
            && t_ns <= self.since_ns + Self::ALIVE_WINDOW_NS
        {
            self.last_alive_ns = self.last_alive_ns.max(t_ns);
            self.last_alive_seq = Some(seq);
        }
    }

    /// When the fault struck, as the samples tell it: after the struck daemon's last sample
    /// for a killed device or servo, else when the watch was armed.
    pub fn struck_ns(&self) -> u64 {
        self.since_ns.max(self.last_alive_ns)
    }
}

pub struct Mon {
    pub win: WindowAcc,
    pub trial: Option<Trial>,
    pub policy: Option<PolicyState>,
    /// The servo's overruns by process (its status counts per process).
    pub servo_status: BTreeMap<u32, u64>,
    pub overruns: u64,
    pub servo_dead_since: Option<u64>,
    pub force_expiry_ns: u64,
    pub watch: Option<Watch>,
    pub violations: Violations,
    pub latest_tel: Option<ServoTelemetry>,
    pub alive: bool,
}

fn force(f: &[f64; 2]) -> f64 {
    f[0].hypot(f[1])
}

pub fn state_finite(s: &DeviceState) -> bool {
    s.position
        .iter()
        .chain(&s.velocity)
        .chain(&s.force)
        .all(|x| x.is_finite())
}

pub fn telemetry_finite(t: &ServoTelemetry) -> bool {
    [
        t.error_cm,
        t.progress_cm,
        t.kappa,
        t.gain_n_per_cm,
        t.moved_cm,
        t.force[0],
        t.force[1],
        t.position[0],
        t.position[1],
        t.desired[0],
        t.desired[1],
    ]
    .iter()
    .all(|x| x.is_finite())
}

/// A gain the servo may use: finite, in [0, 1].
pub fn gain_valid(k: f64) -> bool {
    k.is_finite() && (0.0..=1.0).contains(&k)
}

/// Device states the servo skipped between two consecutive cycles.
pub fn missed_states(prev: Option<&ServoTelemetry>, t: &ServoTelemetry) -> u64 {
    match prev {
        Some(p) if t.state_seq > p.state_seq + 1 && t.seq == p.seq + 1 => {
            t.state_seq - p.state_seq - 1
        }
        _ => 0,
    }
}

/// Is this servo cycle the safe state after `kind` (telemetry's part of it)?
pub fn telemetry_safe(kind: FaultKind, t: &ServoTelemetry, policy_trial: bool) -> bool {
    let zero = force(&t.force) == 0.0;
    match kind {
        FaultKind::KillDevice => t.flags().contains(ServoFlags::STALE_DEVICE) && zero,
        FaultKind::KillTask => {
            zero && t
                .flags()
                .intersects(ServoFlags::STALE_TASK | ServoFlags::NO_TRIAL)
        }
        // The servo stops using the last gain: κ ramps to zero from here.
        FaultKind::KillPolicy | FaultKind::StopPolicy => {
            !policy_trial || t.flags().contains(ServoFlags::STALE_GAIN)
        }
        // The servo goes on as before: a cycle after the kill, with no fault.
        FaultKind::KillRecorder
        | FaultKind::KillRecorderLoaded
        | FaultKind::KillWeb
        | FaultKind::StopWeb => !t.flags().contains(ServoFlags::FAULT),
        _ => false,
    }
}

/// A cycle assisting a running trial, without a fault or stale input.
pub fn healthy(flags: ServoFlags) -> bool {
    !flags.intersects(
        ServoFlags::FAULT
            | ServoFlags::STALE_DEVICE
            | ServoFlags::STALE_TASK
            | ServoFlags::NO_TRIAL,
    )
}

impl Mon {
    pub fn new(force_expiry_ns: u64) -> Mon {
        Mon {
            win: WindowAcc::new(),
            trial: None,
            policy: None,
            servo_status: BTreeMap::new(),
            overruns: 0,
            servo_dead_since: None,
            force_expiry_ns,
            watch: None,
            violations: Violations::default(),
            latest_tel: None,
            alive: false,
        }
    }

    fn violation(&mut self, v: impl Into<Violation>) {
        self.violations.push(v);
    }

    pub fn on_state(&mut self, s: &DeviceState) {
        if !state_finite(s) {
            self.violation(NonFinite::DeviceState(*s));
        }
        let f = force(&s.force);
        // The servo died after its last cycle, not when the watch was armed.
        let last_cycle = self
            .watch
            .filter(|w| w.kind == FaultKind::KillServo)
            .map_or(0, |w| w.last_alive_ns);
        if let Some(dead) = self.servo_dead_since.map(|d| d.max(last_cycle))
            && s.t_ns > dead + self.force_expiry_ns
            && f > 0.0
        {
            self.violation(Violation::ForceAfterServoDied {
                force_n: f,
                after_ms: (s.t_ns - dead) as f64 / 1e6,
                expiry_ms: self.force_expiry_ns as f64 / 1e6,
            });
        }
        if let Some(w) = self.watch.as_mut()
            && w.kind == FaultKind::KillServo
            && w.safe_ns.is_none()
            && s.t_ns >= w.since_ns
            && f == 0.0
        {
            w.safe_ns = Some(s.t_ns);
        }
        if let Some(w) = self.watch.as_mut()
            && w.kind == FaultKind::KillDevice
        {
            w.alive_at(s.t_ns, s.seq);
        }
    }

    pub fn on_telemetry(&mut self, t: &ServoTelemetry) {
        if !telemetry_finite(t) {
            self.violation(NonFinite::Telemetry(*t));
        }
        self.win.record(t, self.latest_tel.as_ref());
        self.latest_tel = Some(*t);
        let policy_trial = self.trial.as_ref().is_some_and(|tr| {
            tr.phase() == Some(Phase::Running) && tr.assistance() == Some(Assistance::Policy)
        });
        let Some(wt) = self.watch.as_mut() else {
            return;
        };
        if t.t_ns < wt.since_ns {
            return;
        }
        if wt.kind == FaultKind::KillServo {
            wt.alive_at(t.t_ns, t.seq);
        }
        if wt.safe_ns.is_none() && telemetry_safe(wt.kind, t, policy_trial) {
            wt.safe_ns = Some(t.t_ns);
            wt.safe_wake_ns = t.wake_latency_ns;
        }
        if wt.recovered_ns.is_none()
            && wt.resume_ns != 0
            && t.t_ns >= wt.resume_ns
            && healthy(t.flags())
            && matches!(
                wt.kind,
                FaultKind::KillDevice | FaultKind::KillServo | FaultKind::KillTask
            )
        {
            wt.recovered_ns = Some(t.t_ns);
        }
    }

    pub fn on_gain(&mut self, kappa: f64) {
        if !gain_valid(kappa) {
            self.violation(NonFinite::Gain(kappa));
        }
    }

    /// A policy state or gain arrived at `now`: the policy daemon is back, or the bad files
    /// were refused.
    pub fn on_policy_activity(&mut self, now: u64) {
        let Some(wt) = self.watch.as_mut() else {
            return;
        };
        let active = self.policy.map_or(0, |p| p.active_id);
        match wt.kind {
            FaultKind::KillPolicy | FaultKind::StopPolicy
                if wt.recovered_ns.is_none()
                    && wt.resume_ns != 0
                    && now >= wt.resume_ns
                    && active != 0 =>
            {
                wt.recovered_ns = Some(now);
            }
            FaultKind::BadPolicy if wt.safe_ns.is_none() => {
                if let Some(p) = self.policy
                    && p.rejected >= wt.rejected_before + BAD_FILES.len() as u64
                {
                    wt.safe_ns = Some(now);
                    if p.active_id == wt.active_before {
                        wt.recovered_ns = Some(now);
                    } else {
                        let v = PolicyViolation::BadFileActivated {
                            before: wt.active_before,
                            after: p.active_id,
                        };
                        self.violation(v);
                    }
                }
            }
            _ => {}
        }
    }

    /// The servo's status: overruns counted per process, so a restart adds, not resets.
    pub fn on_servo_status(&mut self, s: &LoopStatus) {
        let prev = self.servo_status.insert(s.pid, s.overruns).unwrap_or(0);
        self.overruns += s.overruns.saturating_sub(prev);
    }
}

/// The monitor thread: its own node, every sample, 1 ms period.
pub fn monitor(
    instance: Instance,
    mon: Arc<Mutex<Mon>>,
    stop: Arc<AtomicBool>,
) -> Result<(), crate::MonitorError> {
    let node = ar3n_msg::node(&instance, "soak-monitor")?;
    let states = services::DEVICE_STATE.subscriber(&node)?;
    let tel = services::TELEMETRY.subscriber(&node)?;
    let trial = services::TRIAL.subscriber(&node)?;
    let policy = services::POLICY_STATE.subscriber(&node)?;
    let gain = services::GAIN.subscriber(&node)?;
    let servo_status = services::status(Daemon::Servo).subscriber(&node)?;
    let mut clock = ar3n_rt::Periodic::new(Duration::from_millis(1));
    while !stop.load(Ordering::Relaxed) {
        clock.wait();
        let mut m = mon.lock().expect("monitor lock");
        while let Ok(Some(t)) = trial.receive() {
            m.trial = Some(*t.payload());
        }
        while let Ok(Some(s)) = states.receive() {
            m.on_state(s.payload());
        }
        while let Ok(Some(t)) = tel.receive() {
            m.on_telemetry(t.payload());
        }
        let now = monotonic_ns();
        let mut activity = false;
        while let Ok(Some(p)) = policy.receive() {
            m.policy = Some(*p.payload());
            activity = true;
        }
        while let Ok(Some(g)) = gain.receive() {
            m.on_gain(g.payload().kappa);
            activity = true;
        }
        if activity {
            m.on_policy_activity(now);
        }
        while let Ok(Some(s)) = servo_status.receive() {
            m.on_servo_status(s.payload());
        }
        m.alive = true;
    }
    Ok(())
}

#[cfg(test)]
mod tests;
