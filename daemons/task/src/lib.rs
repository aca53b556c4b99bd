//! The task (game state): runs a session, one trial (one tracing of one shape) at a time.
//!
//! It publishes the trial (path and assistance mode), follows the servo's telemetry tick
//! by tick, feeds the core's decision window (the 25-sample error history at 50 Hz, and
//! the reward) and metrics exactly as the offline environment does ([`TrialTracker`]),
//! publishes each history for the policy, ends the trial at the path's end or its time
//! limit, checks that its assistance was what it should be ([`TrialWatch`]), appends
//! the trial's summary to the summaries file (`ar3n-session`) and publishes its end (for
//! the recorder).

mod operate;
mod session;
mod summaries;
mod tracker;
mod watch;

pub use operate::Operator;
pub use summaries::Summaries;
pub use tracker::TrialTracker;
pub use watch::{Interruption, TrialWatch};

use ar3n_core::{AssistLaw, Config};
use ar3n_daemon::{CommonArgs, Started, StatusReporter};
use ar3n_msg::iceoryx2::port::notifier::Notifier;
use ar3n_msg::iceoryx2::service::port_factory::PortFactory as _;
use ar3n_msg::{
    Command, Daemon, ErrorHistory, Phase, Pub, ServoFlags, ServoTelemetry, SessionPhase, Sub, Svc,
    Trial, TrialEnd, monotonic_ns, services,
};
use ar3n_rt::{LoopStats, Periodic, RtGranted};
use ar3n_session::{OperatorAction, Run, Session, TrialSummary};
use std::time::Duration;

#[derive(clap::Parser, Debug)]
#[command(
    name = "ar3n-task",
    version,
    about = "Task (game state): runs a session of trials"
)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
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
    /// Start at this run (from 0): a study session going on from where an earlier one
    /// stopped; trial ids stay the runs' own (index + 1).
    #[arg(long)]
    pub start_at: Option<usize>,
    /// Run the sessions an operator starts (the console's start), waiting between them;
    /// `--session` is then not used.
    #[arg(long, conflicts_with = "session")]
    pub operated: bool,
}

/// The trial message of `run`, after the session's trials `earlier`.
fn trial_message(
    session_id: u64,
    subject: u64,
    run: &Run,
    cfg: &Config,
    earlier: &[TrialSummary],
) -> anyhow::Result<Trial> {
    let mut t = Trial::idle(0);
    t.session_id = session_id;
    t.subject = subject;
    let trial_id = run.index as u64 + 1;
    let pts: Vec<[f64; 2]> = run.shape.path.points().iter().map(|p| [p.x, p.y]).collect();
    t.set_path(&run.shape.name, &pts, run.shape.path.length())?;
    t.trial_id = trial_id;
    t.patient_seed = run.seed;
    t.phase = Phase::Running as u32;
    t.time_limit_s = run.time_limit_s;
    t.set_assistance(run.assistance);
    // The mode's law and κ from the core's one mapping and the configuration's `[assist]`.
    (t.law, t.law_params) = AssistLaw::for_assistance(run.assistance, &cfg.assist).to_wire();
    t.kappa = ar3n_session::trial_kappa(run.assistance, &cfg.assist, earlier);
    t.blinded = run.blinded as u32;
    Ok(t)
}

/// The task's ports, clock and loop statistics.
struct Task {
    trial_pub: Pub<Trial>,
    hist_pub: Pub<ErrorHistory>,
    hist_event: Notifier<Svc>,
    tel_sub: Sub<ServoTelemetry>,
    end_pub: Pub<TrialEnd>,
    end_factory: EndFactory,
    end_seq: u64,
    /// A recorder has been connected during this session (so it waits for the last end).
    recorder_seen: bool,
    session_id: u64,
    /// The study subject of the session (0: none).
    subject: u64,
    op: Operator,
    status: StatusReporter,
    stats: LoopStats,
    clock: Periodic,
    seq: u64,
    _node: ar3n_msg::iceoryx2::node::Node<Svc>,
}

type EndFactory =
    ar3n_msg::iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, TrialEnd, ()>;

/// The task's own period: it drains telemetry every millisecond.
const PERIOD: Duration = Duration::from_millis(1);

enum Healthy {
    Yes,
    Stop,
    TimedOut,
}

