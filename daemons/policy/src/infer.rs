//! The inference thread's loop: one gain per error history, swaps between two histories.

use crate::Swap;
use ar3n_daemon::StatusReporter;
use ar3n_msg::iceoryx2::port::listener::Listener;
use ar3n_msg::{
    ErrorHistory, LoopStatus, PolicyGain, PolicyState, Pub, Sub, Svc, Text, monotonic_ns,
};
use ar3n_policy::Policy;
use ar3n_rt::{Heartbeat, LoopStats, Signals};
use std::sync::mpsc;
use std::time::{Duration, Instant};

pub struct Inference {
    pub listener: Listener<Svc>,
    pub hist_sub: Sub<ErrorHistory>,
    pub gain_pub: Pub<PolicyGain>,
    pub state_pub: Pub<PolicyState>,
    pub status: StatusReporter,
    pub swaps: mpsc::Receiver<Swap>,
    pub trash: mpsc::Sender<Box<Policy>>,
    pub stats: LoopStats,
    active: Option<Box<Policy>>,
    state: PolicyState,
    gain_seq: u64,
    last_kappa: f64,
}

impl Inference {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        listener: Listener<Svc>,
        hist_sub: Sub<ErrorHistory>,
        gain_pub: Pub<PolicyGain>,
        state_pub: Pub<PolicyState>,
        status: StatusReporter,
        swaps: mpsc::Receiver<Swap>,
        trash: mpsc::Sender<Box<Policy>>,
    ) -> Inference {
        Inference {
            listener,
            hist_sub,
            gain_pub,
            state_pub,
            status,
            swaps,
            trash,
            stats: LoopStats::default(),
            active: None,
            state: PolicyState {
                seq: 0,
                t_ns: monotonic_ns(),
                active_id: 0,
                swaps: 0,
                rejected: 0,
                active_path: Text::new(""),
                last_error: Text::new(""),
            },
            gain_seq: 0,
            last_kappa: 0.0,
        }
    }

    /// Runs until a stop is requested; returns the final status.
    pub fn run(mut self, signals: &Signals, heartbeat: &Heartbeat) -> LoopStatus {
        let _ = self.state_pub.send_copy(self.state);
        let mut last_refresh = Instant::now();
        while !signals.stop_requested() {
            let _ = self.listener.timed_wait(|_| {}, Duration::from_millis(50));
            heartbeat.beat();
            // Swaps happen here, between two histories.
            while let Ok(s) = self.swaps.try_recv() {
                self.swap(s);
            }
            while let Ok(Some(sample)) = self.hist_sub.receive() {
                let h: ErrorHistory = *sample.payload();
                self.answer(&h);
            }
            if last_refresh.elapsed() > Duration::from_millis(100) {
                ar3n_msg::refresh(&self.state_pub);
                last_refresh = Instant::now();
            }
            self.status.maybe_publish(monotonic_ns(), &mut self.stats);
        }
        let stats = std::mem::take(&mut self.stats);
        self.status.finish(stats)
    }

    fn swap(&mut self, s: Swap) {
        let state = &mut self.state;
        state.seq += 1;
        state.t_ns = monotonic_ns();
        match s {
            Swap::Activate(p, path) => {
                state.active_id = p.id();
                state.active_path = Text::new(&path.display().to_string());
                state.swaps += 1;
                if let Some(old) = self.active.replace(p) {
                    let _ = self.trash.send(old);
                }
            }
            Swap::Refused(msg) => {
                state.rejected += 1;
                state.last_error = Text::new(&msg);
            }
        }
        let _ = self.state_pub.send_copy(*state);
    }

    /// One gain for one history (none while no policy is active).
    fn answer(&mut self, h: &ErrorHistory) {
        let woke = monotonic_ns();
        let Some(p) = self.active.as_mut() else {
            return;
        };
        if !usable(h) {
            // tract's tanh and sigmoid turn NaN and ±∞ into finite values, so the network
            // would answer a broken history with a plausible κ: answer nothing instead, and the
            // servo ramps κ to zero as for a silent policy.
            self.stats.faults += 1;
            tracing::error!(
                "error history {} of trial {} holds a non-finite or negative error; no gain for it",
                h.seq,
                h.trial_id
            );
            return;
        }
        let t0 = monotonic_ns();
        let kappa = match p.gain(&h.errors) {
            Ok(k) => k as f64,
            Err(e) => {
                // Validated files should not get here; keep the previous gain, no gap.
                self.stats.faults += 1;
                tracing::error!("{e}; repeating the previous gain");
                self.last_kappa
            }
        };
        let t1 = monotonic_ns();
        self.last_kappa = kappa;
        self.gain_seq += 1;
        let _ = self.gain_pub.send_copy(PolicyGain {
            seq: self.gain_seq,
            t_ns: monotonic_ns(),
            history_seq: h.seq,
            history_t_ns: h.t_ns,
            kappa,
            policy_id: p.id(),
        });
        let t = &mut self.stats.timing;
        self.stats.cycles += 1;
        t.wake_latency.record(woke.saturating_sub(h.t_ns));
        t.compute.record(t1 - t0);
        t.latency.record(monotonic_ns().saturating_sub(h.t_ns));
    }
}

/// A history the policy may answer: every error a finite distance (≥ 0 cm).
fn usable(h: &ErrorHistory) -> bool {
    h.errors.iter().all(|e| e.is_finite() && *e >= 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_finite_distances_are_answered() {
        let mut h = ErrorHistory {
            seq: 1,
            t_ns: 0,
            trial_id: 1,
            block: 1,
            errors: [0.3; ar3n_msg::HISTORY_LEN],
            _reserved: 0,
        };
        assert!(usable(&h));
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -0.1] {
            h.errors[7] = bad;
            assert!(!usable(&h), "{bad}");
        }
    }
}
