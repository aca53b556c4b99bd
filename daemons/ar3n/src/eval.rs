//! `ar3n eval`: the paper's simulated comparison of a policy file against no assistance,
//! constant gains, ER and simple gain schedules, on the training and the held-out test
//! shapes, every controller on the same patients and compared with the policy paired.

mod print;

use anyhow::{Context, bail};
use ar3n_core::Config;
use ar3n_eval::{MIN_TARGET_EPISODES, Plan, PolicyFile, compare};
use ar3n_sim::{ControllerSpec, Schedule, SeedStream, ShapeSelection};
use serde::Serialize;
use std::path::PathBuf;

pub use print::print_set;

#[derive(clap::Args)]
pub struct Args {
    /// The policy file to evaluate.
    #[arg(long, default_value = crate::DEFAULT_POLICY)]
    policy: PathBuf,
    /// Constant gains to compare against (comma-separated, each in [0, 1]).
    #[arg(long, value_delimiter = ',', default_value = "0.25,0.5,0.75,1")]
    constants: Vec<f64>,
    /// Gain schedules κ = clamp(GAIN (e − OFFSET), 0, 1) to compare against, `GAIN:OFFSET`
    /// each (comma-separated; `none` for none). The default scored best of a grid.
    #[arg(long, value_delimiter = ',', default_value = "3:0.2")]
    schedules: Vec<String>,
    /// Shape sets to evaluate on, each evaluated on its own: `train`, `test`, a shape
    /// name or a CSV file. Repeat the option for several sets.
    #[arg(long = "shapes", default_values = ["train", "test"])]
    shapes: Vec<ShapeSelection>,
    /// The patients: `report` (never used in training or tuning: the final table) or
    /// `validation` (the patients tuning and model selection use).
    #[arg(long, default_value = "report")]
    stream: SeedStream,
    /// Bootstrap resamples per paired interval.
    #[arg(long, default_value_t = 10_000)]
    resamples: usize,
    #[command(flatten)]
    offline: crate::offline::OfflineArgs,
    /// Exit with status 3 unless the policy meets every target on every shape set (which
    /// needs at least `MIN_TARGET_EPISODES` episodes).
    #[arg(long)]
    require_targets: bool,
}

#[derive(Serialize)]
struct Report<'a> {
    policy: String,
    policy_id: String,
    config: &'a Config,
    sets: Vec<SetJson<'a>>,
}

#[derive(Serialize)]
struct SetJson<'a> {
    #[serde(flatten)]
    report: &'a ar3n_eval::SetReport,
    episodes_by_controller: Vec<ar3n_sim::ControllerReport>,
}

fn parse_schedules(list: &[String]) -> anyhow::Result<Vec<Schedule>> {
    let mut out = Vec::new();
    for s in list
        .iter()
        .map(|s| s.trim())
        .filter(|s| *s != "none" && !s.is_empty())
    {
        match format!("schedule:{s}").parse::<ControllerSpec>()? {
            ControllerSpec::Schedule(s) => out.push(s),
            _ => unreachable!("a schedule spec parses as a schedule"),
        }
    }
    Ok(out)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = crate::load_config(args.offline.config.as_deref())?;
    let policy = PolicyFile::read(&args.policy)
        .with_context(|| format!("cannot read the policy {}", args.policy.display()))?;
    if args.require_targets && args.offline.episodes < MIN_TARGET_EPISODES {
        bail!(
            "--require-targets decides on paired margins of a few thousandths per step: give \
             --episodes {MIN_TARGET_EPISODES} or more (got {})",
            args.offline.episodes
        );
    }
    let plan = Plan {
        constants: args.constants.clone(),
        schedules: parse_schedules(&args.schedules)?,
        stream: args.stream,
        seed: args.offline.seed,
        episodes: args.offline.episodes,
        resamples: args.resamples,
    };
    let mut results = Vec::new();
    for (i, sel) in args.shapes.iter().enumerate() {
        let shapes = sel.resolve(&cfg)?;
        let (report, runs) = compare(&cfg, &policy, &shapes, &plan)?;
        print_set(&report);
        println!();
        if let Some(dir) = &args.offline.plot {
            let sub = dir.join(format!("set{i}-{}", report.shapes.join("-")));
            crate::simulate::write_plots(&sub, &cfg, &shapes, &runs)?;
        }
        results.push((report, runs));
    }
    if let Some(file) = &args.offline.json {
        let report = Report {
            policy: args.policy.display().to_string(),
            policy_id: format!("{:016x}", ar3n_policy::policy_id(&policy.bytes)),
            config: &cfg,
            sets: results
                .iter()
                .map(|(r, runs)| SetJson {
                    report: r,
                    episodes_by_controller: runs.iter().map(|r| r.report()).collect(),
                })
                .collect(),
        };
        std::fs::write(file, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("cannot write {}", file.display()))?;
        tracing::info!("wrote {}", file.display());
    }
    if args.require_targets && !results.iter().all(|(r, _)| r.targets.all()) {
        eprintln!("the policy misses at least one target (see the `targets` lines above)");
        std::process::exit(3);
    }
    Ok(())
}
