//! `ar3n soak`: the whole system under fire, headless, with a report and invariants.
//!
//! Sessions run in a loop on the simulated device while a schedule injects faults one at
//! a time (kill -9 of each daemon in turn, SIGSTOP/SIGCONT of the policy daemon, bad
//! policy files, CPU load) and swaps the policy at an interval. A monitor node watches
//! every device state and servo cycle, timestamps each fault's safe state and recovery by
//! the samples' own clocks, and checks the invariants; resources are sampled from /proc.
//! The exit status is non-zero when any invariant broke.

use crate::supervise::{EventKind, Poll};
use crate::up::{SystemArgs, prepare, start_system, stop_on_signals};
use anyhow::{Context, bail};
use ar3n_msg::{
    Assistance, Daemon, DeviceState, Instance, Phase, PolicyState, ServoFlags, ServoTelemetry,
    Trial, monotonic_ns, services,
};
use ar3n_session::TrialSummary;
use hdrhistogram::Histogram;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// `--policy` as this command uses it.
const POLICY_HELP: &str =
    "The policy to start with (a copy of it is the swap partner); default: the shipped one";

#[derive(clap::Args)]
#[command(mut_arg("policy", |a| a.help(POLICY_HELP)))]
pub struct Args {
    #[command(flatten)]
    system: SystemArgs,
    /// How long to run (e.g. `10m`, `1h`).
    #[arg(long, value_parser = humantime::parse_duration, default_value = "10m")]
    duration: Duration,
    /// Length of one report window.
    #[arg(long, value_parser = humantime::parse_duration, default_value = "30s")]
    window: Duration,
    /// Time from one fault's recovery to the next fault.
    #[arg(long, value_parser = humantime::parse_duration, default_value = "20s")]
    fault_every: Duration,
    /// Interval between policy swaps.
    #[arg(long, value_parser = humantime::parse_duration, default_value = "45s")]
    swap_every: Duration,
    /// How long the policy daemon stays stopped (SIGSTOP) before SIGCONT.
    #[arg(long, value_parser = humantime::parse_duration, default_value = "1s")]
    stop_for: Duration,
    /// How long the CPU-load fault keeps every core busy.
    #[arg(long, value_parser = humantime::parse_duration, default_value = "15s")]
    load_for: Duration,
    /// The faults to rotate through, comma-separated (default: all, in this order):
    /// kill-servo, stop-policy, kill-device, bad-policy, kill-task, cpu-load, kill-policy.
    #[arg(long)]
    faults: Option<String>,
    /// Where to write `soak.json`, `summary.txt` and the sessions' summaries.
    #[arg(long, default_value = "soak-report")]
    out: PathBuf,
    /// Session file run in a loop; default: policy, ER and constant-gain trials.
    #[arg(long)]
    session: Option<PathBuf>,
    /// The instance name.
    #[arg(long, default_value = "soak")]
    instance: String,
}

const SOAK_SESSION: &str = r#"
seed = 3

[[trial]]
name = "policy"
shapes = "triangle"
assistance = "policy"

[[trial]]
name = "error reduction"
shapes = "triangle"
assistance = "er"

[[trial]]
name = "policy"
shapes = "lissajous"
assistance = "policy"

[[trial]]
name = "constant gain"
shapes = "triangle"
assistance = "const:0.5"
"#;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
enum FaultKind {
    KillServo,
    StopPolicy,
    KillDevice,
    BadPolicy,
    KillTask,
    CpuLoad,
    KillPolicy,
}

impl FaultKind {
    const ALL: [FaultKind; 7] = [
        FaultKind::KillServo,
        FaultKind::StopPolicy,
        FaultKind::KillDevice,
        FaultKind::BadPolicy,
        FaultKind::KillTask,
        FaultKind::CpuLoad,
        FaultKind::KillPolicy,
    ];

    fn name(self) -> &'static str {
        match self {
            FaultKind::KillServo => "kill-servo",
            FaultKind::StopPolicy => "stop-policy",
            FaultKind::KillDevice => "kill-device",
            FaultKind::BadPolicy => "bad-policy",
            FaultKind::KillTask => "kill-task",
            FaultKind::CpuLoad => "cpu-load",
            FaultKind::KillPolicy => "kill-policy",
        }
    }

    fn parse(s: &str) -> anyhow::Result<FaultKind> {
        FaultKind::ALL
            .into_iter()
            .find(|k| k.name() == s.trim())
            .with_context(|| {
                format!(
                    "unknown fault `{s}`; the faults are {}",
                    FaultKind::ALL.map(|k| k.name()).join(", ")
                )
            })
    }

    fn daemon(self) -> Option<Daemon> {
        match self {
            FaultKind::KillServo => Some(Daemon::Servo),
            FaultKind::KillDevice => Some(Daemon::Device),
            FaultKind::KillTask => Some(Daemon::Task),
            FaultKind::KillPolicy | FaultKind::StopPolicy | FaultKind::BadPolicy => {
                Some(Daemon::Policy)
            }
            FaultKind::CpuLoad => None,
        }
    }

    /// What "safe" means after this fault.
    fn safe_state(self) -> &'static str {
        match self {
            FaultKind::KillServo => "the device applies zero force (its commands expired)",
            FaultKind::KillDevice => "the servo commands zero force (stale device)",
            FaultKind::KillTask => "the servo commands zero force (no live task)",
            FaultKind::KillPolicy | FaultKind::StopPolicy => {
                "κ ramping to zero in a policy trial (the gain is stale)"
            }
            FaultKind::BadPolicy => "every bad file refused, the running policy kept",
            FaultKind::CpuLoad => "—",
        }
    }
}

#[derive(Debug, Clone, Copy, Default, Serialize)]
struct Pcts {
    p50: f64,
    p99: f64,
    p999: f64,
    max: f64,
    count: u64,
}

fn pcts_us(h: &Histogram<u64>) -> Pcts {
    if h.is_empty() {
        return Pcts::default();
    }
    let q = |x: f64| h.value_at_quantile(x) as f64 / 1e3;
    Pcts {
        p50: q(0.5),
        p99: q(0.99),
        p999: q(0.999),
        max: h.max() as f64 / 1e3,
        count: h.len(),
    }
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds")
}

/// What the monitor accumulates for one window.
struct WindowAcc {
    wake: Histogram<u64>,
    s2c: Histogram<u64>,
    cycles: u64,
    missed_states: u64,
    max_force: f64,
    stale_gain_cycles: u64,
}

impl WindowAcc {
    fn new() -> WindowAcc {
        WindowAcc {
            wake: histogram(),
            s2c: histogram(),
            cycles: 0,
            missed_states: 0,
            max_force: 0.0,
            stale_gain_cycles: 0,
        }
    }
}

