//! Whether a trial's result is what its assistance would give: the checks the task makes
//! on every telemetry sample while a trial runs, and the reason it records when one fails.

use ar3n_msg::{ServoFlags, ServoTelemetry};
pub use ar3n_session::Interruption;

/// The checks of one running trial.
pub struct TrialWatch {
    trial_id: u64,
    policy_trial: bool,
    gap_ns: u64,
    outage_ticks: u64,
    last_tel: u64,
    last_own: u64,
    trial_start: Option<u64>,
    stale_gain_ticks: u64,
    /// The first reason the trial was degraded, if any.
    pub interruption: Option<Interruption>,
    /// Samples of this trial seen.
    pub ticks: u64,
}

impl TrialWatch {
    pub fn new(
        trial_id: u64,
        policy_trial: bool,
        gap_ns: u64,
        outage_ticks: u64,
        now_ns: u64,
    ) -> TrialWatch {
        TrialWatch {
            trial_id,
            policy_trial,
            gap_ns,
            outage_ticks,
            last_tel: now_ns,
            last_own: now_ns,
            trial_start: None,
            stale_gain_ticks: 0,
            interruption: None,
            ticks: 0,
        }
    }

    fn interrupt(&mut self, why: Interruption) {
        self.interruption.get_or_insert(why);
    }

    /// One telemetry sample; true when it belongs to this trial (and is to be tracked).
    pub fn sample(&mut self, t: &ServoTelemetry) -> bool {
        // Gaps by the servo's own clock: a task that was itself delayed finds the
        // telemetry waiting in its buffer and is not fooled.
        let gap = t.t_ns.saturating_sub(self.last_tel);
        if gap > self.gap_ns {
            self.interrupt(Interruption::TelemetryGap {
                ms: gap as f64 / 1e6,
            });
        }
        self.last_tel = self.last_tel.max(t.t_ns);
        let own = t.trial_id == self.trial_id;
        // A stale device or a fault shows in every sample (they carry no trial then).
        if self.interruption.is_none()
            && let Some(why) = self.degraded(t, own && self.policy_trial)
        {
            self.interrupt(why);
        }
        if !own {
            let away = t.t_ns.saturating_sub(self.last_own);
            if away > self.gap_ns {
                self.interrupt(Interruption::NotRunning {
                    ms: away as f64 / 1e6,
                });
            }
            return false;
        }
        self.last_own = self.last_own.max(t.t_ns);
        if *self.trial_start.get_or_insert(t.trial_start_seq) != t.trial_start_seq {
            self.interrupt(Interruption::DeviceRestarted);
        }
        self.ticks += 1;
        true
    }

    /// After a wake-up: no telemetry at all for longer than the gap interrupts too.
    pub fn check_silence(&mut self, received: bool, now_ns: u64) {
        let silent = now_ns.saturating_sub(self.last_tel);
        if !received && silent > self.gap_ns {
            self.interrupt(Interruption::TelemetryGap {
                ms: silent as f64 / 1e6,
            });
        }
    }

    /// Whether this tick degrades the trial: a servo fault, a stale device, or (policy
    /// trials) the policy down for longer than the outage limit.
    fn degraded(&mut self, t: &ServoTelemetry, policy_trial: bool) -> Option<Interruption> {
        let flags = t.flags();
        if flags.contains(ServoFlags::STALE_DEVICE) {
            return Some(Interruption::StaleDevice);
        }
        if flags.contains(ServoFlags::FAULT) {
            return Some(Interruption::ServoFault { code: t.fault });
        }
        if policy_trial && flags.contains(ServoFlags::STALE_GAIN) {
            self.stale_gain_ticks += 1;
            if self.stale_gain_ticks >= self.outage_ticks {
                return Some(Interruption::PolicyOutage {
                    ms: self.stale_gain_ticks,
                });
            }
        } else {
            self.stale_gain_ticks = 0;
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tel(t_ms: u64, trial_id: u64, flags: ServoFlags) -> ServoTelemetry {
        // SAFETY: every field is an integer or a float, for which all-zero bytes are valid.
        let mut t: ServoTelemetry = unsafe { std::mem::zeroed() };
        t.t_ns = t_ms * 1_000_000;
        t.trial_id = trial_id;
        t.trial_start_seq = 5;
        t.flags = flags.bits();
        t
    }

    #[test]
    fn the_first_reason_is_kept() {
        let mut w = TrialWatch::new(3, true, 100_000_000, 200, 0);
        assert!(w.sample(&tel(1, 3, ServoFlags::empty())));
        // A policy trial tolerates a short outage, not a long one.
        for ms in 2..=200 {
            w.sample(&tel(ms, 3, ServoFlags::STALE_GAIN));
        }
        assert_eq!(w.interruption, None);
        w.sample(&tel(201, 3, ServoFlags::STALE_GAIN));
        assert_eq!(w.interruption, Some(Interruption::PolicyOutage { ms: 200 }));
        // Later problems do not replace the first.
        w.sample(&tel(900, 3, ServoFlags::STALE_DEVICE));
        assert_eq!(
            w.interruption.unwrap().to_string(),
            "no fresh gain from the policy daemon for 200 ms; κ ramped to zero"
        );
        let mut w = TrialWatch::new(3, false, 100_000_000, 200, 0);
        assert!(!w.sample(&tel(50, 4, ServoFlags::empty())));
        assert_eq!(w.interruption, None);
        w.sample(&tel(150, 4, ServoFlags::empty()));
        assert_eq!(
            w.interruption.as_ref().unwrap().to_string(),
            "the servo and device have not run this trial for 150 ms"
        );
        let mut w = TrialWatch::new(3, false, 100_000_000, 200, 0);
        w.check_silence(false, 150_000_000);
        assert_eq!(
            w.interruption,
            Some(Interruption::TelemetryGap { ms: 150.0 })
        );
    }
}
