//! `ar3n train`: SAC on the virtual patient, exported as a checked ONNX policy with its
//! model card and learning curve.

use anyhow::{Context, bail};
use ar3n_core::Config;
use ar3n_policy::{INPUT_LEN, Limits, Policy};
use ar3n_sim::{SeedStream, ShapeSelection};
use ar3n_trainer::{CurvePoint, SacParams, Trained};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use rand::{Rng, SeedableRng};
use serde::Serialize;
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

/// Random histories the export is checked on.
const CHECK_INPUTS: usize = 2000;
/// Largest |κ_file − κ_trainer| accepted.
const CHECK_TOLERANCE: f32 = 1e-5;

#[derive(Serialize)]
struct ExportCheck {
    inputs: usize,
    max_abs_diff_writer: f32,
    max_abs_diff_tract: f32,
    tolerance: f32,
}

#[derive(Serialize)]
struct Machine {
    cpus: usize,
    kernel: String,
}

#[derive(Serialize)]
struct ModelCard<'a> {
    file: String,
    policy_id: String,
    sha256: String,
    trainer: &'static str,
    seed: u64,
    steps: u64,
    updates: u64,
    episodes: usize,
    wall_time_s: f64,
    steps_per_s: f64,
    machine: Machine,
    training_shapes: Vec<String>,
    sac: &'a SacParams,
    model: &'a Config,
    export_check: ExportCheck,
    final_mean_reward_last_10_episodes: Option<f64>,
    /// The step whose policy was exported (the best validation with `keep_best`).
    exported_step: u64,
    validation: &'a [ar3n_trainer::ValidationPoint],
    warm_start: Option<&'a ar3n_trainer::warm::WarmStartReport>,
    /// Where every patient came from: three disjoint streams of the seed derivation.
    seed_streams: SeedStreams,
    final_evaluation: Vec<crate::eval::SetReport>,
}

#[derive(Serialize)]
struct SeedStreams {
    training: String,
    validation: String,
    report: String,
}

impl SeedStreams {
    fn new(seed: u64, eval_episodes: usize) -> SeedStreams {
        SeedStreams {
            training: format!("training stream of seed {seed}: every training episode"),
            validation: format!(
                "validation stream of seed {}: checkpoint selection (and tuning), training shapes; \
                 the training-shape rows of final_evaluation ({eval_episodes} episodes)",
                ar3n_trainer::VALIDATION_SEED
            ),
            report: format!(
                "report stream of seed {REPORT_SEED}: held-out test shapes only, the test-shape rows \
                 of final_evaluation ({eval_episodes} episodes)"
            ),
        }
    }
}

/// The report stream's seed for the final table of every run.
pub const REPORT_SEED: u64 = 1;

/// `dir/NAME.onnx` → `dir/NAME-seedS.onnx` when several seeds run.
fn output_for(out: &Path, seed: u64, several: bool) -> PathBuf {
    if !several {
        return out.to_owned();
    }
    let stem = out.file_stem().and_then(|s| s.to_str()).unwrap_or("policy");
    out.with_file_name(format!("{stem}-seed{seed}.onnx"))
}

fn beside(onnx: &Path, suffix: &str) -> PathBuf {
    let stem = onnx
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("policy");
    onnx.with_file_name(format!("{stem}.{suffix}"))
}

/// Through a temporary file and a rename, mode 0644 (see `ar3n_policy::write_file`).
fn write_atomic(file: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    ar3n_policy::write_file(file, bytes).with_context(|| format!("cannot write {}", file.display()))
}

/// Checks the exported network against the trainer's own forward pass, in the writer's
/// f32 arithmetic and through tract as the policy daemon loads it.
fn check_export(t: &Trained, bytes: &[u8], seed: u64) -> anyhow::Result<ExportCheck> {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ 0xc4ec);
    let inputs: Vec<f32> = (0..CHECK_INPUTS * INPUT_LEN)
        .map(|i| {
            // Mostly realistic errors (0–2 cm), some far outside training (up to 10 cm).
            let hi = if (i / INPUT_LEN).is_multiple_of(10) {
                10.0
            } else {
                2.0
            };
            rng.random_range(0.0..hi)
        })
        .collect();
    let reference = ar3n_trainer::actor_kappa(&t.actor, &inputs);
    let mut policy = Policy::load_bytes(bytes, "exported policy", &Limits::default())
        .context("the exported file does not pass the policy loader's checks")?;
    let (mut dw, mut dt) = (0f32, 0f32);
    for (row, &want) in inputs.chunks_exact(INPUT_LEN).zip(&reference) {
        dw = dw.max((t.policy.forward(row) - want).abs());
        let h: [f32; INPUT_LEN] = row.try_into().expect("rows are INPUT_LEN long");
        dt = dt.max((policy.gain(&h)? - want).abs());
    }
    if !(dw <= CHECK_TOLERANCE && dt <= CHECK_TOLERANCE) {
        bail!(
            "the exported policy differs from the trained actor (writer {dw:.2e}, tract {dt:.2e}, tolerance {CHECK_TOLERANCE:.0e}); nothing was written"
        );
    }
    Ok(ExportCheck {
        inputs: CHECK_INPUTS,
        max_abs_diff_writer: dw,
        max_abs_diff_tract: dt,
        tolerance: CHECK_TOLERANCE,
    })
}