/// A fault being followed: set by the main loop, timestamped by the monitor.
#[derive(Clone, Copy)]
struct Watch {
    kind: FaultKind,
    since_ns: u64,
    /// Samples from this time on count for recovery (0: not yet: the daemon is still down).
    resume_ns: u64,
    safe_ns: Option<u64>,
    recovered_ns: Option<u64>,
    rejected_before: u64,
    active_before: u64,
}

struct Mon {
    win: WindowAcc,
    trial: Option<Trial>,
    policy: Option<PolicyState>,
    /// Monotonic time the newest policy state or gain was received.
    servo_status: BTreeMap<u32, u64>,
    overruns: u64,
    servo_dead_since: Option<u64>,
    force_expiry_ns: u64,
    watch: Option<Watch>,
    violations: Vec<String>,
    nonfinite: u64,
    latest_tel: Option<ServoTelemetry>,
    alive: bool,
}

impl Mon {
    fn violation(&mut self, v: String) {
        if self.violations.len() < 50 {
            tracing::error!("invariant broken: {v}");
            self.violations.push(v);
        }
    }

    fn on_state(&mut self, s: &DeviceState) {
        let finite = s
            .position
            .iter()
            .chain(&s.velocity)
            .chain(&s.force)
            .all(|x| x.is_finite());
        if !finite {
            self.nonfinite += 1;
            self.violation(format!("non-finite device state {s:?}"));
        }
        let f = s.force[0].hypot(s.force[1]);
        if let Some(dead) = self.servo_dead_since
            && s.t_ns > dead + self.force_expiry_ns
            && f > 0.0
        {
            self.violation(format!(
                "the device applied {f:.3} N {:.1} ms after the servo died (expiry {:.1} ms)",
                (s.t_ns - dead) as f64 / 1e6,
                self.force_expiry_ns as f64 / 1e6
            ));
        }
        if let Some(w) = self.watch.as_mut()
            && w.kind == FaultKind::KillServo
            && w.safe_ns.is_none()
            && s.t_ns >= w.since_ns
            && f == 0.0
        {
            w.safe_ns = Some(s.t_ns);
        }
    }

    fn on_telemetry(&mut self, t: &ServoTelemetry) {
        let finite = [
            t.error_cm,
            t.progress_cm,
            t.kappa,
            t.gain_n_per_cm,
            t.moved_cm,
            t.force[0],
            t.force[1],
            t.position[0],
            t.position[1],
            t.target[0],
            t.target[1],
        ]
        .iter()
        .all(|x| x.is_finite());
        if !finite {
            self.nonfinite += 1;
            self.violation(format!("non-finite servo telemetry {t:?}"));
        }
        let w = &mut self.win;
        w.cycles += 1;
        let _ = w.wake.record(t.wake_latency_ns.max(1));
        if t.state_to_command_ns > 0 {
            let _ = w.s2c.record(t.state_to_command_ns);
        }
        if let Some(prev) = self.latest_tel
            && t.state_seq > prev.state_seq + 1
            && t.seq == prev.seq + 1
        {
            w.missed_states += t.state_seq - prev.state_seq - 1;
        }
        let f = t.force[0].hypot(t.force[1]);
        w.max_force = w.max_force.max(f);
        if t.flags().contains(ServoFlags::STALE_GAIN) {
            w.stale_gain_cycles += 1;
        }
        self.latest_tel = Some(*t);
        let policy_trial = self.trial.is_some_and(|tr| {
            tr.phase() == Some(Phase::Running) && tr.assistance() == Some(Assistance::Policy)
        });
        let Some(wt) = self.watch.as_mut() else {
            return;
        };
        if t.t_ns < wt.since_ns {
            return;
        }
        if wt.safe_ns.is_none() {
            let safe = match wt.kind {
                FaultKind::KillDevice => t.flags().contains(ServoFlags::STALE_DEVICE) && f == 0.0,
                FaultKind::KillTask => {
                    f == 0.0
                        && t.flags()
                            .intersects(ServoFlags::STALE_TASK | ServoFlags::NO_TRIAL)
                }
                // The servo stops using the last gain: κ ramps to zero from here.
                FaultKind::KillPolicy | FaultKind::StopPolicy => {
                    !policy_trial || t.flags().contains(ServoFlags::STALE_GAIN)
                }
                _ => false,
            };
            if safe {
                wt.safe_ns = Some(t.t_ns);
            }
        }
        let healthy = !t.flags().intersects(
            ServoFlags::FAULT
                | ServoFlags::STALE_DEVICE
                | ServoFlags::STALE_TASK
                | ServoFlags::NO_TRIAL,
        );
        if wt.recovered_ns.is_none()
            && wt.resume_ns != 0
            && t.t_ns >= wt.resume_ns
            && healthy
            && matches!(
                wt.kind,
                FaultKind::KillDevice | FaultKind::KillServo | FaultKind::KillTask
            )
        {
            wt.recovered_ns = Some(t.t_ns);
        }
    }

    fn on_policy_activity(&mut self, now: u64) {
        let Some(wt) = self.watch.as_mut() else {
            return;
        };
        let active = self.policy.map_or(0, |p| p.active_id);
        match wt.kind {
            FaultKind::KillPolicy | FaultKind::StopPolicy
                if wt.recovered_ns.is_none() && wt.resume_ns != 0 && now >= wt.resume_ns =>
            {
                if active != 0 {
                    wt.recovered_ns = Some(now);
                }
            }
            FaultKind::BadPolicy if wt.safe_ns.is_none() => {
                if let Some(p) = self.policy
                    && p.rejected >= wt.rejected_before + BAD_FILES.len() as u64
                {
                    wt.safe_ns = Some(now);
                    if p.active_id == wt.active_before {
                        wt.recovered_ns = Some(now);
                    } else {
                        let v = format!(
                            "a bad policy file changed the active policy ({:016x} → {:016x})",
                            wt.active_before, p.active_id
                        );
                        self.violation(v);
                    }
                }
            }
            _ => {}
        }
    }
}

