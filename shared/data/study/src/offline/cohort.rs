//! A virtual cohort: N virtual subjects in every arm of a study, the same N patients (seeds)
//! in each, simulated on every core and written to the study database by one writer
//! (SQLite has one).

use super::OfflineError;
use super::record::{begin_offline_run, subject_model, write_trial};
use super::simulate::{self, Controllers, PhaseMeans, TrialRecord};
use crate::{Allocation, SubjectSession, VirtualSubject};
use ar3n_store::{Store, StudyRow};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;

/// What a cohort run is asked to do.
pub struct CohortPlan<'a> {
    pub subjects: u32,
    pub sample_every: u64,
    pub threads: usize,
    /// The whole configuration in effect, as each run's record keeps it.
    pub config_toml: &'a str,
    /// The model (the subjects' own patients are drawn from it).
    pub cfg: &'a ar3n_core::Config,
    /// The policy file, or why there is none (an error only if an arm needs it).
    pub policy: Result<std::path::PathBuf, Box<dyn std::error::Error + Send + Sync>>,
    /// The learning-aware policy a `teach` arm runs, or why there is none (the same).
    pub teach: Result<std::path::PathBuf, Box<dyn std::error::Error + Send + Sync>>,
    /// The wall clock, Unix milliseconds: when each subject was enrolled and each run began.
    pub clock: fn() -> i64,
    /// How a `personalised` arm's policy is made in the break.
    pub personalisation: &'a ar3n_personal::Settings,
    /// The online gain-scale layer over the policy's runs, if asked for (an experiment).
    pub online: Option<ar3n_core::online::OnlineParams>,
}

enum Msg {
    Trial(usize, Box<TrialRecord>),
    Personalised(Box<ar3n_store::Personalisation>),
    Done(usize, Option<OfflineError>),
}

/// Enrols the cohort's `n` subjects per arm not yet enrolled; how many were new.
pub fn enroll(
    store: &mut Store,
    study: &StudyRow,
    n: u32,
    now_unix_ms: i64,
) -> Result<usize, OfflineError> {
    let labels = store.arm_labels(study.key)?;
    let alloc = Allocation::new(study.allocation_seed, labels.len(), study.block_size)
        .map_err(OfflineError::Allocation)?;
    let mut new = 0;
    for index in 0..n {
        for label in &labels {
            let c = VirtualSubject {
                index,
                arm: label.clone(),
            }
            .to_string();
            if store.subject(study, &c).is_err() {
                store.enroll(study, &c, now_unix_ms, |_| {
                    (label.clone(), alloc.cohort_seed(index))
                })?;
                new += 1;
            }
        }
    }
    Ok(new)
}

/// The sessions of the cohort's subjects not done, enrolling those missing.
pub fn sessions(
    store: &mut Store,
    study: &StudyRow,
    p: &CohortPlan,
) -> Result<Vec<SubjectSession>, OfflineError> {
    if p.subjects == 0 {
        return Err(OfflineError::BadRequest(
            "--cohort: give at least 1 subject per arm".into(),
        ));
    }
    enroll(store, study, p.subjects, (p.clock)())?;
    let mut out = Vec::new();
    for index in 0..p.subjects {
        for arm in store.arm_labels(study.key)? {
            let code = VirtualSubject { index, arm }.to_string();
            let s = SubjectSession::prepare(store, study.clone(), &code, p.cfg)?;
            if !s.done() {
                out.push(s);
            }
        }
    }
    Ok(out)
}

/// The policy files a cohort's sessions run.
#[derive(Debug, Default, PartialEq)]
pub struct Policies {
    /// The generalist (a `policy` or `personalised` arm, a phase fixed to `policy`).
    pub generalist: Option<std::path::PathBuf>,
    /// The learning-aware policy (a `teach` arm).
    pub teach: Option<std::path::PathBuf>,
}

/// The policies the sessions need: an error when an arm needs one and there is none.
pub fn policy_for(plans: &[SubjectSession], p: &CohortPlan) -> Result<Policies, OfflineError> {
    type Given = Result<std::path::PathBuf, Box<dyn std::error::Error + Send + Sync>>;
    let need = |needed: bool, given: &Given| match (needed, given) {
        (true, Ok(f)) => Ok(Some(f.clone())),
        (true, Err(e)) => Err(OfflineError::PolicyMissing(e.to_string())),
        (false, _) => Ok(None),
    };
    Ok(Policies {
        generalist: need(plans.iter().any(|s| s.uses_policy), &p.policy)?,
        teach: need(plans.iter().any(|s| s.uses_teach), &p.teach)?,
    })
}

