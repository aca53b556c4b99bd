//! One subject's protocol on its virtual patient, in this process: each trial's kept samples
//! and summary, handed to a sink (the database writer, or a grid cell's tally). What the
//! patient learned in one trial carries into the next, as it does in the simulated device.

use super::OfflineError;
use ar3n_core::{Assistance, Config, Env, LearnerState};
use ar3n_session::{Run, Session, TrialSummary};
use ar3n_sim::{Controller, ControllerSpec};
use ar3n_store::Sample;

/// One simulated trial.
pub struct TrialRecord {
    pub run: usize,
    /// The samples kept (every `sample_every`-th tick, from tick 0), with their ticks.
    pub samples: Vec<(u64, Sample)>,
    pub summary: TrialSummary,
    /// What the patient had learned at the trial's end.
    pub learned: LearnerState,
}

/// The controllers a subject's runs need: the rules are built per run; a policy is loaded
/// once (by the caller, per thread: tract's plan is not shared).
pub struct Controllers {
    pub policy: Option<ar3n_sim::PolicyController>,
    /// The online gain-scale layer over the policy's runs (an experiment: `--online-scale`).
    pub online: Option<ar3n_core::online::OnlineParams>,
}

impl Controllers {
    /// The study's controllers: the policy is loaded for every subject of a study that uses
    /// it (a missing file must not tell the arm).
    pub fn new(policy_file: Option<&std::path::Path>) -> Result<Controllers, OfflineError> {
        Ok(Controllers {
            policy: match policy_file {
                Some(f) => Some(ar3n_sim::PolicyController::load(f)?),
                None => None,
            },
            online: None,
        })
    }

    /// The same with the online layer over every policy run (or not).
    pub fn with_online(mut self, online: Option<ar3n_core::online::OnlineParams>) -> Controllers {
        self.online = online;
        self
    }
}

impl Controllers {
    /// Runs the policy file `bytes` from the next trial on (a personalised subject's, in
    /// the break), loaded and checked with the default limits.
    pub fn swap_policy(&mut self, bytes: &[u8]) -> Result<(), OfflineError> {
        let policy =
            ar3n_policy::Policy::load_bytes(bytes, "the subject's policy", &Default::default())?;
        self.policy = Some(ar3n_sim::PolicyController::new(policy));
        Ok(())
    }
}

/// Runs `session`'s runs on `cfg`'s patient (already the subject's own, see
/// `PatientParams::for_subject`), calling `sink` with every run from `first` on; the runs
/// before `first` (done in an earlier session) are simulated again unrecorded, so that the
/// patient starts `first` having learned what it learned in them.
pub fn subject(
    session: &Session,
    first: usize,
    cfg: &Config,
    controllers: &mut Controllers,
    sample_every: u64,
    sink: impl FnMut(TrialRecord) -> Result<(), OfflineError>,
) -> Result<(), OfflineError> {
    subject_with(
        session,
        first,
        cfg,
        controllers,
        &|_| sample_every,
        |_, _| Ok(()),
        sink,
    )
}

/// As [`subject`], keeping every `sample_every(run)`-th tick of each run, with `before`
/// called before every recorded run (its index, and the controllers it may change: a
/// personalised policy swapped in, in the break).
pub fn subject_with(
    session: &Session,
    first: usize,
    cfg: &Config,
    controllers: &mut Controllers,
    sample_every: &dyn Fn(usize) -> u64,
    before: impl FnMut(usize, &mut Controllers) -> Result<(), OfflineError>,
    sink: impl FnMut(TrialRecord) -> Result<(), OfflineError>,
) -> Result<(), OfflineError> {
    subject_from(
        session,
        first,
        cfg,
        controllers,
        sample_every,
        LearnerState::default(),
        before,
        sink,
    )
}

/// As [`subject_with`], the patient starting the session having learned `learned` (a
/// course's earlier sessions).
#[allow(clippy::too_many_arguments)]
pub fn subject_from(
    session: &Session,
    first: usize,
    cfg: &Config,
    controllers: &mut Controllers,
    sample_every: &dyn Fn(usize) -> u64,
    learned: LearnerState,
    mut before: impl FnMut(usize, &mut Controllers) -> Result<(), OfflineError>,
    mut sink: impl FnMut(TrialRecord) -> Result<(), OfflineError>,
) -> Result<(), OfflineError> {
    let mut learned = learned;
    let learns = cfg.patient.learns();
    // One layer for the session: what it learned in one trial carries into the next.
    let mut online = controllers.online.clone().map(|p| {
        ar3n_core::online::OnlineScale::new(p, session.runs.first().map_or(0, |r| r.seed))
    });
    // A mode that adapts from one trial to the next needs the trials before `first` run.
    let adapts = session
        .runs
        .iter()
        .any(|r| matches!(r.assistance, Assistance::Emken | Assistance::Fade { .. }));
    // The session's trials so far: what such a mode's κ is folded from, as the task does.
    let mut earlier: Vec<TrialSummary> = Vec::new();
    for (i, r) in session.runs.iter().enumerate() {
        if i < first && !learns && !adapts {
            continue;
        }
        if i >= first {
            before(i, controllers)?;
        }
        // Emken's rule and a fading schedule at the κ the live task would put in the trial
        // message.
        let built: Option<Box<dyn Controller>> = match r.assistance {
            Assistance::Emken => Some(Box::new(ar3n_sim::Emken::at(
                cfg.assist.emken,
                ar3n_session::trial_kappa(r.assistance, &cfg.assist, &earlier),
            ))),
            Assistance::Fade { ratio, .. } => Some(Box::new(ar3n_sim::Fading::at(
                ratio,
                ar3n_session::trial_kappa(r.assistance, &cfg.assist, &earlier),
            ))),
            a => ControllerSpec::rule(a).and_then(|s| s.build(&cfg.assist)),
        };
        let mut rule: Box<dyn Controller>;
        let (c, layer): (&mut dyn Controller, _) = match built {
            Some(b) => {
                rule = b;
                (rule.as_mut(), None)
            }
            None => match controllers.policy.as_mut() {
                Some(p) => (p, online.as_mut()),
                None => return Err(OfflineError::NoPolicy(i + 1)),
            },
        };
        let record = trial(session, r, cfg, c, layer, learned, sample_every(i));
        learned = record.learned;
        if adapts {
            earlier.push(record.summary.clone());
        }
        if i >= first {
            sink(record)?;
        }
    }
    Ok(())
}

