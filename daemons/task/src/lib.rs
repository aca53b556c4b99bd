//! The task (game state): runs a session, one trial (one tracing of one shape) at a time.
//!
//! It publishes the trial (path and assistance mode), follows the servo's telemetry tick
//! by tick, feeds the core's decision window (the 25-sample error history at 50 Hz, and
//! the reward) and metrics exactly as the offline environment does, publishes each
//! history for the policy, ends the trial at the path's end or its time limit, and
//! appends the trial's summary to a JSON-lines file.

pub mod session;

use anyhow::{Context, bail};
use ar3n_config::SystemConfig;
use ar3n_core::metrics::MetricsAccumulator;
use ar3n_core::{Config, DecisionWindow, EpisodeMetrics};
use ar3n_msg::{
    ErrorHistory, HISTORY_LEN, Instance, ServoTelemetry, Trial, assist_mode, monotonic_ns, names,
    phase, servo_flags,
};
use ar3n_rt::{Heartbeat, LoopStats, Periodic, Signals, StatusReporter};
use serde::{Deserialize, Serialize};
use session::{Assistance, Run, Session};
use std::io::Write;
use std::time::Duration;

#[derive(clap::Parser, Debug)]
#[command(
    name = "ar3n-task",
    version,
    about = "Task (game state): runs a session of trials"
)]
pub struct Args {
    /// The system instance to join.
    #[arg(long, default_value = "main")]
    pub instance: String,
    /// System configuration file (TOML).
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Session file (TOML); the built-in default session when absent.
    #[arg(long)]
    pub session: Option<std::path::PathBuf>,
    /// Where to append trial summaries (JSON lines); default `<run dir>/summaries.jsonl`.
    #[arg(long)]
    pub summaries: Option<std::path::PathBuf>,
}

/// One line of the summaries file.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrialSummary {
    pub session: String,
    pub index: usize,
    pub trial: String,
    pub repetition: u32,
    pub shape: String,
    pub assistance: String,
    pub trial_id: u64,
    pub seed: u64,
    /// Stopped before its end (shutdown, or the servo went away).
    pub interrupted: bool,
    /// Ticks whose telemetry never reached the task.
    pub lost_ticks: u64,
    /// Ticks the servo answered with zero force because of a fault or a stale input.
    pub unsafe_ticks: u64,
    pub metrics: EpisodeMetrics,
}

/// Follows one trial from telemetry: the live counterpart of `Env::step`.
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
            window: DecisionWindow::new(cfg),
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
    /// end of each control period.
    pub fn on_telemetry(&mut self, t: &ServoTelemetry) -> Option<[f32; HISTORY_LEN]> {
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
        if t.flags & (servo_flags::FAULT | servo_flags::STALE_DEVICE) != 0 {
            self.unsafe_ticks += 1;
        }
        let u = (t.force[0] * t.force[0] + t.force[1] * t.force[1]).sqrt();
        let moved = if j == 0 { 0.0 } else { t.moved_cm };
        self.metrics.tick(t.error_cm, u, moved);
        let d = self.window.tick(t.error_cm, u, t.gain_n_per_cm)?;
        self.metrics
            .step(d.terms.total, d.kappa_applied, d.kappa_rate);
        self.block += 1;
        self.completed = t.progress_cm >= self.end_cm;
        self.done = self.completed || j + 1 >= self.tick_limit;
        let mut h = [0.0f32; HISTORY_LEN];
        for (dst, e) in h.iter_mut().zip(self.window.observation()) {
            *dst = *e as f32;
        }
        Some(h)
    }

    pub fn summary(
        &self,
        session: &Session,
        run: &Run,
        trial_id: u64,
        interrupted: bool,
    ) -> TrialSummary {
        TrialSummary {
            session: session.origin.clone(),
            index: run.index,
            trial: run.trial.clone(),
            repetition: run.repetition,
            shape: run.shape.name.clone(),
            assistance: run.assistance.label(),
            trial_id,
            seed: run.seed,
            interrupted,
            lost_ticks: self.lost,
            unsafe_ticks: self.unsafe_ticks,
            metrics: self.metrics.finish(
                &run.shape.name,
                run.seed,
                self.physics_dt,
                run.shape.path.length(),
                self.completed,
            ),
        }
    }
}

