//! `ar3n simulate`: the paper's simulated comparison on the offline environment.

use anyhow::{Context, bail};
use ar3n_plot::Run;
use ar3n_sim::{ControllerSpec, ShapeSelection, episode_plan, run_controller, summarise};
use serde::Serialize;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// A controller to run: `none`, `er`, `er:Z` (a dead band of Z cm), `const:K`
    /// (0 ≤ K ≤ 1), `emken` (Emken et al.'s rule, κ carried from one episode to the next),
    /// `tunnel:W`, `fade:K0:R`, `schedule:GAIN:OFFSET` or `policy:FILE`. Repeat to compare.
    #[arg(long = "controller", default_values = ["none", "er"])]
    controllers: Vec<String>,
    /// `train`, `test`, a built-in shape name, or a CSV file of `x,y` per line (cm);
    /// comma-separated lists are allowed.
    #[arg(long, default_value = "test")]
    shapes: ShapeSelection,
    /// Write the 50 Hz trace (time, position, desired point, error, progress, κ, force) of
    /// each controller's first episode on every shape, as JSON.
    #[arg(long)]
    trace: Option<std::path::PathBuf>,
    #[command(flatten)]
    offline: crate::offline::OfflineArgs,
}

/// One recorded episode of `--trace`.
#[derive(Serialize)]
struct TraceJson<'a> {
    controller: &'a str,
    shape: &'a str,
    seed: u64,
    points: &'a [ar3n_core::TracePoint],
}

#[derive(Serialize)]
struct Report<'a> {
    seed: u64,
    episodes: usize,
    shapes: Vec<&'a str>,
    config: &'a ar3n_core::Config,
    controllers: Vec<ar3n_sim::ControllerReport>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = crate::load_config(args.offline.config.as_deref())?;
    if args.offline.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let mut specs = Vec::new();
    for (i, name) in args.controllers.iter().enumerate() {
        if args.controllers[..i].contains(name) {
            bail!("controller `{name}` is given twice; each controller's results are named by it");
        }
        let spec: ControllerSpec = name.parse()?;
        specs.push((name.as_str(), spec));
    }
    let shapes = args.shapes.resolve(&cfg)?;
    let plan = episode_plan(shapes.len(), args.offline.episodes, args.offline.seed);
    let started = Instant::now();
    let runs: Vec<ar3n_sim::ControllerRun> = specs
        .iter()
        .map(|(name, spec)| -> anyhow::Result<_> {
            let mut c: Box<dyn ar3n_sim::Controller> = match (spec.build(&cfg.assist), spec) {
                (Some(c), _) => c,
                (None, ControllerSpec::Policy(file)) => {
                    Box::new(ar3n_sim::PolicyController::load(file)?)
                }
                (None, _) => unreachable!("only policies are built here"),
            };
            Ok(run_controller(&cfg, name, c.as_mut(), &shapes, &plan))
        })
        .collect::<anyhow::Result<_>>()?;
    let ticks: f64 = runs
        .iter()
        .flat_map(|r| {
            r.episodes
                .iter()
                .map(|e| e.duration_s * cfg.env.physics_hz as f64)
        })
        .sum();
    let secs = started.elapsed().as_secs_f64();
    tracing::info!(
        "simulated {} episodes in {secs:.2} s ({:.2} M physics steps/s)",
        runs.len() * args.offline.episodes,
        ticks / secs / 1e6
    );

    print_table(&runs);

    if let Some(file) = &args.offline.json {
        let report = Report {
            seed: args.offline.seed,
            episodes: args.offline.episodes,
            shapes: shapes.iter().map(|s| s.name.as_str()).collect(),
            config: &cfg,
            controllers: runs.iter().map(|r| r.report()).collect(),
        };
        let text = serde_json::to_string_pretty(&report)?;
        std::fs::write(file, text)
            .with_context(|| format!("cannot write the JSON report to {}", file.display()))?;
        tracing::info!("wrote {}", file.display());
    }
    if let Some(file) = &args.trace {
        let mut out = Vec::new();
        for r in &runs {
            for (si, t) in r.traces.iter().enumerate() {
                let (Some(points), Some(&(_, seed))) = (t, plan.iter().find(|(s, _)| *s == si))
                else {
                    continue;
                };
                out.push(TraceJson {
                    controller: &r.name,
                    shape: &shapes[si].name,
                    seed,
                    points,
                });
            }
        }
        std::fs::write(file, serde_json::to_string(&out)?)
            .with_context(|| format!("cannot write the traces to {}", file.display()))?;
    }
    if let Some(dir) = &args.offline.plot {
        write_plots(dir, &cfg, &shapes, &runs)?;
    }
    Ok(())
}

