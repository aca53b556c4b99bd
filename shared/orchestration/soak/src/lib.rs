//! The soak: the whole system under fire, headless, with a report and invariants (what
//! `ar3n soak` runs).
//!
//! Sessions run in a loop on the simulated device while a schedule injects faults one at
//! a time (kill -9 of each daemon in turn, SIGSTOP/SIGCONT of the policy daemon, bad
//! policy files, CPU load; [`faults`]) and swaps the policy at an interval. A monitor node
//! ([`monitor`]) watches every device state and servo cycle, timestamps each fault's safe
//! state and recovery by the samples' own clocks, and records violations ([`invariants`]);
//! resources are sampled from /proc. The report ([`report`]) goes to `--out`; the exit
//! status is non-zero when any invariant broke.

mod error;
mod faults;
mod invariants;
mod monitor;
mod report;
pub mod schedule;
mod steps;
mod types;

pub use error::{MonitorError, SoakError};
pub use faults::burn;
pub use types::FaultKind;

use ar3n_msg::{Daemon, Instance};
use ar3n_system::Supervisor;
use ar3n_system::{ANY_PORT, Prepared, prepare, start_system, stop_on_signals};
use error::io;
use faults::{ActiveFault, remove_bad_policies};
use invariants::{
    Hit, OtherViolation, RecordedSession, RecordingTotals, Series, SummaryViolation, Violation,
    Violations, check_recording, growth,
};
use monitor::Mon;
use report::{Report, SessionRecord, SwapRecord, WindowRow};
use schedule::{Schedule, Timing};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What a soak runs: the system and the schedule (`ar3n soak`'s options).
#[derive(Debug, Clone)]
pub struct SoakParams {
    /// The configuration, the start-up policy (a copy of it is the swap partner), the
    /// daemons' directory, the device and the console's address.
    pub system: ar3n_system::SystemOptions,
    /// How long to run.
    pub duration: Duration,
    /// Length of one report window (at least 1 s).
    pub window: Duration,
    /// Time from one fault's recovery to the next fault.
    pub fault_every: Duration,
    /// Interval between policy swaps.
    pub swap_every: Duration,
    /// How long the policy daemon stays stopped (SIGSTOP) before SIGCONT.
    pub stop_for: Duration,
    /// How long the CPU-load fault keeps every core busy.
    pub load_for: Duration,
    /// The faults to rotate through, comma-separated; `None`: all ([`FaultKind::ALL`]).
    pub faults: Option<String>,
    /// Where `soak.json`, `summary.txt`, the sessions' summaries and the recording go.
    pub out: PathBuf,
    /// Session file run in a loop; `None`: policy, ER and constant-gain trials.
    pub session: Option<PathBuf>,
    pub instance: String,
    /// An executable with a `burn --threads N --seconds S` subcommand ([`burn`]): the CPU
    /// load runs in a process of its own (`ar3n` passes itself).
    pub burner: PathBuf,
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

/// Resources are sampled this often, in steady state.
const SAMPLE_EVERY: Duration = Duration::from_secs(5);

/// Runs the soak to its end and writes its report; an error when an invariant broke.
pub fn run(args: SoakParams) -> Result<(), SoakError> {
    let mut soak = Soak::start(args)?;
    soak.run_until_end()?;
    let leftover = soak.shut_down();
    let report = soak.report(leftover);
    let txt = write_report(&soak.args.out, &report)?;
    drop(soak.prepared);
    soak.instance.remove_resources();
    if !report.ok {
        return Err(SoakError::Broke {
            count: report.invariants.iter().filter(|i| !i.ok).count(),
            summary: txt,
        });
    }
    Ok(())
}

/// The policies in the instance's watched directory: the start-up one and a copy to swap
/// with (the same network under another name: a swap is a swap).
struct PolicyFiles {
    dir: PathBuf,
    a: PathBuf,
    b: PathBuf,
    /// The start-up policy's bytes (the bad-policy fault truncates and copies them).
    good: Vec<u8>,
}

impl PolicyFiles {
    fn write(instance: &Instance, policy: &Path) -> Result<PolicyFiles, SoakError> {
        let good = std::fs::read(policy).map_err(io("cannot read the policy", policy))?;
        let dir = instance.run_dir().join("policies");
        std::fs::create_dir_all(&dir).map_err(io("cannot create the policy directory", &dir))?;
        remove_bad_policies(&dir);
        let (a, b) = (dir.join("soak-a.onnx"), dir.join("soak-b.onnx"));
        ar3n_policy::write_file(&a, &good).map_err(io("cannot write the policy", &a))?;
        ar3n_policy::write_file(&b, &good).map_err(io("cannot write the policy", &b))?;
        Ok(PolicyFiles { dir, a, b, good })
    }
}

/// The window being accumulated (its start is the schedule's).
struct OpenWindow {
    faults: Vec<String>,
    restarts_before: BTreeMap<String, u32>,
    overruns_before: u64,
}

/// Everything the soak's loop keeps.
struct Soak {
    args: SoakParams,
    machine: ar3n_rt::machine::Machine,
    instance: Instance,
    files: PolicyFiles,
    prepared: Prepared,
    sup: Supervisor,
    stop: Arc<AtomicBool>,
    mon: Arc<Mutex<Mon>>,
    mon_stop: Arc<AtomicBool>,
    mon_thread: Option<JoinHandle<Result<(), MonitorError>>>,
    t0: Instant,
    // What the report gets.
    windows: Vec<WindowRow>,
    faults: Vec<report::FaultRecord>,
    sessions: Vec<SessionRecord>,
    swaps: Vec<SwapRecord>,
    violations: Violations,
    series: Vec<Series>,
    shm_samples: Vec<u64>,
    schedule: Schedule,
    window: OpenWindow,
    active: Option<ActiveFault>,
    cont_at: Option<Instant>,
    load: Option<std::process::Child>,
    session_no: usize,
    hits: Vec<Hit>,
    /// Each session's id and trials, checked against the recording at the end.
    recorded: Vec<RecordedSession>,
    recording: RecordingTotals,
}

impl Soak {
    /// Checks the arguments, writes the policies and the session, starts the system and
    /// the monitor.
    fn start(args: SoakParams) -> Result<Soak, SoakError> {
        let kinds = FaultKind::parse_list(args.faults.as_deref())?;
        if args.window < Duration::from_secs(1) {
            return Err(SoakError::Window);
        }
        let policy = args.system.policy_or_shipped()?;
        std::fs::create_dir_all(args.out.join("sessions"))
            .map_err(io("cannot create the report directory", &args.out))?;
        let machine = ar3n_rt::machine::Machine::describe();
        let instance = Instance::new(&args.instance)?;
        instance.create_dirs()?;
        let files = PolicyFiles::write(&instance, &policy)?;
        let session_file = match &args.session {
            Some(s) => s.clone(),
            None => {
                let f = instance.run_dir().join("soak-session.toml");
                std::fs::write(&f, SOAK_SESSION).map_err(io("cannot write the session", &f))?;
                f
            }
        };
        // The recording is kept with the report (the run directory goes at the end).
        let db = args.out.join("recording.sqlite");
        for suffix in ["", "-wal", "-shm"] {
            let _ = std::fs::remove_file(format!("{}{suffix}", db.display()));
        }
        let mut plan = args
            .system
            .plan(&args.instance, Some(&session_file), Some(&files.a));
        plan.db = Some(&db);
        // Headless: the console on a free port (it is in the soak, and printed).
        plan.web_listen = plan.web_listen.or(Some(ANY_PORT));
        let prepared = prepare(&plan)?;
        let stop = stop_on_signals().map_err(SoakError::Signals)?;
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
        let sup = start_system(&prepared, &stop)?;
        let mon = Arc::new(Mutex::new(Mon::new(expiry_ns(&prepared.cfg))));
        let mon_stop = Arc::new(AtomicBool::new(false));
        let mon_thread = {
            let (i, m, s) = (instance.clone(), mon.clone(), mon_stop.clone());
            std::thread::Builder::new()
                .name("soak-monitor".into())
                .spawn(move || monitor::monitor(i, m, s))
                .map_err(|e| SoakError::Spawn("monitor thread", e))?
        };
        let now = Instant::now();
        let schedule = Schedule::new(
            Timing {
                duration: args.duration,
                fault_every: args.fault_every,
                swap_every: args.swap_every,
                window: args.window,
                sample_every: SAMPLE_EVERY,
            },
            kinds,
        );
        Ok(Soak {
            schedule,
            machine,
            instance,
            files,
            prepared,
            sup,
            stop,
            mon,
            mon_stop,
            mon_thread: Some(mon_thread),
            t0: now,
            windows: Vec::new(),
            faults: Vec::new(),
            sessions: Vec::new(),
            swaps: Vec::new(),
            violations: Violations::default(),
            series: Vec::new(),
            shm_samples: Vec::new(),
            window: OpenWindow {
                faults: Vec::new(),
                restarts_before: BTreeMap::new(),
                overruns_before: 0,
            },
            active: None,
            cont_at: None,
            load: None,
            session_no: 0,
            hits: Vec::new(),
            recorded: Vec::new(),
            recording: RecordingTotals::default(),
            args,
        })
    }

    fn secs(&self, t: Instant) -> f64 {
        self.since(t).as_secs_f64()
    }

    /// `t` as the schedule counts it.
    fn since(&self, t: Instant) -> Duration {
        t.duration_since(self.t0)
    }

    /// The device caps a command's life at its own limit; one device period more.
    fn expiry_ms(&self) -> f64 {
        expiry_ns(&self.prepared.cfg) as f64 / 1e6
    }

    /// Until the schedule is over, a signal, or supervision giving up.
    fn run_until_end(&mut self) -> Result<(), SoakError> {
        loop {
            let now = Instant::now();
            if self.stop.load(Ordering::Relaxed) {
                self.violations.push(OtherViolation::StoppedOnRequest);
                return Ok(());
            }
            if self.schedule.over(self.since(now)) {
                return Ok(());
            }
            if !self.supervise()? {
                return Ok(());
            }
            self.end_servo_death();
            if self.active.is_some() {
                self.follow_fault(now);
            } else if let Some((index, kind)) = self.schedule.fault_due(self.since(now)) {
                self.inject_fault(index, kind, now)?;
            }
            self.maybe_swap(now);
            self.maybe_sample(now);
            self.maybe_close_window(now);
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Stops the system, then the monitor; checks the last session and what the daemons
    /// left behind. The instance's files in /dev/shm after shutdown.
    fn shut_down(&mut self) -> Vec<String> {
        self.end_load();
        let stopped = self.sup.stop_all();
        self.join_monitor();
        // The last session, cut short by the end of the soak: what is there must be whole.
        if let Some(rec) = self.check_summaries(None) {
            self.sessions.push(rec);
        }
        // The recorder has stopped (its last batch written): every trial must be there.
        let (totals, bad) =
            check_recording(&self.prepared.db, &self.prepared.run_uid, &self.recorded);
        self.recording = totals;
        self.violations.extend(bad.into_iter().map(Violation::from));
        let summaries = &self.prepared.summaries;
        let _ = std::fs::copy(summaries, self.session_file());
        if ar3n_session::partial_file(summaries).exists() {
            self.violations.push(SummaryViolation::CheckpointLeft);
        }
        for (daemon, status) in stopped {
            if let Some(status) = status
                && !status.success()
            {
                self.violations
                    .push(OtherViolation::UncleanStop { daemon, status });
            }
        }
        // Give the kernel a moment to release the last mappings, then look for leftovers.
        std::thread::sleep(Duration::from_millis(200));
        // iceoryx2 keeps one segment per domain for good (its node counter, `*.global_mgmt`):
        // not a leftover of a process. Anything else is.
        let leftover: Vec<String> = self
            .instance
            .shm_files()
            .into_iter()
            .filter(|f| !f.ends_with(".global_mgmt"))
            .collect();
        if !leftover.is_empty() {
            self.violations.push(Violation::ShmLeft(leftover.clone()));
        }
        self.violations.extend(
            growth(&self.series, &self.shm_samples)
                .into_iter()
                .map(Violation::from),
        );
        leftover
    }

    /// Stops the monitor and takes its violations.
    fn join_monitor(&mut self) {
        self.mon_stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.mon_thread.take() {
            match t.join() {
                Ok(Ok(())) => {}
                Ok(Err(e)) => self.violations.push(OtherViolation::MonitorFailed(e)),
                Err(_) => self.violations.push(OtherViolation::MonitorPanicked),
            }
        }
        let (mon_violations, alive) = {
            let mut m = self.mon.lock().expect("monitor lock");
            (std::mem::take(&mut m.violations), m.alive)
        };
        if !alive {
            self.violations.push(OtherViolation::MonitorNeverRan);
        }
        self.violations.merge(mon_violations);
    }

    fn report(&mut self, leftover: Vec<String>) -> Report {
        let invariants = self.violations.invariants();
        let ok = invariants.iter().all(|i| i.ok);
        Report {
            machine: self.machine.clone(),
            instance: self.instance.name().to_string(),
            duration_s: self.secs(Instant::now()),
            window_s: self.args.window.as_secs_f64(),
            fault_every_s: self.args.fault_every.as_secs_f64(),
            swap_every_s: self.args.swap_every.as_secs_f64(),
            windows: std::mem::take(&mut self.windows),
            faults: std::mem::take(&mut self.faults),
            sessions: std::mem::take(&mut self.sessions),
            swaps: std::mem::take(&mut self.swaps),
            recording: std::mem::take(&mut self.recording),
            restarts: restarts(&self.sup),
            supervisor_events: self
                .sup
                .events
                .iter()
                .map(|e| report::event_line(e, self.t0))
                .collect(),
            shm_files_after_shutdown: leftover,
            invariants,
            ok,
        }
    }
}

/// The device's command expiry (the servo's, capped by the device's own limit) plus one
/// device period and a half, ns: force after that, with the servo dead, breaks invariant 1.
fn expiry_ns(cfg: &ar3n_config::SystemConfig) -> u64 {
    (cfg.servo
        .command_expiry_ms
        .min(cfg.device.max_command_expiry_ms)
        * 1e6) as u64
        + 1_500_000
}

/// Each core daemon's restarts so far, by name.
fn restarts(sup: &Supervisor) -> BTreeMap<String, u32> {
    Daemon::ALL
        .into_iter()
        .map(|d| (d.name().to_string(), sup.restarts(d)))
        .collect()
}

/// Writes `soak.json` and `summary.txt` and prints the summary; the summary's path.
fn write_report(out: &Path, report: &Report) -> Result<PathBuf, SoakError> {
    let json = out.join("soak.json");
    std::fs::write(&json, serde_json::to_string_pretty(report)?)
        .map_err(io("cannot write", &json))?;
    let text = report::summary_text(report);
    let txt = out.join("summary.txt");
    std::fs::write(&txt, &text).map_err(io("cannot write", &txt))?;
    println!("{text}");
    println!("report: {} and {}", json.display(), txt.display());
    Ok(txt)
}
