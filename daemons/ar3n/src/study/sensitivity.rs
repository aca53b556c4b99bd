//! `ar3n study sensitivity`: the study's arms on the cohort's first N virtual subjects over a
//! grid of learning and slacking scales, each cell's per-subject T1→T3 changes into the
//! study database for `ar3n analyze` to compare (simulated in memory; nothing else recorded).

use super::{find_study, open_existing, unix_ms};
use anyhow::bail;
use ar3n_study::offline::sensitivity::Grid;
use ar3n_study::{Allocation, Protocol};
use ar3n_types::Assistance;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    study: super::StudyArgs,
    /// Factors on the learning rates (B, B_f, B_s), comma-separated.
    #[arg(long, default_value = "0.25,0.5,1,2,4", value_delimiter = ',')]
    learning: Vec<f64>,
    /// Factors on the effort's forgetting (1 − f), comma-separated; 0 is no slacking.
    #[arg(long, default_value = "0,0.5,1,2,4", value_delimiter = ',')]
    slacking: Vec<f64>,
    /// Virtual subjects per arm and cell (the cohort's first N seeds).
    #[arg(long, default_value_t = 20)]
    subjects: u32,
    /// Kept samples per tick, as the cohort keeps them (the change is computed from them).
    #[arg(long, default_value_t = 20)]
    sample_every: u64,
    /// Simulation threads (default: the machine's cores).
    #[arg(long)]
    threads: Option<usize>,
    /// The base configuration (its `[patient.learning]` and `[patient.slacking]`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The policy, for a study with a policy arm (default: the shipped one).
    #[arg(long)]
    policy: Option<PathBuf>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    for (key, v) in [("--learning", &a.learning), ("--slacking", &a.slacking)] {
        if v.iter().any(|x| !(x.is_finite() && *x >= 0.0)) {
            bail!("{key}: the factors must be finite and ≥ 0, got {v:?}");
        }
    }
    if a.subjects < 2 {
        bail!("--subjects: a cell needs at least 2 per arm to compare");
    }
    let sys_cfg = ar3n_config::SystemConfig::load_or_default(a.config.as_deref())?;
    let base = sys_cfg.model();
    let mut store = open_existing(&a.study.db)?;
    let study = find_study(&store, a.study.study.as_deref())?;
    let protocol = Protocol::parse(&study.protocol_toml, &study.name, &base)?;
    let labels = store.arm_labels(study.key)?;
    let mut arms = Vec::new();
    for l in &labels {
        let arm: Assistance = match store.arm_assistance(&study, l)? {
            ar3n_study::Arm::Assist(a) => a,
            ar3n_study::Arm::Personalised => bail!(
                "arm {l}: a personalised arm needs a break to personalise in, which the \
                 sensitivity grid does not run; give the grid a study without one"
            ),
            ar3n_study::Arm::Teach => bail!(
                "arm {l}: the sensitivity grid runs one policy file (--policy); grid the \
                 learning-aware policy as a `policy` arm with --policy policies/ar3n-teach.onnx"
            ),
        };
        arms.push(arm);
    }
    let alloc = Allocation::new(study.allocation_seed, labels.len(), study.block_size)?;
    let cells: Vec<(f64, f64)> = a
        .slacking
        .iter()
        .flat_map(|s| a.learning.iter().map(move |l| (*l, *s)))
        .collect();
    let opt = ar3n_analysis::Options::default();
    let grid = Grid {
        base,
        cells: &cells,
        arms: &arms,
        protocol: &protocol,
        alloc: &alloc,
        study: &study.name,
        sample_every: a.sample_every,
        before: &opt.before,
        after: &opt.after,
    };
    let items = grid.items(a.subjects);
    let policy = match arms.contains(&Assistance::Policy) {
        true => Some(ar3n_system::policy_or_shipped(a.policy.as_deref())?),
        false => None,
    };
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    println!(
        "sensitivity of `{}`: {} cells × {} arms × {} subjects = {} sessions on {threads} threads",
        study.name,
        cells.len(),
        arms.len(),
        a.subjects,
        items.len()
    );
    let t0 = std::time::Instant::now();
    let changes = grid.run_all(&items, threads, policy.as_deref())?;
    let now = unix_ms();
    for (cell, per_arm) in changes.iter().enumerate() {
        for (arm, c) in per_arm.iter().enumerate() {
            store.put_sensitivity(study.key, cells[cell], &labels[arm], c, now)?;
        }
    }
    store.log_event(
        study.key,
        now,
        &format!(
            "sensitivity grid: {} cells, {} subjects per arm",
            cells.len(),
            a.subjects
        ),
    )?;
    println!(
        "{} sessions in {:.1} s; `ar3n analyze {}` shows the grid",
        items.len(),
        t0.elapsed().as_secs_f64(),
        a.study.db.display()
    );
    Ok(())
}
