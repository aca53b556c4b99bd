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
    prewarm: Prewarm,
    /// The online layer over the policy's gain, when `policy.online_scale` is on.
    pub online: Option<OnlineLayer>,
}

/// The online layer live (`ar3n_core::online`, as the offline runner applies it): one
/// bandit per session (a new session is a new `layer_seed`), fed the reward of every
/// decision of the trials that run the policy, told when such a trial ends, and scaling
/// every gain it answers in them. It allocates only when a session begins.
pub struct OnlineLayer {
    params: ar3n_core::online::OnlineParams,
    session: Option<(u64, ar3n_core::online::OnlineScale)>,
    /// The policy trial whose decisions it is counting.
    trial: Option<u64>,
}

impl OnlineLayer {
    pub fn new(params: ar3n_core::online::OnlineParams) -> OnlineLayer {
        OnlineLayer {
            params,
            session: None,
            trial: None,
        }
    }

    /// The gain to run for `raw` (the policy's answer to `h`), and the factor applied.
    pub fn gain(&mut self, h: &ErrorHistory, raw: f64) -> (f64, f64) {
        if h.policy_trial == 0 {
            if let (Some((_, s)), Some(_)) = (self.session.as_mut(), self.trial.take()) {
                s.end_trial();
            }
            return (raw, 1.0);
        }
        if self.session.as_ref().map(|(seed, _)| *seed) != Some(h.layer_seed) {
            let fresh = ar3n_core::online::OnlineScale::new(self.params.clone(), h.layer_seed);
            self.session = Some((h.layer_seed, fresh));
            self.trial = None;
        }
        let Some((_, s)) = self.session.as_mut() else {
            return (raw, 1.0);
        };
        if self.trial.is_some_and(|t| t != h.trial_id) {
            s.end_trial();
        }
        self.trial = Some(h.trial_id);
        s.observe(h.reward);
        (s.apply(raw), s.scale())
    }
}

/// The throw-away inference before each expected history (`policy.prewarm_us`).
///
/// Measured in `benches/policy.rs` (`policy/cadence`): an inference 20 ms after the last
/// takes 272–282 µs at the median on this VM, as the model's code and plan have left the
/// core's caches; one run just before brings the real one to 16–19 µs. The task publishes
/// a history every period, so the next is expected one period after the last one's time.
pub struct Prewarm {
    /// How long before the expected history to warm, ns; 0: never.
    pub lead_ns: u64,
    /// The history period, ns (1 / `env.control_hz`).
    pub period_ns: u64,
    /// The last history answered, to run again; `None` once warmed for the next.
    pending: Option<ErrorHistory>,
    pub count: u64,
}

impl Prewarm {
    /// How much earlier than asked the listener is woken (see `wait_for_history`).
    const COARSE: Duration = Duration::from_millis(5);
    /// The sleeping step in the last `COARSE` before a warm-up.
    const POLL: Duration = Duration::from_micros(500);
    /// How often the model runs while the history is awaited, ns.
    const REWARM_NS: u64 = 100_000;

    pub fn new(lead_ns: u64, period_ns: u64) -> Prewarm {
        Prewarm {
            lead_ns,
            period_ns,
            pending: None,
            count: 0,
        }
    }

    /// When to warm for the history after `h`, if warming is on.
    fn due_ns(&self) -> Option<u64> {
        let h = self.pending.as_ref()?;
        (self.lead_ns > 0).then(|| (h.t_ns + self.period_ns).saturating_sub(self.lead_ns))
    }