/// Each arm's subjects' `before`→`after` changes (percent), from the phase means.
pub fn changes_by_arm<'a>(
    plans: &'a [SubjectSession],
    means: &BTreeMap<usize, PhaseMeans>,
    before: &str,
    after: &str,
) -> BTreeMap<&'a str, Vec<f64>> {
    let mut by_arm: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    for (i, m) in means {
        if let Some(c) = m.change_pct(before, after) {
            by_arm
                .entry(plans[*i].subject.arm.as_str())
                .or_default()
                .push(c);
        }
    }
    by_arm
}

/// Simulates `plans` on `p.threads` threads, writing each trial as it comes; each subject's
/// phase means (from what was written). `done(n, of)` after each session.
pub fn simulate_all(
    store: &mut Store,
    p: &CohortPlan,
    plans: &[SubjectSession],
    policies: &Policies,
    done: impl FnMut(usize, usize),
) -> Result<BTreeMap<usize, PhaseMeans>, OfflineError> {
    let policy = policies.generalist.as_deref();
    let next = AtomicUsize::new(0);
    let (tx, rx) = mpsc::sync_channel::<Msg>(4 * p.threads.max(1));
    let generalist = match (plans.iter().any(|s| s.personalised), policy) {
        (true, Some(f)) => std::fs::read(f)
            .map_err(|e| OfflineError::PolicyMissing(format!("{}: {e}", f.display())))?,
        _ => Vec::new(),
    };
    // A personalised subject resumed after its break runs the decision made then.
    let mut decided = BTreeMap::new();
    for (i, s) in plans.iter().enumerate() {
        if let Some(k) = s.personalise_before().filter(|k| s.first > *k) {
            let file = crate::personal::recorded_policy(store, &s.subject, k, &generalist)?;
            decided.insert(i, file.unwrap_or_else(|| generalist.clone()));
        }
    }
    let (generalist, decided) = (&generalist, &decided);
    std::thread::scope(|sc| {
        for _ in 0..p.threads.max(1) {
            let tx = tx.clone();
            let next = &next;
            sc.spawn(move || {
                // The generalist's controllers, and the learning-aware policy's for a
                // `teach` subject (each subject runs one policy file, as live).
                let made = Controllers::new(policy).and_then(|g| {
                    let t = match &policies.teach {
                        Some(f) => Some(Controllers::new(Some(f))?.with_online(p.online.clone())),
                        None => None,
                    };
                    Ok((g.with_online(p.online.clone()), t))
                });
                let (mut ctl, mut ctl_teach) = match made {
                    Ok(c) => c,
                    Err(e) => {
                        let _ = tx.send(Msg::Done(usize::MAX, Some(e)));
                        return;
                    }
                };
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(s) = plans.get(i) else { return };
                    let c = subject_model(p.cfg, &s.subject);
                    let ctl = match (s.teaches, ctl_teach.as_mut()) {
                        (true, Some(t)) => t,
                        (true, None) => {
                            let e = OfflineError::PolicyMissing("the learning-aware policy".into());
                            let _ = tx.send(Msg::Done(i, Some(e)));
                            return;
                        }
                        (false, _) => &mut ctl,
                    };
                    let r = match s.personalise_before() {
                        None => simulate::subject_with(
                            &s.session,
                            s.first,
                            &c,
                            ctl,
                            &s.keep_every(p.sample_every),
                            |_, _| Ok(()),
                            |rec| {
                                tx.send(Msg::Trial(i, Box::new(rec)))
                                    .map_err(|_| OfflineError::WriterStopped)
                            },
                        ),
                        Some(k) => personalised(
                            p,
                            plans,
                            i,
                            k,
                            &c,
                            policy,
                            generalist,
                            decided.get(&i),
                            &tx,
                        ),
                    };
                    if tx.send(Msg::Done(i, r.err())).is_err() {
                        return;
                    }
                }
            });
        }
        drop(tx);
        write_all(store, p, plans, rx, &next, done)
    })
}

