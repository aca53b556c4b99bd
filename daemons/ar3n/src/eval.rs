//! `ar3n eval`: the paper's simulated comparison of a policy file against no assistance,
//! constant gains, ER and simple gain schedules, on the training and the held-out test
//! shapes, every controller on the same patients and compared with the policy paired.

mod onset;
mod print;

use anyhow::{Context, bail};
use ar3n_core::{Assistance, Config, EpisodeMetrics, Shape};
use ar3n_sim::{
    ControllerRun, ControllerSpec, Schedule, SeedStream, ShapeSelection, run_controller,
};
use ar3n_stats::PairedComparison;
use serde::Serialize;
use std::path::{Path, PathBuf};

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

/// Fewer episodes than this cannot decide the targets (`--require-targets` refuses them):
/// the paired margins over ER are a few thousandths of a reward unit per step.
pub const MIN_TARGET_EPISODES: usize = 200;

/// The family-wise error rate of the reward comparisons.
pub const ALPHA: f64 = 0.05;

/// A mean with its 95 % t-interval over episodes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeanCi {
    pub mean: f64,
    pub sd: f64,
    pub half_width: f64,
}

fn ci(xs: &[f64]) -> MeanCi {
    let mean = ar3n_stats::mean(xs);
    let (lo, _) = ar3n_stats::mean_ci95(xs).unwrap_or((mean, mean));
    MeanCi {
        mean,
        sd: if xs.len() > 1 {
            ar3n_stats::sd(xs)
        } else {
            0.0
        },
        half_width: mean - lo,
    }
}

/// The figures of one controller over the episodes.
#[derive(Debug, Clone, Serialize)]
pub struct ControllerSummary {
    pub name: String,
    pub mean_reward: MeanCi,
    pub mean_error_cm: MeanCi,
    pub mean_force_n: MeanCi,
    pub mean_kappa: MeanCi,
    pub mean_kappa_rate_sq: MeanCi,
    pub assisted_fraction: MeanCi,
    pub completed: f64,
}

/// The targets of the comparison, each decided on the paired comparisons' corrected
/// intervals: a lower bound above zero, not a point estimate.
#[derive(Debug, Clone, Serialize)]
pub struct Targets {
    pub reward_above_er: bool,
    pub reward_above_every_constant: bool,
    pub smoother_than_er: bool,
    pub error_no_worse_than_none: bool,
    /// Reported, not required: the goal beyond the targets.
    pub reward_above_every_schedule: bool,
}

impl Targets {
    pub fn all(&self) -> bool {
        self.reward_above_er
            && self.reward_above_every_constant
            && self.smoother_than_er
            && self.error_no_worse_than_none
    }
}

/// One paired quantity other than the reward: the policy against one baseline.
#[derive(Debug, Clone, Serialize)]
pub struct PairedMetric {
    /// What is compared, as "baseline − policy" so that larger is better for the policy.
    pub what: &'static str,
    pub comparison: PairedComparison,
}

#[derive(Debug, Clone, Serialize)]
pub struct SetReport {
    pub shapes: Vec<String>,
    pub episodes: usize,
    pub stream: SeedStream,
    pub seed: u64,
    pub controllers: Vec<ControllerSummary>,
    /// Mean reward per step, policy − baseline, paired by episode, against ER, every
    /// constant and every schedule: Holm's correction across these.
    pub paired_reward: Vec<PairedComparison>,
    /// κ̇² (ER − policy) and the mean error (none − policy), each a family of one.
    pub paired_other: Vec<PairedMetric>,
    /// Where assistance switches on, policy against ER, for each threshold pair.
    pub onset: Vec<onset::OnsetComparison>,
    pub targets: Targets,
}

/// Name of the policy's row in tables and JSON.
pub const POLICY_NAME: &str = "ar3n";

/// What to compare the policy with, on which patients.
#[derive(Debug, Clone)]
pub struct Plan {
    pub constants: Vec<f64>,
    pub schedules: Vec<Schedule>,
    pub stream: SeedStream,
    pub seed: u64,
    pub episodes: usize,
    pub resamples: usize,
}

impl Plan {
    /// The default baselines on `episodes` patients of `stream`.
    pub fn standard(stream: SeedStream, seed: u64, episodes: usize) -> Plan {
        Plan {
            constants: vec![0.25, 0.5, 0.75, 1.0],
            schedules: vec![Schedule::BEST_SIMPLE],
            stream,
            seed,
            episodes,
            resamples: 10_000,
        }
    }

    fn baselines(&self) -> anyhow::Result<Vec<(String, ControllerSpec)>> {
        let rule = |a| ControllerSpec::rule(a).expect("none, er and constants are rules");
        let mut specs: Vec<(String, ControllerSpec)> = vec![
            ("none".into(), rule(Assistance::None)),
            ("er".into(), rule(Assistance::ErrorReduction)),
        ];
        for &k in &self.constants {
            if !(0.0..=1.0).contains(&k) {
                bail!("constant gain {k} is outside [0, 1]");
            }
            specs.push((format!("const:{k}"), rule(Assistance::Constant(k))));
        }
        for s in &self.schedules {
            specs.push((s.name(), ControllerSpec::Schedule(*s)));
        }
        for (i, (name, _)) in specs.iter().enumerate() {
            if specs[..i].iter().any(|(n, _)| n == name) {
                bail!("the baseline {name} is given twice");
            }
        }
        Ok(specs)
    }
}