/// The monitor thread: its own node, every sample, 1 ms period.
fn monitor(instance: Instance, mon: Arc<Mutex<Mon>>, stop: Arc<AtomicBool>) -> anyhow::Result<()> {
    let node = ar3n_msg::node(&instance, "soak-monitor")?;
    let states = services::DEVICE_STATE.subscriber(&node)?;
    let tel = services::TELEMETRY.subscriber(&node)?;
    let trial = services::TRIAL.subscriber(&node)?;
    let policy = services::POLICY_STATE.subscriber(&node)?;
    let gain = services::GAIN.subscriber(&node)?;
    let servo_status = services::status(Daemon::Servo).subscriber(&node)?;
    let mut clock = ar3n_rt::Periodic::new(Duration::from_millis(1));
    while !stop.load(Ordering::Relaxed) {
        clock.wait();
        let mut m = mon.lock().expect("monitor lock");
        while let Ok(Some(t)) = trial.receive() {
            m.trial = Some(*t.payload());
        }
        while let Ok(Some(s)) = states.receive() {
            m.on_state(s.payload());
        }
        while let Ok(Some(t)) = tel.receive() {
            m.on_telemetry(t.payload());
        }
        let now = monotonic_ns();
        let mut activity = false;
        while let Ok(Some(p)) = policy.receive() {
            m.policy = Some(*p.payload());
            activity = true;
        }
        while let Ok(Some(g)) = gain.receive() {
            let k = g.payload().kappa;
            if !k.is_finite() || !(0.0..=1.0).contains(&k) {
                m.nonfinite += 1;
                m.violation(format!("policy gain out of range: {k}"));
            }
            activity = true;
        }
        if activity {
            m.on_policy_activity(now);
        }
        while let Ok(Some(s)) = servo_status.receive() {
            let s = *s.payload();
            let prev = m.servo_status.insert(s.pid, s.overruns).unwrap_or(0);
            m.overruns += s.overruns.saturating_sub(prev);
        }
        m.alive = true;
    }
    Ok(())
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Resources {
    pid: u32,
    rss_kib: u64,
    fds: u64,
    threads: u64,
}

fn resources(pid: u32) -> Option<Resources> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<u64>().ok())
            .unwrap_or(0)
    };
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as u64;
    Some(Resources {
        pid,
        rss_kib: field("VmRSS:"),
        fds,
        threads: field("Threads:"),
    })
}

#[derive(Debug, Clone, Serialize)]
struct WindowRow {
    index: usize,
    start_s: f64,
    end_s: f64,
    servo_cycles: u64,
    servo_overruns: u64,
    missed_device_states: u64,
    /// Servo wake-up lateness against its absolute deadline, µs.
    wake_latency_us: Pcts,
    /// Device state to the servo's command, µs.
    state_to_command_us: Pcts,
    stale_gain_cycles: u64,
    max_force_n: f64,
    restarts: BTreeMap<String, u32>,
    faults: Vec<String>,
    sessions_completed: usize,
    shm_files: usize,
    iceoryx_files: usize,
    daemons: BTreeMap<String, Resources>,
}

#[derive(Debug, Clone, Serialize)]
struct FaultRecord {
    index: usize,
    kind: FaultKind,
    at_s: f64,
    daemon: Option<&'static str>,
    /// The trial running when the fault hit (session number, trial id).
    trial: Option<(usize, u64)>,
    policy_trial: bool,
    safe_state: &'static str,
    /// The bound the safety chain promises for the safe state, ms.
    safe_limit_ms: Option<f64>,
    time_to_safe_ms: Option<f64>,
    time_to_recovery_ms: Option<f64>,
    ok: bool,
    note: String,
}

#[derive(Debug, Clone, Serialize)]
struct SessionRecord {
    index: usize,
    file: String,
    trials: usize,
    interrupted: usize,
    complete: bool,
}

#[derive(Debug, Clone, Serialize)]
struct SwapRecord {
    at_s: f64,
    file: String,
    ok: bool,
    /// Request to the daemon's answer (load, validation and hand-over), ms.
    ms: f64,
    message: String,
}

#[derive(Debug, Clone, Serialize)]
struct Invariant {
    name: &'static str,
    ok: bool,
    detail: String,
}

#[derive(Debug, Clone, Serialize)]
struct Report {
    machine: crate::machine::Machine,
    instance: String,
    duration_s: f64,
    window_s: f64,
    fault_every_s: f64,
    swap_every_s: f64,
    windows: Vec<WindowRow>,
    faults: Vec<FaultRecord>,
    sessions: Vec<SessionRecord>,
    swaps: Vec<SwapRecord>,
    restarts: BTreeMap<String, u32>,
    /// What the supervisor saw and did, in order.
    supervisor_events: Vec<String>,
    shm_files_after_shutdown: Vec<String>,
    invariants: Vec<Invariant>,
    ok: bool,
}

/// Bad policy files the fault drops into the watched directory: each must be refused.
const BAD_FILES: [&str; 3] = [
    "soak-garbage.onnx",
    "soak-truncated.onnx",
    "soak-writable.onnx",
];

fn drop_bad_policies(dir: &Path, good: &[u8]) -> anyhow::Result<()> {
    use std::os::unix::fs::PermissionsExt;
    let garbage: Vec<u8> = (0..4096u32)
        .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
        .collect();
    std::fs::write(dir.join(BAD_FILES[0]), garbage)?;
    std::fs::write(dir.join(BAD_FILES[1]), &good[..good.len() / 2])?;
    // A valid policy others could have replaced: refused for its mode alone.
    let w = dir.join(BAD_FILES[2]);
    std::fs::write(&w, good)?;
    std::fs::set_permissions(&w, std::fs::Permissions::from_mode(0o666))?;
    Ok(())
}

fn remove_bad_policies(dir: &Path) {
    for f in BAD_FILES {
        let _ = std::fs::remove_file(dir.join(f));
    }
}

/// Keeps every core busy for `d` in a child process of its own (SCHED_OTHER).
fn cpu_load(d: Duration) -> anyhow::Result<std::process::Child> {
    let n = std::thread::available_parallelism().map_or(2, |n| n.get());
    std::process::Command::new(std::env::current_exe()?)
        .args([
            "burn",
            "--threads",
            &n.to_string(),
            "--seconds",
            &d.as_secs_f64().to_string(),
        ])
        .stdin(std::process::Stdio::null())
        .spawn()
        .context("cannot start the CPU load")
}

