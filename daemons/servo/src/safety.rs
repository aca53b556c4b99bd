//! The servo's safety chain, apart from the law: what makes a fault, the fault latch, the
//! overrun count, and the stale-gain ramp. Port-free, plain values in and out.

use crate::timing::ServoTiming;
use ar3n_msg::{DeviceState, DeviceStatus, Fault, PolicyGain};

/// Largest position accepted from the device, cm: beyond any desktop device's reach.
pub const MAX_POSITION_CM: f64 = 100.0;

/// What the chain decided about one device state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Checked {
    /// Position and velocity are finite and in range.
    pub state_ok: bool,
    /// The fault held after this state, if any (force zero).
    pub fault: Option<Fault>,
}

/// A fault starting or clearing: reported off the realtime thread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Transition {
    Latched(Fault),
    Cleared,
}

/// The latch and the counters of the chain.
pub struct SafetyChain {
    timing: ServoTiming,
    max_consecutive_overruns: u32,
    fault: Option<Fault>,
    clear_left: u32,
    consecutive_overruns: u32,
    last_state_seq: Option<u64>,
    over_budget: bool,
    gain_fault: bool,
    pub missed_states: u64,
    pub overruns: u64,
    pub faults: u64,
}

impl SafetyChain {
    pub fn new(timing: ServoTiming, max_consecutive_overruns: u32) -> SafetyChain {
        SafetyChain {
            timing,
            max_consecutive_overruns,
            fault: None,
            clear_left: 0,
            consecutive_overruns: 0,
            last_state_seq: None,
            over_budget: false,
            gain_fault: false,
            missed_states: 0,
            overruns: 0,
            faults: 0,
        }
    }

    pub fn fault(&self) -> Option<Fault> {
        self.fault
    }

    /// The seq of the last device state seen (0: none yet).
    pub fn last_state_seq(&self) -> Option<u64> {
        self.last_state_seq
    }

    /// The previous cycle's compute time was over budget.
    pub fn set_over_budget(&mut self, over: bool) {
        self.over_budget = over;
    }

    /// A gain arrived: the one to keep if it is usable; an unusable one is a fault at the
    /// next state.
    pub fn check_gain(&mut self, g: PolicyGain) -> Option<PolicyGain> {
        let ok = g.kappa.is_finite() && (0.0..=1.0).contains(&g.kappa);
        self.gain_fault |= !ok;
        ok.then_some(g)
    }

    /// Step 5, overruns: a seq gap means states were skipped (never replayed); a cycle over
    /// budget counts too.
    fn count_overruns(&mut self, seq: u64) {
        let mut overrun = self.over_budget;
        if let Some(prev) = self.last_state_seq
            && seq > prev + 1
        {
            self.missed_states += seq - prev - 1;
            overrun = true;
        }
        self.last_state_seq = Some(seq);
        if overrun {
            self.overruns += 1;
            self.consecutive_overruns += 1;
        } else {
            self.consecutive_overruns = 0;
        }
    }

    /// Steps 1 and 5: the checks of one device state, in order, and the latch.
    /// `bad_trial` is a running trial the servo cannot use.
    pub fn check(&mut self, s: &DeviceState, bad_trial: bool) -> (Checked, Option<Transition>) {
        self.count_overruns(s.seq);
        let finite = s.position.iter().chain(&s.velocity).all(|c| c.is_finite());
        let state_ok = finite
            && (s.position[0] * s.position[0] + s.position[1] * s.position[1]).sqrt()
                < MAX_POSITION_CM;
        let now = if !state_ok {
            Some(Fault::NonFiniteState)
        } else if s.status().contains(DeviceStatus::FAULT) {
            Some(Fault::DeviceFault)
        } else if std::mem::take(&mut self.gain_fault) {
            Some(Fault::NonFiniteGain)
        } else if bad_trial {
            Some(Fault::BadTrial)
        } else if self.consecutive_overruns >= self.max_consecutive_overruns {
            Some(Fault::Overruns)
        } else {
            None
        };
        let transition = match now {
            Some(f) => self.latch(f),
            None => self.count_down(),
        };
        let checked = Checked {
            state_ok,
            fault: self.fault,
        };
        (checked, transition)
    }

    /// Step 4: no device state within the timeout: a fault once states had come.
    pub fn stale_device(&mut self) -> Option<Transition> {
        if self.last_state_seq.is_some() {
            self.latch(Fault::StaleDevice)
        } else {
            None
        }
    }

