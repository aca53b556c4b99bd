//! One subject's protocol on its virtual patient, in this process: each trial's kept samples
//! and summary, handed to a sink (the database writer, or a grid cell's tally). What the
//! patient learned in one trial carries into the next, as it does in the simulated device.

use super::OfflineError;
use ar3n_core::{Config, Env, LearnerState};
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
        })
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
    mut before: impl FnMut(usize, &mut Controllers) -> Result<(), OfflineError>,
    mut sink: impl FnMut(TrialRecord) -> Result<(), OfflineError>,
) -> Result<(), OfflineError> {
    let mut learned = LearnerState::default();
    let learns = cfg.patient.learns();
    for (i, r) in session.runs.iter().enumerate() {
        if i < first && !learns {
            continue;
        }
        if i >= first {
            before(i, controllers)?;
        }
        let mut rule: Box<dyn Controller>;
        let c: &mut dyn Controller =
            match ControllerSpec::rule(r.assistance).and_then(|s| s.build()) {
                Some(b) => {
                    rule = b;
                    rule.as_mut()
                }
                None => match controllers.policy.as_mut() {
                    Some(p) => p,
                    None => return Err(OfflineError::NoPolicy(i + 1)),
                },
            };
        let record = trial(session, r, cfg, c, learned, sample_every(i));
        learned = record.learned;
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
    learned: LearnerState,
    sample_every: u64,
) -> TrialRecord {
    let mut run_cfg = cfg.clone();
    run_cfg.env.time_limit_s = r.time_limit_s;
    let mut env = Env::new(&run_cfg, c.law(&cfg.assist), &r.shape, r.seed);
    env.set_learner_state(learned);
    env.set_tick_recording(true);
    c.reset();
    let dt_ns = (cfg.env.physics_dt() * 1e9) as u64;
    let every = sample_every.max(1);
    let mut samples = Vec::new();
    loop {
        let done = env.step(c.gain(env.observation())).done();
        samples.extend(
            env.take_ticks()
                .iter()
                .filter(|t| t.tick % every == 0)
                .map(|t| (t.tick, t.recorded(dt_ns))),
        );
        if done {
            break;
        }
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
