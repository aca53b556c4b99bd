//! `ar3n bench`: the performance figures of `docs/PERFORMANCE.md`, side by side in one run.
//!
//! 1. The whole system on the simulated device (policy trials) for `--rt-for`, with
//!    `cyclictest` at the servo's priority and the device's interval on every CPU at the
//!    same time: device and servo loop timing, state-to-command and history-to-gain
//!    latency from the daemons' own statistics, and hot-swaps (a file renamed into the
//!    watched directory, to the first gain computed by it) during the run.
//! 2. Policy inference alone, environment throughput and training speed, in this process,
//!    one after another on an otherwise quiet system.
//!
//! Writes `bench.md` (tables ready for docs/PERFORMANCE.md) and `bench.json`.

use crate::up::{SystemArgs, prepare, read_stats, start_system};
use anyhow::{Context, bail};
use ar3n_msg::{Daemon, Percentiles, monotonic_ns, services};
use hdrhistogram::Histogram;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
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
    /// Where to write `bench.md` and `bench.json`.
    #[arg(long, default_value = "bench-report")]
    out: PathBuf,
    /// The instance name.
    #[arg(long, default_value = "bench")]
    instance: String,
}

const BENCH_SESSION: &str = r#"
seed = 5

[[trial]]
name = "policy"
shapes = "lissajous"
repetitions = 50
assistance = "policy"
"#;

#[derive(Debug, Clone, Copy, Default, Serialize)]
struct Row {
    p50: f64,
    p99: f64,
    p999: f64,
    max: f64,
    count: u64,
}

fn from_percentiles(p: &Percentiles) -> Row {
    Row {
        p50: p.p50 as f64 / 1e3,
        p99: p.p99 as f64 / 1e3,
        p999: p.p999 as f64 / 1e3,
        max: p.max as f64 / 1e3,
        count: p.count,
    }
}

fn from_histogram(h: &Histogram<u64>, scale: f64) -> Row {
    if h.is_empty() {
        return Row::default();
    }
    Row {
        p50: h.value_at_quantile(0.5) as f64 / scale,
        p99: h.value_at_quantile(0.99) as f64 / scale,
        p999: h.value_at_quantile(0.999) as f64 / scale,
        max: h.max() as f64 / scale,
        count: h.len(),
    }
}

#[derive(Debug, Clone, Serialize)]
struct RtResult {
    seconds: f64,
    fifo_priority: u32,
    cyclictest: Result<Vec<Row>, String>,
    rows: Vec<(String, Row)>,
    device_overruns: u64,
    servo_overruns: u64,
    servo_faults: u64,
    servo_fifo: u32,
    memory_locked: bool,
    swaps_ms: Vec<f64>,
    swap_failures: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
struct Report {
    machine: crate::machine::Machine,
    rt: RtResult,
    inference_us: Row,
    inference_mean_us: f64,
    load_validate_ms: f64,
    env_steps_per_s: f64,
    physics_ticks_per_s: f64,
    train_steps: u64,
    train_updates: u64,
    train_wall_s: f64,
}

/// Parses cyclictest's `--histogram` output: one row per µs bin, one column per CPU.
fn parse_cyclictest(text: &str) -> Result<Vec<Row>, String> {
    let mut hists: Vec<Histogram<u64>> = Vec::new();
    let mut maxes: Vec<u64> = Vec::new();
    let mut overflows: Vec<u64> = Vec::new();
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            maxes = rest
                .split_whitespace()
                .filter_map(|v| v.parse().ok())
                .collect();
        } else if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            overflows = rest
                .split_whitespace()
                .filter_map(|v| v.parse().ok())
                .collect();
        } else if line.starts_with(|c: char| c.is_ascii_digit()) {
            let mut f = line.split_whitespace();
            let Some(bin) = f.next().and_then(|b| b.parse::<u64>().ok()) else {
                continue;
            };
            for (i, c) in f.enumerate() {
                let n: u64 = c.parse().unwrap_or(0);
                if hists.len() <= i {
                    hists.push(Histogram::new_with_bounds(1, 10_000_000, 3).expect("bounds"));
                }
                if n > 0 {
                    let _ = hists[i].record_n(bin.max(1), n);
                }
            }
        }
    }
    if hists.is_empty() {
        return Err(format!(
            "no histogram in cyclictest's output: {}",
            text.lines().take(3).collect::<Vec<_>>().join(" / ")
        ));
    }
    Ok(hists
        .iter()
        .enumerate()
        .map(|(i, h)| {
            let mut r = from_histogram(h, 1.0);
            // Samples past the histogram's last bin count at the maximum.
            let over = overflows.get(i).copied().unwrap_or(0);
            r.count += over;
            if let Some(m) = maxes.get(i) {
                r.max = *m as f64;
            }
            r
        })
        .collect())
}

