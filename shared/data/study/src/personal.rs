//! A subject's policy personalised in the break (issue 24), from the study database: the
//! trials recorded so far fitted (`profile`), the generalist fine-tuned and gated
//! (`ar3n-personal`), and the decision recorded with the subject whatever it is. The live
//! runner and the offline one both call [`personalise_subject`]; neither stops the session
//! for anything it meets here but a database that cannot be written.

use crate::profile::{SubjectProfile, fit_subject};
use ar3n_core::{Config, Shape, Split};
use ar3n_personal::{Decision, Settings, World};
use ar3n_store::{Personalisation, Store, StudyRow, SubjectRow};

/// What a personalisation starts from.
pub struct Personaliser<'a> {
    /// The generalist policy file's bytes.
    pub generalist: &'a [u8],
    pub settings: &'a Settings,
    /// The configuration the subject is recorded with: the dynamics and tracker the fit
    /// inverts; with the paper's patient, the population the personalised policy must still
    /// beat ER on.
    pub cfg: &'a Config,
}

/// What was decided, and the file the subject runs from then on.
pub struct Personalised {
    pub row: Personalisation,
    pub policy: Vec<u8>,
    /// The fit, when it succeeded.
    pub profile: Option<SubjectProfile>,
}

/// The personalisation's seed: fixed by the subject (its patient seed) and the run it
/// precedes, so that the database and the seed reproduce it.
pub fn seed(subject: &SubjectRow, before_run: usize) -> u64 {
    ar3n_core::rng::derive_seed(subject.patient_seed ^ 0x9e75_0000, before_run as u64)
}

/// Fits `subject`'s trials before run `before_run` (0-based), personalises, records the
/// decision and returns the file to run (the generalist's when it stays).
pub fn personalise_subject(
    store: &mut Store,
    study: &StudyRow,
    subject: &SubjectRow,
    before_run: usize,
    p: &Personaliser,
    now_unix_ms: i64,
) -> Result<Personalised, ar3n_store::WriteError> {
    let d = decide(store, study, subject, before_run, p, now_unix_ms);
    store.put_personalisation(&d.row)?;
    Ok(d)
}

impl Personalised {
    /// The generalist stays after all (the decision came too late to be used): the row
    /// says why, and the file to run is the generalist's.
    pub fn overruled(mut self, generalist: &[u8], reason: String) -> Personalised {
        tracing::debug!("the generalist stays: {reason}");
        self.row.personalised = false;
        self.row.reason = Some(reason);
        self.row.policy = None;
        self.row.policy_sha256 = ar3n_policy::sha256_hex(generalist);
        self.policy = generalist.to_vec();
        self
    }
}

/// As [`personalise_subject`], without recording the decision (the caller records it with
/// [`Store::put_personalisation`] once it knows it is used: a live break may end first).
pub fn decide(
    store: &Store,
    study: &StudyRow,
    subject: &SubjectRow,
    before_run: usize,
    p: &Personaliser,
    now_unix_ms: i64,
) -> Personalised {
    let trials: Vec<u32> = (1..=before_run as u32).collect();
    if trials.is_empty() {
        return Personalised::kept(
            subject,
            before_run,
            p.generalist,
            "no trial comes before the arm's first: nothing to fit".into(),
        );
    }
    let fit = fit_subject(store, study, &subject.code, &trials, p.cfg);
    decide_on(fit, subject, before_run, p, now_unix_ms)
}

