//! A session, trial after trial, with the countdown before each, the break after it and
//! the operator's commands between; and the task's entry point, which runs one session
//! from a file, or (`--operated`) every session an operator starts.

use crate::{Args, Healthy, Interruption, Summaries, Task, log_summary, trial_message};
use anyhow::bail;
use ar3n_daemon::Started;
use ar3n_msg::{Command, OperatorCommand, Phase, SessionPhase, Text, monotonic_ns};
use ar3n_session::{OperatorAction, Session};
use std::time::Duration;

/// How a wait for a phase's end came out.
#[derive(Debug, PartialEq)]
enum Waited {
    /// Its time ran out (or the operator resumed or skipped it).
    Done,
    /// The operator stopped the session, or the process is shutting down.
    Stop,
}

/// How a session ended.
enum Ended {
    Complete,
    /// By the operator's stop; the task goes on waiting (operated) or exits.
    Stopped,
    /// The process is shutting down.
    Shutdown,
}

impl Task {
    /// Waits until `until_ns` in `phase` (a countdown or a break), draining telemetry; the
    /// operator may skip it (it ends now), pause it (it holds, and goes on with the time
    /// it had left when resumed) or stop the session.
    fn wait_phase(&mut self, s: &Started, phase: SessionPhase, dur_ns: u64) -> Waited {
        let mut until = monotonic_ns().saturating_add(dur_ns);
        self.op.set(phase, until);
        let mut held_left: Option<u64> = None;
        loop {
            if s.signals.stop_requested() {
                return Waited::Stop;
            }
            let now = monotonic_ns();
            if held_left.is_none() && now >= until {
                return Waited::Done;
            }
            let next = self.op.next_command();
            match next.and_then(|c| c.command()) {
                Some(Command::Stop) => return Waited::Stop,
                // The next session's start, in the pause after a session's last trial: the
                // pause ends and the start is the next command (the console's next subject
                // would otherwise be dropped as ignored).
                Some(Command::Start) if phase == SessionPhase::Done => {
                    self.op.put_back(next.expect("a command was read"));
                    return Waited::Done;
                }
                Some(Command::Skip) => return Waited::Done,
                // Held after a paused trial: resuming goes on with the next.
                Some(Command::Resume) if phase == SessionPhase::Paused => return Waited::Done,
                Some(Command::Pause) if held_left.is_none() => {
                    held_left = Some(until.saturating_sub(now));
                    self.op.set(SessionPhase::Paused, 0);
                }
                Some(Command::Resume) if held_left.is_some() => {
                    until = now.saturating_add(held_left.take().unwrap_or(0));
                    self.op.set(phase, until);
                }
                Some(c) => self.op.ignored(c),
                None => {}
            }
            self.between_trials(s);
        }
    }

    /// One millisecond with no trial running: late joiners connected, telemetry drained
    /// (the next trial starts fresh).
    fn between_trials(&mut self, s: &Started) {
        self.clock.wait();
        s.heartbeat.beat();
        ar3n_msg::refresh(&self.trial_pub);
        self.refresh_ends();
        self.op.keep_up();
        while let Ok(Some(_)) = self.tel_sub.receive() {}
    }

    /// Runs `session` from run `first`.
    fn run_session(
        &mut self,
        s: &Started,
        session: &Session,
        summaries: &mut Summaries,
        first: usize,
    ) -> anyhow::Result<Ended> {
        let wait = Duration::from_secs_f64(s.cfg.task.startup_timeout_s);
        let countdown_ns = (session.countdown_s * 1e9) as u64;
        self.op.state.trials = session.runs.len() as u32;
        self.op.state.origin = Text::new(&session.origin);
        // The session's trials so far, for a mode whose κ adapts from one to the next.
        let mut earlier = summaries.earlier(&session.origin, first)?;
        for run in session.runs.iter().skip(first) {
            // The next trial shown while the system settles (at least 100 ms) and the
            // countdown runs: a patient at a real device moves the pen to its start.
            let mut ready =
                trial_message(self.session_id, self.subject, run, &s.cfg.model(), &earlier)?;
            ready.phase = Phase::Ready as u32;
            self.publish(ready);
            self.op.state.trial_id = run.index as u64 + 1;
            self.op.state.blinded = run.blinded as u32;
            self.op.state.instructions = Text::new(&run.instructions);
            let started = monotonic_ns();
            match self.wait_healthy(s, wait) {
                Healthy::Yes => {}
                Healthy::Stop => return Ok(Ended::Shutdown),
                Healthy::TimedOut => bail!(
                    "no healthy servo telemetry within {} s: are the device (ar3n-device-sim \
                     or ar3n-device-touch) and ar3n-servo running on instance `{}`?",
                    s.cfg.task.startup_timeout_s,
                    s.instance.name()
                ),
            }
            let left = countdown_ns.saturating_sub(monotonic_ns() - started);
            if left > 0 && self.wait_phase(s, SessionPhase::Countdown, left) == Waited::Stop {
                return Ok(self.stopped(s));
            }
            let summary = self.run_trial(s, session, run, summaries, &earlier)?;
            summaries.append(&summary)?;
            earlier.push(summary.clone());
            self.publish_end(&summary);
            log_summary(&summary);
            self.op.state.ended += 1;
            self.op.state.interrupted += summary.interrupted as u32;
            if let Some(why) = summary.shown_interruption() {
                self.op.say(&format!("trial {}: {why}", summary.trial_id));
            }
            if s.signals.stop_requested() {
                return Ok(Ended::Shutdown);
            }
            let operator = |a| {
                summary
                    .interruption
                    .as_ref()
                    .and_then(Interruption::operator)
                    == Some(a)
            };
            if operator(OperatorAction::Stopped) {
                return Ok(self.stopped(s));
            }
            // Paused: held until the operator resumes (or skips, or stops).
            if operator(OperatorAction::Paused)
                && self.wait_phase(s, SessionPhase::Paused, u64::MAX) == Waited::Stop
            {
                return Ok(self.stopped(s));
            }
            if operator(OperatorAction::Skipped) {
                continue;
            }
            let pause_s = s.cfg.task.pause_after_s(run.break_after_s);
            // After the last trial the pause still comes (a daemon that failed at the end is
            // seen before the session counts as complete), shown as the end.
            let phase = match (run.index + 1 == session.runs.len(), run.break_after_s > 0.0) {
                (true, _) => SessionPhase::Done,
                (false, true) => SessionPhase::Break,
                (false, false) => SessionPhase::Countdown,
            };
            if self.wait_phase(s, phase, (pause_s * 1e9) as u64) == Waited::Stop {
                return Ok(self.stopped(s));
            }
        }
        Ok(Ended::Complete)
    }