/// One run from `learned`, keeping every `sample_every`-th tick.
fn trial(
    session: &Session,
    r: &Run,
    cfg: &Config,
    c: &mut dyn Controller,
    mut online: Option<&mut ar3n_core::online::OnlineScale>,
    learned: LearnerState,
    sample_every: u64,
) -> TrialRecord {
    let mut run_cfg = cfg.clone();
    run_cfg.env.time_limit_s = r.time_limit_s;
    let mut env = Env::new(&run_cfg, c.law(&cfg.assist), &r.shape, r.seed);
    env.set_learner_state(learned);
    env.set_tick_recording(true);
    c.reset();
    let every = sample_every.max(1);
    let mut samples = Vec::new();
    loop {
        let proposed = c.gain(env.observation());
        let kappa = online.as_deref().map_or(proposed, |o| o.apply(proposed));
        let outcome = env.step(kappa);
        if let Some(o) = online.as_deref_mut() {
            o.observe(outcome.reward);
        }
        let done = outcome.done();
        samples.extend(
            env.take_ticks()
                .into_iter()
                .filter(|(tick, _)| tick % every == 0),
        );
        if done {
            break;
        }
    }
    if let Some(o) = online {
        o.end_trial();
    }
    let trial_id = r.index as u64 + 1;
    TrialRecord {
        run: r.index,
        samples,
        summary: TrialSummary {
            ticks: env.ticks(),
            ..TrialSummary::new(session, r, trial_id, None, env.metrics())
        },
        learned: env.learner_state(),
    }
}

/// A subject's T1→T3 change as the analysis computes it from the kept samples: the mean
/// error over every kept sample of each phase, in percent of the first.
#[derive(Debug, Default, Clone)]
pub struct PhaseMeans {
    sums: std::collections::BTreeMap<String, (f64, u64)>,
}

impl PhaseMeans {
    pub fn add(&mut self, phase: &str, r: &TrialRecord) {
        let e = self.sums.entry(phase.to_owned()).or_default();
        for (_, s) in &r.samples {
            e.0 += s.error_cm;
            e.1 += 1;
        }
    }

    pub fn mean(&self, phase: &str) -> Option<f64> {
        self.sums
            .get(phase)
            .filter(|(_, n)| *n > 0)
            .map(|(s, n)| s / *n as f64)
    }

    pub fn change_pct(&self, before: &str, after: &str) -> Option<f64> {
        Some(ar3n_stats::percent_change(
            self.mean(before)?,
            self.mean(after)?,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The online layer scales the policy's gains and nothing else: the unassisted and the
    /// ER trials run as without it, the policy's trials with other gains.
    #[test]
    fn the_online_layer_changes_only_the_policys_runs() {
        let cfg = Config::default();
        let protocol = crate::Protocol::parse(crate::PAPER_SHORT, "short", &cfg).unwrap();
        let text = protocol.session_toml(ar3n_core::Assistance::Policy, 7);
        let session = Session::parse(&text, "test", None, &cfg).unwrap();
        let shipped = std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../../policies/ar3n-default.onnx"
        ));
        let run = |online: Option<ar3n_core::online::OnlineParams>| {
            let mut c = Controllers::new(Some(shipped)).unwrap().with_online(online);
            let mut out = Vec::new();
            subject(&session, 0, &cfg, &mut c, 1, |r| {
                out.push(r);
                Ok(())
            })
            .unwrap();
            out
        };
        let plain = run(None);
        // Blocks of 20 decisions (0.4 s), so that the short trials hold several.
        let layered = run(Some(ar3n_core::online::OnlineParams {
            block_decisions: 20,
            ..Default::default()
        }));
        for (a, b) in plain.iter().zip(&layered) {
            let r = &session.runs[a.run];
            let kappas =
                |t: &TrialRecord| t.samples.iter().map(|(_, s)| s.kappa).collect::<Vec<_>>();
            if r.assistance == ar3n_core::Assistance::Policy {
                assert_ne!(kappas(a), kappas(b), "trial {}", a.run + 1);
                // Every gain still within [0, 1].
                assert!(kappas(b).iter().all(|k| (0.0..=1.0).contains(k)));
            } else {
                assert_eq!(kappas(a), kappas(b), "trial {}", a.run + 1);
            }
        }
        assert!(
            session
                .runs
                .iter()
                .any(|r| r.assistance == ar3n_core::Assistance::Policy)
        );
    }
}
