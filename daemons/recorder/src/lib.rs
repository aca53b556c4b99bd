//! The recorder: a run of the system into the study database.
//!
//! Two threads, so that the disk never slows the reading: the receiver drains the trial,
//! telemetry, gain, policy and trial-end topics every 10 ms (an ordinary subscriber: the
//! servo's telemetry buffer holds 256 ms, and a slow recorder only loses its own samples,
//! counted as gaps) and hands events to the writer, which commits them every
//! `recorder.commit_ms` ([`Recording`]). A database that cannot be opened or written is
//! logged and retried; the system goes on (the recorder is never on a realtime path).

mod recording;
#[cfg(test)]
mod tests;

pub use recording::{CommitError, Counters, Event, Recording};

use ar3n_daemon::{CommonArgs, Started, StatusReporter};
use ar3n_msg::{
    Daemon, Phase, PolicyGain, PolicyState, ServoTelemetry, Sub, Trial, TrialEnd, services,
};
use ar3n_rt::{LoopStats, Periodic, RtGranted, monotonic_ns};
use ar3n_session::{Interruption, TrialSummary};
use ar3n_store::{Gain, RunInfo, Summary, TrialInfo};
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

#[derive(clap::Parser, Debug)]
#[command(
    name = "ar3n-recorder",
    version,
    about = "Recorder: every servo cycle, gain, trial summary and policy swap into SQLite"
)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// The database; default: the configuration's `recorder.db`, else
    /// `<run dir>/recording.sqlite`.
    #[arg(long)]
    pub db: Option<PathBuf>,
    /// This run's unique id: a restarted recorder given the same id goes on recording the
    /// same run. Default: made from the instance, the time and the process id.
    #[arg(long)]
    pub run_uid: Option<String>,
    /// The study subject (its row id in the database) whose session this run is.
    #[arg(long)]
    pub subject: Option<i64>,
}

/// The receiver's period: the telemetry buffer holds 256 ms, so 10 ms drains it with a wide
/// margin, at a fifth of the wake-ups of the 2 ms it first had (on two cores every wake-up
/// of a watcher is time the task, not realtime but on the 50 Hz path, may wait for).
const PERIOD: Duration = Duration::from_millis(10);

/// The trial as the topics describe it (the protocol's name for it comes with its end).
fn trial_info(t: &Trial) -> TrialInfo {
    TrialInfo {
        session: t.session_id,
        trial_id: t.trial_id,
        name: String::new(),
        shape: t.name().to_owned(),
        assistance: t.assistance().map(|a| a.label()).unwrap_or_default(),
        patient_seed: t.patient_seed,
        blinded: t.blinded != 0,
    }
}

/// One servo cycle of a trial, if it belongs to one.
pub fn sample_event(t: &ServoTelemetry) -> Option<Event> {
    if t.trial_id == 0 || t.state_seq < t.trial_start_seq {
        return None;
    }
    Some(Event::Sample {
        session: t.session_id,
        trial_id: t.trial_id,
        tick: t.state_seq - t.trial_start_seq,
        missed_states: t.missed_states,
        sample: t.sample(),
    })
}

/// A trial's end. What the recording needs comes as the message's typed fields; its JSON
/// (the metrics, free-form) is stored as it came, and read for the trial as the summary
/// describes it. A summary missing, not UTF-8 or not a summary is recorded as unreadable
/// (`summary_readable = 0`), logged here as what it is and counted by the recording.
pub fn end_event(e: &TrialEnd) -> Event {
    let why = format!("session {} trial {}", e.session_id, e.trial_id);
    let interruption = match Interruption::from_wire(e.interruption_kind, e.interruption_value) {
        Ok(i) => i,
        Err(err) => {
            tracing::error!("{why}: its end names an {err}; recorded as unrecognised");
            Some(Interruption::Unrecognised {
                text: format!(
                    "wire kind {} ({})",
                    e.interruption_kind, e.interruption_value
                ),
            })
        }
    };
    let (json, parsed) = match e.summary_json() {
        Err(n) => {
            tracing::error!("{why}: its summary ({n} bytes) is not UTF-8; recorded unreadable");
            (String::new(), None)
        }
        Ok("") => {
            tracing::error!(
                "{why}: its end came without its summary (too long for the message; the \
                 summaries file has it); recorded unreadable"
            );
            (String::new(), None)
        }
        Ok(json) => match serde_json::from_str::<TrialSummary>(json) {
            Ok(s) => (json.to_owned(), Some(s)),
            Err(err) => {
                tracing::error!(
                    "{why}: its summary is not a trial summary ({err}); stored as it came, \
                     recorded unreadable"
                );
                (json.to_owned(), None)
            }
        },
    };
    Event::End {
        session: e.session_id,
        trial_id: e.trial_id,
        name: e.name.as_str().to_owned(),
        summary: Summary {
            interrupted: e.interrupted != 0,
            interruption,
            readable: parsed.is_some(),
            ticks: e.ticks,
            info: parsed.map(|s| TrialInfo {
                session: e.session_id,
                trial_id: e.trial_id,
                name: s.trial,
                shape: s.shape,
                assistance: s.assistance,
                patient_seed: s.seed,
                blinded: s.blinded,
            }),
            json,
        },
    }
}

