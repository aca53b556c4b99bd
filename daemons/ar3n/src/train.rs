//! `ar3n train`: SAC on the virtual patient, exported as a checked ONNX policy with its
//! model card and learning curve.

use anyhow::{Context, bail};
use ar3n_core::Config;
use ar3n_sim::ShapeSelection;
use ar3n_trainer::SacParams;
use ar3n_trainer::ship::{ShipInput, beside, ship};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

#[derive(clap::Args)]
pub struct Args {
    /// Where to write the policy (`NAME.onnx`); the model card (`NAME.card.json`) and the
    /// learning curve (`NAME.curve.csv`) go beside it. With several seeds each file gets
    /// `-seedS` before `.onnx`.
    #[arg(long, required_unless_present = "print_params")]
    out: Option<PathBuf>,
    /// Environment steps (50 Hz decisions); overrides `steps` in the parameter file.
    #[arg(long)]
    steps: Option<u64>,
    /// Seed, or comma-separated seeds trained in parallel (one per core at a time).
    #[arg(
        long = "seeds",
        alias = "seed",
        value_delimiter = ',',
        default_value = "1"
    )]
    seeds: Vec<u64>,
    /// SAC parameters (TOML, the keys of `ar3n train --print-params`); defaults are the paper's.
    #[arg(long)]
    params: Option<PathBuf>,
    /// Model configuration file (TOML): patient, reward, environment.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Shapes to train on.
    #[arg(long, default_value = "train")]
    shapes: ShapeSelection,
    /// Draw the learning curve as `NAME.curve.png`.
    #[arg(long)]
    plot: bool,
    /// Episodes of the final evaluation (per shape set) written into the model card.
    #[arg(long, default_value_t = 20)]
    eval_episodes: usize,
    /// Parallel training runs (default: the number of CPUs).
    #[arg(long)]
    jobs: Option<usize>,
    /// Print the effective SAC parameters as TOML and exit.
    #[arg(long)]
    print_params: bool,
}

/// `dir/NAME.onnx` → `dir/NAME-seedS.onnx` when several seeds run.
fn output_for(out: &Path, seed: u64, several: bool) -> PathBuf {
    if !several {
        return out.to_owned();
    }
    let stem = out.file_stem().and_then(|s| s.to_str()).unwrap_or("policy");
    out.with_file_name(format!("{stem}-seed{seed}.onnx"))
}

struct Job<'a> {
    out: &'a Path,
    cfg: &'a Config,
    params: &'a SacParams,
    shapes: &'a [ar3n_core::Shape],
    args: &'a Args,
}

fn train_one(job: &Job, seed: u64, bar: &ProgressBar) -> anyhow::Result<PathBuf> {
    let several = job.args.seeds.len() > 1;
    let out = output_for(job.out, seed, several);
    let mut next_log = 0.1;
    let trained = ar3n_trainer::train(job.cfg, job.params, job.shapes, seed, |p| {
        bar.set_position(p.step);
        let reward = p
            .recent_mean_reward
            .map_or("-".into(), |r| format!("{r:.4}"));
        bar.set_message(format!(
            "{:.0} steps/s · reward/step {reward} (last {} episodes)",
            p.steps_per_s, job.params.reward_window
        ));
        let frac = p.step as f64 / p.steps as f64;
        if bar.is_hidden() && frac >= next_log {
            next_log += 0.1;
            tracing::info!(
                "seed {seed}: step {}/{} · {:.0} steps/s · recent reward/step {reward}",
                p.step,
                p.steps,
                p.steps_per_s
            );
        }
    })?;
    bar.finish_with_message(format!(
        "{:.1} s, {:.0} steps/s",
        trained.wall_s,
        trained.steps as f64 / trained.wall_s
    ));
    let file_name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let input = ShipInput {
        cfg: job.cfg,
        params: job.params,
        shapes: job.shapes,
        seed,
        file_name: &file_name,
        eval_episodes: job.args.eval_episodes,
    };
    let shipped = ship(&input, trained)?;
    shipped.write(&out)?;
    if job.args.plot {
        plot_curve(&out, seed, &shipped.trained)?;
    }
    Ok(out)
}

fn plot_curve(out: &Path, seed: u64, trained: &ar3n_trainer::Trained) -> anyhow::Result<()> {
    let series: Vec<(f64, f64, f64)> = trained
        .curve
        .iter()
        .map(|c| (c.step as f64, c.mean_reward, c.recent_mean_reward))
        .collect();
    let validation: Vec<(f64, f64)> = trained
        .validation
        .iter()
        .map(|v| (v.step as f64, v.mean_reward))
        .collect();
    ar3n_plot::learning_curve(
        &beside(out, "curve.png"),
        &format!("SAC, seed {seed}"),
        &series,
        &validation,
    )?;
    Ok(())
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = crate::load_config(args.config.as_deref())?;
    let mut params: SacParams = match &args.params {
        Some(f) => {
            let (text, origin) = ar3n_core::config::read_file(f)?;
            ar3n_core::config::parse_toml(&text, &origin)?
        }
        None => SacParams::default(),
    };
    if let Some(s) = args.steps {
        params.steps = s;
    }
    params.validate()?;
    if args.print_params {
        print!("{}", toml::to_string(&params)?);
        return Ok(());
    }
    if args.seeds.is_empty() {
        bail!("--seeds needs at least one seed");
    }
    for (i, s) in args.seeds.iter().enumerate() {
        if args.seeds[..i].contains(s) {
            bail!("seed {s} is given twice");
        }
    }
    let out = args.out.as_deref().context("--out is required")?;
    if out.extension().and_then(|e| e.to_str()) != Some("onnx") {
        bail!(
            "--out {}: the policy file must end in .onnx (the policy daemon ignores other names)",
            out.display()
        );
    }
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create the output directory {}", dir.display()))?;
    }
    let shapes = args.shapes.resolve(&cfg)?;
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, args.seeds.len());

    let multi = MultiProgress::new();
    let style = ProgressStyle::with_template(
        "{prefix:>8} [{elapsed_precise}] {bar:30} {pos:>6}/{len} {msg}",
    )
    .expect("valid template");
    let bars: Vec<ProgressBar> = args
        .seeds
        .iter()
        .map(|s| {
            multi
                .add(ProgressBar::new(params.steps))
                .with_style(style.clone())
                .with_prefix(format!("seed {s}"))
        })
        .collect();
    let job = Job {
        out,
        cfg: &cfg,
        params: &params,
        shapes: &shapes,
        args: &args,
    };
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<(u64, anyhow::Result<PathBuf>)>> = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&seed) = args.seeds.get(i) else {
                        break;
                    };
                    let r = train_one(&job, seed, &bars[i]);
                    results.lock().expect("no panics hold it").push((seed, r));
                }
            });
        }
    });
    let mut results = results.into_inner().expect("threads joined");
    results.sort_by_key(|(s, _)| *s);
    let mut failed = 0;
    for (seed, r) in results {
        match r {
            Ok(file) => println!("seed {seed}: wrote {}", file.display()),
            Err(e) => {
                failed += 1;
                eprintln!("seed {seed}: {e:#}");
            }
        }
    }
    if failed > 0 {
        bail!("{failed} of {} training runs failed", args.seeds.len());
    }
    Ok(())
}