fn write_curve(file: &Path, curve: &[CurvePoint]) -> anyhow::Result<()> {
    let mut text = String::from(CurvePoint::CSV_HEADER);
    text.push('\n');
    for c in curve {
        text.push_str(&c.csv_row());
        text.push('\n');
    }
    write_atomic(file, text.as_bytes())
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
    let mut mlp = trained.policy.clone();
    mlp.metadata.push((
        "ar3n.reward".into(),
        format!(
            "{:?}/{:?} α={} β={} δ={}",
            job.cfg.reward.error_term,
            job.cfg.reward.kappa_rate,
            job.cfg.reward.alpha,
            job.cfg.reward.beta,
            job.cfg.reward.delta
        ),
    ));
    let bytes = mlp
        .to_onnx()
        .context("the trained network cannot be written as ONNX")?;
    let check = check_export(&trained, &bytes, seed)?;
    write_atomic(&out, &bytes)?;
    write_curve(&beside(&out, "curve.csv"), &trained.curve)?;
    if job.args.plot {
        plot_curve(&out, seed, &trained)?;
    }
    let evaluation = evaluate(job, &out)?;
    write_card(job, &out, seed, &bytes, &trained, check, evaluation)?;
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

/// The written policy against no assistance, constant gains, ER and the best simple
/// schedule: on the training shapes with validation patients, on the held-out shapes with
/// report patients.
fn evaluate(job: &Job, out: &Path) -> anyhow::Result<Vec<crate::eval::SetReport>> {
    let mut evaluation = Vec::new();
    for (sel, stream, seed) in [
        (
            "train",
            SeedStream::Validation,
            ar3n_trainer::VALIDATION_SEED,
        ),
        ("test", SeedStream::Report, REPORT_SEED),
    ] {
        let sel: ShapeSelection = sel.parse().expect("built-in split");
        let shapes = sel.resolve(job.cfg)?;
        let plan = crate::eval::Plan::standard(stream, seed, job.args.eval_episodes);
        let (report, _) = crate::eval::compare(job.cfg, out, &shapes, &plan)?;
        evaluation.push(report);
    }
    Ok(evaluation)
}

fn write_card(
    job: &Job,
    out: &Path,
    seed: u64,
    bytes: &[u8],
    trained: &ar3n_trainer::Trained,
    check: ExportCheck,
    evaluation: Vec<crate::eval::SetReport>,
) -> anyhow::Result<()> {
    let sha = ar3n_policy::sha256_hex(bytes);
    let card = ModelCard {
        file: out
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        policy_id: format!("{:016x}", ar3n_policy::policy_id(bytes)),
        sha256: sha,
        trainer: concat!(
            "ar3n-trainer ",
            env!("CARGO_PKG_VERSION"),
            " (SAC, hand-written backward on matrixmultiply 0.3)"
        ),
        seed,
        steps: trained.steps,
        updates: trained.updates,
        episodes: trained.curve.len(),
        wall_time_s: trained.wall_s,
        steps_per_s: trained.steps as f64 / trained.wall_s,
        machine: Machine {
            cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
            kernel: ar3n_system::measure::kernel(),
        },
        training_shapes: job.shapes.iter().map(|s| s.name.clone()).collect(),
        sac: job.params,
        model: job.cfg,
        export_check: check,
        final_mean_reward_last_10_episodes: trained.curve.last().map(|c| c.recent_mean_reward),
        exported_step: trained.exported_step,
        validation: &trained.validation,
        warm_start: trained.warm_start.as_ref(),
        seed_streams: SeedStreams::new(seed, job.args.eval_episodes),
        final_evaluation: evaluation,
    };
    write_atomic(
        &beside(out, "card.json"),
        serde_json::to_string_pretty(&card)?.as_bytes(),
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
