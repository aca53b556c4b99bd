//! A `personalised` course (issue 36): before each session, the patient is refitted from the
//! unassisted trials of every session held before it, the generalist fine-tuned to the fit
//! and gated ([`crate::personal::decide_on`]), and the session runs what the gate decided.
//! Where the learning-aware policy exists (`ar3n-teach`), it is then asked the learning
//! gate ([`ar3n_personal::learning`]) against the policy the reward gate left: it runs the
//! session if it leaves the fitted patient more learned under every learning model, within
//! the burden and force of that policy. What the patient keeps is a course's outcome, so a
//! teach policy that passes is preferred to a fine-tune that passed the reward gate.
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
use ar3n_core::{Shape, Split};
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
/// made now from the earlier sessions and recorded. `teach` is the learning-aware policy's
/// file, where one exists. Returns the file and whether the decision was made now.
pub fn before_session(
    store: &mut Store,
    view: &CourseView,
    row: &CourseSessionRow,
    s: &SubjectSession,
    p: &Personaliser,
    teach: Option<&[u8]>,
    now_unix_ms: i64,
) -> Result<(Vec<u8>, bool), RefitError> {
    if let Some(file) = recorded_policy(store, &s.subject, 0, p.generalist)? {
        return Ok((file, false));
    }
    let mut d = decide(store, view, row, s, p, now_unix_ms)?;
    if let Some(teach) = teach {
        ask_learning(&mut d, teach, p);
    }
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

/// Which policy a decision runs, in the card's `chosen` (the report's "policy run").
pub const CHOSEN_TEACH: &str = "learning-aware";

/// Asks the learning gate of `teach` against the policy `d` runs, on the fitted patient, and
/// runs `teach` if it passes; the report goes into the card (`learning_gate`, `chosen`) and
/// its outcome into the reason. Nothing to ask without a fit.
fn ask_learning(d: &mut Personalised, teach: &[u8], p: &Personaliser) {
    let Some(fit) = &d.profile else { return };
    let incumbent = match d.row.personalised {
        true => "the personalised policy",
        false => "the generalist",
    };
    let mut card: serde_json::Value =
        serde_json::from_str(&d.row.card_json).unwrap_or_else(|_| serde_json::json!({}));
    let outcome = Shape::split(Split::Test, p.cfg)
        .map_err(|e| format!("the shapes: {e}"))
        .and_then(|shapes| {
            ar3n_personal::learning_gate(
                teach,
                &d.policy,
                p.cfg,
                &ar3n_personal::as_fitted(fit.profile.patient),
                &shapes,
                &p.settings.learning,
                d.row.seed ^ 0x1ea7,
            )
            .map_err(|e| e.to_string())
        });
    let said = match outcome {
        Err(e) => format!("the learning gate could not run: {e}"),
        Ok(r) => {
            card["learning_gate"] = serde_json::to_value(&r).expect("a report serialises");
            let kept: Vec<String> = r
                .models
                .iter()
                .map(|m| {
                    format!(
                        "{} {:+.4} [{:+.4}, {:+.4}]",
                        ar3n_personal::learning::response_name(m.response),
                        m.learned.mean_difference,
                        m.learned.ci.low,
                        m.learned.ci.high
                    )
                })
                .collect();
            if r.passed {
                let mut why = format!(
                    "the learning-aware policy: it leaves the fitted patient more learned than \
                     {incumbent} under every learning model (skill kept, {})",
                    kept.join("; ")
                );
                if !r.warnings.is_empty() {
                    why.push_str(&format!(", although {}", r.warnings.join("; ")));
                }
                d.policy = teach.to_vec();
                d.row.personalised = true;
                d.row.policy = Some(teach.to_vec());
                d.row.policy_sha256 = ar3n_policy::sha256_hex(teach);
                d.row.reason = Some(why);
                card["chosen"] = CHOSEN_TEACH.into();
                d.row.card_json = card.to_string();
                return;
            }
            format!(
                "the learning-aware policy was not chosen: {}",
                r.reasons.join("; ")
            )
        }
    };
    card["chosen"] = match d.row.personalised {
        true => "personalised",
        false => "generalist",
    }
    .into();
    d.row.card_json = card.to_string();
    d.row.reason = Some(match d.row.reason.take() {
        Some(r) => format!("{r}; {said}"),
        None => format!("personalised; {said}"),
    });
}
