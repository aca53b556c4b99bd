//! The policy of a session the console started, when it is not simply the one active: a
//! `personalised` subject's break (the patient fitted and the policy tuned and gated on a
//! thread of its own while the session goes on, `ar3n_study::personal::LiveBreak`), or a
//! policy activated for the session alone (a personalised course's refit, a personalised
//! subject resumed after the break). One keeper thread follows the task's state for it: it
//! polls the break, notices the break ended before a decision was in (the operator ended it
//! early, or it ran out), and when the session ends it records what is left and activates
//! the generalist again, so that the next subject starts where every subject starts.
//!
//! Blinding: the console shows every break as "break · preparing the next phase"
//! (console.js), whatever the arm and whatever the preparation is doing; only the record in
//! the database says more.

use ar3n_msg::{SessionPhase, TaskState};
use ar3n_store::{Store, StudyKey};
use ar3n_study::personal::{BreakEvent, LiveBreak};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use crate::bridge::Shared;

/// What the console shows in the break that prepares the next phase.
pub const PREPARING: &str = "preparing the next phase";

/// The file in the run directory naming the policy to activate again after a console
/// session that activated another (kept until it is done: a web daemon restarted part way
/// activates it at start).
pub const RESTORE_FILE: &str = "console-restore-policy";

/// A session's policy beside the generalist, handed to the keeper before the session starts.
pub struct SessionPolicy {
    /// The task's subject id of the session (its row in the study database).
    pub subject: u64,
    /// The subject's code and study, for the study's log.
    pub code: String,
    pub study: StudyKey,
    pub db: PathBuf,
    /// The trial (1-based id) after which the break prepares the next phase: set for every
    /// subject of a study with a `personalised` arm, whatever their arm.
    pub prepares_after: Option<u64>,
    /// The personalised subject's break, to prepare while the session runs.
    pub brk: Option<LiveBreak>,
    /// The policy to activate again when the session ends (the generalist), if the session
    /// may run another.
    pub restore: Option<PathBuf>,
    /// Files written for this session alone, removed when it ends (the decision and the
    /// file are in the database).
    pub installed: Vec<PathBuf>,
}

/// What the keeper saw happen to its session.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Seen {
    /// The task moved past the preparing break before it ended by itself (`early`: at least
    /// half a second before its time: the operator ended it).
    BreakOver { early: bool },
    /// The session ended (done, stopped, another subject's session, or never began).
    Over,
}

/// The task's state, as the keeper reads it: which session it is in, and where.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskView {
    pub subject: u64,
    pub phase: Option<SessionPhase>,
    pub trial_id: u64,
    pub until_ns: u64,
}

impl TaskView {
    pub fn of(t: &TaskState) -> TaskView {
        TaskView {
            subject: t.subject,
            phase: t.phase(),
            trial_id: t.trial_id,
            until_ns: t.until_ns,
        }
    }
}

/// How long a session handed to the keeper may take to appear in the task's state.
const BEGIN_TIMEOUT: Duration = Duration::from_secs(60);

/// The session's course, from the task's state alone (no ports, no clock of its own).
#[derive(Debug)]
pub struct Tracker {
    subject: u64,
    prepares_after: Option<u64>,
    handed: Instant,
    began: bool,
    /// The preparing break's end, as last seen (a pause holds it).
    break_until: Option<u64>,
    past_break: bool,
}

impl Tracker {
    pub fn new(subject: u64, prepares_after: Option<u64>, handed: Instant) -> Tracker {
        Tracker {
            subject,
            prepares_after,
            handed,
            began: false,
            break_until: None,
            past_break: false,
        }
    }

    /// One look at the task (none: no task seen) at `now` (monotonic ns, the task's clock).
    pub fn observe(&mut self, task: Option<TaskView>, now_ns: u64, at: Instant) -> Option<Seen> {
        let ended = |t: &TaskView| {
            matches!(
                t.phase,
                None | Some(SessionPhase::Idle | SessionPhase::Done)
            )
        };
        let Some(t) = task else {
            return (!self.began && at.duration_since(self.handed) > BEGIN_TIMEOUT)
                .then_some(Seen::Over);
        };
        if !self.began {
            if t.subject == self.subject && !ended(&t) {
                self.began = true;
            } else {
                return (at.duration_since(self.handed) > BEGIN_TIMEOUT).then_some(Seen::Over);
            }
        }
        if t.subject != self.subject || ended(&t) {
            return Some(Seen::Over);
        }
        let k = self.prepares_after?;
        if t.trial_id == k && t.phase == Some(SessionPhase::Break) && t.until_ns > 0 {
            self.break_until = Some(t.until_ns);
        }
        if !self.past_break && t.trial_id > k {
            self.past_break = true;
            let early = self
                .break_until
                .is_some_and(|u| now_ns.saturating_add(500_000_000) < u);
            return Some(Seen::BreakOver { early });
        }
        None
    }
}

