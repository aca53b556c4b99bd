//! `ar3n bench`: the performance figures of `docs/PERFORMANCE.md`, side by side in one run.
//!
//! 1. The whole system on the simulated device (policy trials) for `--rt-for`, with
//!    `cyclictest` at the servo's priority and the device's interval on every CPU at the
//!    same time: device and servo loop timing, state-to-command and history-to-gain
//!    latency from the daemons' own statistics, and hot-swaps (a file renamed into the
//!    watched directory, to the first gain computed by it) during the run ([`rt`]).
//! 2. Policy inference alone, environment throughput and training speed, in this process,
//!    one after another on an otherwise quiet system.
//! 3. The break's preparation for a personalised arm: fit, fine-tune and gate ([`personal`]).
//!
//! Writes `bench.md` (tables ready for docs/PERFORMANCE.md, [`markdown`]) and `bench.json`.

mod markdown;
mod personal;

use crate::up::SystemArgs;
use anyhow::Context;
use ar3n_msg::monotonic_ns;
use ar3n_system::bench::{RtBench, RtResult, rt_run};
pub use ar3n_system::measure::Quantiles;
use hdrhistogram::Histogram;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// `--policy` as this command uses it.
const POLICY_HELP: &str = "The policy to run and time; default: the shipped one";

#[derive(clap::Args)]
#[command(mut_arg("policy", |a| a.help(POLICY_HELP)))]
pub struct Args {
    #[command(flatten)]
    system: SystemArgs,
    /// How long the system runs beside cyclictest.
    #[arg(long, value_parser = humantime::parse_duration, default_value = "60s")]
    rt_for: Duration,
    /// Hot-swaps during the system run.
    #[arg(long, default_value_t = 10)]
    swaps: usize,
    /// Single inferences timed for the inference percentiles.
    #[arg(long, default_value_t = 100_000)]
    inferences: usize,
    /// How long the environment-throughput loop runs.
    #[arg(long, value_parser = humantime::parse_duration, default_value = "5s")]
    env_for: Duration,
    /// Environment steps of the training-speed run (the paper's settings otherwise).
    #[arg(long, default_value_t = 10_000)]
    train_steps: u64,
    /// Train the teaching policy as shipped (`policies/ar3n-teach.sac.toml` and
    /// `.config.toml` under the working directory) and report its wall time.
    #[arg(long)]
    teach: bool,
    /// Fine-tune and gate settings of the break's preparation (TOML, `ar3n_personal::Settings`;
    /// default: the defaults a study uses).
    #[arg(long, value_name = "FILE")]
    personalisation: Option<PathBuf>,
    /// Where to write `bench.md` and `bench.json`.
    #[arg(long, default_value = "bench-report")]
    out: PathBuf,
    /// The instance name.
    #[arg(long, default_value = "bench")]
    instance: String,
}

#[derive(Debug, Serialize)]
struct Report {
    machine: ar3n_rt::machine::Machine,
    rt: RtResult,
    inference_us: Quantiles,
    inference_mean_us: f64,
    load_validate_ms: f64,
    env_steps_per_s: f64,
    physics_ticks_per_s: f64,
    train_steps: u64,
    train_updates: u64,
    train_wall_s: f64,
    /// `--teach`: the teaching policy's training as shipped (steps, wall time).
    teach_training: Option<(u64, f64)>,
    personalisation: personal::BreakFigures,
}

/// Policy inference alone, in this process.
struct Inference {
    us: Quantiles,
    mean_us: f64,
    load_validate_ms: f64,
}

fn inference(policy: &Path, calls: usize) -> anyhow::Result<Inference> {
    let t = Instant::now();
    let mut p = ar3n_policy::Policy::load_file(policy, &ar3n_policy::Limits::default())?;
    let load_validate_ms = t.elapsed().as_secs_f64() * 1e3;
    let probes = ar3n_policy::probes();
    let mut h = Histogram::<u64>::new_with_bounds(1, 1_000_000_000, 3).expect("bounds");
    let t = Instant::now();
    for i in 0..calls {
        let x = &probes[i % probes.len()].1;
        let t0 = monotonic_ns();
        std::hint::black_box(p.gain(x)?);
        let _ = h.record((monotonic_ns() - t0).max(1));
    }
    Ok(Inference {
        us: Quantiles::from_histogram(&h, 1e3),
        mean_us: t.elapsed().as_secs_f64() * 1e6 / calls.max(1) as f64,
        load_validate_ms,
    })
}