    fn latch(&mut self, f: Fault) -> Option<Transition> {
        let was = self.fault.replace(f);
        self.clear_left = self.timing.fault_clear_cycles;
        if was.is_none() {
            self.faults += 1;
        }
        (was != Some(f)).then_some(Transition::Latched(f))
    }

    /// Valid inputs count a held fault down; it clears after the configured time.
    fn count_down(&mut self) -> Option<Transition> {
        self.fault?;
        self.clear_left = self.clear_left.saturating_sub(1);
        if self.clear_left == 0 {
            self.fault = None;
            return Some(Transition::Cleared);
        }
        None
    }

    /// Step 4: the κ of a policy trial: the newest gain while fresh, else ramping from the
    /// current κ to zero (returns κ and whether the gain was stale).
    pub fn policy_kappa(
        &self,
        gain: Option<&PolicyGain>,
        current: f64,
        now_ns: u64,
    ) -> (f64, bool) {
        match gain.filter(|g| now_ns.saturating_sub(g.t_ns) <= self.timing.gain_stale_ns) {
            Some(g) => (g.kappa, false),
            None => ((current - self.timing.kappa_ramp_per_cycle).max(0.0), true),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ar3n_config::ServoParams;

    fn chain(max_overruns: u32) -> SafetyChain {
        let p = ServoParams {
            fault_clear_ms: 3.0,
            ..ServoParams::default()
        };
        SafetyChain::new(ServoTiming::new(&p, 1000), max_overruns)
    }

    /// A device state of trial 1 at x (the servo tests' own).
    fn state(seq: u64, x: f64) -> DeviceState {
        crate::tests::state(seq, [x, 0.0], 1)
    }

    #[test]
    fn a_fault_latches_once_and_clears_after_its_time_of_valid_states() {
        let mut c = chain(100);
        assert_eq!(c.check(&state(1, 1.0), false).1, None);
        let (checked, t) = c.check(&state(2, f64::NAN), false);
        assert!(!checked.state_ok);
        assert_eq!(t, Some(Transition::Latched(Fault::NonFiniteState)));
        // Held, and not reported again, while it goes on.
        assert_eq!(c.check(&state(3, f64::NAN), false).1, None);
        assert_eq!(c.faults, 1);
        // 3 ms at 1 kHz: the third valid state clears it.
        for seq in 4..6 {
            let (checked, t) = c.check(&state(seq, 1.0), false);
            assert_eq!((checked.fault, t), (Some(Fault::NonFiniteState), None));
        }
        assert_eq!(c.check(&state(6, 1.0), false).1, Some(Transition::Cleared));
        assert_eq!(c.fault(), None);
        // Out of reach is not a valid state either; a bad trial is its own fault.
        assert!(!c.check(&state(7, MAX_POSITION_CM), false).0.state_ok);
        assert_eq!(
            c.check(&state(8, 1.0), true).1,
            Some(Transition::Latched(Fault::BadTrial))
        );
    }

    #[test]
    fn skipped_states_are_overruns_and_enough_in_a_row_are_a_fault() {
        let mut c = chain(2);
        c.check(&state(1, 1.0), false);
        assert_eq!(c.check(&state(3, 1.0), false).1, None);
        assert_eq!((c.missed_states, c.overruns), (1, 1));
        assert_eq!(
            c.check(&state(5, 1.0), false).1,
            Some(Transition::Latched(Fault::Overruns))
        );
        // A state on time resets the run.
        c.check(&state(6, 1.0), false);
        assert_eq!((c.overruns, c.consecutive_overruns), (2, 0));
    }

    #[test]
    fn a_stale_device_is_a_fault_only_once_states_had_come() {
        let mut c = chain(100);
        assert_eq!(c.stale_device(), None);
        c.check(&state(1, 1.0), false);
        assert_eq!(
            c.stale_device(),
            Some(Transition::Latched(Fault::StaleDevice))
        );
        assert_eq!(c.stale_device(), None);
    }

    #[test]
    fn an_unusable_gain_is_refused_and_faults_the_next_state() {
        let mut c = chain(100);
        let g = |kappa| PolicyGain {
            seq: 1,
            t_ns: 0,
            history_seq: 1,
            history_t_ns: 0,
            kappa,
            policy_id: 1,
            scale: 1.0,
        };
        assert!(c.check_gain(g(0.5)).is_some());
        assert!(c.check_gain(g(f64::NAN)).is_none());
        assert!(c.check_gain(g(1.5)).is_none());
        assert_eq!(
            c.check(&state(1, 1.0), false).1,
            Some(Transition::Latched(Fault::NonFiniteGain))
        );
    }
}