/// The keeper's thread: takes sessions from `plans`, one at a time (a new one ends the
/// last), until the daemon stops.
pub fn keep(
    shared: Arc<Shared>,
    instance: ar3n_msg::Instance,
    plans: Receiver<SessionPolicy>,
    signals: ar3n_rt::Signals,
) {
    restore_left_over(&instance, &signals);
    let mut current: Option<Kept> = None;
    let mut last_poll = Instant::now();
    while !signals.stop_requested() {
        while let Ok(p) = plans.try_recv() {
            if let Some(k) = current.take() {
                k.end(&instance, &signals);
            }
            current = Some(Kept::new(p, &instance));
        }
        if let Some(k) = current.as_mut() {
            let task = shared.live().task.as_ref().map(TaskView::of);
            match k
                .tracker
                .observe(task, ar3n_rt::monotonic_ns(), Instant::now())
            {
                Some(Seen::BreakOver { early }) => k.break_over(early),
                Some(Seen::Over) => {
                    if let Some(k) = current.take() {
                        k.end(&instance, &signals);
                    }
                }
                None => {}
            }
        }
        if let Some(k) = current.as_mut()
            && last_poll.elapsed() >= Duration::from_secs(1)
        {
            last_poll = Instant::now();
            k.poll();
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    if let Some(k) = current.take() {
        k.end(&instance, &signals);
    }
}

/// A session the keeper follows.
struct Kept {
    p: SessionPolicy,
    tracker: Tracker,
    store: Option<Store>,
}

impl Kept {
    fn new(p: SessionPolicy, instance: &ar3n_msg::Instance) -> Kept {
        if let Some(g) = &p.restore {
            let file = instance.run_dir().join(RESTORE_FILE);
            let tmp = file.with_extension("tmp");
            if let Err(e) = std::fs::write(&tmp, g.display().to_string())
                .and_then(|()| std::fs::rename(&tmp, &file))
            {
                tracing::warn!(
                    "cannot note the policy to activate after the session in {}: {e}; a web \
                     daemon restarted before the session ends would leave the session's policy \
                     active",
                    file.display()
                );
            }
        }
        let store = match Store::open(&p.db) {
            Ok(s) => Some(s),
            Err(e) => {
                tracing::error!(
                    "the console's session of {}: cannot open the study database {}: {e}; the \
                     break cannot be prepared and the generalist stays",
                    p.code,
                    p.db.display()
                );
                None
            }
        };
        Kept {
            tracker: Tracker::new(p.subject, p.prepares_after, Instant::now()),
            p,
            store,
        }
    }

    fn log(&self, what: &str) {
        if let Some(store) = &self.store
            && let Err(e) = store.log_event(self.p.study, ar3n_rt::unix_ms(), what)
        {
            tracing::warn!("cannot record `{what}` in the study's log: {e}");
        }
    }

    fn poll(&mut self) {
        let (Some(b), Some(store)) = (self.p.brk.as_mut(), self.store.as_mut()) else {
            return;
        };
        match b.poll(store) {
            // The same words in every arm's break: nothing here tells the arm.
            Ok(Some(BreakEvent::Began)) => tracing::info!("the break: {PREPARING}"),
            Ok(Some(BreakEvent::Ready { seconds } | BreakEvent::TooLate { seconds })) => {
                tracing::debug!("the break's preparation ended after {seconds:.1} s");
            }
            Ok(None) => {}
            Err(e) => {
                tracing::error!("the break's preparation: {e}; the generalist stays");
                self.p.brk = None;
            }
        }
    }

    fn break_over(&mut self, early: bool) {
        if early {
            let k = self.p.prepares_after.unwrap_or(0);
            self.log(&format!(
                "{}: the break after trial {k} ended early by the operator (console)",
                self.p.code
            ));
        }
        let (Some(b), Some(store)) = (self.p.brk.as_mut(), self.store.as_mut()) else {
            return;
        };
        let reason = if early {
            "the operator ended the break early, before the preparation was done"
        } else {
            "the next trial began before the preparation was done"
        };
        if let Err(e) = b.break_over(store, reason) {
            tracing::error!("cannot record the break's end: {e}");
        }
    }

    fn end(mut self, instance: &ar3n_msg::Instance, signals: &ar3n_rt::Signals) {
        if let (Some(b), Some(store)) = (self.p.brk.take(), self.store.as_mut())
            && let Err(e) = b.finish(store)
        {
            tracing::error!("cannot record the break at the session's end: {e}");
        }
        for f in &self.p.installed {
            let _ = std::fs::remove_file(f);
        }
        if self.p.restore.is_some() {
            restore_left_over(instance, signals);
        }
    }
}

/// Activates the policy [`RESTORE_FILE`] names, if it is not active (a session's own
/// policy activated and the session over, or a web daemon that stopped part way).
fn restore_left_over(instance: &ar3n_msg::Instance, signals: &ar3n_rt::Signals) {
    let file = instance.run_dir().join(RESTORE_FILE);
    let Ok(text) = std::fs::read_to_string(&file) else {
        return;
    };
    let generalist = PathBuf::from(text.trim());
    let active = std::fs::read_to_string(instance.run_dir().join(ar3n_msg::ACTIVE_POLICY_FILE))
        .map(|t| PathBuf::from(t.trim()))
        .ok();
    let same = active
        .as_deref()
        .and_then(|a| std::fs::canonicalize(a).ok())
        == std::fs::canonicalize(&generalist).ok();
    if !same {
        // The policy daemon may be starting with the system: asked again for up to 30 s.
        let until = Instant::now() + Duration::from_secs(30);
        loop {
            match ar3n_daemon::request_activation(&generalist, instance, Duration::from_secs(10)) {
                Ok(_) => {
                    tracing::info!(
                        "console: the generalist {} active again",
                        generalist.display()
                    );
                    break;
                }
                Err(e) if Instant::now() >= until || signals.stop_requested() => {
                    tracing::error!(
                        "cannot activate the generalist {} again after the console's session: \
                         {e:#}; activate it from the console's policy list or with `ar3n policy \
                         activate`",
                        generalist.display()
                    );
                    return;
                }
                Err(_) => std::thread::sleep(Duration::from_millis(500)),
            }
        }
    }
    let _ = std::fs::remove_file(&file);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(subject: u64, phase: SessionPhase, trial_id: u64, until_ns: u64) -> Option<TaskView> {
        Some(TaskView {
            subject,
            phase: Some(phase),
            trial_id,
            until_ns,
        })
    }

    #[test]
    fn the_break_is_over_when_the_next_trial_comes_early_only_before_its_time() {
        let t0 = Instant::now();
        let s = Duration::from_secs(1);
        let mut tr = Tracker::new(7, Some(2), t0);
        // The last session still shown: not this one yet.
        assert_eq!(tr.observe(at(3, SessionPhase::Done, 4, 0), 0, t0), None);
        assert_eq!(
            tr.observe(at(7, SessionPhase::Running, 1, 0), 0, t0 + s),
            None
        );
        assert_eq!(
            tr.observe(at(7, SessionPhase::Running, 2, 0), 0, t0 + s),
            None
        );
        // The break after trial 2, until 10 s; paused (no end shown) and resumed.
        assert_eq!(
            tr.observe(at(7, SessionPhase::Break, 2, 10_000_000_000), 1, t0),
            None
        );
        assert_eq!(tr.observe(at(7, SessionPhase::Paused, 2, 0), 2, t0), None);
        // Skipped at 4 s: the next trial's countdown, six seconds early.
        assert_eq!(
            tr.observe(at(7, SessionPhase::Countdown, 3, 9), 4_000_000_000, t0),
            Some(Seen::BreakOver { early: true })
        );
        assert_eq!(tr.observe(at(7, SessionPhase::Running, 3, 0), 5, t0), None);
        assert_eq!(
            tr.observe(at(7, SessionPhase::Done, 4, 0), 6, t0),
            Some(Seen::Over)
        );
        // A break that ran its time is not early.
        let mut tr = Tracker::new(7, Some(2), t0);
        tr.observe(at(7, SessionPhase::Break, 2, 10_000_000_000), 0, t0);
        assert_eq!(
            tr.observe(at(7, SessionPhase::Countdown, 3, 0), 9_900_000_000, t0),
            Some(Seen::BreakOver { early: false })
        );
    }

    #[test]
    fn a_session_that_never_begins_or_is_another_subject_s_is_over() {
        let t0 = Instant::now();
        let mut tr = Tracker::new(7, None, t0);
        assert_eq!(tr.observe(None, 0, t0 + Duration::from_secs(5)), None);
        assert_eq!(
            tr.observe(at(3, SessionPhase::Idle, 0, 0), 0, t0 + BEGIN_TIMEOUT * 2),
            Some(Seen::Over)
        );
        let mut tr = Tracker::new(7, None, t0);
        assert_eq!(
            tr.observe(at(7, SessionPhase::Countdown, 1, 5), 0, t0),
            None
        );
        assert_eq!(
            tr.observe(at(8, SessionPhase::Countdown, 1, 5), 0, t0),
            Some(Seen::Over)
        );
        // Stopped by the operator: the task idles.
        let mut tr = Tracker::new(7, Some(1), t0);
        tr.observe(at(7, SessionPhase::Running, 1, 0), 0, t0);
        assert_eq!(
            tr.observe(at(7, SessionPhase::Idle, 1, 0), 0, t0),
            Some(Seen::Over)
        );
    }
}