struct Ports {
    trial: Sub<Trial>,
    telemetry: Sub<ServoTelemetry>,
    gain: Sub<PolicyGain>,
    policy: Sub<PolicyState>,
    end: Sub<TrialEnd>,
    _node: ar3n_msg::iceoryx2::node::Node<ar3n_msg::Svc>,
}

impl Ports {
    fn open(s: &Started) -> anyhow::Result<Ports> {
        let node = ar3n_msg::node(&s.instance, Daemon::Recorder.name())?;
        let (trial, telemetry, gain, policy, end) =
            ar3n_msg::retry(ar3n_msg::OPEN_TIMEOUT, || {
                Ok::<_, ar3n_msg::PortError>((
                    services::TRIAL.subscriber(&node)?,
                    services::TELEMETRY.subscriber(&node)?,
                    services::GAIN.subscriber(&node)?,
                    services::POLICY_STATE.subscriber(&node)?,
                    services::TRIAL_END.subscriber(&node)?,
                ))
            })?;
        Ok(Ports {
            trial,
            telemetry,
            gain,
            policy,
            end,
            _node: node,
        })
    }

    /// Everything received since the last drain, in an order that keeps each trial's
    /// samples before its end. Returns the number of events sent.
    fn drain(&self, swaps: &mut Option<(u64, u64)>, tx: &mpsc::Sender<Event>) -> usize {
        let mut n = 0;
        let mut send = |e| {
            n += 1;
            let _ = tx.send(e);
        };
        while let Ok(Some(t)) = self.trial.receive() {
            if t.trial_id != 0 && t.phase() != Some(Phase::Idle) {
                if t.subject != 0 {
                    send(Event::Subject {
                        session: t.session_id,
                        subject: t.subject as i64,
                    });
                }
                send(Event::Trial(trial_info(&t)));
            }
        }
        while let Ok(Some(t)) = self.telemetry.receive() {
            if let Some(e) = sample_event(&t) {
                send(e);
            }
        }
        while let Ok(Some(g)) = self.gain.receive() {
            send(Event::Gain(Gain {
                seq: g.seq,
                t_ns: g.t_ns,
                kappa: g.kappa,
                policy_id: g.policy_id,
                scale: g.scale,
            }));
        }
        while let Ok(Some(p)) = self.policy.receive() {
            let key = (p.swaps, p.active_id);
            if p.active_id != 0 && *swaps != Some(key) {
                *swaps = Some(key);
                send(Event::PolicySwap {
                    t_ns: p.t_ns,
                    policy_id: p.active_id,
                });
            }
        }
        while let Ok(Some(e)) = self.end.receive() {
            send(end_event(&e));
        }
        n
    }
}

/// What the writer tells the receiver (which owns the status).
struct Written {
    commit_ns: u64,
    /// The oldest sample's age when its transaction committed.
    age_ns: u64,
    failed: bool,
}