impl Task {
    fn new(s: &Started, session_id: u64, operated: bool) -> anyhow::Result<Task> {
        let node = ar3n_msg::node(&s.instance, Daemon::Task.name())?;
        let (trial_pub, hist_pub, hist_event, tel_sub, end_pub, op) =
            ar3n_msg::retry(ar3n_msg::OPEN_TIMEOUT, || {
                Ok::<_, ar3n_msg::PortError>((
                    services::TRIAL.publisher(&node)?,
                    services::ERROR_HISTORY.publisher(&node)?,
                    services::ERROR_HISTORY_EVENT.notifier(&node)?,
                    services::TELEMETRY.subscriber(&node)?,
                    services::TRIAL_END.publisher(&node)?,
                    Operator::new(&node, operated)?,
                ))
            })?;
        Ok(Task {
            trial_pub,
            hist_pub,
            hist_event,
            tel_sub,
            end_pub,
            end_factory: services::TRIAL_END.open(&node)?,
            end_seq: 0,
            recorder_seen: false,
            session_id,
            subject: 0,
            op,
            status: StatusReporter::spawn(&s.instance, Daemon::Task, RtGranted::default())?,
            stats: LoopStats::default(),
            clock: Periodic::new(PERIOD),
            seq: 0,
            _node: node,
        })
    }

    fn publish(&mut self, mut t: Trial) {
        self.seq += 1;
        t.seq = self.seq;
        let _ = self.trial_pub.send_copy(t);
    }

    /// The end of a trial whose summary is in the summaries file. A summary too long for
    /// the message (its list of the errors at which assistance switched on grows with the
    /// trial) goes without that list, which the recorded samples hold.
    fn publish_end(&mut self, summary: &TrialSummary) {
        let mut json = serde_json::to_string(summary).expect("a summary serialises");
        if json.len() > ar3n_msg::SUMMARY_LEN {
            let mut v = serde_json::to_value(summary).expect("a summary serialises");
            let n = summary.metrics.assist_on_errors_cm.len();
            v["metrics"]["assist_on_errors_cm"] = serde_json::json!([]);
            v["metrics"]["assist_on_errors_omitted"] = n.into();
            json = v.to_string();
        }
        let mut end = TrialEnd::new(
            ar3n_msg::EndFields {
                session_id: self.session_id,
                trial_id: summary.trial_id,
                ticks: summary.ticks,
                interrupted: summary.interrupted,
                interruption: Interruption::to_wire(summary.interruption.as_ref()),
                name: &summary.trial,
            },
            &json,
        );
        if !end.carries_summary() {
            tracing::warn!(
                "trial {}: its summary ({} bytes) is too long for the trial-end message; \
                 the summaries file has it, the recording has the end without it",
                summary.trial_id,
                json.len()
            );
        }
        self.end_seq += 1;
        end.seq = self.end_seq;
        let _ = self.end_pub.send_copy(end);
    }

    /// Connects recorders that joined since (the ends' history reaches them only through
    /// this or the next send).
    fn refresh_ends(&mut self) {
        ar3n_msg::refresh(&self.end_pub);
        self.recorder_seen |= self.end_factory.dynamic_config().number_of_subscribers() > 0;
    }

    /// At the session's end: a recorder that is restarting gets the last ends before this
    /// publisher (and its history) goes away; up to 5 s, and only if one was connected.
    fn hand_over_ends(&mut self, s: &Started) {
        self.refresh_ends();
        if !self.recorder_seen || self.end_seq == 0 {
            return;
        }
        let deadline = monotonic_ns() + 5_000_000_000;
        while self.end_factory.dynamic_config().number_of_subscribers() == 0
            && monotonic_ns() < deadline
        {
            s.heartbeat.beat();
            std::thread::sleep(Duration::from_millis(10));
        }
        ar3n_msg::refresh(&self.end_pub);
        // The recorder drains every 10 ms.
        std::thread::sleep(Duration::from_millis(50));
    }

    fn publish_idle(&mut self) {
        self.publish(Trial::idle(0));
    }

