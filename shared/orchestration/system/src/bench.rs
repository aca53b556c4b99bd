//! The bench's system run (`ar3n bench`, part 1): the daemons on the simulated device
//! beside cyclictest, with hot-swaps during the run; loop timing from the daemons' own
//! statistics.

use crate::measure::Quantiles;
use crate::{SystemOptions, prepare, read_stats, start_system};
use ar3n_msg::{Daemon, Instance, LoopStatus, monotonic_ns, services};
use hdrhistogram::Histogram;
use serde::Serialize;
use std::fmt;
use std::path::Path;
use std::process::Child;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// The bench's system run failed: what it was doing and why.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Instance(#[from] ar3n_msg::InstanceError),
    #[error(transparent)]
    Prepare(#[from] crate::PrepareError),
    #[error(transparent)]
    NotStarted(#[from] crate::NotStarted),
    #[error(transparent)]
    Node(#[from] ar3n_msg::NodeError),
    #[error(transparent)]
    Port(#[from] ar3n_msg::PortError),
    #[error("{what} {}", path.display())]
    Io {
        what: &'static str,
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write the seeded example policy the swaps alternate with")]
    Example(#[source] ar3n_policy::writer::WriteError),
    #[error("the system failed during the bench: {0}")]
    Failed(String),
    #[error("the daemons' statistics are missing from {}: did they stop cleanly?", .0.display())]
    NoStats(std::path::PathBuf),
}

fn io(what: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> BenchError {
    let path = path.to_owned();
    move |source| BenchError::Io { what, path, source }
}

const BENCH_SESSION: &str = r#"
seed = 5

[[trial]]
name = "policy"
shapes = "lissajous"
repetitions = 50
assistance = "policy"
"#;

#[derive(Debug, Serialize)]
pub struct RtResult {
    pub seconds: f64,
    pub fifo_priority: u32,
    pub cyclictest: Result<Vec<Quantiles>, CyclictestError>,
    pub rows: Vec<(String, Quantiles)>,
    pub device_overruns: u64,
    pub servo_overruns: u64,
    pub servo_faults: u64,
    pub servo_fifo: u32,
    pub memory_locked: bool,
    pub swaps_ms: Vec<f64>,
    pub swap_failures: Vec<String>,
}

/// Why there are no cyclictest figures. Written to `bench.json` as its message.
#[derive(Debug)]
pub enum CyclictestError {
    /// cyclictest could not be started.
    NotRun(std::io::Error),
    /// Its output held no histogram: its first lines, joined.
    NoHistogram { head: String },
}

impl fmt::Display for CyclictestError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CyclictestError::NotRun(e) => write!(
                f,
                "cyclictest could not run ({e}); install rt-tests (`apt-get install rt-tests`)"
            ),
            CyclictestError::NoHistogram { head } => {
                write!(f, "no histogram in cyclictest's output: {head}")
            }
        }
    }
}

impl std::error::Error for CyclictestError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            CyclictestError::NotRun(e) => Some(e),
            CyclictestError::NoHistogram { .. } => None,
        }
    }
}

