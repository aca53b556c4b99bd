//! Following one trial from the servo's telemetry: the live counterpart of `Env::step`.

use ar3n_core::metrics::MetricsAccumulator;
use ar3n_core::{Config, DecisionWindow};
use ar3n_msg::{HISTORY_LEN, ServoFlags, ServoTelemetry};
use ar3n_session::{Run, Session, TrialSummary};

/// Feeds the core's decision window (the error history at 50 Hz, and the reward) and
/// metrics exactly as the offline environment does.
pub struct TrialTracker {
    window: DecisionWindow,
    metrics: MetricsAccumulator,
    expected: u64,
    lost: u64,
    unsafe_ticks: u64,
    tick_limit: u64,
    end_cm: f64,
    completed: bool,
    done: bool,
    physics_dt: f64,
    block: u64,
}

impl TrialTracker {
    pub fn new(cfg: &Config, run: &Run) -> TrialTracker {
        TrialTracker {
            window: DecisionWindow::new(&cfg.window_params()),
            metrics: MetricsAccumulator::default(),
            expected: 0,
            lost: 0,
            unsafe_ticks: 0,
            tick_limit: (run.time_limit_s * cfg.env.physics_hz as f64).round() as u64,
            end_cm: run.shape.path.length() - cfg.env.end_tolerance_cm,
            completed: false,
            done: false,
            physics_dt: cfg.env.physics_dt(),
            block: 0,
        }
    }

    pub fn done(&self) -> bool {
        self.done
    }

    /// Feeds one telemetry sample of this trial; returns the history to publish at the
    /// end of each control period, and the reward of the decision that ended there.
    pub fn on_telemetry(&mut self, t: &ServoTelemetry) -> Option<([f32; HISTORY_LEN], f64)> {
        if self.done || t.state_seq < t.trial_start_seq {
            return None;
        }
        let j = t.state_seq - t.trial_start_seq;
        if j < self.expected {
            return None;
        }
        if j > self.expected {
            self.lost += j - self.expected;
        }
        self.expected = j + 1;
        if t.flags()
            .intersects(ServoFlags::FAULT | ServoFlags::STALE_DEVICE)
        {
            self.unsafe_ticks += 1;
        }
        let u = (t.force[0] * t.force[0] + t.force[1] * t.force[1]).sqrt();
        let moved = if j == 0 { 0.0 } else { t.moved_cm };
        self.metrics.tick(t.error_cm, u, moved);
        let d = self.window.tick(t.error_cm, u, t.gain_n_per_cm)?;
        self.metrics
            .step(d.terms.total, d.kappa_applied, d.kappa_rate, t.error_cm);
        self.block += 1;
        self.completed = t.progress_cm >= self.end_cm;
        self.done = self.completed || j + 1 >= self.tick_limit;
        let mut h = [0.0f32; HISTORY_LEN];
        for (dst, e) in h.iter_mut().zip(self.window.observation()) {
            *dst = *e as f32;
        }
        Some((h, d.terms.total))
    }

    pub fn summary(
        &self,
        session: &Session,
        run: &Run,
        trial_id: u64,
        interruption: Option<ar3n_session::Interruption>,
    ) -> TrialSummary {
        let metrics = self.metrics.finish(
            &run.shape.name,
            run.seed,
            self.physics_dt,
            run.shape.path.length(),
            self.completed,
        );
        TrialSummary {
            ticks: self.expected,
            lost_ticks: self.lost,
            unsafe_ticks: self.unsafe_ticks,
            ..TrialSummary::new(session, run, trial_id, interruption, metrics)
        }
    }
}
