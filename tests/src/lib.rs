//! Helpers for end-to-end tests: finding (and building) the project's binaries, scratch
//! directories that are removed afterwards, systems of real daemons on isolated instances,
//! `ar3n up` runs and their summaries, and the machine lock.

pub mod browser;
pub mod device;
mod drained;
pub mod fake_driver;

pub use drained::Drained;

use ar3n_core::rng::derive_seed;
use ar3n_core::{Config, Shape};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The target directory this test binary was built into (`target/<profile>`).
fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test knows its own path");
    // target/<profile>/deps/<test-binary>
    exe.parent()
        .and_then(Path::parent)
        .expect("test binaries live in target/<profile>/deps")
        .to_path_buf()
}

/// Path of the workspace binary `name`, built first with the same profile, so a test
/// never runs a stale binary.
pub fn bin(name: &str) -> PathBuf {
    static BUILT: OnceLock<()> = OnceLock::new();
    let dir = profile_dir();
    BUILT.get_or_init(|| {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let workspace = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut cmd = Command::new(cargo);
        // `--all-targets`, as the tests themselves are built: the same features resolve, so
        // this reuses what is built instead of compiling the dependencies a second time.
        cmd.current_dir(&workspace)
            .args(["build", "--quiet", "--workspace", "--all-targets"]);
        if dir.file_name().is_some_and(|p| p == "release") {
            cmd.arg("--release");
        }
        let status = cmd
            .status()
            .expect("cargo can be started to build the binaries");
        assert!(status.success(), "building the workspace binaries failed");
    });
    let path = dir.join(name);
    assert!(
        path.exists(),
        "binary {} is missing after the build",
        path.display()
    );
    path
}

/// A fresh directory under the system's temp dir, removed on drop.
pub struct Scratch(PathBuf);