    /// Waits for 100 ms of telemetry without a fault or a stale device: every trial starts
    /// on a healthy servo answering a live device (at start-up, and after an interrupted
    /// trial, when a daemon may be restarting).
    fn wait_healthy(&mut self, s: &Started, timeout: Duration) -> Healthy {
        let deadline = monotonic_ns() + timeout.as_nanos() as u64;
        let mut healthy_since: Option<u64> = None;
        let mut n = 0u64;
        let mut last_rx = monotonic_ns();
        while healthy_since.is_none_or(|t| monotonic_ns() - t < 100_000_000) {
            if s.signals.stop_requested() {
                return Healthy::Stop;
            }
            if monotonic_ns() > deadline {
                return Healthy::TimedOut;
            }
            self.clock.wait();
            s.heartbeat.beat();
            n += 1;
            if n.is_multiple_of(100) {
                ar3n_msg::refresh(&self.trial_pub);
                self.refresh_ends();
                self.op.keep_up();
            }
            while let Ok(Some(t)) = self.tel_sub.receive() {
                last_rx = monotonic_ns();
                let bad = t
                    .flags()
                    .intersects(ServoFlags::FAULT | ServoFlags::STALE_DEVICE);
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

    /// Runs one trial to its end, or until it is interrupted; returns its summary.
    fn run_trial(
        &mut self,
        s: &Started,
        session: &Session,
        run: &Run,
        summaries: &Summaries,
        earlier: &[TrialSummary],
    ) -> anyhow::Result<TrialSummary> {
        let model = s.cfg.model();
        let trial_id = run.index as u64 + 1;
        self.publish(trial_message(
            self.session_id,
            self.subject,
            run,
            &model,
            earlier,
        )?);
        self.op.set(SessionPhase::Running, 0);
        tracing::info!(
            "trial {trial_id}: `{}` repetition {} on {}, assistance {}",
            run.trial,
            run.repetition + 1,
            run.shape.name,
            run.shown_assistance()
        );
        let mut tracker = TrialTracker::new(&model, run);
        let crashed = || Some(Interruption::TaskStopped);
        summaries.checkpoint(&tracker.summary(session, run, trial_id, crashed()))?;
        let outage_ticks =
            (s.cfg.task.policy_outage_ms * 1e-3 * s.cfg.env.physics_hz as f64) as u64;
        let mut watch = TrialWatch::new(
            trial_id,
            run.assistance == ar3n_msg::Assistance::Policy,
            (s.cfg.task.telemetry_gap_ms * 1e6) as u64,
            outage_ticks,
            monotonic_ns(),
        );
        let mut hist_seq = 0u64;
        let runs_policy = run.assistance == ar3n_msg::Assistance::Policy;
        // The online layer's seed for the session, as the offline runner's.
        let layer_seed = session.runs.first().map_or(0, |r| r.seed);
        while !tracker.done() && watch.interruption.is_none() {
            if s.signals.stop_requested() {
                watch.interruption = Some(Interruption::Stopped);
                break;
            }
            if let Some(c) = self.op.next_command().and_then(|c| c.command()) {
                match c {
                    Command::Pause | Command::Skip | Command::Stop => {
                        let action = match c {
                            Command::Pause => OperatorAction::Paused,
                            Command::Skip => OperatorAction::Skipped,
                            _ => OperatorAction::Stopped,
                        };
                        watch.interruption = Some(Interruption::Operator { action });
                        break;
                    }
                    _ => self.op.ignored(c),
                }
            }
            let wake = self.clock.wait();
            self.stats
                .wake(wake.latency_ns(), wake.woke_ns, PERIOD.as_nanos() as u64);
            self.stats.overruns += wake.skipped;
            s.heartbeat.beat();
            let mut received = false;
            while let Ok(Some(sample)) = self.tel_sub.receive() {
                received = true;
                let t = *sample.payload();
                if !watch.sample(&t) {
                    continue;
                }
                if let Some((errors, reward)) = tracker.on_telemetry(&t) {
                    hist_seq += 1;
                    let _ = self.hist_pub.send_copy(ErrorHistory {
                        seq: hist_seq,
                        t_ns: monotonic_ns(),
                        trial_id,
                        block: hist_seq,
                        errors,
                        policy_trial: runs_policy as u32,
                        reward,
                        layer_seed,
                    });
                    let _ = self.hist_event.notify();
                }
            }
            watch.check_silence(received, monotonic_ns());
            // Late joiners (a restarted servo or device, `ar3n status`) get the trial.
            if self.stats.cycles.is_multiple_of(100) {
                ar3n_msg::refresh(&self.trial_pub);
                self.refresh_ends();
                self.op.keep_up();
            }
            if self.stats.cycles.is_multiple_of(1000) {
                summaries.checkpoint(&tracker.summary(session, run, trial_id, crashed()))?;
            }
            self.stats
                .timing
                .compute
                .record(monotonic_ns() - wake.woke_ns);
            self.status.maybe_publish(wake.woke_ns, &mut self.stats);
        }
        let mut done = trial_message(self.session_id, self.subject, run, &model, earlier)?;
        done.phase = Phase::Done as u32;
        self.publish(done);
        let summary = tracker.summary(session, run, trial_id, watch.interruption);
        if let Some(why) = summary.shown_interruption() {
            tracing::warn!(
                "trial {trial_id} interrupted after {} ticks: {why}",
                watch.ticks
            );
        }
        Ok(summary)
    }

    /// The session is over (or stopped): idle trial, final status.
    fn finish(mut self, s: &Started) {
        self.hand_over_ends(s);
        self.publish_idle();
        let stats = std::mem::take(&mut self.stats);
        self.status.finish(stats);
    }
}

fn log_summary(summary: &TrialSummary) {
    let m = &summary.metrics;
    tracing::info!(
        "trial {} {}: mean error {:.3} cm, mean force {:.3} N, reward/step {:.3}{}",
        summary.trial_id,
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
}

pub use session::run;