/// A personalised subject: its trials before the break kept in memory as they are sent,
/// fitted, tuned and gated in the break on this worker, the decision sent to the writer.
#[allow(clippy::too_many_arguments)]
fn personalised(
    p: &CohortPlan,
    plans: &[SubjectSession],
    i: usize,
    k: usize,
    model: &ar3n_core::Config,
    policy: Option<&std::path::Path>,
    generalist: &[u8],
    decided: Option<&Vec<u8>>,
    tx: &mpsc::SyncSender<Msg>,
) -> Result<(), OfflineError> {
    let s = &plans[i];
    // Its own controllers: the swap must not outlive the subject on this worker.
    let mut ctl = Controllers::new(policy)?.with_online(p.online.clone());
    let kept = std::cell::RefCell::new(Vec::new());
    let personaliser = crate::personal::Personaliser {
        generalist,
        settings: p.personalisation,
        cfg: p.cfg,
    };
    simulate::subject_with(
        &s.session,
        s.first,
        model,
        &mut ctl,
        &s.keep_every(p.sample_every),
        |run, c| {
            if run != k.max(s.first) {
                return Ok(());
            }
            let bytes = match decided {
                Some(b) => b.clone(),
                None => {
                    let trials = (s.first as u32 + 1..=k as u32).collect();
                    let fit = crate::profile::fit_recorded(
                        &s.subject.code,
                        trials,
                        &kept.borrow(),
                        p.cfg,
                    );
                    let d =
                        crate::personal::decide_on(fit, &s.subject, k, &personaliser, (p.clock)());
                    tx.send(Msg::Personalised(Box::new(d.row)))
                        .map_err(|_| OfflineError::WriterStopped)?;
                    d.policy
                }
            };
            c.swap_policy(&bytes)
        },
        |rec| {
            if rec.run < k {
                kept.borrow_mut()
                    .push((s.session.runs[rec.run].shape.clone(), rec.samples.clone()));
            }
            tx.send(Msg::Trial(i, Box::new(rec)))
                .map_err(|_| OfflineError::WriterStopped)
        },
    )
}