impl Scratch {
    pub fn new(tag: &str) -> Scratch {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static N: AtomicUsize = AtomicUsize::new(0);
        let p = std::env::temp_dir().join(format!(
            "ar3n-{tag}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&p).expect("temp dir is writable");
        Scratch(p)
    }
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A hold on the machine: shared by every test that runs realtime daemons, exclusive for
/// the few that need the machine to themselves (whole uninterrupted trials compared with
/// the offline simulator, the soak's CPU load). An `flock` on one file, so it holds across
/// test processes (nextest) and across the threads of one test binary (`cargo test`).
pub struct MachineLock(#[allow(dead_code)] std::fs::File);

std::thread_local! {
    /// This thread holds the machine alone: its own systems need no shared hold.
    static ALONE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn lock(op: i32) -> MachineLock {
    use std::os::fd::AsRawFd;
    let path = std::env::temp_dir().join("ar3n-system-tests.lock");
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .unwrap_or_else(|e| panic!("cannot open the machine lock {}: {e}", path.display()));
    // SAFETY: flock on a descriptor this function owns; it blocks until granted.
    let rc = unsafe { libc::flock(f.as_raw_fd(), op) };
    assert_eq!(
        rc,
        0,
        "flock {}: {}",
        path.display(),
        std::io::Error::last_os_error()
    );
    MachineLock(f)
}

/// Waits until no other test runs daemons, and keeps them out until dropped.
pub fn machine_alone() -> MachineLock {
    let l = lock(libc::LOCK_EX);
    ALONE.with(|a| a.set(true));
    l
}

/// A shared hold (none when this thread already has the machine alone).
pub fn machine_shared() -> Option<MachineLock> {
    (!ALONE.with(|a| a.get())).then(|| lock(libc::LOCK_SH))
}

impl Drop for MachineLock {
    fn drop(&mut self) {
        // Exclusive and shared holds are never nested on one thread but in this order.
        ALONE.with(|a| a.set(false));
    }
}

/// Daemons of one isolated instance, started as real processes; killed and cleaned up on drop.
pub struct System {
    pub instance: ar3n_msg::Instance,
    pub dir: Scratch,
    children: Vec<(String, std::process::Child)>,
    /// Environment for every process this system starts (`up`, `start`).
    pub env: Vec<(String, String)>,
    _machine: Option<MachineLock>,
}

pub use ar3n_session::Interruption;

/// A summaries line's interruption, if it has one (the summaries file's JSON).
pub fn interruption(line: &serde_json::Value) -> Option<Interruption> {
    match &line["interruption"] {
        serde_json::Value::Null => None,
        v => Some(serde_json::from_value(v.clone()).expect("an interruption of a known kind")),
    }
}

/// Whether a host stall causes `interruption` (the task rightly stops the trial):
/// [`Interruption::is_host_stall`], the product's own rule.
pub fn is_stall(interruption: Option<&Interruption>) -> bool {
    interruption.is_some_and(Interruption::is_host_stall)
}

/// Whether a servo fault is the one a host stall causes on the simulated device (no fresh
/// state: the servo rightly latches it). Not overruns: the servo's own lateness is its fault.
pub fn is_stall_fault(fault: ar3n_msg::Fault) -> bool {
    fault == ar3n_msg::Fault::StaleDevice
}

impl System {
    pub fn new(tag: &str) -> System {
        System {
            _machine: machine_shared(),
            instance: ar3n_msg::Instance::isolated(tag).expect("an isolated instance"),
            dir: Scratch::new(tag),
            children: Vec::new(),
            env: Vec::new(),
        }
    }

    /// `ar3n up --headless` on this instance, running the session `session` (TOML, written
    /// to `<dir>/session.toml`), with `extra` arguments.
    pub fn up(&self, session: &str, extra: &[&str]) -> Command {
        let file = self.dir.path().join("session.toml");
        std::fs::write(&file, session).expect("the scratch directory is writable");
        let mut cmd = Command::new(bin("ar3n"));
        cmd.args(["up", "--headless", "--instance", self.instance.name()])
            .args(["--web-listen", "127.0.0.1:0"])
            .arg("--session")
            .arg(&file)
            .args(extra)
            .envs(self.env.iter().cloned());
        cmd
    }

    /// Each trial of `session` once whole, from at most `attempts` runs of `ar3n up`; the
    /// last run's output.
    ///
    /// On this 2-vCPU VM the host stalls a pinned SCHED_FIFO loop for over 10 ms now and then
    /// (docs/realtime.md; cyclictest at FIFO 80 on 2026-12-17: 67 latencies over 2 ms in
    /// 30 s, at most 12.8 ms); the task then rightly interrupts the trial (a stale device, or
    /// no telemetry), and a live-against-offline comparison needs whole trials. The trials
    /// are deterministic (seeded), so a trial a stall hit in one run is taken from a later
    /// run where it ran clean (not interrupted, no zero-force tick), each retry said on
    /// stderr. Lost telemetry ticks alone do not disqualify a trial: the ticks a stalled
    /// device loop skips are lost to every reader, and the comparisons' tolerances judge
    /// them. A failed `ar3n up`, or an interruption that is not a stall, is returned as it
    /// is for the test to fail on; a trial that never ran clean panics, naming what hit it.
    pub fn up_whole(
        &self,
        session: &str,
        extra: &[&str],
        attempts: usize,
    ) -> (std::process::Output, Vec<serde_json::Value>) {
        let mut clean: Vec<Option<serde_json::Value>> = Vec::new();
        let mut hits = Vec::new();
        for attempt in 1..=attempts {
            let out = self.up(session, extra).output().expect("ar3n up starts");
            if !out.status.success() {
                return (out, Vec::new());
            }
            let lines = self.summaries();
            if clean.len() != lines.len() {
                clean = vec![None; lines.len()];
            }
            for (slot, line) in clean.iter_mut().zip(&lines) {
                let why = interruption(line);
                let interrupted = line["interrupted"] == true;
                if interrupted && !is_stall(why.as_ref()) {
                    return (out, lines);
                }
                if !interrupted && line["unsafe_ticks"] == 0 {
                    slot.get_or_insert_with(|| line.clone());
                } else {
                    hits.push(format!(
                        "attempt {attempt}, {}: {why:?} ({} lost, {} unsafe ticks)",
                        line["shape"], line["lost_ticks"], line["unsafe_ticks"]
                    ));
                }
            }
            if clean.iter().all(Option::is_some) {
                return (out, clean.into_iter().flatten().collect());
            }
            eprintln!("attempt {attempt} of {attempts}: host stalls hit trials: {hits:?}");
        }
        panic!("a trial never ran clean in {attempts} runs: {hits:?}");
    }

    /// The path of this instance's summaries file (as `ar3n up` writes it).
    pub fn summaries_file(&self) -> PathBuf {
        self.instance.run_dir().join("summaries.jsonl")
    }

    /// The trial summaries `ar3n up` wrote on this instance, one JSON value per line.
    pub fn summaries(&self) -> Vec<serde_json::Value> {
        let file = self.summaries_file();
        std::fs::read_to_string(&file)
            .unwrap_or_else(|e| panic!("cannot read {}: {e}", file.display()))
            .lines()
            .map(|l| serde_json::from_str(l).expect("each summary line is JSON"))
            .collect()
    }

    /// Starts `binary` on this instance with `args`; its stderr goes to `<dir>/<name>.log`.
    pub fn start(&mut self, name: &str, binary: &str, args: &[&str]) -> u32 {
        let log = std::fs::File::create(self.dir.path().join(format!("{name}.log"))).unwrap();
        let child = Command::new(bin(binary))
            .args(["--instance", self.instance.name()])
            .args(args)
            .envs(self.env.iter().cloned())
            .env(
                "IOX2_LOG_LEVEL",
                std::env::var("IOX2_LOG_LEVEL").unwrap_or_else(|_| "warn".into()),
            )
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {binary}: {e}"));
        let pid = child.id();
        self.children.push((name.to_owned(), child));
        pid
    }

    pub fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.path().join(format!("{name}.log"))).unwrap_or_default()
    }

    /// Sends `signal` to the daemon `name` (the most recent one of that name).
    pub fn signal(&mut self, name: &str, signal: i32) {
        let (_, c) = self
            .children
            .iter_mut()
            .rev()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("no daemon {name}"));
        // SAFETY: signalling our own child.
        unsafe { libc::kill(c.id() as i32, signal) };
        if signal == libc::SIGKILL {
            let _ = c.wait();
        }
    }

    /// The exit code of the daemon `name` (most recent), once it has exited.
    pub fn exit_code(&mut self, name: &str) -> Option<i32> {
        self.children
            .iter_mut()
            .rev()
            .find(|(n, _)| n == name)
            .and_then(|(_, c)| c.try_wait().ok().flatten())
            .and_then(|s| s.code())
    }

    /// True while the daemon `name` (most recent) runs.
    pub fn alive(&mut self, name: &str) -> bool {
        self.children
            .iter_mut()
            .rev()
            .find(|(n, _)| n == name)
            .is_some_and(|(_, c)| matches!(c.try_wait(), Ok(None)))
    }

    /// Stops every daemon, in reverse start order, as the supervisor does
    /// ([`ar3n_system::process::stop`]: a SIGSTOPped one continued first, SIGTERM, SIGKILL
    /// after 5 s), and returns their exit statuses by name.
    pub fn stop_all(&mut self) -> Vec<(String, std::process::ExitStatus)> {
        let mut out = Vec::new();
        for (name, c) in self.children.iter_mut().rev() {
            let s = ar3n_system::process::stop(name, c, std::time::Duration::from_secs(5))
                .expect("a child of this test can be waited for");
            out.push((name.clone(), s));
        }
        self.children.clear();
        out
    }
}

impl Drop for System {
    fn drop(&mut self) {
        if std::thread::panicking() {
            // Show what the daemons said: the reason a test failed is usually there.
            let mut names: Vec<String> = self.children.iter().map(|(n, _)| n.clone()).collect();
            names.dedup();
            for name in names {
                let log = self.log(&name);
                let tail: Vec<&str> = log.lines().rev().take(60).collect();
                eprintln!("---- {name} log (last {} lines) ----", tail.len());
                for l in tail.iter().rev() {
                    eprintln!("{l}");
                }
            }
        }
        for (_, c) in self.children.iter_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
        self.instance.remove_resources();
    }
}

/// Polls `f` every millisecond until it returns `Some`, or panics after `secs` with `what`.
pub fn wait_for<T>(secs: f64, what: &str, f: impl FnMut() -> Option<T>) -> T {
    poll(secs, std::time::Duration::from_millis(1), f)
        .unwrap_or_else(|| panic!("timed out after {secs} s waiting for {what}"))
}

/// Polls `f` every `period` until it returns `Some`; `None` after `secs`. A slower period
/// than [`wait_for`]'s for reads that cost (a file, a database) and would take the cores
/// from the process that writes them.
pub fn poll<T>(
    secs: f64,
    period: std::time::Duration,
    mut f: impl FnMut() -> Option<T>,
) -> Option<T> {
    let start = std::time::Instant::now();
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if start.elapsed().as_secs_f64() >= secs {
            return None;
        }
        std::thread::sleep(period);
    }
}

/// Live and offline runs of the same seed differ only where the live system loses ticks
/// (a late servo answers a state one tick late, a VM stall skips a state): on the mean
/// tracking error and mean force we accept 10 %, and the same outcome.
const TOLERANCE: f64 = 0.10;

pub fn offline(shape: &str, controller: &str, seed: u64) -> ar3n_core::EpisodeMetrics {
    let cfg = Config::default();
    let shape = Shape::builtin(shape, &cfg).unwrap();
    let spec: ar3n_sim::ControllerSpec = controller.parse().unwrap();
    let mut c = spec.build(&cfg.assist).expect("not a policy");
    let run = ar3n_sim::run_controller(&cfg, controller, c.as_mut(), &[shape], &[(0, seed)]);
    run.episodes.into_iter().next().unwrap()
}

fn close(live: f64, off: f64, what: &str) {
    let scale = off.abs().max(1e-3);
    assert!(
        (live - off).abs() / scale <= TOLERANCE,
        "{what}: live {live} vs offline {off} (more than {:.0} % apart)",
        TOLERANCE * 100.0
    );
}

/// Each summary line of a live session (one trial of `shape` per controller, session seed
/// `seed`) against the offline simulator: whole trials, the same outcome, mean error and
/// mean force within [`TOLERANCE`], and the steps within 3 %.
pub fn assert_matches_offline(lines: &[Value], shape: &str, controllers: &[&str], seed: u64) {
    assert_eq!(lines.len(), controllers.len(), "{lines:?}");
    for (i, (line, &controller)) in lines.iter().zip(controllers).enumerate() {
        assert_eq!(line["interrupted"], false, "{line}");
        assert_eq!(line["assistance"], controller);
        let m = &line["metrics"];
        assert_eq!(m["completed"], true, "{line}");
        let off = offline(shape, controller, derive_seed(seed, i as u64));
        assert_eq!(line["seed"].as_u64().unwrap(), derive_seed(seed, i as u64));
        close(
            m["mean_error_cm"].as_f64().unwrap(),
            off.mean_error_cm,
            &format!("{controller} mean error"),
        );
        if controller != "none" {
            close(
                m["mean_force_n"].as_f64().unwrap(),
                off.mean_force_n,
                &format!("{controller} mean force"),
            );
        } else {
            assert_eq!(m["mean_force_n"].as_f64().unwrap(), 0.0);
        }
        // A stall of the task alone overflows its telemetry subscriber: the ticks it
        // lost (counted in the summary) are missing from its decision steps, 20 ticks
        // each. A CI run lost 160 ticks that way (167 steps against 175 offline).
        let lost = line["lost_ticks"].as_u64().unwrap();
        let substeps = Config::default().env.substeps() as f64;
        let steps = m["steps"].as_f64().unwrap() + lost as f64 / substeps;
        assert!(
            (steps - off.steps as f64).abs() <= 0.03 * off.steps as f64,
            "{controller}: {steps} steps (with {lost} lost ticks) vs {}",
            off.steps
        );
    }
}

/// The repository's root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Opens a report in headless Chromium; the `figures-shown` count its page sets once every
/// figure has decoded ("shown/all").
pub fn figures_shown_in_a_browser(html: &Path) -> String {
    let chromium = ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|b| {
            std::process::Command::new(b)
                .arg("--version")
                .output()
                .is_ok()
        })
        .expect("a Chromium for the browser test: apt-get install chromium (.ci/run does)");
    let out = std::process::Command::new(chromium)
        .args(["--headless", "--no-sandbox", "--disable-gpu", "--dump-dom"])
        .arg(format!("file://{}", html.display()))
        .output()
        .unwrap();
    let dom = String::from_utf8_lossy(&out.stdout);
    dom.split("data-figures-shown=\"")
        .nth(1)
        .and_then(|s| s.split('"').next())
        .unwrap_or_else(|| {
            panic!(
                "the report did not load in the browser:\n{}",
                &dom[..dom.len().min(400)]
            )
        })
        .to_owned()
}

/// `ar3n ARGS`, asserting success (the output in the failure); (stdout, stderr).
pub fn ar3n_ok(args: &[&str]) -> (String, String) {
    let out = Command::new(bin("ar3n")).args(args).output().unwrap();
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    assert!(
        out.status.success(),
        "ar3n {args:?} failed:\n{}\n{}",
        text(&out.stdout),
        text(&out.stderr)
    );
    (text(&out.stdout), text(&out.stderr))
}