impl Serialize for CyclictestError {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

/// Parses cyclictest's `--histogram` output: one row per µs bin, one column per CPU.
pub fn parse_cyclictest(text: &str) -> Result<Vec<Quantiles>, CyclictestError> {
    let mut hists: Vec<Histogram<u64>> = Vec::new();
    let mut maxes: Vec<u64> = Vec::new();
    let mut overflows: Vec<u64> = Vec::new();
    let numbers = |rest: &str| -> Vec<u64> {
        rest.split_whitespace()
            .filter_map(|v| v.parse().ok())
            .collect()
    };
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            maxes = numbers(rest);
        } else if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            overflows = numbers(rest);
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
        return Err(CyclictestError::NoHistogram {
            head: text.lines().take(3).collect::<Vec<_>>().join(" / "),
        });
    }
    Ok(hists
        .iter()
        .enumerate()
        .map(|(i, h)| {
            let mut r = Quantiles::from_histogram(h, 1.0);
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

/// cyclictest at the servo's priority and the device's interval on every CPU for `d`,
/// writing its histogram to `out`.
fn start_cyclictest(
    cfg: &ar3n_config::SystemConfig,
    d: Duration,
    out: &Path,
) -> Result<std::io::Result<Child>, BenchError> {
    let priority = cfg.servo.rt.fifo_priority;
    let interval_us = 1_000_000 / cfg.env.physics_hz.max(1);
    let secs = d.as_secs().max(1);
    Ok(std::process::Command::new("cyclictest")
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
        .stdout(std::fs::File::create(out).map_err(io("cannot create cyclictest's output", out))?)
        .stderr(std::process::Stdio::null())
        .spawn())
}

/// Waits for cyclictest to end and reads its figures.
fn finish_cyclictest(
    child: std::io::Result<Child>,
    out: &Path,
) -> Result<Vec<Quantiles>, CyclictestError> {
    let mut c = child.map_err(CyclictestError::NotRun)?;
    let _ = c.wait();
    parse_cyclictest(&std::fs::read_to_string(out).unwrap_or_default())
}

/// Hot-swaps: renames each file into the watched directory and waits for the first gain
/// computed by it.
fn swaps(
    instance: &Instance,
    dir: &Path,
    files: &[(u64, Vec<u8>)],
    n: usize,
) -> Result<(Vec<f64>, Vec<String>), BenchError> {
    let node = ar3n_msg::node(instance, "bench-swap")?;
    let gains = services::GAIN.subscriber(&node)?;
    let mut times = Vec::new();
    let mut failures = Vec::new();
    for k in 0..n {
        let (id, bytes) = &files[(k + 1) % files.len()];
        let file = dir.join(format!("bench-swap-{k}.onnx"));
        while gains.receive().ok().flatten().is_some() {}
        let t0 = monotonic_ns();
        ar3n_policy::write_file(&file, bytes)
            .map_err(io("cannot write the swapped policy", &file))?;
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

/// The two policies the swaps alternate between: the one under test and a seeded example.
fn swap_files(policy: &Path) -> Result<Vec<(u64, Vec<u8>)>, BenchError> {
    let good = std::fs::read(policy).map_err(io("cannot read the policy", policy))?;
    let example =
        ar3n_policy::writer::seeded_mlp(&[25, 32, 32, 32, 1], 7, ar3n_policy::writer::Head::Kappa)
            .to_onnx()
            .map_err(BenchError::Example)?;
    Ok(vec![
        (ar3n_policy::policy_id(&good), good),
        (ar3n_policy::policy_id(&example), example),
    ])
}

/// The statistics of the device, servo and policy daemons after the run.
struct LoopStats {
    device: LoopStatus,
    servo: LoopStatus,
    policy: LoopStatus,
}

impl LoopStats {
    fn read(run_dir: &Path) -> Result<LoopStats, BenchError> {
        let (dev, servo, pol) = (
            read_stats(run_dir, Daemon::Device),
            read_stats(run_dir, Daemon::Servo),
            read_stats(run_dir, Daemon::Policy),
        );
        let (Some(device), Some(servo), Some(policy)) = (dev, servo, pol) else {
            return Err(BenchError::NoStats(run_dir.to_owned()));
        };
        Ok(LoopStats {
            device,
            servo,
            policy,
        })
    }

    /// The loop-timing table's rows, in µs.
    fn rows(&self) -> Vec<(String, Quantiles)> {
        let (dev, servo, pol) = (&self.device, &self.servo, &self.policy);
        let q = Quantiles::from_percentiles;
        [
            (
                "device wake latency (after its deadline)",
                q(&dev.wake_latency),
            ),
            (
                "device period jitter (abs(Δt − 1 ms))",
                q(&dev.period_jitter),
            ),
            (
                "servo wake (device publish → servo wakes)",
                q(&servo.wake_latency),
            ),
            ("servo period jitter", q(&servo.period_jitter)),
            ("servo compute", q(&servo.compute)),
            (
                "state-to-command (device publish → command sent)",
                q(&servo.latency),
            ),
            ("policy inference in the daemon", q(&pol.compute)),
            (
                "history-to-gain (task publish → gain sent)",
                q(&pol.latency),
            ),
        ]
        .map(|(name, row)| (name.to_string(), row))
        .to_vec()
    }
}

/// What the system run is given.
#[derive(Debug, Clone)]
pub struct RtBench {
    pub instance: String,
    pub options: SystemOptions,
    /// How long the system runs beside cyclictest.
    pub duration: Duration,
    /// Hot-swaps during the run.
    pub swaps: usize,
}

/// Runs the system with `policy` for `bench.duration`, cyclictest beside it; its session,
/// cyclictest's output and the run's files go to `out`.
pub fn rt_run(bench: &RtBench, policy: &Path, out: &Path) -> Result<RtResult, BenchError> {
    let instance = Instance::new(&bench.instance)?;
    instance.create_dirs()?;
    let session = out.join("bench-session.toml");
    std::fs::write(&session, BENCH_SESSION)
        .map_err(io("cannot write the bench's session", &session))?;
    let mut plan = bench
        .options
        .plan(&bench.instance, Some(&session), Some(policy));
    plan.web_listen = plan.web_listen.or(Some(crate::ANY_PORT));
    let prepared = prepare(&plan)?;
    let priority = prepared.cfg.servo.rt.fifo_priority;
    let ct_out = out.join("cyclictest.txt");
    let cyclictest = start_cyclictest(&prepared.cfg, bench.duration, &ct_out)?;
    let stop = AtomicBool::new(false);
    let mut sup = start_system(&prepared, &stop)?;
    let started = Instant::now();
    let files = swap_files(policy)?;
    // Swaps in the middle of the run, once trials are going.
    std::thread::sleep(bench.duration.mul_f64(0.3).min(Duration::from_secs(10)));
    let dir = instance.run_dir().join("policies");
    let (swaps_ms, swap_failures) = swaps(&instance, &dir, &files, bench.swaps)?;
    while started.elapsed() < bench.duration {
        if let crate::Poll::Failed(f) = sup.poll() {
            sup.stop_all();
            return Err(BenchError::Failed(f.to_string()));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    sup.stop_all();
    let cyclictest = finish_cyclictest(cyclictest, &ct_out);
    let stats = LoopStats::read(instance.run_dir())?;
    drop(prepared);
    instance.remove_resources();
    Ok(RtResult {
        seconds: started.elapsed().as_secs_f64(),
        fifo_priority: priority as u32,
        cyclictest,
        rows: stats.rows(),
        device_overruns: stats.device.overruns,
        servo_overruns: stats.servo.overruns,
        servo_faults: stats.servo.faults,
        servo_fifo: stats.servo.fifo_priority,
        memory_locked: stats.servo.memory_locked == 1,
        swaps_ms,
        swap_failures,
    })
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
    }

    #[test]
    fn output_without_a_histogram_is_a_typed_error_with_its_first_lines() {
        let e =
            parse_cyclictest("cyclictest: command not found\nsecond\nthird\nfourth").unwrap_err();
        assert!(
            matches!(&e, CyclictestError::NoHistogram { head }
                if head == "cyclictest: command not found / second / third"),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            "no histogram in cyclictest's output: cyclictest: command not found / second / third"
        );
    }

    #[test]
    fn a_missing_cyclictest_says_what_to_install_and_serializes_as_its_message() {
        let e = finish_cyclictest(
            Err(std::io::Error::from(std::io::ErrorKind::NotFound)),
            Path::new("/nonexistent"),
        )
        .unwrap_err();
        let words = e.to_string();
        assert!(
            words.starts_with("cyclictest could not run (entity not found)"),
            "{words}"
        );
        assert!(words.ends_with("install rt-tests (`apt-get install rt-tests`)"));
        // bench.json keeps the shape it had with a String error.
        let r: Result<Vec<Quantiles>, CyclictestError> = Err(e);
        assert_eq!(
            serde_json::to_value(&r).unwrap(),
            serde_json::json!({ "Err": words })
        );
    }
}
