//! The faults: their kinds, what safe means after each and its bound, the bad policy files
//! and the CPU load; injecting one and following it to its safe state and recovery.

use super::Soak;
use super::error::{SoakError, io};
use super::invariants::{FaultViolation, Hit};
use super::monitor::Watch;
use super::report::FaultRecord;
pub use super::types::{BAD_FILES, FaultKind};
use ar3n_msg::{Assistance, Daemon, Phase, ServoFlags, monotonic_ns};
use std::path::Path;
use std::time::{Duration, Instant};

/// How long a fault may take to reach its safe state and recover.
const FAULT_TIMEOUT: Duration = Duration::from_secs(30);

fn drop_bad_policies(dir: &Path, good: &[u8]) -> Result<(), SoakError> {
    use std::os::unix::fs::PermissionsExt;
    let garbage: Vec<u8> = (0..4096u32)
        .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
        .collect();
    let bad = |i: usize| dir.join(BAD_FILES[i]);
    let what = "cannot write the bad policy";
    std::fs::write(bad(0), garbage).map_err(io(what, &bad(0)))?;
    std::fs::write(bad(1), &good[..good.len() / 2]).map_err(io(what, &bad(1)))?;
    // A valid policy others could have replaced: refused for its mode alone.
    let w = bad(2);
    std::fs::write(&w, good).map_err(io(what, &w))?;
    std::fs::set_permissions(&w, std::fs::Permissions::from_mode(0o666))
        .map_err(io("cannot make world-writable", &w))?;
    Ok(())
}

pub fn remove_bad_policies(dir: &Path) {
    for f in BAD_FILES {
        let _ = std::fs::remove_file(dir.join(f));
    }
}

/// Keeps every core busy for `d` in a child process of its own (SCHED_OTHER).
fn cpu_load(burner: &Path, d: Duration) -> Result<std::process::Child, SoakError> {
    let n = std::thread::available_parallelism().map_or(2, |n| n.get());
    std::process::Command::new(burner)
        .args([
            "burn",
            "--threads",
            &n.to_string(),
            "--seconds",
            &d.as_secs_f64().to_string(),
        ])
        .stdin(std::process::Stdio::null())
        .spawn()
        .map_err(|e| SoakError::Spawn("CPU load", e))
}