/// `ar3n burn`: spin on `threads` threads for `seconds` (the soak's CPU load).
pub fn burn(threads: usize, seconds: f64) {
    let until = Instant::now() + Duration::from_secs_f64(seconds);
    let hs: Vec<_> = (0..threads.max(1))
        .map(|_| {
            std::thread::spawn(move || {
                let mut x = 1u64;
                while Instant::now() < until {
                    for _ in 0..10_000 {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                }
            })
        })
        .collect();
    for h in hs {
        let _ = h.join();
    }
}

/// Checks one session's summaries file; returns (trials, interrupted) or what is wrong.
fn check_session(
    file: &Path,
    expected: Option<usize>,
) -> Result<(Vec<TrialSummary>, usize), String> {
    let text = std::fs::read_to_string(file).map_err(|e| format!("{}: {e}", file.display()))?;
    let mut rows = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line)
            .map_err(|e| format!("{} line {}: not JSON ({e})", file.display(), n + 1))?;
        if has_null(&v) {
            return Err(format!(
                "{} line {}: a non-finite value (written as null)",
                file.display(),
                n + 1
            ));
        }
        let s: TrialSummary = serde_json::from_value(v).map_err(|e| {
            format!(
                "{} line {}: not a trial summary ({e})",
                file.display(),
                n + 1
            )
        })?;
        if s.index != n {
            return Err(format!(
                "{} line {}: trial index {} where {} was expected (a trial lost or repeated)",
                file.display(),
                n + 1,
                s.index,
                n
            ));
        }
        if s.interrupted && s.interruption.is_none() {
            return Err(format!(
                "{} line {}: interrupted without a reason",
                file.display(),
                n + 1
            ));
        }
        rows.push(s);
    }
    if let Some(e) = expected
        && rows.len() != e
    {
        return Err(format!(
            "{}: {} trial summaries for a session of {e} trials",
            file.display(),
            rows.len()
        ));
    }
    let interrupted = rows.iter().filter(|r| r.interrupted).count();
    Ok((rows, interrupted))
}

/// Trials of session `session` that a fault hit but whose summary is not marked interrupted.
fn unmarked(rows: &[TrialSummary], hit: &[(usize, u64, String)], session: usize) -> Vec<String> {
    hit.iter()
        .filter(|(s, id, _)| {
            *s == session && rows.iter().any(|r| r.trial_id == *id && !r.interrupted)
        })
        .map(|(s, id, why)| {
            format!(
                "session {s} trial {id} was hit by {why} but its summary is not marked interrupted"
            )
        })
        .collect()
}

fn has_null(v: &serde_json::Value) -> bool {
    match v {
        serde_json::Value::Null => true,
        serde_json::Value::Array(a) => a.iter().any(has_null),
        serde_json::Value::Object(o) => o.iter().any(|(k, v)| k != "interruption" && has_null(v)),
        _ => false,
    }
}