fn column(run: &ControllerRun, f: fn(&EpisodeMetrics) -> f64) -> Vec<f64> {
    run.episodes.iter().map(f).collect()
}

fn summary(run: &ControllerRun) -> ControllerSummary {
    let col = |f| column(run, f);
    ControllerSummary {
        name: run.name.clone(),
        mean_reward: ci(&col(|e| e.mean_reward)),
        mean_error_cm: ci(&col(|e| e.mean_error_cm)),
        mean_force_n: ci(&col(|e| e.mean_force_n)),
        mean_kappa: ci(&col(|e| e.mean_kappa)),
        mean_kappa_rate_sq: ci(&col(|e| e.mean_kappa_rate_sq)),
        assisted_fraction: ci(&col(|e| e.assisted_fraction)),
        completed: ar3n_stats::mean(&col(|e| f64::from(u8::from(e.completed)))),
    }
}

/// Runs the comparison on one shape set. The policy's run is named [`POLICY_NAME`],
/// ER's `er`, no assistance `none`, constants `const:K`, schedules `schedule:G:O`.
pub fn compare(
    cfg: &Config,
    policy: &Path,
    shapes: &[Shape],
    plan: &Plan,
) -> anyhow::Result<(SetReport, Vec<ControllerRun>)> {
    if plan.episodes < 3 {
        bail!("--episodes must be at least 3 for the paired tests");
    }
    let specs = plan.baselines()?;
    let mut policy_ctl = ar3n_sim::PolicyController::load(policy)
        .with_context(|| format!("cannot evaluate {}", policy.display()))?;
    let patients = plan.stream.plan(shapes.len(), plan.episodes, plan.seed);
    let mut runs: Vec<ControllerRun> = specs
        .iter()
        .map(|(name, spec)| {
            let mut c = spec.build().expect("baselines build without a policy file");
            run_controller(cfg, name, c.as_mut(), shapes, &patients)
        })
        .collect();
    runs.push(run_controller(
        cfg,
        POLICY_NAME,
        &mut policy_ctl,
        shapes,
        &patients,
    ));
    let run = |n: &str| {
        runs.iter()
            .find(|r| r.name == n)
            .expect("every baseline ran")
    };
    let reward = |r: &ControllerRun| column(r, |e| e.mean_reward);
    let mine = reward(run(POLICY_NAME));
    let family: Vec<(String, Vec<f64>)> = runs
        .iter()
        .filter(|r| r.name != POLICY_NAME && r.name != "none")
        .map(|r| (r.name.clone(), reward(r)))
        .collect();
    let refs: Vec<(&str, &[f64])> = family.iter().map(|(n, v)| (n.as_str(), &v[..])).collect();
    let paired_reward = ar3n_stats::compare_paired(&mine, &refs, ALPHA, plan.resamples, plan.seed)
        .context("the paired comparison of mean rewards")?;
    // "Larger is better for the policy": baseline − policy for κ̇² and the error.
    let one = |what, base: &ControllerRun, f: fn(&EpisodeMetrics) -> f64| {
        let b = column(base, f);
        let p = column(run(POLICY_NAME), f);
        ar3n_stats::compare_paired(
            &b,
            &[(base.name.as_str(), &p[..])],
            ALPHA,
            plan.resamples,
            plan.seed,
        )
        .map(|mut v| PairedMetric {
            what,
            comparison: v.remove(0),
        })
        .with_context(|| format!("the paired comparison of {what}"))
    };
    let paired_other = vec![
        one("mean κ̇², er − policy", run("er"), |e| {
            e.mean_kappa_rate_sq
        })?,
        one("mean error (cm), none − policy", run("none"), |e| {
            e.mean_error_cm
        })?,
    ];
    let above = |prefix: &str| {
        paired_reward
            .iter()
            .filter(|c| c.baseline.starts_with(prefix))
            .all(PairedComparison::resolved_above_zero)
    };
    let targets = Targets {
        reward_above_er: above("er"),
        reward_above_every_constant: above("const:"),
        smoother_than_er: paired_other[0].comparison.resolved_above_zero(),
        error_no_worse_than_none: paired_other[1].comparison.resolved_above_zero(),
        reward_above_every_schedule: above("schedule:"),
    };
    let report = SetReport {
        shapes: shapes.iter().map(|s| s.name.clone()).collect(),
        episodes: plan.episodes,
        stream: plan.stream,
        seed: plan.seed,
        controllers: runs.iter().map(summary).collect(),
        paired_reward,
        paired_other,
        onset: onset::compare(
            &run(POLICY_NAME).episodes,
            &run("er").episodes,
            plan.resamples,
            plan.seed,
        ),
        targets,
    };
    Ok((report, runs))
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
    report: &'a SetReport,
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
    let bytes = std::fs::read(&args.policy)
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
        let (report, runs) = compare(&cfg, &args.policy, &shapes, &plan)?;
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
            policy_id: format!("{:016x}", ar3n_policy::policy_id(&bytes)),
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