/// Environment steps per second for `d` (proportional law, κ 0.5, Lissajous), and the
/// physics ticks per step.
fn env_throughput(cfg: &ar3n_core::Config, d: Duration) -> anyhow::Result<(f64, f64)> {
    let shape = ar3n_core::Shape::builtin("lissajous", cfg)?;
    let mut env = ar3n_core::Env::new(
        cfg,
        ar3n_core::AssistLaw::proportional(&cfg.assist),
        &shape,
        1,
    );
    let mut steps = 0u64;
    let mut episode = 1u64;
    let t = Instant::now();
    while t.elapsed() < d {
        for _ in 0..100 {
            let o = env.step(0.5);
            steps += 1;
            if o.completed || o.truncated {
                episode += 1;
                env.reset(&shape, episode);
            }
        }
    }
    let steps_per_s = steps as f64 / t.elapsed().as_secs_f64();
    let ticks_per_step = (cfg.env.physics_hz / cfg.env.control_hz.max(1)) as f64;
    Ok((steps_per_s, ticks_per_step))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let policy = args.system.policy_or_shipped()?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let out = std::fs::canonicalize(&args.out)?;
    let machine = ar3n_rt::machine::Machine::describe();
    eprintln!("machine: {}", machine.line());
    eprintln!(
        "1/5 the system beside cyclictest for {:?}, with {} hot-swaps",
        args.rt_for, args.swaps
    );
    let bench = RtBench {
        instance: args.instance.clone(),
        options: args.system.options(),
        duration: args.rt_for,
        swaps: args.swaps,
    };
    let rt = rt_run(&bench, &policy, &out)?;

    eprintln!("2/5 policy inference, {} calls", args.inferences);
    let cfg = crate::load_config(args.system.config.as_deref())?;
    let inf = inference(&policy, args.inferences)?;

    eprintln!("3/5 environment throughput for {:?}", args.env_for);
    let (env_steps_per_s, ticks_per_step) = env_throughput(&cfg, args.env_for)?;

    eprintln!("4/5 training speed, {} steps", args.train_steps);
    let shapes = ar3n_core::Shape::split(ar3n_core::shapes::Split::Train, &cfg)?;
    let params = ar3n_trainer::SacParams {
        steps: args.train_steps,
        ..Default::default()
    };
    let trained = ar3n_trainer::train(&cfg, &params, &shapes, 1, |_| {})?;

    let teach_training = if args.teach {
        eprintln!("4/5 (--teach) the teaching policy's training as shipped");
        let t = teach_training()?;
        Some((t.steps, t.wall_s))
    } else {
        None
    };

    eprintln!("5/5 the break's preparation: fit, fine-tune and gate for a personalised arm");
    let settings = ar3n_personal::Settings::load(args.personalisation.as_deref())?;
    let personalisation = personal::run(&cfg, &policy, &settings, &out)?;

    let report = Report {
        machine,
        rt,
        inference_us: inf.us,
        inference_mean_us: inf.mean_us,
        load_validate_ms: inf.load_validate_ms,
        env_steps_per_s,
        physics_ticks_per_s: env_steps_per_s * ticks_per_step,
        train_steps: trained.steps,
        train_updates: trained.updates,
        train_wall_s: trained.wall_s,
        teach_training,
        personalisation,
    };
    write_report(&out, &report)
}

/// `policies/ar3n-teach.onnx`'s training, with its own SAC settings and reward, in this
/// process (the file is not written).
fn teach_training() -> anyhow::Result<ar3n_trainer::Trained> {
    let dir = Path::new("policies");
    let cfg = crate::load_config(Some(&dir.join("ar3n-teach.config.toml")))?;
    let (text, origin) = ar3n_core::config::read_file(&dir.join("ar3n-teach.sac.toml"))?;
    let params: ar3n_trainer::SacParams = ar3n_core::config::parse_toml(&text, &origin)?;
    params.validate()?;
    let shapes = ar3n_core::Shape::split(ar3n_core::shapes::Split::Train, &cfg)?;
    Ok(ar3n_trainer::train(&cfg, &params, &shapes, 1, |_| {})?)
}

fn write_report(out: &Path, report: &Report) -> anyhow::Result<()> {
    let md = markdown::markdown(report);
    std::fs::write(out.join("bench.md"), &md)?;
    std::fs::write(
        out.join("bench.json"),
        serde_json::to_string_pretty(report)?,
    )?;
    println!("{md}");
    println!(
        "report: {} and {}",
        out.join("bench.md").display(),
        out.join("bench.json").display()
    );
    Ok(())
}