/// A steady rise over an incarnation: the last third above the first third by more than
/// `slack`, with (nearly) every step non-decreasing.
fn grows(values: &[u64], slack: u64) -> bool {
    if values.len() < 6 {
        return false;
    }
    let third = values.len() / 3;
    let med = |s: &[u64]| {
        let mut v = s.to_vec();
        v.sort_unstable();
        v[v.len() / 2]
    };
    let first = med(&values[..third]);
    let last = med(&values[values.len() - third..]);
    let rising = values.windows(2).filter(|w| w[1] >= w[0]).count();
    last > first + slack && rising * 10 >= (values.len() - 1) * 9
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let kinds: Vec<FaultKind> = match &args.faults {
        Some(list) if list.trim().is_empty() || list.trim() == "none" => Vec::new(),
        Some(list) => list
            .split(',')
            .map(FaultKind::parse)
            .collect::<Result<_, _>>()?,
        None => FaultKind::ALL.to_vec(),
    };
    if args.window < Duration::from_secs(1) {
        bail!("--window must be at least 1 s");
    }
    let policy = args.system.policy_or_shipped()?;
    let good = std::fs::read(&policy)
        .with_context(|| format!("cannot read the policy {}", policy.display()))?;
    std::fs::create_dir_all(args.out.join("sessions"))
        .with_context(|| format!("cannot create the report directory {}", args.out.display()))?;
    let machine = crate::machine::Machine::describe();

    // The policies live in the instance's watched directory: the start-up one and a copy
    // to swap with (the same network under another name: a swap is a swap).
    let instance = Instance::new(&args.instance)?;
    instance.create_dirs()?;
    let policy_dir = instance.run_dir().join("policies");
    std::fs::create_dir_all(&policy_dir)?;
    remove_bad_policies(&policy_dir);
    let pa = policy_dir.join("soak-a.onnx");
    let pb = policy_dir.join("soak-b.onnx");
    ar3n_policy::write_file(&pa, &good)?;
    ar3n_policy::write_file(&pb, &good)?;
    let session_file = match &args.session {
        Some(s) => s.clone(),
        None => {
            let f = instance.run_dir().join("soak-session.toml");
            std::fs::write(&f, SOAK_SESSION)?;
            f
        }
    };
    let prepared = prepare(
        &args
            .system
            .plan(&args.instance, Some(&session_file), Some(&pa)),
    )?;
    let cfg = prepared.cfg.clone();
    let runs = prepared.session.runs.len();
    let summaries = prepared.summaries.clone();

    let stop = stop_on_signals()?;
    tracing::info!(
        "soak on instance `{}` for {:?}: faults {}, policy swap every {:?}; {}",
        instance.name(),
        args.duration,
        kinds
            .iter()
            .map(|k| k.name())
            .collect::<Vec<_>>()
            .join(", "),
        args.swap_every,
        machine.line()
    );
    let mut sup = start_system(&prepared, &stop)?;

    // The device caps a command's life at its own limit; allow one device period more.
    let expiry_ns = (cfg
        .servo
        .command_expiry_ms
        .min(cfg.device.max_command_expiry_ms)
        * 1e6) as u64
        + 1_500_000;
    let mon = Arc::new(Mutex::new(Mon {
        win: WindowAcc::new(),
        trial: None,
        policy: None,
        servo_status: BTreeMap::new(),
        overruns: 0,
        servo_dead_since: None,
        force_expiry_ns: expiry_ns,
        watch: None,
        violations: Vec::new(),
        nonfinite: 0,
        latest_tel: None,
        alive: false,
    }));
    let mon_stop = Arc::new(AtomicBool::new(false));
    let mon_thread = {
        let (i, m, s) = (instance.clone(), mon.clone(), mon_stop.clone());
        std::thread::Builder::new()
            .name("soak-monitor".into())
            .spawn(move || monitor(i, m, s))?
    };

    let t0 = Instant::now();
    let secs = |t: Instant| t.duration_since(t0).as_secs_f64();
    let mut windows: Vec<WindowRow> = Vec::new();
    let mut faults: Vec<FaultRecord> = Vec::new();
    let mut sessions: Vec<SessionRecord> = Vec::new();
    let mut swaps: Vec<SwapRecord> = Vec::new();
    let mut violations: Vec<String> = Vec::new();
    let mut samples: BTreeMap<(String, u32), Vec<Resources>> = BTreeMap::new();
    let mut shm_samples: Vec<u64> = Vec::new();
    let mut window_start = Instant::now();
    let mut window_faults: Vec<String> = Vec::new();
    let mut restarts_before: BTreeMap<String, u32> = BTreeMap::new();
    let mut overruns_before = 0u64;
    let mut next_fault = Instant::now() + args.fault_every;
    let mut next_swap = Instant::now() + args.swap_every;
    let mut next_sample = Instant::now() + Duration::from_secs(5);
    let mut fault_n = 0usize;
    let mut active: Option<(FaultRecord, Instant, Option<u32>)> = None;
    let mut cont_at: Option<Instant> = None;
    let mut load: Option<std::process::Child> = None;
    let mut swap_to_b = true;
    let mut session_no = 0usize;
    let mut interrupted_expected: Vec<(usize, u64, String)> = Vec::new();
    let end = t0 + args.duration;
    let hard_end = end + Duration::from_secs(60);

    loop {
        let now = Instant::now();
        if stop.load(Ordering::Relaxed) {
            violations.push("stopped on request before the end".into());
            break;
        }
        if (now >= end && active.is_none()) || now >= hard_end {
            break;
        }
        match sup.poll() {
            Poll::Ok => {}
            Poll::SessionComplete => {
                let file = args
                    .out
                    .join("sessions")
                    .join(format!("session-{session_no:03}.jsonl"));
                let rec = match check_session(&summaries, Some(runs)) {
                    Ok((rows, interrupted)) => {
                        violations.extend(unmarked(&rows, &interrupted_expected, session_no));
                        SessionRecord {
                            index: session_no,
                            file: file.display().to_string(),
                            trials: rows.len(),
                            interrupted,
                            complete: true,
                        }
                    }
                    Err(e) => {
                        violations.push(format!("trial summaries: {e}"));
                        SessionRecord {
                            index: session_no,
                            file: file.display().to_string(),
                            trials: 0,
                            interrupted: 0,
                            complete: false,
                        }
                    }
                };
                tracing::info!(
                    "session {session_no} complete: {} trials, {} interrupted",
                    rec.trials,
                    rec.interrupted
                );
                sessions.push(rec);
                std::fs::rename(&summaries, &file)
                    .or_else(|_| std::fs::copy(&summaries, &file).map(|_| ()))
                    .with_context(|| format!("cannot keep {}", file.display()))?;
                std::fs::write(&summaries, "")?;
                session_no += 1;
                if let Err(e) = sup.restart_fresh(Daemon::Task) {
                    violations.push(format!("cannot start the next session: {e:#}"));
                    break;
                }
            }
            Poll::Failed(f) => {
                violations.push(format!("supervision gave up: {f}"));
                break;
            }
        }

        // The servo's death ends when a new servo process exists.
        {
            let mut m = mon.lock().expect("monitor lock");
            if m.servo_dead_since.is_some()
                && let Some((rec, _, Some(old))) = &active
                && rec.kind == FaultKind::KillServo
                && sup.pid(Daemon::Servo).is_some_and(|p| p != *old)
            {
                m.servo_dead_since = None;
            }
        }

        // The fault in progress.
        if let Some((rec, started, old_pid)) = active.as_mut() {
            let mut m = mon.lock().expect("monitor lock");
            let mut w = m.watch.expect("a watch for the active fault");
            if w.resume_ns == 0 {
                let back = match rec.kind {
                    // SIGCONT due, or the watchdog already replaced the stopped daemon.
                    FaultKind::StopPolicy => {
                        cont_at.is_some_and(|t| now >= t)
                            || (sup.is_ready(Daemon::Policy) && sup.pid(Daemon::Policy) != *old_pid)
                    }
                    FaultKind::BadPolicy | FaultKind::CpuLoad => true,
                    k => {
                        let d = k.daemon().expect("kill faults name a daemon");
                        sup.is_ready(d) && sup.pid(d) != *old_pid
                    }
                };
                if back {
                    if rec.kind == FaultKind::StopPolicy {
                        // Only the stopped process itself (still our child): a replaced one
                        // was reaped and its pid may be another's now.
                        if let Some(pid) = *old_pid
                            && sup.pid(Daemon::Policy) == Some(pid)
                        {
                            // SAFETY: signalling our own child.
                            unsafe { libc::kill(pid as i32, libc::SIGCONT) };
                        }
                        cont_at = None;
                    }
                    w.resume_ns = monotonic_ns();
                }
            }
            let load_done = load
                .as_mut()
                .map(|c| matches!(c.try_wait(), Ok(Some(_))))
                .unwrap_or(true);
            if rec.kind == FaultKind::CpuLoad && load_done && w.recovered_ns.is_none() {
                w.safe_ns = Some(w.since_ns);
                w.recovered_ns = Some(monotonic_ns());
            }
            m.watch = Some(w);
            let timed_out = now.duration_since(*started) > Duration::from_secs(30);
            if w.recovered_ns.is_some() || timed_out {
                let ms = |t: Option<u64>| t.map(|t| t.saturating_sub(w.since_ns) as f64 / 1e6);
                rec.time_to_safe_ms = ms(w.safe_ns);
                rec.time_to_recovery_ms = ms(w.recovered_ns);
                if rec.kind == FaultKind::CpuLoad {
                    rec.time_to_safe_ms = None;
                }
                let needs_safe = rec.kind != FaultKind::CpuLoad;
                rec.ok = w.recovered_ns.is_some() && (!needs_safe || w.safe_ns.is_some());
                if !rec.ok {
                    let v = format!(
                        "fault {} ({}): {}",
                        rec.index,
                        rec.kind.name(),
                        if w.safe_ns.is_none() && needs_safe {
                            format!("no safe state ({}) within 30 s", rec.kind.safe_state())
                        } else {
                            "no recovery within 30 s".to_string()
                        }
                    );
                    violations.push(v);
                }
                if let (Some(safe), Some(limit)) = (rec.time_to_safe_ms, rec.safe_limit_ms)
                    && safe > limit
                {
                    rec.ok = false;
                    violations.push(format!(
                        "fault {} ({}): safe only after {safe:.1} ms, beyond its bound of {limit:.1} ms",
                        rec.index,
                        rec.kind.name()
                    ));
                }
                tracing::info!(
                    "fault {} {}: safe in {}, recovered in {}",
                    rec.index,
                    rec.kind.name(),
                    rec.time_to_safe_ms
                        .map_or("—".into(), |v| format!("{v:.1} ms")),
                    rec.time_to_recovery_ms
                        .map_or("—".into(), |v| format!("{v:.0} ms"))
                );
                m.watch = None;
                m.servo_dead_since = None;
                drop(m);
                if rec.kind == FaultKind::BadPolicy {
                    remove_bad_policies(&policy_dir);
                }
                if let Some(c) = load.as_mut() {
                    let _ = c.kill();
                    let _ = c.wait();
                }
                load = None;
                faults.push(rec.clone());
                active = None;
                next_fault = now + args.fault_every;
            }
        } else if !kinds.is_empty() && now >= next_fault && now < end {
            let kind = kinds[fault_n % kinds.len()];
            let daemon = kind.daemon();
            let pid = daemon.and_then(|d| sup.pid(d));
            let mut m = mon.lock().expect("monitor lock");
            let tel = m.latest_tel;
            let running = m.trial.filter(|t| t.phase() == Some(Phase::Running));
            let trial = tel
                .filter(|t| !t.flags().contains(ServoFlags::NO_TRIAL) && t.trial_id != 0)
                .map(|t| (session_no, t.trial_id));
            let policy_trial = running.is_some_and(|t| t.assistance() == Some(Assistance::Policy));
            let since = monotonic_ns();
            let (rejected_before, active_before) =
                m.policy.map_or((0, 0), |p| (p.rejected, p.active_id));
            m.watch = Some(Watch {
                kind,
                since_ns: since,
                resume_ns: 0,
                safe_ns: None,
                recovered_ns: None,
                rejected_before,
                active_before,
            });
            if kind == FaultKind::KillServo {
                m.servo_dead_since = Some(since);
            }
            drop(m);
            let mut note = String::new();
            match kind {
                FaultKind::KillServo
                | FaultKind::KillDevice
                | FaultKind::KillTask
                | FaultKind::KillPolicy => {
                    if let Some(p) = pid {
                        // SAFETY: signalling our own child.
                        unsafe { libc::kill(p as i32, libc::SIGKILL) };
                    }
                    if let (Some((s, id)), true) = (trial, kind != FaultKind::KillPolicy) {
                        interrupted_expected.push((s, id, kind.name().to_string()));
                    }
                }
                FaultKind::StopPolicy => {
                    if let Some(p) = pid {
                        // SAFETY: signalling our own child.
                        unsafe { libc::kill(p as i32, libc::SIGSTOP) };
                    }
                    cont_at = Some(now + args.stop_for);
                    note = format!("stopped for {:?}", args.stop_for);
                }
                FaultKind::BadPolicy => {
                    drop_bad_policies(&policy_dir, &good)?;
                    note = format!(
                        "{} files: garbage, truncated, world-writable",
                        BAD_FILES.len()
                    );
                }
                FaultKind::CpuLoad => {
                    load = Some(cpu_load(args.load_for)?);
                    note = format!("every core busy for {:?}", args.load_for);
                }
            }
            tracing::info!("fault {fault_n}: {}", kind.name());
            window_faults.push(kind.name().to_string());
            active = Some((
                FaultRecord {
                    index: fault_n,
                    kind,
                    at_s: secs(now),
                    daemon: daemon.map(Daemon::name),
                    trial,
                    policy_trial,
                    safe_state: kind.safe_state(),
                    safe_limit_ms: match kind {
                        FaultKind::KillServo => Some(expiry_ns as f64 / 1e6),
                        FaultKind::KillDevice => Some(cfg.servo.state_timeout_ms + 2.0),
                        // The servo notices the task gone one history period late at most.
                        FaultKind::KillTask => Some(cfg.servo.task_stale_ms + 25.0),
                        FaultKind::KillPolicy | FaultKind::StopPolicy => {
                            Some(cfg.servo.gain_stale_ms + 25.0)
                        }
                        FaultKind::BadPolicy | FaultKind::CpuLoad => None,
                    },
                    time_to_safe_ms: None,
                    time_to_recovery_ms: None,
                    ok: false,
                    note,
                },
                now,
                pid,
            ));
            fault_n += 1;
        }

        // Policy swaps, while the policy daemon is up and no policy fault runs.
        if now >= next_swap
            && now < end
            && sup.is_ready(Daemon::Policy)
            && !active
                .as_ref()
                .is_some_and(|a| a.0.kind.daemon() == Some(Daemon::Policy))
        {
            let file = if swap_to_b { &pb } else { &pa };
            let t = Instant::now();
            let r = crate::policy::request_activation(file, &instance, Duration::from_secs(10));
            let ms = t.elapsed().as_secs_f64() * 1e3;
            let (ok, message) = match r {
                Ok((_, m)) => (true, m),
                Err(e) => (false, format!("{e:#}")),
            };
            if !ok {
                violations.push(format!(
                    "policy swap to {} failed: {message}",
                    file.display()
                ));
            }
            swaps.push(SwapRecord {
                at_s: secs(now),
                file: file.display().to_string(),
                ok,
                ms,
                message,
            });
            swap_to_b = !swap_to_b;
            next_swap = now + args.swap_every;
        }

        // Resources every 5 s, in steady state only (no fault, everything up).
        if now >= next_sample {
            next_sample = now + Duration::from_secs(5);
            let steady = active.is_none() && sup.all_ready(&Daemon::ALL);
            if steady {
                for (name, pid) in sup.pids() {
                    if let Some(r) = resources(pid) {
                        samples.entry((name.to_string(), pid)).or_default().push(r);
                    }
                }
                shm_samples.push(instance.shm_files().len() as u64);
            }
        }

        // Window rows.
        if now.duration_since(window_start) >= args.window {
            let (acc, overruns) = {
                let mut m = mon.lock().expect("monitor lock");
                (std::mem::replace(&mut m.win, WindowAcc::new()), m.overruns)
            };
            let mut restarts = BTreeMap::new();
            for d in Daemon::ALL {
                let r = sup.restarts(d);
                let before = restarts_before.insert(d.to_string(), r).unwrap_or(0);
                restarts.insert(d.to_string(), r - before);
            }
            let mut daemons = BTreeMap::new();
            for (name, pid) in sup.pids() {
                if let Some(r) = resources(pid) {
                    daemons.insert(name.to_string(), r);
                }
            }
            let row = WindowRow {
                index: windows.len(),
                start_s: secs(window_start),
                end_s: secs(now),
                servo_cycles: acc.cycles,
                servo_overruns: overruns - overruns_before,
                missed_device_states: acc.missed_states,
                wake_latency_us: pcts_us(&acc.wake),
                state_to_command_us: pcts_us(&acc.s2c),
                stale_gain_cycles: acc.stale_gain_cycles,
                max_force_n: acc.max_force,
                restarts,
                faults: std::mem::take(&mut window_faults),
                sessions_completed: sessions.len(),
                shm_files: instance.shm_files().len(),
                iceoryx_files: instance.iceoryx_files(),
                daemons,
            };
            overruns_before = overruns;
            eprintln!("{}", window_line(&row));
            windows.push(row);
            window_start = now;
        }
        std::thread::sleep(Duration::from_millis(5));
    }

    // Shutdown: the system first, then the monitor, then look for leftovers.
    if let Some(c) = load.as_mut() {
        let _ = c.kill();
        let _ = c.wait();
    }
    let stopped = sup.stop_all();
    mon_stop.store(true, Ordering::Relaxed);
    match mon_thread.join() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => violations.push(format!("the monitor failed: {e:#}")),
        Err(_) => violations.push("the monitor panicked".into()),
    }
    let (mon_violations, nonfinite, monitor_alive) = {
        let m = mon.lock().expect("monitor lock");
        (m.violations.clone(), m.nonfinite, m.alive)
    };
    if !monitor_alive {
        violations.push("the monitor never ran".into());
    }
    // The last session, cut short by the end of the soak: what is there must be whole.
    let last = args
        .out
        .join("sessions")
        .join(format!("session-{session_no:03}.jsonl"));
    match check_session(&summaries, None) {
        Ok((rows, interrupted)) => {
            sessions.push(SessionRecord {
                index: session_no,
                file: last.display().to_string(),
                trials: rows.len(),
                interrupted,
                complete: false,
            });
            violations.extend(unmarked(&rows, &interrupted_expected, session_no));
        }
        Err(e) => violations.push(format!("trial summaries: {e}")),
    }
    let _ = std::fs::copy(&summaries, &last);
    if ar3n_session::partial_file(&summaries).exists() {
        violations.push("a trial checkpoint was left behind: its summary was never written".into());
    }
    for (name, status) in &stopped {
        if let Some(s) = status
            && !s.success()
        {
            violations.push(format!(
                "{name} did not stop cleanly at the end: {}",
                crate::supervise::describe_exit(*s)
            ));
        }
    }
    // Give the kernel a moment to release the last mappings, then look for leftovers.
    std::thread::sleep(Duration::from_millis(200));
    // iceoryx2 keeps one segment per domain for good (its node counter, `*.global_mgmt`):
    // not a leftover of a process. Anything else is.
    let leftover: Vec<String> = instance
        .shm_files()
        .into_iter()
        .filter(|f| !f.ends_with(".global_mgmt"))
        .collect();

    let mut invariants = Vec::new();
    let mut inv = |name: &'static str, bad: Vec<String>| {
        invariants.push(Invariant {
            name,
            ok: bad.is_empty(),
            detail: if bad.is_empty() {
                "held".into()
            } else {
                bad.join("; ")
            },
        });
    };
    let force_bad: Vec<String> = mon_violations
        .iter()
        .filter(|v| v.contains("after the servo died"))
        .cloned()
        .chain(
            violations
                .iter()
                .filter(|v| v.contains("after the servo died"))
                .cloned(),
        )
        .collect();
    inv(
        "no force while the servo is dead past the command expiry",
        force_bad,
    );
    inv(
        "every value finite",
        if nonfinite > 0 {
            vec![format!("{nonfinite} non-finite samples")]
        } else {
            Vec::new()
        },
    );
    inv(
        "every trial summary whole, in order, and interrupted where a fault hit it",
        violations
            .iter()
            .filter(|v| v.contains("summar") || v.contains("checkpoint"))
            .cloned()
            .collect(),
    );
    let mut growth = Vec::new();
    for ((name, pid), rs) in &samples {
        let rss_slack = (rs[0].rss_kib / 5).max(8 << 10);
        let series: [(&str, fn(&Resources) -> u64, u64); 3] = [
            ("RSS KiB", |r| r.rss_kib, rss_slack),
            ("fds", |r| r.fds, 3),
            ("threads", |r| r.threads, 2),
        ];
        for (what, get, slack) in series {
            let v: Vec<u64> = rs.iter().map(get).collect();
            if grows(&v, slack) {
                growth.push(format!(
                    "{name} (pid {pid}) {what} {} → {}",
                    v[0],
                    v[v.len() - 1]
                ));
            }
        }
    }
    if grows(&shm_samples, 2) {
        growth.push(format!(
            "shared-memory files {} → {}",
            shm_samples[0],
            shm_samples[shm_samples.len() - 1]
        ));
    }
    inv("no resource grows steadily", growth);
    inv(
        "no shared memory left after shutdown",
        if leftover.is_empty() {
            Vec::new()
        } else {
            vec![format!("{} files: {}", leftover.len(), leftover.join(", "))]
        },
    );
    inv(
        "every fault reached its safe state and recovered",
        violations
            .iter()
            .filter(|v| v.starts_with("fault ") || v.starts_with("supervision"))
            .cloned()
            .collect(),
    );
    inv(
        "policy swaps and refusals behaved",
        violations
            .iter()
            .chain(&mon_violations)
            .filter(|v| v.contains("policy swap") || v.contains("bad policy"))
            .cloned()
            .collect(),
    );
    let accounted: Vec<&String> = violations
        .iter()
        .chain(&mon_violations)
        .filter(|v| {
            !(v.contains("after the servo died")
                || v.contains("summar")
                || v.contains("checkpoint")
                || v.starts_with("fault ")
                || v.starts_with("supervision")
                || v.contains("policy swap")
                || v.contains("bad policy")
                || v.contains("non-finite")
                || v.contains("out of range"))
        })
        .collect();
    inv(
        "nothing else went wrong",
        accounted.into_iter().cloned().collect(),
    );
    let mut restarts = BTreeMap::new();
    for d in Daemon::ALL {
        restarts.insert(d.to_string(), sup.restarts(d));
    }
    let ok = invariants.iter().all(|i| i.ok);
    let report = Report {
        machine,
        instance: instance.name().to_string(),
        duration_s: secs(Instant::now()),
        window_s: args.window.as_secs_f64(),
        fault_every_s: args.fault_every.as_secs_f64(),
        swap_every_s: args.swap_every.as_secs_f64(),
        windows,
        faults,
        sessions,
        swaps,
        restarts,
        supervisor_events: sup
            .events
            .iter()
            .map(|e| {
                let what = match &e.kind {
                    EventKind::Died { how, restart_in } => {
                        format!("{how}; restart in {:.0} ms", restart_in.as_secs_f64() * 1e3)
                    }
                    EventKind::Hung { silent, restart_in } => format!(
                        "hung ({:.1} s without a watchdog ping), killed; restart in {:.0} ms",
                        silent.as_secs_f64(),
                        restart_in.as_secs_f64() * 1e3
                    ),
                    EventKind::Ready { down } => {
                        format!("ready again after {:.0} ms down", down.as_secs_f64() * 1e3)
                    }
                    EventKind::GaveUp { restarts } => {
                        format!("gave up after {restarts} restarts")
                    }
                };
                format!("{:8.1} s {}: {what}", secs(e.at), e.daemon)
            })
            .collect(),
        shm_files_after_shutdown: leftover,
        invariants,
        ok,
    };
    let json = args.out.join("soak.json");
    std::fs::write(&json, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("cannot write {}", json.display()))?;
    let text = summary_text(&report);
    let txt = args.out.join("summary.txt");
    std::fs::write(&txt, &text).with_context(|| format!("cannot write {}", txt.display()))?;
    println!("{text}");
    println!("report: {} and {}", json.display(), txt.display());
    drop(prepared);
    instance.remove_resources();
    if !ok {
        bail!(
            "the soak broke {} invariant(s); see {}",
            report.invariants.iter().filter(|i| !i.ok).count(),
            txt.display()
        );
    }
    Ok(())
}