    /// How long to wait for a history at `now`: until the warm-up is due, at most `idle`.
    /// (Once due, the wait is zero until the warm-up has run and cleared `pending`.)
    fn wait(&self, now: u64, idle: Duration) -> Duration {
        self.due_ns().map_or(idle, |due| {
            idle.min(Duration::from_nanos(due.saturating_sub(now)))
        })
    }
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
        prewarm: Prewarm,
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
            prewarm,
            online: None,
        }
    }

    /// Runs until a stop is requested; returns the final status and the warm-up count.
    pub fn run(mut self, signals: &Signals, heartbeat: &Heartbeat) -> (LoopStatus, u64) {
        let _ = self.state_pub.send_copy(self.state);
        let mut last_refresh = Instant::now();
        while !signals.stop_requested() {
            let wait = self.prewarm.wait(monotonic_ns(), Duration::from_millis(50));
            self.wait_for_history(wait);
            heartbeat.beat();
            // Swaps happen here, between two histories.
            while let Ok(s) = self.swaps.try_recv() {
                self.swap(s);
            }
            let mut answered = false;
            while let Ok(Some(sample)) = self.hist_sub.receive() {
                let h: ErrorHistory = *sample.payload();
                self.answer(&h);
                answered = true;
            }
            if !answered {
                self.maybe_warm(monotonic_ns());
            }
            if last_refresh.elapsed() > Duration::from_millis(100) {
                ar3n_msg::refresh(&self.state_pub);
                last_refresh = Instant::now();
            }
            self.status.maybe_publish(monotonic_ns(), &mut self.stats);
        }
        let stats = std::mem::take(&mut self.stats);
        (self.status.finish(stats), self.prewarm.count)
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

    /// Waits for a history event for `wait` at most. The listener's timeout is coarse: asked
    /// for 18.4 ms it returned after 19.5 ms, on the next history rather than at the timeout
    /// (`ar3n up` here); so the last [`Prewarm::COARSE`] before a warm-up is slept on the
    /// monotonic clock instead.
    fn wait_for_history(&mut self, wait: Duration) {
        if wait > Prewarm::COARSE {
            let _ = self.listener.timed_wait(|_| {}, wait - Prewarm::COARSE);
        } else {
            // In steps, so that a history that comes early waits half a millisecond at most.
            let step = wait.min(Prewarm::POLL);
            ar3n_rt::sleep_until(monotonic_ns() + step.as_nanos() as u64);
            let _ = self.listener.try_wait(|_| {});
        }
    }

    /// The throw-away inference, once per expected history, when it is due.
    fn maybe_warm(&mut self, now: u64) {
        let Some(due) = self.prewarm.due_ns() else {
            return;
        };
        if now < due || self.active.is_none() {
            return;
        }
        let Some(h) = self.prewarm.pending.take() else {
            return;
        };
        // Until the history comes, poll for it and run the model again every
        // `REWARM_NS`: even spinning, this VM's caches cool within a millisecond.
        let until = now + 2 * self.prewarm.lead_ns;
        let mut last = 0;
        loop {
            let t = monotonic_ns();
            if t >= until {
                return;
            }
            if t - last >= Prewarm::REWARM_NS
                && let Some(p) = self.active.as_mut()
            {
                let _ = p.gain(&h.errors);
                self.prewarm.count += 1;
                last = t;
            }
            if let Ok(Some(sample)) = self.hist_sub.receive() {
                let next: ErrorHistory = *sample.payload();
                drop(sample);
                self.answer(&next);
                return;
            }
            std::hint::spin_loop();
        }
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
        // The policy's own gain is what a failed inference repeats; the layer scales it.
        self.last_kappa = kappa;
        let (kappa, scale) = match self.online.as_mut() {
            Some(layer) => layer.gain(h, kappa),
            None => (kappa, 1.0),
        };
        let t1 = monotonic_ns();
        self.prewarm.pending = Some(*h);
        self.gain_seq += 1;
        let _ = self.gain_pub.send_copy(PolicyGain {
            seq: self.gain_seq,
            t_ns: monotonic_ns(),
            history_seq: h.seq,
            history_t_ns: h.t_ns,
            kappa,
            policy_id: p.id(),
            scale,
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

    fn history(t_ns: u64) -> ErrorHistory {
        ErrorHistory {
            seq: 1,
            t_ns,
            trial_id: 1,
            block: 1,
            errors: [0.3; ar3n_msg::HISTORY_LEN],
            policy_trial: 1,
            reward: 0.0,
            layer_seed: 0,
        }
    }

    #[test]
    fn the_warm_up_is_due_one_lead_before_the_next_expected_history() {
        let idle = Duration::from_millis(50);
        let mut w = Prewarm::new(1_000_000, 20_000_000);
        // Nothing answered yet: nothing to warm, wait the idle time.
        assert_eq!(w.due_ns(), None);
        assert_eq!(w.wait(5, idle), idle);
        w.pending = Some(history(100_000_000));
        assert_eq!(w.due_ns(), Some(119_000_000));
        assert_eq!(w.wait(110_000_000, idle), Duration::from_millis(9));
        // Late (the history is overdue): due now, no negative wait.
        assert_eq!(w.wait(130_000_000, idle), Duration::ZERO);
        // Off.
        let mut off = Prewarm::new(0, 20_000_000);
        off.pending = Some(history(100_000_000));
        assert_eq!(off.due_ns(), None);
        assert_eq!(off.wait(110_000_000, idle), idle);
    }

    /// The layer fed live (one history per decision, the reward of the decision that ended
    /// with it) makes the same choices as the offline runner's (apply, step, observe, and
    /// the trial's end), from the same seed and rewards; trials without the policy pass
    /// through unscaled and teach it nothing.
    #[test]
    fn the_online_layer_live_chooses_as_offline_from_the_same_rewards() {
        let params = ar3n_core::online::OnlineParams {
            scales: vec![0.5, 0.8, 1.0],
            block_decisions: 10,
            ..Default::default()
        };
        let reward = |trial: u64, k: u64| -0.01 * ((trial * 37 + k * 11) % 7) as f64;
        let mut offline = ar3n_core::online::OnlineScale::new(params.clone(), 42);
        let mut expected = Vec::new();
        for trial in [2u64, 3] {
            for k in 1..=27 {
                expected.push(offline.scale());
                offline.observe(reward(trial, k));
            }
            offline.end_trial();
        }
        let mut live = OnlineLayer::new(params);
        let h = |trial_id, k, policy| ErrorHistory {
            seq: k,
            t_ns: 0,
            trial_id,
            block: k,
            errors: [0.3; ar3n_msg::HISTORY_LEN],
            policy_trial: policy,
            reward: if policy == 1 {
                reward(trial_id, k)
            } else {
                -9.0
            },
            layer_seed: 42,
        };
        // An unassisted trial first: unscaled, not counted.
        for k in 1..=30 {
            assert_eq!(live.gain(&h(1, k, 0), 0.4), (0.4, 1.0));
        }
        // The gain answering history k runs in decision k + 1, under the scale chosen after
        // decision k's reward: offline's `scale()` before decision k + 1's `observe`. (A
        // trial's first decision runs before any history: the servo's gain then.)
        let mut got = Vec::new();
        let mut want = Vec::new();
        for (t, trial) in [2u64, 3].into_iter().enumerate() {
            for k in 1..=27 {
                let (kappa, scale) = live.gain(&h(trial, k, 1), 0.4);
                assert!((kappa - (0.4 * scale).min(1.0)).abs() < 1e-12);
                if k < 27 {
                    got.push(scale);
                    want.push(expected[t * 27 + k as usize]);
                }
            }
        }
        assert_eq!(got, want);
        assert!(
            expected.iter().any(|s| *s != 1.0),
            "the test chose nothing: {expected:?}"
        );
        // A new session (a new seed) starts the bandit afresh.
        let before = live.session.as_ref().map(|(seed, _)| *seed);
        let mut next = h(1, 1, 1);
        next.layer_seed = 7;
        let (_, scale) = live.gain(&next, 0.4);
        assert_eq!((before, scale), (Some(42), 1.0));
    }

    #[test]
    fn only_finite_distances_are_answered() {
        let mut h = ErrorHistory {
            seq: 1,
            t_ns: 0,
            trial_id: 1,
            block: 1,
            errors: [0.3; ar3n_msg::HISTORY_LEN],
            policy_trial: 1,
            reward: 0.0,
            layer_seed: 0,
        };
        assert!(usable(&h));
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -0.1] {
            h.errors[7] = bad;
            assert!(!usable(&h), "{bad}");
        }
    }
}