fn trial_message(seq: u64, trial_id: u64, run: &Run, cfg: &Config) -> anyhow::Result<Trial> {
    let mut t = Trial::idle(seq);
    t.set_shape(&run.shape)?;
    t.trial_id = trial_id;
    t.patient_seed = run.seed;
    t.phase = phase::RUNNING;
    t.time_limit_s = run.time_limit_s;
    t.er_zone_cm = cfg.assist.er_zone_cm;
    t.er_gain_n_per_cm = cfg.assist.er_gain_n_per_cm;
    (t.mode, t.kappa) = match run.assistance {
        Assistance::None => (assist_mode::NONE, 0.0),
        Assistance::ErrorReduction => (assist_mode::ER, 0.0),
        Assistance::Constant(k) => (assist_mode::CONSTANT, k),
        Assistance::Policy => (assist_mode::POLICY, 0.0),
    };
    Ok(t)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = SystemConfig::load_or_default(args.config.as_deref())?;
    let model = cfg.model();
    let session = match &args.session {
        Some(f) => Session::load(f, &model)?,
        None => Session::default_session(&model),
    };
    let instance = Instance::new(&args.instance)?;
    instance.create_dirs()?;
    let summaries_file = args
        .summaries
        .clone()
        .unwrap_or_else(|| instance.run_dir().join("summaries.jsonl"));
    let mut summaries = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&summaries_file)
        .with_context(|| {
            format!(
                "cannot open the summaries file {}",
                summaries_file.display()
            )
        })?;
    let signals = Signals::install().context("cannot install signal handlers")?;

    let node = ar3n_msg::node(&instance, "task")?;
    let (trial_pub, hist_pub, hist_event, tel_sub, status_pub) =
        ar3n_msg::retry(ar3n_msg::OPEN_TIMEOUT, || {
            Ok((
                ar3n_msg::publisher::<Trial>(&ar3n_msg::trial(&node)?, names::TRIAL)?,
                ar3n_msg::publisher(&ar3n_msg::error_history(&node)?, names::ERROR_HISTORY)?,
                ar3n_msg::notifier(&ar3n_msg::error_history_event(&node)?, names::ERROR_HISTORY)?,
                ar3n_msg::subscriber(&ar3n_msg::telemetry(&node)?, names::TELEMETRY)?,
                ar3n_msg::publisher(&ar3n_msg::status(&node, "task")?, "ar3n/task/status")?,
            ))
        })?;
    let mut status = StatusReporter::new(status_pub, ar3n_rt::RtGranted::default());
    let mut stats = LoopStats::default();
    let heartbeat = Heartbeat::default();
    let _watchdog = ar3n_rt::spawn_watchdog(heartbeat.clone(), signals.clone());
    let mut seq = 0u64;
    let publish_trial = |t: Trial| {
        let _ = trial_pub.send_copy(t);
    };
    seq += 1;
    publish_trial(Trial::idle(seq));
    ar3n_rt::notify_ready("task ready");
    tracing::info!(
        "task: session {} with {} trials on instance `{}`",
        session.origin,
        session.runs.len(),
        instance.name()
    );

    let period = Duration::from_millis(1);
    let mut clock = Periodic::new(period);
    // Wait for a healthy servo answering a live device.
    let deadline = monotonic_ns() + (cfg.task.startup_timeout_s * 1e9) as u64;
    let mut healthy_since: Option<u64> = None;
    while healthy_since.is_none_or(|t| monotonic_ns() - t < 100_000_000) {
        if signals.stop_requested() {
            return Ok(());
        }
        if monotonic_ns() > deadline {
            bail!(
                "no healthy servo telemetry within {} s: are ar3n-device-sim and ar3n-servo running on \
                 instance `{}`?",
                cfg.task.startup_timeout_s,
                instance.name()
            );
        }
        clock.wait();
        heartbeat.beat();
        while let Ok(Some(t)) = tel_sub.receive() {
            let bad = t.flags & (servo_flags::FAULT | servo_flags::STALE_DEVICE) != 0;
            healthy_since = if bad {
                None
            } else {
                healthy_since.or(Some(monotonic_ns()))
            };
        }
    }

    let servo_silence_ns = 2_000_000_000u64;
    for run in &session.runs {
        let trial_id = run.index as u64 + 1;
        seq += 1;
        publish_trial(trial_message(seq, trial_id, run, &model)?);
        tracing::info!(
            "trial {trial_id}: `{}` repetition {} on {}, assistance {}",
            run.trial,
            run.repetition + 1,
            run.shape.name,
            run.assistance.label()
        );
        let mut tracker = TrialTracker::new(&model, run);
        let mut last_tel = monotonic_ns();
        let mut hist_seq = 0u64;
        let mut interrupted = false;
        while !tracker.done() {
            if signals.stop_requested() {
                interrupted = true;
                break;
            }
            let wake = clock.wait();
            stats.wake(wake.latency_ns(), wake.woke_ns, period.as_nanos() as u64);
            stats.overruns += wake.skipped;
            heartbeat.beat();
            while let Ok(Some(s)) = tel_sub.receive() {
                let t = *s.payload();
                last_tel = wake.woke_ns;
                if t.trial_id != trial_id {
                    continue;
                }
                if let Some(errors) = tracker.on_telemetry(&t) {
                    hist_seq += 1;
                    let _ = hist_pub.send_copy(ErrorHistory {
                        seq: hist_seq,
                        t_ns: monotonic_ns(),
                        trial_id,
                        block: hist_seq,
                        errors,
                        _reserved: 0,
                    });
                    let _ = hist_event.notify();
                }
            }
            if wake.woke_ns.saturating_sub(last_tel) > servo_silence_ns {
                tracing::error!(
                    "trial {trial_id}: no telemetry from the servo for 2 s; trial interrupted"
                );
                interrupted = true;
                break;
            }
            // Late joiners (a restarted servo or device, `ar3n status`) get the trial.
            if stats.cycles % 100 == 0 {
                ar3n_msg::refresh(&trial_pub);
            }
            stats.compute.record(monotonic_ns() - wake.woke_ns);
            status.maybe_publish(wake.woke_ns, &stats);
        }
        let mut done = trial_message(seq + 1, trial_id, run, &model)?;
        seq += 1;
        done.phase = phase::DONE;
        publish_trial(done);
        let summary = tracker.summary(&session, run, trial_id, interrupted);
        let line = serde_json::to_string(&summary)?;
        writeln!(summaries, "{line}")
            .and_then(|_| summaries.flush())
            .with_context(|| format!("cannot write to {}", summaries_file.display()))?;
        let m = &summary.metrics;
        tracing::info!(
            "trial {trial_id} {}: mean error {:.3} cm, mean force {:.3} N, reward/step {:.3}{}",
            if m.completed { "complete" } else { "stopped" },
            m.mean_error_cm,
            m.mean_force_n,
            m.mean_reward,
            if summary.lost_ticks > 0 {
                format!(", {} ticks of telemetry lost", summary.lost_ticks)
            } else {
                String::new()
            }
        );
        if interrupted {
            seq += 1;
            publish_trial(Trial::idle(seq));
            status.write_final(instance.run_dir(), "task", &stats);
            if signals.stop_requested() {
                return Ok(());
            }
            bail!("the session stopped: the servo went silent during trial {trial_id}");
        }
        // The pause between trials; keep draining telemetry so the buffer starts fresh.
        let pause_until = monotonic_ns() + (cfg.task.inter_trial_s * 1e9) as u64;
        while monotonic_ns() < pause_until && !signals.stop_requested() {
            clock.wait();
            heartbeat.beat();
            ar3n_msg::refresh(&trial_pub);
            while let Ok(Some(_)) = tel_sub.receive() {}
        }
    }
    seq += 1;
    publish_trial(Trial::idle(seq));
    status.write_final(instance.run_dir(), "task", &stats);
    tracing::info!("session complete: {} trials", session.runs.len());
    Ok(())
}
