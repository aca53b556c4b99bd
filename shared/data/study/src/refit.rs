//! A `personalised` course (issue 36): before each session, the patient is refitted from the
//! unassisted trials of every session held before it, the generalist fine-tuned to the fit
//! and gated ([`crate::personal::decide_on`]), and the session runs what the gate decided.
//! The decision is recorded once per session (`personalisations`, before run 0 of the
//! session's subject), so that a session resumed runs the decision it began with; the first
//! session, with nothing to fit, runs the generalist and says so.
//!
//! Which trials: the unassisted ones (the assessments), where the device does not move the
//! pen, recorded at every tick (a fit needs every tick: an offline session run with
//! `--sample-every` above 1 gives none). A fitted trial is numbered 1000 · session + trial
//! (both 1-based) in the decision's `fitted_trials`.

use crate::SubjectSession;
use crate::course::CourseView;
use crate::personal::{Personalised, Personaliser, decide_on, recorded_policy};
use ar3n_core::Shape;
use ar3n_store::{CourseSessionRow, Store};
use ar3n_types::Assistance;

/// The refit could not be read or recorded.
#[derive(Debug, thiserror::Error)]
pub enum RefitError {
    #[error(transparent)]
    Read(#[from] ar3n_store::StoreError),
    #[error(transparent)]
    Write(#[from] ar3n_store::WriteError),
    #[error(transparent)]
    Course(#[from] ar3n_store::CourseError),
}

/// The policy file the course session `row` runs: the decision recorded for it, else one
/// made now from the earlier sessions and recorded. Returns the file and whether the
/// decision was made now.
pub fn before_session(
    store: &mut Store,
    view: &CourseView,
    row: &CourseSessionRow,
    s: &SubjectSession,
    p: &Personaliser,
    now_unix_ms: i64,
) -> Result<(Vec<u8>, bool), RefitError> {
    if let Some(file) = recorded_policy(store, &s.subject, 0, p.generalist)? {
        return Ok((file, false));
    }
    let d = decide(store, view, row, s, p, now_unix_ms)?;
    store.put_personalisation(&d.row)?;
    Ok((d.policy, true))
}

/// The decision for session `row`, not recorded.
fn decide(
    store: &Store,
    view: &CourseView,
    row: &CourseSessionRow,
    s: &SubjectSession,
    p: &Personaliser,
    now_unix_ms: i64,
) -> Result<Personalised, RefitError> {
    let mut earlier: Vec<CourseSessionRow> = store
        .course_sessions(&view.patient)?
        .into_iter()
        .filter(|e| e.slot != row.slot && e.started_unix_ms <= row.started_unix_ms)
        .collect();
    earlier.sort_by_key(|e| (e.started_unix_ms, e.slot));
    let unassisted = |index: u32| {
        s.session
            .runs
            .get(index as usize)
            .is_some_and(|r| r.assistance == Assistance::None)
    };
    let (mut numbers, mut loaded, mut thinned) = (Vec::new(), Vec::new(), 0usize);
    for e in &earlier {
        for t in store.subject_trials(e.subject)? {
            if !unassisted(t.index) {
                continue;
            }
            if t.completeness.sample_every > 1 {
                thinned += 1;
                continue;
            }
            let Ok(shape) = Shape::builtin(&t.shape, p.cfg) else {
                continue;
            };
            numbers.push(1000 * (e.slot + 1) + t.index + 1);
            loaded.push((shape, store.samples(t.trial)?));
        }
    }
    if loaded.is_empty() {
        let reason = match (earlier.is_empty(), thinned) {
            (true, _) => "the course's first session: no earlier session to fit".to_owned(),
            (false, 0) => "no unassisted trial in the earlier sessions to fit".to_owned(),
            (false, n) => format!(
                "the earlier sessions' {n} unassisted trials were kept at fewer than every tick \
                 (a fit needs every tick; `ar3n patient session` refuses --sample-every for a \
                 personalised course)"
            ),
        };
        return Ok(Personalised::kept(&s.subject, 0, p.generalist, reason));
    }
    let fit = crate::profile::fit_recorded(&view.patient.code, numbers, &loaded, p.cfg);
    Ok(decide_on(fit, &s.subject, 0, p, now_unix_ms))
}