/// As [`decide`], on a fit already made (from the database, or from trials in memory).
pub fn decide_on(
    fit: Result<SubjectProfile, crate::profile::ProfileError>,
    subject: &SubjectRow,
    before_run: usize,
    p: &Personaliser,
    now_unix_ms: i64,
) -> Personalised {
    let seed = seed(subject, before_run);
    let trials: Vec<u32> = (1..=before_run as u32).collect();
    let generalist_sha256 = ar3n_policy::sha256_hex(p.generalist);
    let shapes = (
        Shape::split(Split::Train, p.cfg),
        Shape::split(Split::Test, p.cfg),
    );
    let (decision, policy, card_json, fit, caveat) = match (fit, shapes) {
        (Err(e), _) => (
            Decision::Generalist {
                reason: format!("the patient could not be fitted: {e}"),
            },
            p.generalist.to_vec(),
            "{}".to_string(),
            None,
            None,
        ),
        (Ok(_), (Err(e), _) | (_, Err(e))) => (
            Decision::Generalist {
                reason: format!("the shapes: {e}"),
            },
            p.generalist.to_vec(),
            "{}".to_string(),
            None,
            None,
        ),
        (Ok(fit), (Ok(train), Ok(test))) => {
            let standard = ar3n_personal::standard_population(p.cfg);
            let world = World {
                cfg: p.cfg,
                standard: &standard,
                train_shapes: &train,
                test_shapes: &test,
            };
            let o =
                ar3n_personal::personalise(p.generalist, &fit.profile, &world, p.settings, seed);
            let card = serde_json::to_string(&o.card).expect("a card serialises");
            // What the gate saw beside its decision (a policy worse than ER on this very
            // patient) is recorded with a personalised decision as its caveat.
            let caveat = o
                .card
                .gate
                .as_ref()
                .filter(|g| !g.warnings.is_empty())
                .map(|g| g.warnings.join("; "));
            let policy = o.policy(p.generalist).to_vec();
            (o.decision, policy, card, Some(fit), caveat)
        }
    };
    if let Decision::Generalist { reason } = &decision {
        // Debug only: an operator's terminal must not tell the arm.
        tracing::debug!("subject {}: the generalist stays: {reason}", subject.code);
    }
    let personalised = decision == Decision::Personalised;
    let row = Personalisation {
        subject: subject.key,
        created_unix_ms: now_unix_ms,
        before_run: before_run as u32,
        fitted_trials: fit.as_ref().map_or(trials, |f| f.trials.clone()),
        data_sha256: fit
            .as_ref()
            .map_or(String::new(), |f| f.data_sha256.clone()),
        seed,
        personalised,
        reason: match &decision {
            // The gate's warnings go with either decision (the generalist kept may itself be
            // worse than ER on this patient).
            Decision::Generalist { reason } => Some(match &caveat {
                None => reason.clone(),
                Some(c) => format!("{reason}; and {c}"),
            }),
            Decision::Personalised => caveat.map(|c| format!("personalised, although {c}")),
        },
        generalist_sha256,
        policy_sha256: ar3n_policy::sha256_hex(&policy),
        profile_json: fit
            .as_ref()
            .map(|f| serde_json::to_string(&f.profile).expect("a profile serialises")),
        card_json,
        policy: personalised.then(|| policy.clone()),
    };
    Personalised {
        row,
        policy,
        profile: fit,
    }
}

/// The file of the decision in force at run `run`, if one was made: the personalised file, or
/// `generalist` when it stayed. The one reading of a recorded decision for what to run.
pub fn recorded_policy(
    store: &Store,
    subject: &SubjectRow,
    run: usize,
    generalist: &[u8],
) -> Result<Option<Vec<u8>>, ar3n_store::StoreError> {
    Ok(store
        .personalisation_for(subject.key, run as u32)?
        .map(|d| d.policy.unwrap_or_else(|| generalist.to_vec())))
}