/// Fig. 4 (trajectories, force along the path) per shape and Fig. 5 (assistance-on
/// errors) for every controller run.
pub fn write_plots(
    dir: &std::path::Path,
    cfg: &ar3n_core::Config,
    shapes: &[ar3n_core::Shape],
    runs: &[ar3n_sim::ControllerRun],
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create the plot directory {}", dir.display()))?;
    let limit = cfg.assist.force_limit_n;
    for (si, shape) in shapes.iter().enumerate() {
        let recorded: Vec<Run> = runs
            .iter()
            .filter_map(|r| {
                r.traces[si].as_deref().map(|t| Run {
                    name: &r.name,
                    trace: t,
                })
            })
            .collect();
        if recorded.is_empty() {
            continue; // fewer episodes than shapes: this one never ran
        }
        let stem = file_stem(&shape.name);
        ar3n_plot::trajectories(
            &dir.join(format!("trajectory-{si}-{stem}.png")),
            shape,
            &recorded,
            limit,
        )?;
        ar3n_plot::force_profile(
            &dir.join(format!("force-{si}-{stem}.png")),
            shape,
            &recorded,
            limit,
        )?;
    }
    let groups: Vec<(&str, Vec<f64>)> = runs
        .iter()
        .map(|r| (r.name.as_str(), r.onset_errors()))
        .collect();
    ar3n_plot::assist_on_violins(&dir.join("assist-on-errors.png"), &groups)?;
    tracing::info!("wrote plots to {}", dir.display());
    Ok(())
}

/// A shape name made safe for a file name (user CSV names can be anything).
fn file_stem(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

pub fn print_table(runs: &[ar3n_sim::ControllerRun]) {
    const COLS: [(&str, &str, f64); 10] = [
        ("mean_reward", "reward/step", 1.0),
        ("mean_error_cm", "mean e cm", 1.0),
        ("rms_error_cm", "rms e cm", 1.0),
        ("max_error_cm", "max e cm", 1.0),
        ("mean_force_n", "mean |u| N", 1.0),
        ("impulse_n_s", "impulse Ns", 1.0),
        ("mean_kappa", "mean k", 1.0),
        ("mean_kappa_rate_sq", "mean dk^2", 1.0),
        ("assisted_fraction", "assisted %", 100.0),
        ("completed", "done %", 100.0),
    ];
    let width = runs.iter().map(|r| r.name.len()).max().unwrap_or(0).max(10);
    print!("{:<width$}", "controller");
    for (_, h, _) in COLS {
        print!(" {h:>17}");
    }
    println!();
    for r in runs {
        let stats = summarise(&r.episodes);
        print!("{:<width$}", r.name);
        for (key, _, scale) in COLS {
            let s = &stats
                .iter()
                .find(|(k, _)| *k == key)
                .expect("every column is a metric")
                .1;
            let cell = format!("{:.4} ±{:.4}", s.mean * scale, s.sd * scale);
            print!(" {cell:>17}");
        }
        println!();
    }
    println!(
        "(mean ± sd over {} episodes)",
        runs.first().map_or(0, |r| r.episodes.len())
    );
}