/// Hot-swaps: renames each file into the watched directory and waits for the first gain
/// computed by it.
fn swaps(
    instance: &ar3n_msg::Instance,
    dir: &Path,
    files: &[(u64, Vec<u8>)],
    n: usize,
) -> anyhow::Result<(Vec<f64>, Vec<String>)> {
    let node = ar3n_msg::node(instance, "bench-swap")?;
    let gains = services::GAIN.subscriber(&node)?;
    let mut times = Vec::new();
    let mut failures = Vec::new();
    for k in 0..n {
        let (id, bytes) = &files[(k + 1) % files.len()];
        let file = dir.join(format!("bench-swap-{k}.onnx"));
        while gains.receive().ok().flatten().is_some() {}
        let t0 = monotonic_ns();
        ar3n_policy::write_file(&file, bytes)?;
        let deadline = Instant::now() + Duration::from_secs(3);
        let mut got = None;
        while Instant::now() < deadline && got.is_none() {
            while let Ok(Some(g)) = gains.receive() {
                if g.payload().policy_id == *id && g.payload().t_ns >= t0 {
                    got = Some(g.payload().t_ns);
                }
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        match got {
            Some(t) => times.push((t - t0) as f64 / 1e6),
            None => failures.push(format!("swap {k}: no gain from {:016x} within 3 s", id)),
        }
        std::thread::sleep(Duration::from_millis(300));
    }
    Ok((times, failures))
}

fn rt_run(args: &Args, policy: &Path, out: &Path) -> anyhow::Result<RtResult> {
    let instance = ar3n_msg::Instance::new(&args.instance)?;
    instance.create_dirs()?;
    let session = out.join("bench-session.toml");
    std::fs::write(&session, BENCH_SESSION)?;
    let prepared = prepare(
        &args
            .system
            .plan(&args.instance, Some(&session), Some(policy)),
    )?;
    let cfg = prepared.cfg.clone();
    let priority = cfg.servo.rt.fifo_priority;
    let interval_us = 1_000_000 / cfg.env.physics_hz.max(1);
    let secs = args.rt_for.as_secs().max(1);
    let ct_out = out.join("cyclictest.txt");
    let cyclictest = std::process::Command::new("cyclictest")
        .args([
            "--mlockall",
            "--smp",
            &format!("--priority={priority}"),
            &format!("--interval={interval_us}"),
            "--distance=0",
            &format!("--duration={secs}"),
            "--histogram=20000",
            "--quiet",
        ])
        .stdout(std::fs::File::create(&ct_out)?)
        .stderr(std::process::Stdio::null())
        .spawn();
    let stop = AtomicBool::new(false);
    let mut sup = start_system(&prepared, &stop)?;
    let started = Instant::now();
    let good = std::fs::read(policy)?;
    let example =
        ar3n_policy::writer::seeded_mlp(&[25, 32, 32, 32, 1], 7, ar3n_policy::writer::Head::Kappa)
            .to_onnx()?;
    let files = vec![
        (ar3n_policy::policy_id(&good), good),
        (ar3n_policy::policy_id(&example), example),
    ];
    // Swaps in the middle of the run, once trials are going.
    std::thread::sleep(args.rt_for.mul_f64(0.3).min(Duration::from_secs(10)));
    let dir = instance.run_dir().join("policies");
    let (swaps_ms, swap_failures) = swaps(&instance, &dir, &files, args.swaps)?;
    while started.elapsed() < args.rt_for {
        if let crate::supervise::Poll::Failed(f) = sup.poll() {
            sup.stop_all();
            bail!("the system failed during the bench: {f}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    sup.stop_all();
    let cyclictest = match cyclictest {
        Ok(mut c) => {
            let _ = c.wait();
            parse_cyclictest(&std::fs::read_to_string(&ct_out).unwrap_or_default())
        }
        Err(e) => Err(format!(
            "cyclictest could not run ({e}); install rt-tests (`apt-get install rt-tests`)"
        )),
    };
    let run_dir = instance.run_dir();
    let (dev, servo, pol) = (
        read_stats(run_dir, Daemon::Device),
        read_stats(run_dir, Daemon::Servo),
        read_stats(run_dir, Daemon::Policy),
    );
    let (Some(dev), Some(servo), Some(pol)) = (dev, servo, pol) else {
        bail!(
            "the daemons' statistics are missing from {}: did they stop cleanly?",
            run_dir.display()
        );
    };
    let rows = vec![
        (
            "device wake latency (after its deadline)".to_string(),
            from_percentiles(&dev.wake_latency),
        ),
        (
            "device period jitter (abs(Δt − 1 ms))".into(),
            from_percentiles(&dev.period_jitter),
        ),
        (
            "servo wake (device publish → servo wakes)".into(),
            from_percentiles(&servo.wake_latency),
        ),
        (
            "servo period jitter".into(),
            from_percentiles(&servo.period_jitter),
        ),
        ("servo compute".into(), from_percentiles(&servo.compute)),
        (
            "state-to-command (device publish → command sent)".into(),
            from_percentiles(&servo.latency),
        ),
        (
            "policy inference in the daemon".into(),
            from_percentiles(&pol.compute),
        ),
        (
            "history-to-gain (task publish → gain sent)".into(),
            from_percentiles(&pol.latency),
        ),
    ];
    drop(prepared);
    instance.remove_resources();
    Ok(RtResult {
        seconds: started.elapsed().as_secs_f64(),
        fifo_priority: priority as u32,
        cyclictest,
        rows,
        device_overruns: dev.overruns,
        servo_overruns: servo.overruns,
        servo_faults: servo.faults,
        servo_fifo: servo.fifo_priority,
        memory_locked: servo.memory_locked == 1,
        swaps_ms,
        swap_failures,
    })
}

pub fn run(args: Args) -> anyhow::Result<()> {
    // Training speed as `ar3n train` runs it.
    crate::train::one_rayon_thread();
    let policy = args.system.policy_or_shipped()?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let out = std::fs::canonicalize(&args.out)?;
    let machine = crate::machine::Machine::describe();
    eprintln!("machine: {}", machine.line());
    eprintln!(
        "1/4 the system beside cyclictest for {:?}, with {} hot-swaps",
        args.rt_for, args.swaps
    );
    let rt = rt_run(&args, &policy, &out)?;

    eprintln!("2/4 policy inference, {} calls", args.inferences);
    let cfg = crate::load_config(args.system.config.as_deref())?;
    let t = Instant::now();
    let mut p = ar3n_policy::Policy::load_file(&policy, &ar3n_policy::Limits::default())?;
    let load_validate_ms = t.elapsed().as_secs_f64() * 1e3;
    let probes = ar3n_policy::probes();
    let mut h = Histogram::<u64>::new_with_bounds(1, 1_000_000_000, 3).expect("bounds");
    let t = Instant::now();
    for i in 0..args.inferences {
        let x = &probes[i % probes.len()].1;
        let t0 = monotonic_ns();
        std::hint::black_box(p.gain(x)?);
        let _ = h.record((monotonic_ns() - t0).max(1));
    }
    let inference_mean_us = t.elapsed().as_secs_f64() * 1e6 / args.inferences.max(1) as f64;
    let inference_us = from_histogram(&h, 1e3);

    eprintln!("3/4 environment throughput for {:?}", args.env_for);
    let shape = ar3n_core::Shape::builtin("lissajous", &cfg)?;
    let mut env = ar3n_core::Env::new(
        &cfg,
        ar3n_core::AssistLaw::proportional(&cfg.assist),
        &shape,
        1,
    );
    let mut steps = 0u64;
    let mut episode = 1u64;
    let t = Instant::now();
    while t.elapsed() < args.env_for {
        for _ in 0..100 {
            let o = env.step(0.5);
            steps += 1;
            if o.completed || o.truncated {
                episode += 1;
                env.reset(&shape, episode);
            }
        }
    }
    let env_steps_per_s = steps as f64 / t.elapsed().as_secs_f64();
    let ticks_per_step = (cfg.env.physics_hz / cfg.env.control_hz.max(1)) as f64;

    eprintln!("4/4 training speed, {} steps", args.train_steps);
    let shapes = ar3n_core::Shape::split(ar3n_core::shapes::Split::Train, &cfg)?;
    let params = ar3n_trainer::SacParams {
        steps: args.train_steps,
        ..Default::default()
    };
    let trained = ar3n_trainer::train(&cfg, &params, &shapes, 1, |_| {})?;

    let report = Report {
        machine,
        rt,
        inference_us,
        inference_mean_us,
        load_validate_ms,
        env_steps_per_s,
        physics_ticks_per_s: env_steps_per_s * ticks_per_step,
        train_steps: trained.steps,
        train_updates: trained.updates,
        train_wall_s: trained.wall_s,
    };
    let md = markdown(&report);
    std::fs::write(out.join("bench.md"), &md)?;
    std::fs::write(
        out.join("bench.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    println!("{md}");
    println!(
        "report: {} and {}",
        out.join("bench.md").display(),
        out.join("bench.json").display()
    );
    Ok(())
}

fn row(s: &mut String, name: &str, r: &Row) {
    let _ = writeln!(
        s,
        "| {name} | {:.0} | {:.0} | {:.0} | {:.0} | {} |",
        r.p50, r.p99, r.p999, r.max, r.count
    );
}

fn markdown(r: &Report) -> String {
    let mut s = String::new();
    let m = &r.machine;
    let _ = writeln!(s, "## `ar3n bench` run\n");
    let _ = writeln!(s, "Machine: {}.\n", m.line());
    let rt = &r.rt;
    let _ = writeln!(
        s,
        "### Loop timing beside cyclictest ({:.0} s, FIFO {}, 1 ms)\n",
        rt.seconds, rt.fifo_priority
    );
    let _ = writeln!(
        s,
        "The system ran policy trials on the Lissajous shape while `cyclictest --mlockall --smp \
         --priority={} --interval=1000 --distance=0` ran on every CPU. Servo: SCHED_FIFO {}, memory \
         locked {}.\n",
        rt.fifo_priority,
        if rt.servo_fifo > 0 {
            rt.servo_fifo.to_string()
        } else {
            "refused".into()
        },
        rt.memory_locked
    );
    let _ = writeln!(s, "| loop (µs) | p50 | p99 | p99.9 | max | samples |");
    let _ = writeln!(s, "| --- | --- | --- | --- | --- | --- |");
    match &rt.cyclictest {
        Ok(cpus) => {
            for (i, c) in cpus.iter().enumerate() {
                row(&mut s, &format!("cyclictest CPU {i} (wake latency)"), c);
            }
        }
        Err(e) => {
            let _ = writeln!(s, "| cyclictest: {e} | | | | | |");
        }
    }
    for (name, x) in &rt.rows {
        row(&mut s, name, x);
    }
    let _ = writeln!(
        s,
        "\nDevice overruns {}; servo overruns {}, faults {}.",
        rt.device_overruns, rt.servo_overruns, rt.servo_faults
    );
    if let Ok(cpus) = &rt.cyclictest
        && let Some(worst) = cpus.iter().map(|c| c.p999).reduce(f64::max)
        && worst > 0.0
    {
        let jitter = rt
            .rows
            .iter()
            .find(|(n, _)| n == "servo period jitter")
            .map_or(0.0, |x| x.1.p999);
        let _ = writeln!(
            s,
            "Servo period jitter p99.9 / cyclictest's worst CPU p99.9: {:.2}.",
            jitter / worst
        );
    }
    let mut sw = rt.swaps_ms.clone();
    sw.sort_by(f64::total_cmp);
    let _ = writeln!(s, "\n### Policy\n");
    let _ = writeln!(s, "| measure | p50 | p99 | p99.9 | max | n |");
    let _ = writeln!(s, "| --- | --- | --- | --- | --- | --- |");
    let i = &r.inference_us;
    let _ = writeln!(
        s,
        "| inference alone, µs (mean {:.1}) | {:.1} | {:.1} | {:.1} | {:.0} | {} |",
        r.inference_mean_us, i.p50, i.p99, i.p999, i.max, i.count
    );
    if sw.is_empty() {
        let _ = writeln!(s, "| hot-swap: no swap completed | | | | | |");
    } else {
        let q = |f: f64| sw[((sw.len() - 1) as f64 * f).round() as usize];
        let _ = writeln!(
            s,
            "| hot-swap, file renamed in → first gain from it, ms | {:.1} | {:.1} | — | {:.1} | {} |",
            q(0.5),
            q(0.99),
            sw[sw.len() - 1],
            sw.len()
        );
    }
    for f in &rt.swap_failures {
        let _ = writeln!(s, "\nFailed: {f}");
    }
    let _ = writeln!(
        s,
        "\nLoading and validating the policy file: {:.1} ms.",
        r.load_validate_ms
    );
    let _ = writeln!(s, "\n### Environment and training\n");
    let _ = writeln!(s, "| measure | value |");
    let _ = writeln!(s, "| --- | --- |");
    let _ = writeln!(
        s,
        "| environment steps/s (proportional law, κ 0.5, Lissajous) | {:.0} |",
        r.env_steps_per_s
    );
    let _ = writeln!(
        s,
        "| physics ticks/s | {:.2} M |",
        r.physics_ticks_per_s / 1e6
    );
    let _ = writeln!(
        s,
        "| training, paper settings: {} steps, {} updates | {:.1} s, {:.0} steps/s |",
        r.train_steps,
        r.train_updates,
        r.train_wall_s,
        r.train_steps as f64 / r.train_wall_s
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cyclictest_histograms_give_percentiles_and_the_reported_max() {
        let mut text = String::from("# /dev/cpu_dma_latency set to 0us\n");
        for bin in 0..100u64 {
            let (a, b) = if bin == 10 {
                (980, 990)
            } else if bin == 50 {
                (10, 9)
            } else {
                (0, 0)
            };
            text.push_str(&format!("{bin:06} {a:06}\t{b:06}\n"));
        }
        text.push_str("# Total: 000990 000999\n# Min Latencies: 00010 00010\n");
        text.push_str("# Max Latencies: 00050 00250\n# Histogram Overflows: 00000 00001\n");
        let rows = parse_cyclictest(&text).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].count, 990);
        assert!((rows[0].p50 - 10.0).abs() < 0.5 && (rows[0].p999 - 50.0).abs() < 0.5);
        assert_eq!(rows[1].count, 1000);
        assert_eq!(rows[1].max, 250.0);
        assert!(parse_cyclictest("cyclictest: command not found").is_err());
    }
}
