//! `ar3n study run --offline --cohort N`: the cohort runner of `ar3n_study::offline::cohort`,
//! with what it prints.

use super::{find_study, open_existing, unix_ms};
use ar3n_study::offline::cohort::{self, CohortPlan};

pub fn run(db: &std::path::Path, study: Option<&str>, p: CohortPlan) -> anyhow::Result<()> {
    if p.subjects == 0 {
        anyhow::bail!("--cohort: give at least 1 subject per arm");
    }
    if !p.cfg.patient.learns() {
        tracing::warn!(
            "the virtual patients neither learn nor slack ([patient.learning] and [patient.slacking] \
             are `none`): T1→T3 changes are only the shapes' and winds' differences"
        );
    }
    let mut store = open_existing(db)?;
    let study = find_study(&store, study)?;
    let plans = cohort::sessions(&mut store, &study, &p)?;
    let policy = cohort::policy_for(&plans, &p)?;
    let runs_each = plans.first().map_or(0, |s| s.session.runs.len());
    println!(
        "cohort of {} subjects per arm in `{}`: {} sessions to run ({} trials each), {} threads, {} recorded",
        p.subjects,
        study.name,
        plans.len(),
        runs_each,
        p.threads,
        match p.sample_every {
            1 => "every tick".to_string(),
            k => format!("every {k}th tick"),
        }
    );
    let t0 = std::time::Instant::now();
    let means = cohort::simulate_all(&mut store, &p, &plans, &policy, |done, of| {
        if done.is_multiple_of((of / 10).max(1)) {
            println!("    {done}/{of} sessions done");
        }
    })?;
    let wall = t0.elapsed().as_secs_f64();
    let opt = ar3n_analysis::Options::default();
    for (arm, c) in &cohort::changes_by_arm(&plans, &means, &opt.before, &opt.after) {
        println!(
            "    arm {arm}: {} subjects, mean {}→{} change {:+.1} %",
            c.len(),
            opt.before,
            opt.after,
            c.iter().sum::<f64>() / c.len() as f64
        );
    }
    println!(
        "{} sessions in {wall:.1} s ({:.2} s a session); `ar3n analyze {}` reports them",
        plans.len(),
        wall / plans.len().max(1) as f64,
        db.display()
    );
    Ok(())
}

/// The clock the cohort's records are stamped with.
pub const CLOCK: fn() -> i64 = unix_ms;