/// `ar3n burn`: spin on `threads` threads for `seconds` (the soak's CPU load).
pub fn burn(threads: usize, seconds: f64) {
    let until = Instant::now() + Duration::from_secs_f64(seconds);
    let hs: Vec<_> = (0..threads.max(1))
        .map(|_| {
            std::thread::spawn(move || {
                let mut x = 1u64;
                while Instant::now() < until {
                    for _ in 0..10_000 {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                }
            })
        })
        .collect();
    for h in hs {
        let _ = h.join();
    }
}

fn signal(pid: u32, sig: i32) {
    // SAFETY: signalling our own child.
    unsafe { libc::kill(pid as i32, sig) };
}

/// The fault in progress: its record so far, when it struck, and the pid it struck.
pub struct ActiveFault {
    pub rec: FaultRecord,
    pub started: Instant,
    pub old_pid: Option<u32>,
}

/// The fault's times from its watch, and what went wrong: no safe state (every fault but
/// the CPU load needs one), no recovery, or a safe state later than its bound.
pub fn judge(rec: &mut FaultRecord, w: &Watch) -> Vec<FaultViolation> {
    let ms = |t: Option<u64>| t.map(|t| t.saturating_sub(w.struck_ns()) as f64 / 1e6);
    let needs_safe = rec.kind != FaultKind::CpuLoad;
    rec.time_to_safe_ms = if needs_safe { ms(w.safe_ns) } else { None };
    rec.time_to_recovery_ms = ms(w.recovered_ns);
    rec.ok = w.recovered_ns.is_some() && (!needs_safe || w.safe_ns.is_some());
    let (index, kind) = (rec.index, rec.kind);
    let mut bad = Vec::new();
    if !rec.ok {
        bad.push(if w.safe_ns.is_none() && needs_safe {
            FaultViolation::NoSafeState { index, kind }
        } else {
            FaultViolation::NoRecovery { index, kind }
        });
    }
    if rec.kind == FaultKind::KillDevice && w.safe_ns.is_some() {
        rec.host_delay_ms = Some(w.safe_wake_ns as f64 / 1e6);
    }
    let limit = rec
        .safe_limit_ms
        .map(|l| l + rec.host_delay_ms.unwrap_or(0.0));
    if let (Some(safe_ms), Some(limit_ms)) = (rec.time_to_safe_ms, limit)
        && safe_ms > limit_ms
    {
        rec.ok = false;
        bad.push(FaultViolation::SafeTooLate {
            index,
            kind,
            safe_ms,
            limit_ms,
        });
    }
    bad
}

impl Soak {
    /// Strikes the next fault of the rotation and starts following it.
    pub(super) fn inject_fault(
        &mut self,
        index: usize,
        kind: FaultKind,
        now: Instant,
    ) -> Result<(), SoakError> {
        let pid = kind.daemon().and_then(|d| self.sup.pid(d));
        let (trial, policy_trial) = self.watch(kind);
        let note = self.strike(kind, pid, now)?;
        if let (Some((session, trial)), true) = (trial, kind.interrupts_trial()) {
            self.hits.push(Hit {
                session,
                trial,
                fault: kind,
            });
        }
        tracing::info!("fault {index}: {}", kind.name());
        self.window.faults.push(kind.name().to_string());
        self.active = Some(ActiveFault {
            rec: FaultRecord {
                index,
                kind,
                at_s: self.secs(now),
                daemon: kind.daemon(),
                trial,
                policy_trial,
                safe_state: kind.safe_state(),
                safe_limit_ms: kind.safe_limit_ms(&self.prepared.cfg, self.expiry_ms()),
                host_delay_ms: None,
                time_to_safe_ms: None,
                time_to_recovery_ms: None,
                ok: false,
                note,
            },
            started: now,
            old_pid: pid,
        });
        Ok(())
    }

    /// Arms the monitor's watch for `kind`; the trial it hits (session, trial id) and
    /// whether that is a policy trial.
    fn watch(&mut self, kind: FaultKind) -> (Option<(usize, u64)>, bool) {
        let mut m = self.mon.lock().expect("monitor lock");
        let trial = m
            .latest_tel
            .filter(|t| !t.flags().contains(ServoFlags::NO_TRIAL) && t.trial_id != 0)
            .map(|t| (self.session_no, t.trial_id));
        let policy_trial = m
            .trial
            .filter(|t| t.phase() == Some(Phase::Running))
            .is_some_and(|t| t.assistance() == Some(Assistance::Policy));
        let since = monotonic_ns();
        let (rejected_before, active_before) =
            m.policy.map_or((0, 0), |p| (p.rejected, p.active_id));
        m.watch = Some(Watch {
            kind,
            since_ns: since,
            last_alive_ns: 0,
            last_alive_seq: None,
            resume_ns: 0,
            safe_ns: None,
            safe_wake_ns: 0,
            recovered_ns: None,
            rejected_before,
            active_before,
        });
        if kind == FaultKind::KillServo {
            m.servo_dead_since = Some(since);
        }
        (trial, policy_trial)
    }

    /// Does the fault itself; a note for the report.
    fn strike(
        &mut self,
        kind: FaultKind,
        pid: Option<u32>,
        now: Instant,
    ) -> Result<String, SoakError> {
        Ok(match kind {
            FaultKind::KillServo
            | FaultKind::KillDevice
            | FaultKind::KillTask
            | FaultKind::KillPolicy
            | FaultKind::KillRecorder
            | FaultKind::KillWeb => {
                if let Some(p) = pid {
                    signal(p, libc::SIGKILL);
                }
                String::new()
            }
            FaultKind::KillRecorderLoaded => {
                self.load = Some(cpu_load(&self.args.burner, self.args.load_for)?);
                if let Some(p) = pid {
                    signal(p, libc::SIGKILL);
                }
                format!(
                    "the recorder killed as every core is made busy for {:?}",
                    self.args.load_for
                )
            }
            FaultKind::StopPolicy | FaultKind::StopWeb => {
                if let Some(p) = pid {
                    signal(p, libc::SIGSTOP);
                }
                self.cont_at = Some(now + self.args.stop_for);
                format!("stopped for {:?}", self.args.stop_for)
            }
            FaultKind::BadPolicy => {
                drop_bad_policies(&self.files.dir, &self.files.good)?;
                format!(
                    "{} files: garbage, truncated, world-writable",
                    BAD_FILES.len()
                )
            }
            FaultKind::CpuLoad => {
                self.load = Some(cpu_load(&self.args.burner, self.args.load_for)?);
                format!("every core busy for {:?}", self.args.load_for)
            }
        })
    }

    /// Is the struck daemon back (samples from now on count for recovery)?
    fn back(&self, a: &ActiveFault, now: Instant) -> bool {
        match a.rec.kind {
            // SIGCONT due, or the watchdog already replaced the stopped daemon.
            k if k.stops() => {
                let d = k.daemon().expect("stop faults name a daemon");
                self.cont_at.is_some_and(|t| now >= t)
                    || (self.sup.is_ready(d) && self.sup.pid(d) != a.old_pid)
            }
            FaultKind::BadPolicy | FaultKind::CpuLoad => true,
            k => {
                let d = k.daemon().expect("kill faults name a daemon");
                self.sup.is_ready(d) && self.sup.pid(d) != a.old_pid
            }
        }
    }

    /// Follows the fault in progress: resumes the stopped daemon, ends the load, and closes
    /// the fault once it recovered or timed out.
    pub(super) fn follow_fault(&mut self, now: Instant) {
        let Some(a) = self.active.take() else {
            return;
        };
        // The monitor's lock is held from reading the watch to writing it back, so no
        // time it records in between is lost.
        let mon = self.mon.clone();
        let mut m = mon.lock().expect("monitor lock");
        let mut w = m.watch.expect("a watch for the active fault");
        if w.resume_ns == 0 && self.back(&a, now) {
            if a.rec.kind.stops() {
                // Only the stopped process itself (still our child): a replaced one was
                // reaped and its pid may be another's now.
                let d = a.rec.kind.daemon().expect("stop faults name a daemon");
                if let Some(pid) = a.old_pid
                    && self.sup.pid(d) == Some(pid)
                {
                    signal(pid, libc::SIGCONT);
                }
                self.cont_at = None;
            }
            w.resume_ns = monotonic_ns();
        }
        let load_done = self
            .load
            .as_mut()
            .map(|c| matches!(c.try_wait(), Ok(Some(_))))
            .unwrap_or(true);
        if a.rec.kind == FaultKind::CpuLoad && load_done && w.recovered_ns.is_none() {
            w.safe_ns = Some(w.since_ns);
            w.recovered_ns = Some(monotonic_ns());
        }
        if a.rec.kind.recovers_when_back()
            && w.resume_ns != 0
            && load_done
            && w.safe_ns.is_some()
            && w.recovered_ns.is_none()
        {
            w.recovered_ns = Some(monotonic_ns());
        }
        m.watch = Some(w);
        drop(m);
        if w.recovered_ns.is_some() || now.duration_since(a.started) > FAULT_TIMEOUT {
            self.close_fault(a, &w, now);
        } else {
            self.active = Some(a);
        }
    }

    fn close_fault(&mut self, mut a: ActiveFault, w: &Watch, now: Instant) {
        let rec = &mut a.rec;
        self.violations
            .extend(judge(rec, w).into_iter().map(Into::into));
        tracing::info!(
            "fault {} {}: safe in {}, recovered in {}",
            rec.index,
            rec.kind.name(),
            rec.time_to_safe_ms
                .map_or("—".into(), |v| format!("{v:.1} ms")),
            rec.time_to_recovery_ms
                .map_or("—".into(), |v| format!("{v:.0} ms"))
        );
        {
            let mut m = self.mon.lock().expect("monitor lock");
            m.watch = None;
            m.servo_dead_since = None;
        }
        if rec.kind == FaultKind::BadPolicy {
            remove_bad_policies(&self.files.dir);
        }
        self.end_load();
        self.faults.push(a.rec);
        self.schedule.fault_closed(self.since(now));
    }

    /// Stops the CPU load, if one runs.
    pub(super) fn end_load(&mut self) {
        if let Some(mut c) = self.load.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// The servo's death ends when a new servo process exists.
    pub(super) fn end_servo_death(&mut self) {
        let Some(a) = &self.active else {
            return;
        };
        let mut m = self.mon.lock().expect("monitor lock");
        if m.servo_dead_since.is_some()
            && a.rec.kind == FaultKind::KillServo
            && let Some(old) = a.old_pid
            && self.sup.pid(Daemon::Servo).is_some_and(|p| p != old)
        {
            m.servo_dead_since = None;
        }
    }
}

#[cfg(test)]
mod tests;