    /// The session was stopped (by the operator, or by shutdown between trials).
    fn stopped(&mut self, s: &Started) -> Ended {
        if s.signals.stop_requested() {
            return Ended::Shutdown;
        }
        self.publish_idle();
        self.op.state.phase = SessionPhase::Idle as u32;
        self.op.say("session stopped by the operator");
        Ended::Stopped
    }

    /// Waits for an operator's start; `None` at shutdown.
    fn await_start(&mut self, s: &Started) -> Option<OperatorCommand> {
        // A completed session shows as done until the next starts.
        if self.op.state.phase() != Some(SessionPhase::Done) {
            self.op.set(SessionPhase::Idle, 0);
        }
        while !s.signals.stop_requested() {
            match self.op.next_command() {
                Some(c) if c.command() == Some(Command::Start) => return Some(c),
                Some(c) => self.op.ignored(c.command().unwrap_or(Command::Stop)),
                None => {}
            }
            self.between_trials(s);
        }
        None
    }

    /// The sessions operators start, one after another, until shutdown.
    fn operated(&mut self, s: &Started, summaries: &mut Summaries) -> anyhow::Result<()> {
        let model = s.cfg.model();
        while let Some(start) = self.await_start(s) {
            let file = start.session.as_str().to_owned();
            let mut session = match Session::load(std::path::Path::new(&file), &model) {
                Ok(session) => session,
                Err(e) => {
                    self.op.say(&format!("start refused: {e}"));
                    continue;
                }
            };
            if !start.origin.as_str().is_empty() {
                session.origin = start.origin.as_str().to_owned();
            }
            let first = start.start_at as usize;
            if first >= session.runs.len() {
                self.op.say(&format!(
                    "start refused: run {} of a session of {} runs",
                    first + 1,
                    session.runs.len()
                ));
                continue;
            }
            self.session_id = summaries.session_id(false)?;
            self.subject = start.subject;
            self.op.state = ar3n_msg::TaskState {
                session_id: self.session_id,
                subject: start.subject,
                ..ar3n_msg::TaskState::idle(true)
            };
            self.op.say(&format!(
                "{} from trial {} started",
                session.origin,
                first + 1
            ));
            match self.run_session(s, &session, summaries, first)? {
                Ended::Shutdown => return Ok(()),
                Ended::Stopped => continue,
                Ended::Complete => {
                    self.hand_over_ends(s);
                    self.publish_idle();
                    self.op.set(SessionPhase::Done, 0);
                    self.op
                        .say(&format!("session complete: {} trials", session.runs.len()));
                }
            }
        }
        Ok(())
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let s = Started::new(&args.common)?;
    let model = s.cfg.model();
    let session = match (&args.session, args.operated) {
        (_, true) => None,
        (Some(f), _) => Some(Session::load(f, &model)?),
        (None, false) => Some(Session::default_session(&model)),
    };
    let file = args
        .summaries
        .clone()
        .unwrap_or_else(|| s.instance.run_dir().join("summaries.jsonl"));
    let runs = session.as_ref().map_or(usize::MAX, |s| s.runs.len());
    let (mut summaries, recovered) = Summaries::open(&file, args.resume, runs)?;
    let first = recovered.first.max(args.start_at.unwrap_or(0));
    let session_id = summaries.session_id(args.resume)?;
    let mut task = Task::new(&s, session_id, args.operated)?;
    task.publish_idle();
    if let Some(last) = &recovered.last_ended {
        task.publish_end(last);
    }
    ar3n_rt::notify_ready("task ready");
    let Some(session) = session else {
        tracing::info!(
            "task: waiting for an operator's sessions on instance `{}`",
            s.instance.name()
        );
        task.operated(&s, &mut summaries)?;
        task.finish(&s);
        return Ok(());
    };
    tracing::info!(
        "task: session {} with {} trials on instance `{}`{}",
        session.origin,
        session.runs.len(),
        s.instance.name(),
        if args.resume {
            format!(", resuming at trial {}", first + 1)
        } else {
            String::new()
        }
    );
    task.op.state.session_id = session_id;
    let ended = task.run_session(&s, &session, &mut summaries, first)?;
    task.op.set(SessionPhase::Done, 0);
    task.finish(&s);
    if let Ended::Complete = ended {
        tracing::info!("session complete: {} trials", session.runs.len());
    }
    Ok(())
}