fn window_line(r: &WindowRow) -> String {
    format!(
        "window {:>3} [{:>6.0}–{:>6.0} s] cycles {:>6}, overruns {:>3}, wake p99.9 {:>6.1} µs max {:>7.1} µs, s→c p99.9 {:>6.1} µs, shm {:>3}, restarts {}{}",
        r.index,
        r.start_s,
        r.end_s,
        r.servo_cycles,
        r.servo_overruns,
        r.wake_latency_us.p999,
        r.wake_latency_us.max,
        r.state_to_command_us.p999,
        r.shm_files,
        r.restarts.values().sum::<u32>(),
        if r.faults.is_empty() {
            String::new()
        } else {
            format!(", faults: {}", r.faults.join(" "))
        }
    )
}

fn summary_text(r: &Report) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "AR3n-rt soak: {:.0} s on instance `{}`",
        r.duration_s, r.instance
    );
    let _ = writeln!(s, "machine: {}", r.machine.line());
    let _ = writeln!(s, "\nWindows ({:.0} s):", r.window_s);
    let _ = writeln!(
        s,
        "{:>3} {:>13} {:>7} {:>5} {:>6} {:>9} {:>9} {:>9} {:>9} {:>5} {:>5} {:>4}  {}",
        "#",
        "time s",
        "cycles",
        "over",
        "missed",
        "wake99.9",
        "wake max",
        "s→c 99.9",
        "s→c max",
        "shm",
        "iox",
        "rst",
        "resources (RSS MiB / fds / threads)"
    );
    for w in &r.windows {
        let res: Vec<String> = w
            .daemons
            .iter()
            .map(|(n, x)| {
                format!(
                    "{n} {:.1}/{}/{}",
                    x.rss_kib as f64 / 1024.0,
                    x.fds,
                    x.threads
                )
            })
            .collect();
        let _ = writeln!(
            s,
            "{:>3} {:>6.0}–{:<6.0} {:>7} {:>5} {:>6} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>5} {:>5} {:>4}  {}{}",
            w.index,
            w.start_s,
            w.end_s,
            w.servo_cycles,
            w.servo_overruns,
            w.missed_device_states,
            w.wake_latency_us.p999,
            w.wake_latency_us.max,
            w.state_to_command_us.p999,
            w.state_to_command_us.max,
            w.shm_files,
            w.iceoryx_files,
            w.restarts.values().sum::<u32>(),
            res.join(", "),
            if w.faults.is_empty() {
                String::new()
            } else {
                format!("  [{}]", w.faults.join(" "))
            }
        );
    }
    let _ = writeln!(s, "\nFaults:");
    let _ = writeln!(
        s,
        "{:>3} {:>7} {:<12} {:<10} {:>8} {:>8} {:>13}  {}",
        "#", "at s", "fault", "trial", "safe ms", "bound", "recovered ms", "safe state"
    );
    for f in &r.faults {
        let _ = writeln!(
            s,
            "{:>3} {:>7.1} {:<12} {:<10} {:>8} {:>8} {:>13}  {}{}{}",
            f.index,
            f.at_s,
            f.kind.name(),
            f.trial.map_or("-".into(), |(s, t)| format!(
                "s{s} t{t}{}",
                if f.policy_trial { " π" } else { "" }
            )),
            f.time_to_safe_ms.map_or("—".into(), |v| format!("{v:.1}")),
            f.safe_limit_ms.map_or("—".into(), |v| format!("{v:.1}")),
            f.time_to_recovery_ms
                .map_or("—".into(), |v| format!("{v:.0}")),
            f.safe_state,
            if f.note.is_empty() {
                String::new()
            } else {
                format!(" ({})", f.note)
            },
            if f.ok { "" } else { "  FAILED" }
        );
    }
    let mut by_kind: BTreeMap<&str, Vec<&FaultRecord>> = BTreeMap::new();
    for f in &r.faults {
        by_kind.entry(f.kind.name()).or_default().push(f);
    }
    let _ = writeln!(s, "\nPer fault kind (worst case):");
    for (k, fs) in &by_kind {
        let worst = |g: fn(&FaultRecord) -> Option<f64>| {
            fs.iter()
                .filter_map(|f| g(f))
                .fold(None, |a: Option<f64>, v| Some(a.map_or(v, |a| a.max(v))))
        };
        let _ = writeln!(
            s,
            "  {k:<12} ×{:<3} safe ≤ {}, recovered ≤ {}",
            fs.len(),
            worst(|f| f.time_to_safe_ms).map_or("—".into(), |v| format!("{v:.1} ms")),
            worst(|f| f.time_to_recovery_ms).map_or("—".into(), |v| format!("{v:.0} ms"))
        );
    }
    let complete = r.sessions.iter().filter(|x| x.complete).count();
    let trials: usize = r.sessions.iter().map(|x| x.trials).sum();
    let interrupted: usize = r.sessions.iter().map(|x| x.interrupted).sum();
    let _ = writeln!(
        s,
        "\nSessions: {complete} complete (+1 cut by the end), {trials} trial summaries, {interrupted} interrupted"
    );
    let swaps_ok = r.swaps.iter().filter(|x| x.ok).count();
    let swap_max = r.swaps.iter().map(|x| x.ms).fold(0.0, f64::max);
    let _ = writeln!(
        s,
        "Policy swaps: {swaps_ok}/{} accepted, slowest {swap_max:.1} ms (request to answer)",
        r.swaps.len()
    );
    let _ = writeln!(
        s,
        "Restarts: {}",
        r.restarts
            .iter()
            .map(|(d, n)| format!("{d} {n}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let _ = writeln!(s, "\nInvariants:");
    for i in &r.invariants {
        let _ = writeln!(
            s,
            "  [{}] {}{}",
            if i.ok { "ok" } else { "BROKEN" },
            i.name,
            if i.ok {
                String::new()
            } else {
                format!(": {}", i.detail)
            }
        );
    }
    let _ = writeln!(s, "\n{}", if r.ok { "SOAK PASSED" } else { "SOAK FAILED" });
    s
}