/// The break's personalisation could not be read or recorded.
#[derive(Debug, thiserror::Error)]
pub enum BreakError {
    #[error(transparent)]
    Read(#[from] ar3n_store::StoreError),
    #[error(transparent)]
    Write(#[from] ar3n_store::WriteError),
    #[error("cannot write the subject's policy {0} for the policy daemon: {1}")]
    Install(String, std::io::Error),
}

/// The policy a personalised subject runs from run `run` on (0-based: the first arm trial,
/// or a later one when a session resumes): the decision already recorded for it, else one
/// made now. Returns the file and whether it was made now.
pub fn at_break(
    store: &mut Store,
    study: &StudyRow,
    subject: &SubjectRow,
    run: usize,
    p: &Personaliser,
    now_unix_ms: i64,
) -> Result<(Vec<u8>, bool), BreakError> {
    if let Some(file) = recorded_policy(store, subject, run, p.generalist)? {
        return Ok((file, false));
    }
    let started = std::time::Instant::now();
    let d = personalise_subject(store, study, subject, run, p, now_unix_ms)?;
    tracing::debug!(
        "subject {}: the break's preparation took {:.1} s",
        subject.code,
        started.elapsed().as_secs_f64()
    );
    Ok((d.policy, true))
}

/// A live session's break, personalised: [`LiveBreak::poll`] once a second while the
/// daemons run. When the trials before the first arm trial are recorded, the patient is
/// fitted and the policy tuned and gated on a thread of its own (the session goes on); a
/// decision ready before the break ends is written into the directory the policy daemon
/// watches (it swaps to it between two histories) and recorded; one that comes later is
/// recorded as the generalist staying, and why.
pub struct LiveBreak {
    db: std::path::PathBuf,
    study: StudyRow,
    subject: SubjectRow,
    run: usize,
    break_s: f64,
    policy_dir: std::path::PathBuf,
    /// The policy daemon's limits: a file it would refuse is not installed.
    limits: ar3n_policy::Limits,
    generalist: std::sync::Arc<Vec<u8>>,
    settings: std::sync::Arc<Settings>,
    cfg: std::sync::Arc<Config>,
    state: BreakState,
}

enum BreakState {
    Waiting,
    Preparing {
        since: std::time::Instant,
        job: std::thread::JoinHandle<Personalised>,
    },
    Done,
}

/// What a poll saw happen.
#[derive(Debug, Clone, PartialEq)]
pub enum BreakEvent {
    /// The trials before the break are recorded; the preparation began.
    Began,
    /// The subject's policy for the next phase is in place (personalised or not: blinded),
    /// after this many seconds.
    Ready { seconds: f64 },
    /// The preparation took longer than the break: the generalist stays.
    TooLate { seconds: f64 },
}

/// Seconds before the break's end a decision must be in: the break is timed from the poll
/// that saw T1 recorded (up to a second and the recorder's commit after T1's end), then the
/// daemon's load and the swap.
const SWAP_MARGIN_S: f64 = 5.0;

impl LiveBreak {
    /// For `subject`'s break before run `run` (its [`crate::SubjectSession::personalise_before`]),
    /// lasting `break_s`; `policy_dir` is the one the instance's policy daemon watches.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        db: &std::path::Path,
        study: StudyRow,
        subject: SubjectRow,
        run: usize,
        break_s: f64,
        policy_dir: &std::path::Path,
        limits: ar3n_policy::Limits,
        generalist: Vec<u8>,
        settings: Settings,
        cfg: Config,
    ) -> LiveBreak {
        LiveBreak {
            db: db.to_owned(),
            study,
            subject,
            run,
            break_s,
            policy_dir: policy_dir.to_owned(),
            limits,
            generalist: generalist.into(),
            settings: settings.into(),
            cfg: cfg.into(),
            state: BreakState::Waiting,
        }
    }

    /// The file a personalised policy is written to for the daemon (removed by
    /// [`LiveBreak::finish`]).
    pub fn file(&self) -> std::path::PathBuf {
        self.policy_dir.join(format!(
            "study-{}-{}-trial{}.onnx",
            self.study.name,
            self.subject.code,
            self.run + 1
        ))
    }

    pub fn done(&self) -> bool {
        matches!(self.state, BreakState::Done)
    }

    /// One look at the database (`store`, the runner's connection) and the preparation.
    pub fn poll(&mut self, store: &mut Store) -> Result<Option<BreakEvent>, BreakError> {
        match &self.state {
            BreakState::Done => Ok(None),
            BreakState::Waiting => {
                let recorded = store
                    .subject_trials(self.subject.key)?
                    .iter()
                    .filter(|t| (t.index as usize) < self.run && t.completeness.ticks.is_some())
                    .map(|t| t.index)
                    .collect::<std::collections::BTreeSet<_>>()
                    .len();
                if recorded < self.run {
                    return Ok(None);
                }
                let (db, study, subject, run) = (
                    self.db.clone(),
                    self.study.clone(),
                    self.subject.clone(),
                    self.run,
                );
                let (generalist, settings, cfg) = (
                    self.generalist.clone(),
                    self.settings.clone(),
                    self.cfg.clone(),
                );
                let spawned = std::thread::Builder::new()
                    .name("personalise".into())
                    .spawn(move || {
                        // Fault injection for the soak (tests/tests/soak_study.rs): the
                        // preparation's thread dies as a bug in it would.
                        if std::env::var_os("AR3N_INJECT_PREPARATION_PANIC").is_some() {
                            panic!("AR3N_INJECT_PREPARATION_PANIC: the preparation dies");
                        }
                        let p = Personaliser {
                            generalist: &generalist,
                            settings: &settings,
                            cfg: &cfg,
                        };
                        match Store::open(&db) {
                            Ok(store) => {
                                decide(&store, &study, &subject, run, &p, ar3n_rt::unix_ms())
                            }
                            Err(e) => Personalised::kept(
                                &subject,
                                run,
                                &generalist,
                                format!("the study database could not be read: {e}"),
                            ),
                        }
                    });
                let job = match spawned {
                    Ok(j) => j,
                    Err(e) => {
                        let d = Personalised::kept(
                            &self.subject,
                            self.run,
                            &self.generalist,
                            format!("the preparation's thread could not start: {e}"),
                        );
                        self.state = BreakState::Done;
                        store.put_personalisation(&d.row)?;
                        return Ok(Some(BreakEvent::Ready { seconds: 0.0 }));
                    }
                };
                self.state = BreakState::Preparing {
                    since: std::time::Instant::now(),
                    job,
                };
                Ok(Some(BreakEvent::Began))
            }
            BreakState::Preparing { job, .. } if !job.is_finished() => Ok(None),
            BreakState::Preparing { .. } => {
                let BreakState::Preparing { since, job } =
                    std::mem::replace(&mut self.state, BreakState::Done)
                else {
                    unreachable!("matched above")
                };
                let seconds = since.elapsed().as_secs_f64();
                let d = job.join().unwrap_or_else(|_| {
                    Personalised::kept(
                        &self.subject,
                        self.run,
                        &self.generalist,
                        "the preparation panicked".into(),
                    )
                });
                let late = seconds > self.break_s - SWAP_MARGIN_S;
                let mut d = if late {
                    d.overruled(
                        &self.generalist,
                        format!(
                            "the preparation took {seconds:.1} s, longer than the {:.0} s break",
                            self.break_s
                        ),
                    )
                } else {
                    d
                };
                if d.row.personalised
                    && let Err(e) =
                        ar3n_policy::Policy::load_bytes(&d.policy, "personalised", &self.limits)
                {
                    d = d.overruled(
                        &self.generalist,
                        format!("the policy daemon's limits refuse the personalised file: {e}"),
                    );
                }
                // Recorded first: a file the daemon swaps to always has its row; and only a
                // decision that is the one recorded is installed.
                let recorded = store.put_personalisation(&d.row)?;
                if d.row.personalised && recorded {
                    std::fs::create_dir_all(&self.policy_dir)
                        .and_then(|()| ar3n_policy::write_file(&self.file(), &d.policy))
                        .map_err(|e| BreakError::Install(self.file().display().to_string(), e))?;
                }
                Ok(Some(if late {
                    BreakEvent::TooLate { seconds }
                } else {
                    BreakEvent::Ready { seconds }
                }))
            }
        }
    }
}

impl LiveBreak {
    /// The break is over before a decision was in place (the operator ended it early, or
    /// the next trial began before the preparation was done): the generalist stays for the
    /// rest of the session, recorded with `reason`. A preparation still running goes on
    /// on its own thread to its end and its result is dropped (the trainer has no way to be
    /// stopped part way); nothing is installed. Returns whether a decision was recorded
    /// now (none when the break's decision was already in).
    pub fn break_over(&mut self, store: &mut Store, reason: &str) -> Result<bool, BreakError> {
        if self.done() {
            return Ok(false);
        }
        self.state = BreakState::Done;
        let d = Personalised::kept(&self.subject, self.run, &self.generalist, reason.to_owned());
        Ok(store.put_personalisation(&d.row)?)
    }