fn writer(
    mut rec: Recording,
    rx: mpsc::Receiver<Event>,
    done: mpsc::Sender<Written>,
    commit: Duration,
) -> Counters {
    let mut next = Instant::now() + commit;
    let mut oldest: Option<u64> = None;
    loop {
        let disconnected = match rx.recv_timeout(next.saturating_duration_since(Instant::now())) {
            Ok(e) => {
                if let Event::Sample { sample, .. } = &e {
                    oldest.get_or_insert(sample.t_ns);
                }
                rec.push(e);
                false
            }
            Err(mpsc::RecvTimeoutError::Timeout) => false,
            Err(mpsc::RecvTimeoutError::Disconnected) => true,
        };
        if disconnected || Instant::now() >= next {
            let t0 = monotonic_ns();
            let failed = rec.commit().is_err();
            let now = monotonic_ns();
            let _ = done.send(Written {
                commit_ns: now - t0,
                age_ns: oldest.take().map_or(0, |t| now.saturating_sub(t)),
                failed,
            });
            next = Instant::now() + commit;
            if disconnected {
                // Stopping: a few more tries for the last batch, then say what is lost.
                for _ in 0..20 {
                    if rec.problem.is_none() {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(100));
                    let _ = rec.commit();
                }
                if let Some(p) = &rec.problem {
                    tracing::error!("stopping with recording not written: {p}");
                }
                return rec.counters;
            }
        }
    }
}

fn run_info(s: &Started, args: &Args) -> anyhow::Result<RunInfo> {
    let unix_ms = ar3n_rt::unix_ms();
    // The run's configuration is part of its record: one that cannot be written out is
    // an error, not an empty record.
    let config_toml = toml::to_string(&s.cfg).map_err(|e| {
        anyhow::anyhow!("cannot write the configuration into the recording's run: {e}")
    })?;
    Ok(RunInfo {
        started_unix_ms: unix_ms,
        software_version: format!("ar3n {}", env!("CARGO_PKG_VERSION")),
        instance: s.instance.name().to_owned(),
        config_toml,
        uid: Some(
            args.run_uid.clone().unwrap_or_else(|| {
                format!("{}-{unix_ms}-{}", s.instance.name(), std::process::id())
            }),
        ),
        subject: args.subject.map(ar3n_store::SubjectKey),
    })
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let s = Started::new(&args.common)?;
    ar3n_daemon::be_nice("recorder");
    let db = match (&args.db, s.cfg.recorder.db.as_str()) {
        (Some(d), _) => d.clone(),
        (None, "") => s.instance.run_dir().join("recording.sqlite"),
        (None, d) => PathBuf::from(d),
    };
    let ports = Ports::open(&s)?;
    let max_pending = (s.cfg.recorder.max_pending_s * s.cfg.env.physics_hz as f64) as usize;
    let commit = Duration::from_secs_f64(s.cfg.recorder.commit_ms * 1e-3);
    let mut rec = Recording::new(db.clone(), run_info(&s, &args)?, max_pending);
    // Open now, so that a bad path is said at start-up (and retried after).
    let _ = rec.commit();
    let (tx, rx) = mpsc::channel();
    let (done_tx, done_rx) = mpsc::channel();
    let writer = std::thread::Builder::new()
        .name("recorder-writer".into())
        .spawn(move || writer(rec, rx, done_tx, commit))?;
    let mut status = StatusReporter::spawn(&s.instance, Daemon::Recorder, RtGranted::default())?;
    let mut stats = LoopStats::default();
    let mut clock = Periodic::new(PERIOD);
    let mut swaps = None;
    ar3n_rt::notify_ready("recorder ready");
    tracing::info!(
        "recorder on instance `{}`, writing {}",
        s.instance.name(),
        db.display()
    );
    while !s.signals.stop_requested() {
        let wake = clock.wait();
        stats.wake(wake.latency_ns(), wake.woke_ns, PERIOD.as_nanos() as u64);
        stats.overruns += wake.skipped;
        s.heartbeat.beat();
        ports.drain(&mut swaps, &tx);
        while let Ok(w) = done_rx.try_recv() {
            stats.timing.compute.record(w.commit_ns);
            stats.timing.latency.record(w.age_ns);
            stats.faults += w.failed as u64;
        }
        status.maybe_publish(wake.woke_ns, &mut stats);
    }
    ar3n_rt::notify_stopping();
    ports.drain(&mut swaps, &tx);
    drop(tx);
    let counters = writer.join().expect("the writer does not panic");
    status.finish(stats);
    tracing::info!(
        "recorder stopped: {} samples and {} trials written, {} ticks counted as gaps, {} failed commits, \
         {} unreadable summaries",
        counters.samples_written,
        counters.trials_finished,
        counters.gap_ticks,
        counters.write_errors,
        counters.unreadable_summaries
    );
    Ok(())
}
