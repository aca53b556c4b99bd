//! The soak loop's steps besides the faults: supervision and the sessions it completes,
//! policy swaps, resource samples and the windows' rows.

use super::error::{SoakError, io};
use super::invariants::{
    CheckedSession, FaultViolation, OtherViolation, PolicyViolation, RecordedSession, Series,
    Violation, check_session, unmarked,
};
use super::monitor::WindowAcc;
use super::report::{self, SessionRecord, SwapRecord, WindowRow, resources};
use super::schedule::SwapTo;
use super::{Soak, restarts};
use ar3n_msg::Daemon;
use ar3n_system::Poll;
use ar3n_system::measure::Quantiles;
use std::path::PathBuf;
use std::time::{Duration, Instant};

impl Soak {
    /// One supervision step; a completed session is checked, kept, and the next started.
    /// False when the soak cannot go on.
    pub(super) fn supervise(&mut self) -> Result<bool, SoakError> {
        match self.sup.poll() {
            Poll::Ok => Ok(true),
            Poll::SessionComplete => {
                self.session_complete()?;
                if let Err(e) = self.sup.restart_fresh(Daemon::Task) {
                    self.violations.push(OtherViolation::NextSession(e));
                    return Ok(false);
                }
                Ok(true)
            }
            Poll::Failed(f) => {
                self.violations.push(FaultViolation::SupervisionGaveUp(f));
                Ok(false)
            }
        }
    }

    /// The id the task gave the session now in the summaries file (beside it).
    fn session_id(&self) -> u64 {
        let mut name = self.prepared.summaries.as_os_str().to_owned();
        name.push(".session");
        std::fs::read_to_string(PathBuf::from(name))
            .ok()
            .and_then(|t| t.trim().parse().ok())
            .unwrap_or(0)
    }

    pub(super) fn session_file(&self) -> PathBuf {
        self.args
            .out
            .join("sessions")
            .join(format!("session-{:03}.jsonl", self.session_no))
    }

    /// Checks the summaries of the session now in the summaries file (`expected` trials
    /// when it completed): its record, or `None` when they are not whole (a violation).
    pub(super) fn check_summaries(&mut self, expected: Option<usize>) -> Option<SessionRecord> {
        match check_session(&self.prepared.summaries, expected) {
            Ok(CheckedSession { rows, interrupted }) => {
                let bad = unmarked(&rows, &self.hits, self.session_no);
                self.violations.extend(bad.into_iter().map(Violation::from));
                self.recorded.push(RecordedSession {
                    session_id: self.session_id(),
                    trials: rows.iter().map(|r| (r.trial_id, r.ticks)).collect(),
                });
                Some(SessionRecord {
                    index: self.session_no,
                    file: self.session_file().display().to_string(),
                    trials: rows.len(),
                    interrupted,
                    complete: expected.is_some(),
                })
            }
            Err(e) => {
                self.violations.push(e);
                None
            }
        }
    }

    pub(super) fn session_complete(&mut self) -> Result<(), SoakError> {
        let runs = self.prepared.session.runs.len();
        let rec = self
            .check_summaries(Some(runs))
            .unwrap_or_else(|| SessionRecord {
                index: self.session_no,
                file: self.session_file().display().to_string(),
                trials: 0,
                interrupted: 0,
                complete: false,
            });
        tracing::info!(
            "session {} complete: {} trials, {} interrupted",
            self.session_no,
            rec.trials,
            rec.interrupted
        );
        self.sessions.push(rec);
        let (summaries, file) = (&self.prepared.summaries, self.session_file());
        std::fs::rename(summaries, &file)
            .or_else(|_| std::fs::copy(summaries, &file).map(|_| ()))
            .map_err(io("cannot keep the session's summaries as", &file))?;
        std::fs::write(summaries, "").map_err(io("cannot empty", summaries))?;
        self.session_no += 1;
        Ok(())
    }

    /// A policy swap when the schedule says so.
    pub(super) fn maybe_swap(&mut self, now: Instant) {
        let ready = self.sup.is_ready(Daemon::Policy);
        let Some(to) = self.schedule.swap_due(self.since(now), ready) else {
            return;
        };
        let file = match to {
            SwapTo::A => &self.files.a,
            SwapTo::B => &self.files.b,
        };
        let t = Instant::now();
        let r = ar3n_daemon::request_activation(file, &self.instance, Duration::from_secs(10));
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let (ok, message) = match r {
            Ok((_, m)) => (true, m),
            Err(e) => (false, format!("{e:#}")),
        };
        if !ok {
            self.violations.push(PolicyViolation::SwapFailed {
                file: file.clone(),
                message: message.clone(),
            });
        }
        self.swaps.push(SwapRecord {
            at_s: self.secs(now),
            file: file.display().to_string(),
            ok,
            ms,
            message,
        });
    }

    /// Resources every 5 s, in steady state only (no fault, everything up).
    pub(super) fn maybe_sample(&mut self, now: Instant) {
        if !self.schedule.sample_due(self.since(now)) {
            return;
        }
        if self.active.is_some() || !self.sup.all_ready(&Daemon::ALL) {
            return;
        }
        for (daemon, pid) in self.sup.pids() {
            let Some(r) = resources(pid) else {
                continue;
            };
            match self
                .series
                .iter_mut()
                .find(|s| s.daemon == daemon && s.pid == pid)
            {
                Some(s) => s.samples.push(r),
                None => self.series.push(Series {
                    daemon,
                    pid,
                    samples: vec![r],
                }),
            }
        }
        self.shm_samples
            .push(self.instance.shm_files().len() as u64);
    }

    pub(super) fn maybe_close_window(&mut self, now: Instant) {
        let Some(start) = self.schedule.window_due(self.since(now)) else {
            return;
        };
        let (acc, overruns) = {
            let mut m = self.mon.lock().expect("monitor lock");
            (std::mem::replace(&mut m.win, WindowAcc::new()), m.overruns)
        };
        let totals = restarts(&self.sup);
        let restarts = totals
            .iter()
            .map(|(d, r)| {
                let before = self.window.restarts_before.get(d).copied().unwrap_or(0);
                (d.clone(), r - before)
            })
            .collect();
        let row = WindowRow {
            index: self.windows.len(),
            start_s: start.as_secs_f64(),
            end_s: self.secs(now),
            servo_cycles: acc.cycles,
            servo_overruns: overruns - self.window.overruns_before,
            missed_device_states: acc.missed_states,
            wake_latency_us: Quantiles::from_histogram(&acc.wake, 1e3),
            state_to_command_us: Quantiles::from_histogram(&acc.s2c, 1e3),
            stale_gain_cycles: acc.stale_gain_cycles,
            max_force_n: acc.max_force,
            restarts,
            faults: std::mem::take(&mut self.window.faults),
            sessions_completed: self.sessions.len(),
            shm_files: self.instance.shm_files().len(),
            iceoryx_files: self.instance.iceoryx_files(),
            daemons: self
                .sup
                .pids()
                .into_iter()
                .filter_map(|(d, pid)| Some((d.name().to_string(), resources(pid)?)))
                .collect(),
        };
        eprintln!("{}", report::window_line(&row));
        self.windows.push(row);
        self.window.restarts_before = totals;
        self.window.overruns_before = overruns;
    }
}