    /// At the session's end: a preparation still running is recorded at once as the
    /// generalist staying, the session having ended first — not waited for: it goes on on
    /// its thread and its result is dropped, so that the session's end (and the console's
    /// next subject) never waits on the trainer. A break still waiting for its trials records
    /// nothing (the session resumed comes to it again). The installed file is removed (the
    /// decision and the file are in the database).
    pub fn finish(mut self, store: &mut Store) -> Result<(), BreakError> {
        if matches!(
            std::mem::replace(&mut self.state, BreakState::Done),
            BreakState::Preparing { .. }
        ) {
            let d = Personalised::kept(
                &self.subject,
                self.run,
                &self.generalist,
                "the session ended before the preparation did".into(),
            );
            store.put_personalisation(&d.row)?;
        }
        let _ = std::fs::remove_file(self.file());
        Ok(())
    }
}

impl Personalised {
    /// The generalist kept before anything was fitted, for `reason`.
    pub(crate) fn kept(
        subject: &SubjectRow,
        run: usize,
        generalist: &[u8],
        reason: String,
    ) -> Personalised {
        let sha = ar3n_policy::sha256_hex(generalist);
        Personalised {
            row: Personalisation {
                subject: subject.key,
                created_unix_ms: ar3n_rt::unix_ms(),
                before_run: run as u32,
                fitted_trials: Vec::new(),
                data_sha256: String::new(),
                seed: seed(subject, run),
                personalised: false,
                reason: Some(reason),
                generalist_sha256: sha.clone(),
                policy_sha256: sha,
                profile_json: None,
                card_json: "{}".into(),
                policy: None,
            },
            policy: generalist.to_vec(),
            profile: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::admin::{NewStudyRequest, create_study, enroll, find_study, open_existing};
    use crate::offline::record::{begin_offline_run, subject_model, write_trial};
    use crate::offline::simulate::{self, Controllers};

    fn generalist() -> Vec<u8> {
        std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../../policies/ar3n-default.onnx"
        ))
        .unwrap()
    }