/// The writer: every trial into the database as it arrives (one run per subject session).
fn write_all(
    store: &mut Store,
    p: &CohortPlan,
    plans: &[SubjectSession],
    rx: mpsc::Receiver<Msg>,
    next: &AtomicUsize,
    mut on_done: impl FnMut(usize, usize),
) -> Result<BTreeMap<usize, PhaseMeans>, OfflineError> {
    let mut runs = BTreeMap::new();
    let mut means: BTreeMap<usize, PhaseMeans> = BTreeMap::new();
    let mut done = 0usize;
    let session_id = (p.clock)() as u64;
    for msg in rx {
        match msg {
            Msg::Trial(i, rec) => {
                let s = &plans[i];
                let run = match runs.get(&i) {
                    Some(r) => *r,
                    None => {
                        let r =
                            begin_offline_run(store, p.config_toml, s.subject.key, (p.clock)())?;
                        runs.insert(i, r);
                        r
                    }
                };
                let r = &s.session.runs[rec.run];
                let every = s.keep_every(p.sample_every)(rec.run);
                write_trial(store, run, session_id, r, &rec, every).map_err(|e| {
                    OfflineError::Writing {
                        who: s.subject.code.clone(),
                        trial: rec.run + 1,
                        source: Box::new(e),
                    }
                })?;
                means.entry(i).or_default().add(&r.trial, &rec);
            }
            Msg::Personalised(row) => {
                store.put_personalisation(&row)?;
            }
            Msg::Done(i, Some(e)) => {
                // Stop the workers at their next subject; what was written stays.
                next.store(usize::MAX / 2, Ordering::Relaxed);
                let who = plans
                    .get(i)
                    .map_or("a worker".into(), |s| s.subject.code.clone());
                return Err(OfflineError::Failed {
                    who,
                    source: Box::new(e),
                });
            }
            Msg::Done(_, None) => {
                done += 1;
                on_done(done, plans.len());
            }
        }
    }
    Ok(means)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ar3n_store::NewStudy;

    fn clock() -> i64 {
        1_765_000_000_000
    }

    /// A study of `arms` on a real SQLite file: no policy arm, so no policy file is needed.
    fn study(db: &std::path::Path) -> (Store, StudyRow) {
        let mut store = Store::open(db).unwrap();
        store
            .create_study(&NewStudy {
                name: "c".into(),
                created_unix_ms: clock(),
                protocol_toml: crate::PAPER_SHORT.into(),
                allocation_seed: 5,
                block_size: 2,
                arms: vec![
                    ("A".into(), "er".parse().unwrap()),
                    ("B".into(), "none".parse().unwrap()),
                ],
            })
            .unwrap();
        let row = store.study("c").unwrap();
        (store, row)
    }

    #[test]
    fn a_cohort_enrols_the_same_patients_in_every_arm_records_every_kept_tick_and_goes_on() {
        let dir = std::env::temp_dir().join(format!("ar3n-cohort-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let (mut store, row) = study(&dir.join("c.sqlite"));
        let mut cfg = ar3n_core::Config::default();
        cfg.patient.learning.model = ar3n_core::learning::LearningModel::TwoState;
        let plan = CohortPlan {
            subjects: 2,
            sample_every: 20,
            threads: 2,
            config_toml: "# test\n",
            cfg: &cfg,
            policy: Err("no policy in this test".into()),
            teach: Err("no policy in this test".into()),
            clock,
            personalisation: &Default::default(),
            online: None,
        };
        let plans = sessions(&mut store, &row, &plan).unwrap();
        let codes: Vec<&str> = plans.iter().map(|s| s.subject.code.as_str()).collect();
        assert_eq!(codes, ["V001-A", "V001-B", "V002-A", "V002-B"]);
        // The same patient (seed) in each arm.
        assert_eq!(plans[0].subject.patient_seed, plans[1].subject.patient_seed);
        assert_ne!(plans[0].subject.patient_seed, plans[2].subject.patient_seed);
        assert_eq!(policy_for(&plans, &plan).unwrap(), Policies::default());
        let mut done = Vec::new();
        let means = simulate_all(&mut store, &plan, &plans, &Policies::default(), |n, of| {
            done.push((n, of))
        })
        .unwrap();
        assert_eq!(done.last(), Some(&(4, 4)));
        let by_arm = changes_by_arm(&plans, &means, "T1", "T3");
        assert_eq!(by_arm.values().map(Vec::len).collect::<Vec<_>>(), [2, 2]);
        // Every trial of every subject is in the database, each kept tick accounted.
        for s in &plans {
            let trials = store.subject_trials(s.subject.key).unwrap();
            assert_eq!(trials.len(), s.session.runs.len(), "{}", s.subject.code);
            assert!(
                trials.iter().all(|t| t.completeness.accounted()),
                "{trials:?}"
            );
        }
        // Running again finds them done and runs nothing; a new subject count adds only the
        // new ones.
        assert!(sessions(&mut store, &row, &plan).unwrap().is_empty());
        let more = CohortPlan {
            subjects: 3,
            ..plan
        };
        let left = sessions(&mut store, &row, &more).unwrap();
        let codes: Vec<&str> = left.iter().map(|s| s.subject.code.as_str()).collect();
        assert_eq!(codes, ["V003-A", "V003-B"]);
        let none = CohortPlan {
            subjects: 0,
            ..more
        };
        assert!(matches!(
            sessions(&mut store, &row, &none),
            Err(OfflineError::BadRequest(_))
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_personalised_arm_in_a_cohort_is_decided_in_the_break_and_recorded_blinded() {
        let dir = std::env::temp_dir().join(format!("ar3n-cohort-p-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut store = Store::open(&dir.join("c.sqlite")).unwrap();
        store
            .create_study(&NewStudy {
                name: "p".into(),
                created_unix_ms: clock(),
                protocol_toml: crate::PAPER.into(),
                allocation_seed: 5,
                block_size: 2,
                arms: vec![
                    ("A".into(), "personalised".parse().unwrap()),
                    ("B".into(), "er".parse().unwrap()),
                ],
            })
            .unwrap();
        let row = store.study("p").unwrap();
        let cfg = ar3n_core::Config::default();
        let mut settings = ar3n_personal::Settings {
            train_draws: 2,
            ..Default::default()
        };
        settings.sac.steps = 400;
        settings.sac.actor_delay = 200;
        settings.sac.validate_every = 200;
        settings.sac.validation_episodes = 2;
        settings.gate.fitted_episodes = 4;
        settings.gate.draws = 2;
        settings.gate.er_episodes = 4;
        settings.gate.resamples = 200;
        let shipped = std::path::PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../../policies/ar3n-default.onnx"
        ));
        let plan = CohortPlan {
            subjects: 2,
            sample_every: 20,
            threads: 2,
            config_toml: "# test\n",
            cfg: &cfg,
            policy: Ok(shipped.clone()),
            teach: Err("no teach arm in this test".into()),
            clock,
            personalisation: &settings,
            online: None,
        };
        let plans = sessions(&mut store, &row, &plan).unwrap();
        let policies = policy_for(&plans, &plan).unwrap();
        assert_eq!(policies.generalist.as_ref(), Some(&shipped));
        simulate_all(&mut store, &plan, &plans, &policies, |_, _| {}).unwrap();
        for s in &plans {
            let trials = store.subject_trials(s.subject.key).unwrap();
            assert_eq!(trials.len(), 14, "{}", s.subject.code);
            // T0–T1 at every tick in both arms (the recording does not tell the arm), the
            // rest at every 20th.
            let every: Vec<u64> = trials.iter().map(|t| t.completeness.sample_every).collect();
            assert_eq!(every, [1, 1, 1, 1, 1, 1, 20, 20, 20, 20, 20, 20, 20, 20]);
            assert!(trials.iter().all(|t| t.completeness.accounted()));
            let decisions = store.personalisations(s.subject.key).unwrap();
            match s.personalised {
                true => {
                    assert_eq!(decisions.len(), 1, "{}", s.subject.code);
                    assert_eq!(decisions[0].before_run, 6);
                    assert_eq!(decisions[0].fitted_trials, [1, 2, 3, 4, 5, 6]);
                    assert_eq!(decisions[0].data_sha256.len(), 64);
                }
                false => assert!(decisions.is_empty()),
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A `teach` arm runs the learning-aware policy's file and a `policy` arm the
    /// generalist's, on the same patients: the practice differs, the unassisted phase does
    /// not; given the generalist's file as the teach policy, the two arms are the same.
    #[test]
    fn a_teach_arm_runs_the_learning_aware_policy_file() {
        let dir = std::env::temp_dir().join(format!("ar3n-cohort-t-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let policies =
            std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../policies"));
        let cfg = ar3n_core::Config::default();
        let run = |name: &str, teach_file: &str| {
            let mut store = Store::open(&dir.join(format!("{name}.sqlite"))).unwrap();
            store
                .create_study(&NewStudy {
                    name: name.into(),
                    created_unix_ms: clock(),
                    protocol_toml: crate::PAPER_SHORT.into(),
                    allocation_seed: 5,
                    block_size: 2,
                    arms: vec![
                        ("A".into(), "teach".parse().unwrap()),
                        ("B".into(), "policy".parse().unwrap()),
                    ],
                })
                .unwrap();
            let row = store.study(name).unwrap();
            let plan = CohortPlan {
                subjects: 1,
                sample_every: 20,
                threads: 2,
                config_toml: "# test\n",
                cfg: &cfg,
                policy: Ok(policies.join("ar3n-default.onnx")),
                teach: Ok(policies.join(teach_file)),
                clock,
                personalisation: &Default::default(),
                online: None,
            };
            let plans = sessions(&mut store, &row, &plan).unwrap();
            assert!(plans.iter().all(|s| s.uses_policy && s.uses_teach));
            assert_eq!(
                plans.iter().map(|s| s.teaches).collect::<Vec<_>>(),
                [true, false]
            );
            let policies = policy_for(&plans, &plan).unwrap();
            let means = simulate_all(&mut store, &plan, &plans, &policies, |_, _| {}).unwrap();
            let phase = |i: usize, ph: &str| means[&i].mean(ph).unwrap();
            (
                phase(0, "T2") - phase(1, "T2"),
                phase(0, "T1") - phase(1, "T1"),
            )
        };
        let (practice, unassisted) = run("teach", "ar3n-teach.onnx");
        assert_eq!(unassisted, 0.0);
        // ar3n-teach lets more error through in practice than the paper's AR3n.
        assert!(practice > 0.01, "{practice}");
        let (practice, unassisted) = run("same", "ar3n-default.onnx");
        assert_eq!((practice, unassisted), (0.0, 0.0));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
