//! The policy of a session the console started, when it is not simply the one active: a
//! `personalised` subject's break (the patient fitted and the policy tuned and gated on a
//! thread of its own while the session goes on, `ar3n_study::personal::LiveBreak`), or a
//! policy activated for the session alone (a personalised course's refit, a personalised
//! subject resumed after the break). One keeper thread follows the task's state for it: it
//! polls the break, notices the break ended before a decision was in (the operator ended it
//! early, or it ran out), and when the session ends it records what is left and activates
//! the generalist again, so that the next subject starts where every subject starts.
//!
//! The session is written to `<run dir>/console-session.json` while it is followed, so that
//! a web daemon killed or restarted part way takes it up again at start: a break not yet
//! decided is prepared again (or, the session past it, recorded as the generalist staying),
//! and the generalist is activated again only once the session is over.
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

/// The file in the run directory holding the session the keeper follows ([`Persisted`]).
pub const SESSION_FILE: &str = "console-session.json";

/// What a restarted keeper needs to take its session up again.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Persisted {
    pub subject: u64,
    pub code: String,
    pub study: String,
    pub db: PathBuf,
    pub prepares_after: Option<u64>,
    /// The personalised subject's break: the run it comes before, and its length, s.
    pub brk: Option<(usize, f64)>,
    pub restore: Option<PathBuf>,
    pub installed: Vec<PathBuf>,
}

impl Persisted {
    /// The session a keeper was following when its daemon stopped, if any.
    pub fn read(instance: &ar3n_msg::Instance) -> Option<Persisted> {
        let file = instance.run_dir().join(SESSION_FILE);
        let text = std::fs::read_to_string(&file).ok()?;
        match serde_json::from_str(&text) {
            Ok(p) => Some(p),
            Err(e) => {
                tracing::error!(
                    "{} cannot be read ({e}); the console's last session is not taken up again",
                    file.display()
                );
                None
            }
        }
    }

    fn write(&self, instance: &ar3n_msg::Instance) {
        let file = instance.run_dir().join(SESSION_FILE);
        let tmp = file.with_extension("tmp");
        let text = serde_json::to_string(self).expect("a session serialises");
        if let Err(e) = std::fs::write(&tmp, text).and_then(|()| std::fs::rename(&tmp, &file)) {
            tracing::warn!(
                "cannot note the console's session in {}: {e}; a web daemon restarted before \
                 it ends would not take it up again",
                file.display()
            );
        }
    }
}

/// A session's policy beside the generalist, handed to the keeper before the session starts.
pub struct SessionPolicy {
    /// The task's subject id of the session (its row in the study database).
    pub subject: u64,
    /// The subject's code and study, for the study's log.
    pub code: String,
    pub study: StudyKey,
    pub study_name: String,
    pub db: PathBuf,
    /// The trial (1-based id) after which the break prepares the next phase: set for every
    /// subject of a study with a `personalised` arm, whatever their arm.
    pub prepares_after: Option<u64>,
    /// The personalised subject's break, to prepare while the session runs, with the run
    /// it comes before and its length (s).
    pub brk: Option<LiveBreak>,
    pub brk_at: Option<(usize, f64)>,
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