    /// Small enough for a debug build: a fine-tune of 800 steps and a gate of a few dozen
    /// episodes (the defaults are sized for the break in a release build).
    fn small() -> Settings {
        let mut s = Settings {
            train_draws: 3,
            ..Settings::default()
        };
        s.sac.steps = 800;
        s.sac.actor_delay = 200;
        s.sac.validate_every = 400;
        s.sac.validation_episodes = 4;
        s.sac.learning_rate = 1e-3;
        s.gate.fitted_episodes = 8;
        s.gate.draws = 4;
        s.gate.er_episodes = 8;
        s.gate.resamples = 500;
        s
    }

    /// Every subject of a two-arm study (`personalised` and ER) run offline, the policy
    /// personalised in the break before the arm's first trial.
    fn study(name: &str, protocol: &str) -> (std::path::PathBuf, Store, StudyRow) {
        let dir = std::env::temp_dir().join(format!("ar3n-personal-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let db = dir.join("study.sqlite");
        create_study(
            &db,
            &NewStudyRequest {
                name,
                protocol,
                arms: "personalised,er",
                seed: Some(4),
                block_size: Some(2),
                created_unix_ms: 1,
            },
        )
        .unwrap();
        let mut store = open_existing(&db).unwrap();
        let study = find_study(&store, None).unwrap();
        let g = generalist();
        let settings = small();
        let cfg = Config::default();
        let p = Personaliser {
            generalist: &g,
            settings: &settings,
            cfg: &cfg,
        };
        for code in ["S01", "S02"] {
            enroll(&mut store, &study, code, 2).unwrap();
            let s = crate::SubjectSession::prepare(&store, study.clone(), code, &cfg).unwrap();
            let run = begin_offline_run(&mut store, "# test\n", s.subject.key, 3).unwrap();
            let model = subject_model(&cfg, &s.subject);
            let mut controllers = Controllers::new(Some(std::path::Path::new(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../../policies/ar3n-default.onnx"
            ))))
            .unwrap();
            let at = s.personalise_before();
            let store = std::cell::RefCell::new(&mut store);
            simulate::subject_with(
                &s.session,
                0,
                &model,
                &mut controllers,
                &|_| 1,
                |i, c| {
                    if at == Some(i) {
                        let (bytes, _) =
                            at_break(&mut store.borrow_mut(), &s.study, &s.subject, i, &p, 9)?;
                        c.swap_policy(&bytes)?;
                    }
                    Ok(())
                },
                |rec| {
                    write_trial(
                        &mut store.borrow_mut(),
                        run,
                        7,
                        &s.session.runs[rec.run],
                        &rec,
                        1,
                    )
                },
            )
            .unwrap();
        }
        (dir, store, study)
    }

    fn subject_in(store: &Store, study: &StudyRow, arm: &str) -> SubjectRow {
        store
            .subjects(study)
            .unwrap()
            .into_iter()
            .find(|s| store.arm_assistance(study, &s.arm).unwrap().label() == arm)
            .unwrap()
    }

    #[test]
    fn a_personalised_arm_is_fitted_tuned_gated_and_recorded_in_the_break() {
        let (dir, mut store, study) = study("pers", "paper");
        let me = subject_in(&store, &study, "personalised");
        let rows = store.personalisations(me.key).unwrap();
        assert_eq!(rows.len(), 1, "one decision, in the break after T1");
        let d = &rows[0];
        // The paper's protocol: T0 (2 trials) and T1 (4) before the first arm trial.
        assert_eq!(d.before_run, 6);
        assert_eq!(d.fitted_trials, [1, 2, 3, 4, 5, 6]);
        assert_eq!(d.data_sha256.len(), 64);
        assert_eq!(d.generalist_sha256, ar3n_policy::sha256_hex(&generalist()));
        assert!(
            d.profile_json
                .as_deref()
                .is_some_and(|p| p.contains("lambda_t"))
        );
        let card: serde_json::Value = serde_json::from_str(&d.card_json).unwrap();
        assert_eq!(card["seed"].as_u64(), Some(d.seed));
        assert!(card["exported_step"].is_u64(), "the fine-tune ran: {card}");
        match d.personalised {
            true => {
                let file = d.policy.as_ref().unwrap();
                assert_eq!(ar3n_policy::sha256_hex(file), d.policy_sha256);
                // A reason only as the gate's caveat (worse than ER on this patient).
                assert!(d.reason.as_deref().is_none_or(|r| r.contains("than ER")));
            }
            false => {
                assert!(d.policy.is_none() && d.reason.is_some());
                assert_eq!(d.policy_sha256, d.generalist_sha256);
            }
        }
        eprintln!(
            "decision: personalised = {}, reason {:?}",
            d.personalised, d.reason
        );
        // Every trial ran, the arm's blinded.
        let trials = store.subject_trials(me.key).unwrap();
        assert_eq!(trials.len(), 14);
        // The ER subject has no personalisation.
        let er = subject_in(&store, &study, "er");
        assert!(store.personalisations(er.key).unwrap().is_empty());
        // Reproducible from the database and the seed: the same decision and file again.
        let g = generalist();
        let settings = small();
        let cfg = Config::default();
        let p = Personaliser {
            generalist: &g,
            settings: &settings,
            cfg: &cfg,
        };
        let again = personalise_subject(&mut store, &study, &me, 6, &p, 10).unwrap();
        assert_eq!(again.row.personalised, d.personalised);
        assert_eq!(again.row.policy_sha256, d.policy_sha256);
        assert_eq!(again.row.data_sha256, d.data_sha256);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_break_over_before_its_decision_keeps_the_generalist_once() {
        let dir = std::env::temp_dir().join(format!("ar3n-break-over-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let db = dir.join("study.sqlite");
        create_study(
            &db,
            &NewStudyRequest {
                name: "b",
                protocol: "paper-short",
                arms: "personalised,er",
                seed: Some(4),
                block_size: Some(2),
                created_unix_ms: 1,
            },
        )
        .unwrap();
        let mut store = open_existing(&db).unwrap();
        let study = find_study(&store, None).unwrap();
        for code in ["S01", "S02"] {
            enroll(&mut store, &study, code, 2).unwrap();
        }
        let me = subject_in(&store, &study, "personalised");
        let cfg = Config::default();
        let s = crate::SubjectSession::prepare(&store, study.clone(), &me.code, &cfg).unwrap();
        let k = s.personalise_before().unwrap();
        let mut b = LiveBreak::new(
            &db,
            study.clone(),
            me.clone(),
            k,
            30.0,
            &dir.join("policies"),
            ar3n_policy::Limits::default(),
            generalist(),
            small(),
            cfg,
        );
        // Nothing recorded yet: the break waits for the trials before it.
        assert_eq!(b.poll(&mut store).unwrap(), None);
        assert!(
            b.break_over(&mut store, "the operator ended the break early")
                .unwrap()
        );
        // Once: a second end, a poll and the session's end record nothing more.
        assert!(!b.break_over(&mut store, "again").unwrap());
        assert_eq!(b.poll(&mut store).unwrap(), None);
        let file = b.file();
        b.finish(&mut store).unwrap();
        let rows = store.personalisations(me.key).unwrap();
        assert_eq!(rows.len(), 1, "{rows:?}");
        assert!(!rows[0].personalised);
        assert_eq!(rows[0].before_run as usize, k);
        assert_eq!(
            rows[0].reason.as_deref(),
            Some("the operator ended the break early")
        );
        assert_eq!(
            rows[0].policy_sha256,
            ar3n_policy::sha256_hex(&generalist())
        );
        assert!(!file.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn too_little_tracing_keeps_the_generalist_and_says_why() {
        // The shortened protocol's T0 and T1 are 12 s: too few wind draws to fit.
        let (dir, store, study) = study("short", "paper-short");
        let me = subject_in(&store, &study, "personalised");
        let rows = store.personalisations(me.key).unwrap();
        assert_eq!(rows.len(), 1);
        let d = &rows[0];
        assert!(!d.personalised);
        let reason = d.reason.as_deref().unwrap();
        assert!(reason.contains("could not be fitted"), "{reason}");
        assert_eq!(d.policy_sha256, d.generalist_sha256);
        assert_eq!(
            store.subject_trials(me.key).unwrap().len(),
            4,
            "the session went on"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
