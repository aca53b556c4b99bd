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
    /// Continue a session after a crash: the trials already in the summaries file are
    /// skipped, and a trial the previous process left unfinished is recorded as interrupted
    /// from its checkpoint (`<summaries>.partial`).
    #[arg(long)]
    pub resume: bool,
}

/// The checkpoint of the running trial: its summary so far, rewritten every second.
pub fn partial_file(summaries: &std::path::Path) -> std::path::PathBuf {
    let mut name = summaries.as_os_str().to_owned();
    name.push(".partial");
    name.into()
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
    /// Stopped before its end, or its assistance was degraded on the way (shutdown, a
    /// servo fault or restart, a stale device, the policy down in a policy trial).
    pub interrupted: bool,
    /// Why it was interrupted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interruption: Option<String>,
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
        interruption: Option<String>,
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
            interrupted: interruption.is_some(),
            interruption,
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
    let partial = partial_file(&summaries_file);
    let first = if args.resume {
        recover(&summaries_file, &partial, &session)?
    } else {
        let _ = std::fs::remove_file(&partial);
        0
    };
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
        "task: session {} with {} trials on instance `{}`{}",
        session.origin,
        session.runs.len(),
        instance.name(),
        if args.resume {
            format!(", resuming at trial {}", first + 1)
        } else {
            String::new()
        }
    );

    let period = Duration::from_millis(1);
    let mut clock = Periodic::new(period);
    let gap_ns = (cfg.task.telemetry_gap_ms * 1e6) as u64;
    let outage_ticks = (cfg.task.policy_outage_ms * 1e-3 * cfg.env.physics_hz as f64) as u64;
    let checkpoint_every = 1000u64;
    for run in session.runs.iter().skip(first) {
        // Every trial starts on a healthy servo answering a live device: at start-up, and
        // after an interrupted trial (a daemon may be restarting).
        let wait = Duration::from_secs_f64(cfg.task.startup_timeout_s);
        match wait_healthy(&tel_sub, &mut clock, &heartbeat, &signals, wait, || {
            ar3n_msg::refresh(&trial_pub)
        }) {
            Healthy::Yes => {}
            Healthy::Stop => return Ok(()),
            Healthy::TimedOut => bail!(
                "no healthy servo telemetry within {} s: are ar3n-device-sim and ar3n-servo running \
                 on instance `{}`?",
                cfg.task.startup_timeout_s,
                instance.name()
            ),
        }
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
        let policy_trial = matches!(run.assistance, Assistance::Policy);
        let mut tracker = TrialTracker::new(&model, run);
        let crashed = || Some("the task daemon stopped during the trial".to_string());
        write_partial(
            &partial,
            &tracker.summary(&session, run, trial_id, crashed()),
        )?;
        let mut last_tel = monotonic_ns();
        let mut last_own = last_tel;
        let mut trial_start: Option<u64> = None;
        let mut hist_seq = 0u64;
        let mut stale_gain_ticks = 0u64;
        let mut interruption: Option<String> = None;
        let mut ticks = 0u64;
        while !tracker.done() && interruption.is_none() {
            if signals.stop_requested() {
                interruption = Some("stopped on request".into());
                break;
            }
            let wake = clock.wait();
            stats.wake(wake.latency_ns(), wake.woke_ns, period.as_nanos() as u64);
            stats.overruns += wake.skipped;
            heartbeat.beat();
            let mut received = false;
            while let Ok(Some(s)) = tel_sub.receive() {
                let t = *s.payload();
                // Gaps by the servo's own clock: a task that was itself delayed finds the
                // telemetry waiting in its buffer and is not fooled.
                let gap = t.t_ns.saturating_sub(last_tel);
                if gap > gap_ns && interruption.is_none() {
                    interruption = Some(format!(
                        "no telemetry from the servo for {:.0} ms",
                        gap as f64 / 1e6
                    ));
                }
                last_tel = last_tel.max(t.t_ns);
                received = true;
                let own = t.trial_id == trial_id;
                // A stale device or a fault shows in every sample (they carry no trial then).
                if interruption.is_none() {
                    interruption =
                        degraded(&t, own && policy_trial, &mut stale_gain_ticks, outage_ticks);
                }
                if !own {
                    if interruption.is_none() && t.t_ns.saturating_sub(last_own) > gap_ns {
                        interruption = Some(format!(
                            "the servo and device have not run this trial for {:.0} ms",
                            t.t_ns.saturating_sub(last_own) as f64 / 1e6
                        ));
                    }
                    continue;
                }
                last_own = last_own.max(t.t_ns);
                // A restarted device starts the trial over: what follows is another tracing.
                if *trial_start.get_or_insert(t.trial_start_seq) != t.trial_start_seq
                    && interruption.is_none()
                {
                    interruption = Some("the device started the trial over (it restarted)".into());
                }
                ticks += 1;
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
            let silent = monotonic_ns().saturating_sub(last_tel);
            if !received && silent > gap_ns && interruption.is_none() {
                interruption = Some(format!(
                    "no telemetry from the servo for {:.0} ms",
                    silent as f64 / 1e6
                ));
            }
            // Late joiners (a restarted servo or device, `ar3n status`) get the trial.
            if stats.cycles % 100 == 0 {
                ar3n_msg::refresh(&trial_pub);
            }
            if stats.cycles % checkpoint_every == 0 {
                write_partial(
                    &partial,
                    &tracker.summary(&session, run, trial_id, crashed()),
                )?;
            }
            stats.compute.record(monotonic_ns() - wake.woke_ns);
            status.maybe_publish(wake.woke_ns, &stats);
        }
        let mut done = trial_message(seq + 1, trial_id, run, &model)?;
        seq += 1;
        done.phase = phase::DONE;
        publish_trial(done);
        if let Some(why) = &interruption {
            tracing::warn!("trial {trial_id} interrupted after {ticks} ticks: {why}");
        }
        let summary = tracker.summary(&session, run, trial_id, interruption.clone());
        let line = serde_json::to_string(&summary)?;
        writeln!(summaries, "{line}")
            .and_then(|_| summaries.flush())
            .and_then(|_| summaries.sync_data())
            .with_context(|| format!("cannot write to {}", summaries_file.display()))?;
        let _ = std::fs::remove_file(&partial);
        let m = &summary.metrics;
        tracing::info!(
            "trial {trial_id} {}: mean error {:.3} cm, mean force {:.3} N, reward/step {:.3}{}",
            if summary.interrupted {
                "interrupted"
            } else if m.completed {
                "complete"
            } else {
                "stopped"
            },
            m.mean_error_cm,
            m.mean_force_n,
            m.mean_reward,
            if summary.lost_ticks > 0 {
                format!(", {} ticks of telemetry lost", summary.lost_ticks)
            } else {
                String::new()
            }
        );
        if signals.stop_requested() {
            seq += 1;
            publish_trial(Trial::idle(seq));
            status.write_final(instance.run_dir(), "task", &stats);
            return Ok(());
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

enum Healthy {
    Yes,
    Stop,
    TimedOut,
}

/// Waits for 100 ms of telemetry without a fault or a stale device.
fn wait_healthy(
    tel_sub: &ar3n_msg::Sub<ServoTelemetry>,
    clock: &mut Periodic,
    heartbeat: &Heartbeat,
    signals: &Signals,
    timeout: Duration,
    mut each: impl FnMut(),
) -> Healthy {
    let deadline = monotonic_ns() + timeout.as_nanos() as u64;
    let mut healthy_since: Option<u64> = None;
    let mut n = 0u64;
    let mut last_rx = monotonic_ns();
    while healthy_since.is_none_or(|t| monotonic_ns() - t < 100_000_000) {
        if signals.stop_requested() {
            return Healthy::Stop;
        }
        if monotonic_ns() > deadline {
            return Healthy::TimedOut;
        }
        clock.wait();
        heartbeat.beat();
        n += 1;
        if n % 100 == 0 {
            each();
        }
        while let Ok(Some(t)) = tel_sub.receive() {
            last_rx = monotonic_ns();
            let bad = t.flags & (servo_flags::FAULT | servo_flags::STALE_DEVICE) != 0;
            healthy_since = if bad {
                None
            } else {
                healthy_since.or(Some(monotonic_ns()))
            };
        }
        // Healthy means answering: 20 ms without telemetry starts the count again.
        if monotonic_ns() - last_rx > 20_000_000 {
            healthy_since = None;
        }
    }
    Healthy::Yes
}

/// Whether this tick degrades the trial so that its result is not what its assistance
/// would give: a servo fault, a stale device, or (policy trials) the policy down.
fn degraded(
    t: &ServoTelemetry,
    policy_trial: bool,
    stale_gain_ticks: &mut u64,
    outage_ticks: u64,
) -> Option<String> {
    if t.flags & servo_flags::STALE_DEVICE != 0 {
        return Some("the servo had no fresh device state (device down)".into());
    }
    if t.flags & servo_flags::FAULT != 0 {
        return Some(format!(
            "servo fault: {}",
            ar3n_msg::fault::describe(t.fault)
        ));
    }
    if policy_trial && t.flags & servo_flags::STALE_GAIN != 0 {
        *stale_gain_ticks += 1;
        if *stale_gain_ticks >= outage_ticks {
            return Some(format!(
                "no fresh gain from the policy daemon for {stale_gain_ticks} ms; κ ramped to zero"
            ));
        }
    } else {
        *stale_gain_ticks = 0;
    }
    None
}

/// Rewrites the running trial's checkpoint (temporary file and rename: never half a file).
fn write_partial(file: &std::path::Path, s: &TrialSummary) -> anyhow::Result<()> {
    let tmp = file.with_extension("partial.tmp");
    std::fs::write(&tmp, serde_json::to_vec(s)?)
        .and_then(|_| std::fs::rename(&tmp, file))
        .with_context(|| format!("cannot write the trial checkpoint {}", file.display()))
}

/// Restores a session after a crash; returns the index of the first trial to run.
///
/// A line cut short by the crash is dropped (its trial's checkpoint has it), a checkpoint
/// not yet in the file is appended as an interrupted trial, and the trials recorded are
/// skipped.
pub fn recover(
    summaries: &std::path::Path,
    partial: &std::path::Path,
    session: &Session,
) -> anyhow::Result<usize> {
    let text = match std::fs::read_to_string(summaries) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", summaries.display())),
    };
    let complete = match text.rfind('\n') {
        Some(i) => &text[..=i],
        None => "",
    };
    if complete.len() != text.len() {
        tracing::warn!(
            "{}: dropping a summary line cut short by a crash ({} bytes)",
            summaries.display(),
            text.len() - complete.len()
        );
        std::fs::write(summaries, complete)
            .with_context(|| format!("cannot repair {}", summaries.display()))?;
    }
    let mut done = 0usize;
    for (n, line) in complete.lines().enumerate() {
        let s: TrialSummary = serde_json::from_str(line).with_context(|| {
            format!(
                "{} line {} is not a trial summary; move the file away to start afresh",
                summaries.display(),
                n + 1
            )
        })?;
        done = done.max(s.index + 1);
    }
    if let Ok(bytes) = std::fs::read(partial) {
        match serde_json::from_slice::<TrialSummary>(&bytes) {
            Ok(s) if s.index >= done => {
                tracing::warn!(
                    "trial {} was left unfinished by the previous task process; recorded as interrupted",
                    s.index + 1
                );
                let mut f = std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(summaries)?;
                writeln!(f, "{}", serde_json::to_string(&s)?)?;
                f.sync_data()?;
                done = s.index + 1;
            }
            Ok(_) => {}
            Err(e) => tracing::warn!(
                "ignoring an unreadable checkpoint {}: {e}",
                partial.display()
            ),
        }
        let _ = std::fs::remove_file(partial);
    }
    Ok(done.min(session.runs.len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn session(cfg: &Config) -> Session {
        Session::parse(
            "[[trial]]\nshapes = \"circle\"\nrepetitions = 4\nassistance = \"er\"\n",
            "s.toml",
            None,
            cfg,
        )
        .unwrap()
    }

    fn line(s: &Session, cfg: &Config, i: usize, why: Option<&str>) -> String {
        let run = &s.runs[i];
        let t = TrialTracker::new(cfg, run);
        serde_json::to_string(&t.summary(s, run, i as u64 + 1, why.map(String::from))).unwrap()
    }

    #[test]
    fn a_crashed_task_resumes_after_its_last_whole_summary_and_keeps_the_checkpointed_trial() {
        let cfg = Config::default();
        let s = session(&cfg);
        let dir = std::env::temp_dir().join(format!("ar3n-recover-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("summaries.jsonl");
        let partial = partial_file(&file);
        // Two whole lines, a third cut short by the crash, and the third trial's checkpoint.
        let cut = line(&s, &cfg, 2, Some("x"));
        std::fs::write(
            &file,
            format!(
                "{}\n{}\n{}",
                line(&s, &cfg, 0, None),
                line(&s, &cfg, 1, None),
                &cut[..cut.len() / 2]
            ),
        )
        .unwrap();
        std::fs::write(
            &partial,
            line(
                &s,
                &cfg,
                2,
                Some("the task daemon stopped during the trial"),
            ),
        )
        .unwrap();
        assert_eq!(recover(&file, &partial, &s).unwrap(), 3);
        let rows: Vec<TrialSummary> = std::fs::read_to_string(&file)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(rows.len(), 3);
        assert_eq!(rows.iter().map(|r| r.index).collect::<Vec<_>>(), [0, 1, 2]);
        assert!(rows[2].interrupted && rows[2].interruption.as_deref().unwrap().contains("task"));
        assert!(!partial.exists());
        // Recovering again changes nothing: the checkpoint is gone, three trials are recorded.
        assert_eq!(recover(&file, &partial, &s).unwrap(), 3);
        // A checkpoint of a trial already recorded is not added twice.
        std::fs::write(&partial, line(&s, &cfg, 1, Some("dup"))).unwrap();
        assert_eq!(recover(&file, &partial, &s).unwrap(), 3);
        assert_eq!(std::fs::read_to_string(&file).unwrap().lines().count(), 3);
        // A file that is not a summaries file is refused with a way out, not overwritten.
        std::fs::write(&file, "not json\n").unwrap();
        let e = recover(&file, &partial, &s).unwrap_err().to_string();
        assert!(e.contains("move the file away"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