    /// A session taken up again part way, the task seen at `trial_id`.
    pub fn adopted(subject: u64, prepares_after: Option<u64>, trial_id: u64) -> Tracker {
        Tracker {
            began: true,
            past_break: prepares_after.is_some_and(|k| trial_id > k),
            ..Tracker::new(subject, prepares_after, Instant::now())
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

/// How a session's break is made again after a restart, from what was persisted and what
/// is left of the break (s): the break (none when decided already) and the study's key
/// (the console's `break_again`).
pub type BreakAgain = Box<
    dyn Fn(&Persisted, Option<f64>) -> anyhow::Result<(Option<LiveBreak>, Option<StudyKey>)> + Send,
>;

/// The file noting a generalist the keeper could not activate again after a session
/// ([`Pending`]).
pub const RESTORE_PENDING_FILE: &str = "console-restore-pending.json";

/// A generalist not active again after a console session: the policy daemon refused it for
/// the whole of [`RESTORE_PATIENCE`]. The daemon may still run the session's own file (a
/// personalised or course policy), so the console starts nothing until the keeper, retrying,
/// gets it active again (or the operator activates it); the session's files stay till then.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Pending {
    pub generalist: PathBuf,
    pub installed: Vec<PathBuf>,
    pub error: String,
}

impl Pending {
    pub fn read(instance: &ar3n_msg::Instance) -> Option<Pending> {
        let text = std::fs::read_to_string(instance.run_dir().join(RESTORE_PENDING_FILE)).ok()?;
        serde_json::from_str(&text).ok()
    }

    fn write(&self, instance: &ar3n_msg::Instance) {
        let file = instance.run_dir().join(RESTORE_PENDING_FILE);
        let text = serde_json::to_string(self).expect("a pending restore serialises");
        if let Err(e) = std::fs::write(&file, text) {
            tracing::error!("cannot note the pending restore in {}: {e}", file.display());
        }
    }

    /// Once: the generalist active again, the session's files removed and the note with them.
    fn retry(&self, instance: &ar3n_msg::Instance, signals: &ar3n_rt::Signals) -> bool {
        if restore(instance, signals, &self.generalist, Duration::ZERO).is_err() {
            return false;
        }
        for f in &self.installed {
            let _ = std::fs::remove_file(f);
        }
        let _ = std::fs::remove_file(instance.run_dir().join(RESTORE_PENDING_FILE));
        true
    }

    /// What the console answers a start with while this is pending.
    pub fn refusal(&self) -> String {
        format!(
            "the generalist {} is not active again after the last console session ({}); the \
             console retries every 5 s: activate it from the policy list or with `ar3n policy \
             activate`, then start",
            self.generalist.display(),
            self.error
        )
    }
}

/// How long a generalist is asked for at a session's end before it is pending.
const RESTORE_PATIENCE: Duration = Duration::from_secs(30);

/// The keeper's thread: takes sessions from `plans`, one at a time (a new one ends the
/// last), until the daemon stops.
pub fn keep(
    shared: Arc<Shared>,
    instance: ar3n_msg::Instance,
    plans: Receiver<SessionPolicy>,
    signals: ar3n_rt::Signals,
    again: BreakAgain,
) {
    let mut current: Option<Kept> = None;
    // A session followed before a restart: taken up once the task's state is seen (the
    // bridge's first drain), or after 5 s without a task.
    let mut left: Option<(Persisted, Instant)> =
        Persisted::read(&instance).map(|p| (p, Instant::now()));
    let mut last_poll = Instant::now();
    let mut last_retry = Instant::now();
    while !signals.stop_requested() {
        if current.is_none() && last_retry.elapsed() >= Duration::from_secs(5) {
            last_retry = Instant::now();
            if let Some(p) = Pending::read(&instance)
                && p.retry(&instance, &signals)
            {
                tracing::info!("console: the pending generalist is active again");
            }
        }
        if let Some((p, since)) = left.take() {
            let task = shared.live().task.as_ref().map(TaskView::of);
            if task.is_none() && since.elapsed() < Duration::from_secs(5) {
                left = Some((p, since));
            } else {
                current = Kept::adopt(p, task, &instance, &signals, &again);
            }
        }
        while let Ok(p) = plans.try_recv() {
            // The new session's policy is already the one it runs (its start activated
            // it): the old one ends without activating the generalist over it.
            if let Some(k) = current.take() {
                k.end(&instance, &signals, false);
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
                        k.end(&instance, &signals, true);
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
    // Stopping is not the session's end: the session file stays for the next start (the
    // break's preparation, on a thread of this process, goes with it).
}

/// A session the keeper follows.
struct Kept {
    p: SessionPolicy,
    tracker: Tracker,
    store: Option<Store>,
}

impl Kept {
    fn new(p: SessionPolicy, instance: &ar3n_msg::Instance) -> Kept {
        Persisted {
            subject: p.subject,
            code: p.code.clone(),
            study: p.study_name.clone(),
            db: p.db.clone(),
            prepares_after: p.prepares_after,
            brk: p.brk_at,
            restore: p.restore.clone(),
            installed: p.installed.clone(),
        }
        .write(instance);
        let store = match Store::open(&p.db) {
            Ok(s) => Some(s),
            Err(e) => {
                tracing::error!(
                    "the console's session of {}: cannot open the study database {}: {e}; \
                     tried again every second: until it opens, the break cannot be prepared \
                     (the generalist stays) and nothing of it is recorded",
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

    /// The session `p` a stopped keeper was following, taken up again: followed on if the
    /// task is still in it (its break prepared again if not yet decided), else ended.
    fn adopt(
        p: Persisted,
        task: Option<TaskView>,
        instance: &ar3n_msg::Instance,
        signals: &ar3n_rt::Signals,
        again: &BreakAgain,
    ) -> Option<Kept> {
        let running = task.filter(|t| {
            t.subject == p.subject
                && !matches!(
                    t.phase,
                    None | Some(SessionPhase::Idle | SessionPhase::Done)
                )
        });
        tracing::info!(
            "taking up the console's session of {} again ({})",
            p.code,
            if running.is_some() {
                "still running"
            } else {
                "over"
            }
        );
        let left_s = running
            .filter(|t| {
                t.phase == Some(SessionPhase::Break) && Some(t.trial_id) == p.prepares_after
            })
            .map(|t| t.until_ns.saturating_sub(ar3n_rt::monotonic_ns()) as f64 / 1e9);
        let (brk, study) = match again(&p, left_s) {
            Ok(b) => b,
            Err(e) => {
                tracing::error!(
                    "the console's session of {}: {e:#}; its break is not taken up",
                    p.code
                );
                (None, None)
            }
        };
        let mut k = Kept {
            tracker: Tracker::adopted(
                p.subject,
                p.prepares_after,
                running.map_or(0, |t| t.trial_id),
            ),
            store: Store::open(&p.db).ok(),
            p: SessionPolicy {
                subject: p.subject,
                code: p.code.clone(),
                study: study.unwrap_or(StudyKey(0)),
                study_name: p.study.clone(),
                db: p.db.clone(),
                prepares_after: p.prepares_after,
                brk,
                brk_at: p.brk,
                restore: p.restore.clone(),
                installed: p.installed.clone(),
            },
        };
        let past = k.tracker.past_break;
        if running.is_none() || past {
            let why = match running {
                None => "the session ended while the console's web daemon was down",
                Some(_) => "the break ended while the console's web daemon was down",
            };
            if let (Some(b), Some(store)) = (k.p.brk.as_mut(), k.store.as_mut())
                && let Err(e) = b.break_over(store, why)
            {
                tracing::error!("cannot record the break's end: {e}");
            }
        }
        if running.is_none() {
            k.end(instance, signals, true);
            return None;
        }
        Some(k)
    }

    fn log(&self, what: &str) {
        if let Some(store) = &self.store
            && let Err(e) = store.log_event(self.p.study, ar3n_rt::unix_ms(), what)
        {
            tracing::warn!("cannot record `{what}` in the study's log: {e}");
        }
    }

    fn poll(&mut self) {
        // A database that could not be opened (a lock held, a disk full) is tried again: its
        // break is prepared and recorded once it opens.
        if self.store.is_none() && self.p.brk.is_some() {
            self.store = Store::open(&self.p.db).ok();
            if self.store.is_some() {
                tracing::info!(
                    "the console's session of {}: the study database is open",
                    self.p.code
                );
            }
        }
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

    fn end(mut self, instance: &ar3n_msg::Instance, signals: &ar3n_rt::Signals, restoring: bool) {
        if let (Some(b), Some(store)) = (self.p.brk.take(), self.store.as_mut())
            && let Err(e) = b.finish(store)
        {
            tracing::error!("cannot record the break at the session's end: {e}");
        }
        if let Some(g) = self.p.restore.as_ref().filter(|_| restoring)
            && let Err(error) = restore(instance, signals, g, RESTORE_PATIENCE)
        {
            Pending {
                generalist: g.clone(),
                installed: self.p.installed.clone(),
                error,
            }
            .write(instance);
            let _ = std::fs::remove_file(instance.run_dir().join(SESSION_FILE));
            return;
        }
        for f in &self.p.installed {
            let _ = std::fs::remove_file(f);
        }
        let _ = std::fs::remove_file(instance.run_dir().join(SESSION_FILE));
    }
}

/// Activates `generalist` if it is not the active policy (a session's own policy activated
/// and the session over).
fn restore(
    instance: &ar3n_msg::Instance,
    signals: &ar3n_rt::Signals,
    generalist: &std::path::Path,
    patience: Duration,
) -> Result<(), String> {
    let active = std::fs::read_to_string(instance.run_dir().join(ar3n_msg::ACTIVE_POLICY_FILE))
        .map(|t| PathBuf::from(t.trim()))
        .ok();
    let same = active
        .as_deref()
        .and_then(|a| std::fs::canonicalize(a).ok())
        == std::fs::canonicalize(generalist).ok();
    if same {
        return Ok(());
    }
    // The policy daemon may be starting with the system: asked again for `patience`.
    let until = Instant::now() + patience;
    loop {
        match ar3n_daemon::request_activation(generalist, instance, Duration::from_secs(10)) {
            Ok(_) => {
                tracing::info!(
                    "console: the generalist {} active again",
                    generalist.display()
                );
                return Ok(());
            }
            Err(e) if Instant::now() >= until || signals.stop_requested() => {
                if !patience.is_zero() {
                    tracing::error!(
                        "cannot activate the generalist {} again after the console's session: \
                         {e:#}; the console starts nothing until it is active (retried every \
                         5 s): activate it from the console's policy list or with `ar3n policy \
                         activate`",
                        generalist.display()
                    );
                }
                return Err(format!("{e:#}"));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(500)),
        }
    }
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
