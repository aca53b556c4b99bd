//! `ar3n eval`: the paper's simulated comparison of a policy file against no assistance,
//! constant gains and ER, on the training and the held-out test shapes.

use anyhow::{Context, bail};
use ar3n_core::{Assistance, Config, Shape};
use ar3n_sim::stats::{MeanCi, Welch, mean_ci, welch};
use ar3n_sim::{ControllerRun, ControllerSpec, ShapeSelection, episode_plan, run_controller};
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// The policy file to evaluate.
    #[arg(long, default_value = crate::DEFAULT_POLICY)]
    policy: PathBuf,
    /// Constant gains to compare against (comma-separated, each in [0, 1]).
    #[arg(long, value_delimiter = ',', default_value = "0.25,0.5,0.75,1")]
    constants: Vec<f64>,
    /// Shape sets to evaluate on, each evaluated on its own: `train`, `test`, a shape
    /// name or a CSV file. Repeat the option for several sets.
    #[arg(long = "shapes", default_values = ["train", "test"])]
    shapes: Vec<ShapeSelection>,
    #[command(flatten)]
    offline: crate::offline::OfflineArgs,
    /// Exit with status 3 unless the policy meets every target on every shape set.
    #[arg(long)]
    require_targets: bool,
}

/// The figures of one controller with 95 % confidence intervals of the episode means.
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
    pub assist_on_count: usize,
    pub assist_on_mean_error_cm: Option<f64>,
}

/// The targets of the comparison, each as measured.
#[derive(Debug, Clone, Serialize)]
pub struct Targets {
    pub reward_above_er: bool,
    pub reward_above_every_constant: bool,
    pub smoother_than_er: bool,
    pub error_no_worse_than_none: bool,
}

impl Targets {
    pub fn all(&self) -> bool {
        self.reward_above_er
            && self.reward_above_every_constant
            && self.smoother_than_er
            && self.error_no_worse_than_none
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct SetReport {
    pub shapes: Vec<String>,
    pub episodes: usize,
    pub seed: u64,
    pub controllers: Vec<ControllerSummary>,
    /// Welch's t-test of the assistance-on errors, policy − ER (the paper: t = −24.28).
    pub welch_assist_on_error: Option<Welch>,
    /// Welch's t-test of the episodes' mean rewards, policy − ER.
    pub welch_mean_reward: Option<Welch>,
    pub targets: Targets,
}

/// `compare` runs at least two episodes, so every interval exists.
fn ci(xs: &[f64]) -> MeanCi {
    mean_ci(xs, 0.95).expect("at least two episodes")
}

fn summary(run: &ControllerRun) -> ControllerSummary {
    let col = |f: fn(&ar3n_core::EpisodeMetrics) -> f64| -> Vec<f64> {
        run.episodes.iter().map(f).collect()
    };
    let on = run.assist_on_errors();
    ControllerSummary {
        name: run.name.clone(),
        mean_reward: ci(&col(|e| e.mean_reward)),
        mean_error_cm: ci(&col(|e| e.mean_error_cm)),
        mean_force_n: ci(&col(|e| e.mean_force_n)),
        mean_kappa: ci(&col(|e| e.mean_kappa)),
        mean_kappa_rate_sq: ci(&col(|e| e.mean_kappa_rate_sq)),
        assisted_fraction: ci(&col(|e| e.assisted_fraction)),
        completed: col(|e| if e.completed { 1.0 } else { 0.0 })
            .iter()
            .sum::<f64>()
            / run.episodes.len().max(1) as f64,
        assist_on_count: on.len(),
        assist_on_mean_error_cm: (!on.is_empty()).then(|| on.iter().sum::<f64>() / on.len() as f64),
    }
}

/// Name of the policy's row in tables and JSON.
pub const POLICY_NAME: &str = "ar3n";

/// Runs the comparison on one shape set. The policy's run is named [`POLICY_NAME`],
/// ER's `er`, no assistance `none`, constants `const:K`.
pub fn compare(
    cfg: &Config,
    policy: &Path,
    shapes: &[Shape],
    constants: &[f64],
    episodes: usize,
    seed: u64,
) -> anyhow::Result<(SetReport, Vec<ControllerRun>)> {
    if episodes < 2 {
        bail!("--episodes must be at least 2 for confidence intervals and t-tests");
    }
    let rule = |a| ControllerSpec::rule(a).expect("none, er and constants are rules");
    let mut specs: Vec<(String, ControllerSpec)> = vec![
        ("none".into(), rule(Assistance::None)),
        ("er".into(), rule(Assistance::ErrorReduction)),
    ];
    for &k in constants {
        if !(0.0..=1.0).contains(&k) {
            bail!("constant gain {k} is outside [0, 1]");
        }
        let name = format!("const:{k}");
        if specs.iter().any(|(n, _)| *n == name) {
            bail!("constant gain {k} is given twice");
        }
        specs.push((name, rule(Assistance::Constant(k))));
    }
    let mut policy_ctl = crate::policy::PolicyController::load(policy)
        .with_context(|| format!("cannot evaluate {}", policy.display()))?;
    let plan = episode_plan(shapes.len(), episodes, seed);
    let mut runs: Vec<ControllerRun> = specs
        .iter()
        .map(|(name, spec)| {
            let mut c = spec.build().expect("baselines build without a policy file");
            run_controller(cfg, name, c.as_mut(), shapes, &plan)
        })
        .collect();
    runs.push(run_controller(
        cfg,
        POLICY_NAME,
        &mut policy_ctl,
        shapes,
        &plan,
    ));
    let controllers: Vec<ControllerSummary> = runs.iter().map(summary).collect();
    let get = |n: &str| {
        controllers
            .iter()
            .find(|c| c.name == n)
            .expect("every baseline ran")
    };
    let (p, er, none) = (get(POLICY_NAME), get("er"), get("none"));
    let targets = Targets {
        reward_above_er: p.mean_reward.mean > er.mean_reward.mean,
        reward_above_every_constant: controllers
            .iter()
            .filter(|c| c.name.starts_with("const:"))
            .all(|c| p.mean_reward.mean > c.mean_reward.mean),
        smoother_than_er: p.mean_kappa_rate_sq.mean < er.mean_kappa_rate_sq.mean,
        error_no_worse_than_none: p.mean_error_cm.mean <= none.mean_error_cm.mean,
    };
    let run = |n: &str| runs.iter().find(|r| r.name == n).expect("ran");
    let rewards =
        |r: &ControllerRun| -> Vec<f64> { r.episodes.iter().map(|e| e.mean_reward).collect() };
    let report = SetReport {
        shapes: shapes.iter().map(|s| s.name.clone()).collect(),
        episodes,
        seed,
        welch_assist_on_error: welch(
            &run(POLICY_NAME).assist_on_errors(),
            &run("er").assist_on_errors(),
        ),
        welch_mean_reward: welch(&rewards(run(POLICY_NAME)), &rewards(run("er"))),
        controllers,
        targets,
    };
    Ok((report, runs))
}

pub fn print_set(r: &SetReport) {
    println!(
        "shapes {} — {} episodes, seed {}, mean ± 95% CI over episodes",
        r.shapes.join(", "),
        r.episodes,
        r.seed
    );
    let width = r
        .controllers
        .iter()
        .map(|c| c.name.len())
        .max()
        .unwrap_or(0)
        .max(10);
    println!(
        "{:<width$} {:>18} {:>18} {:>18} {:>20} {:>10} {:>12}",
        "controller",
        "reward/step",
        "mean e (cm)",
        "mean |u| (N)",
        "mean dk^2",
        "assist %",
        "on-error cm"
    );
    for c in &r.controllers {
        let f = |m: &MeanCi, d: usize| format!("{:.d$} ±{:.d$}", m.mean, m.half_width);
        println!(
            "{:<width$} {:>18} {:>18} {:>18} {:>20} {:>10.1} {:>12}",
            c.name,
            f(&c.mean_reward, 4),
            f(&c.mean_error_cm, 4),
            f(&c.mean_force_n, 4),
            format!(
                "{:.2e} ±{:.1e}",
                c.mean_kappa_rate_sq.mean, c.mean_kappa_rate_sq.half_width
            ),
            c.assisted_fraction.mean * 100.0,
            c.assist_on_mean_error_cm
                .map_or("-".into(), |v| format!("{v:.4}")),
        );
    }
    let w = |name: &str, t: &Option<Welch>| match t {
        Some(t) => println!(
            "Welch t-test, {name}, {POLICY_NAME} − er: t = {:.2}, df = {:.1}, p = {:.3e} (n = {}, {})",
            t.t, t.df, t.p, t.n_a, t.n_b
        ),
        None => {
            println!("Welch t-test, {name}: not defined (fewer than two values or no variance)")
        }
    };
    w("assistance-on error", &r.welch_assist_on_error);
    w("episode mean reward", &r.welch_mean_reward);
    let t = &r.targets;
    let mark = |b: bool| if b { "yes" } else { "NO" };
    println!(
        "targets: reward > er {} · reward > every constant {} · smoother than er {} · error ≤ none {}",
        mark(t.reward_above_er),
        mark(t.reward_above_every_constant),
        mark(t.smoother_than_er),
        mark(t.error_no_worse_than_none)
    );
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

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = crate::load_config(args.offline.config.as_deref())?;
    let bytes = std::fs::read(&args.policy)
        .with_context(|| format!("cannot read the policy {}", args.policy.display()))?;
    let mut results = Vec::new();
    for (i, sel) in args.shapes.iter().enumerate() {
        let shapes = sel.resolve(&cfg)?;
        let (report, runs) = compare(
            &cfg,
            &args.policy,
            &shapes,
            &args.constants,
            args.offline.episodes,
            args.offline.seed,
        )?;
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
