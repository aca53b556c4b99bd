//! The simulated device: the 1 kHz clock master of the system.
//!
//! Every tick it takes the newest force command, enforces its own safety (a force clamp,
//! and zero force when the newest command has expired or was never sent), integrates the
//! core's physics with the virtual patient tracing the trial's path, and publishes the
//! device state, waking the servo.

use anyhow::Context;
use ar3n_config::SystemConfig;
use ar3n_core::{Config, Path, Plant, Tracker, Vec2, assist::saturate};
use ar3n_msg::{
    DeviceCommand, DeviceState, Instance, MAX_PATH_SAMPLES, Trial, command_mode, device_status,
    monotonic_ns, names, newest, phase,
};
use ar3n_rt::{Heartbeat, LoopStats, Periodic, Signals, StatusReporter};
use std::time::Duration;

#[derive(clap::Parser, Debug)]
#[command(
    name = "ar3n-device-sim",
    version,
    about = "Simulated haptic device (1 kHz clock master)"
)]
pub struct Args {
    /// The system instance to join.
    #[arg(long, default_value = "main")]
    pub instance: String,
    /// System configuration file (TOML).
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Fault injection for tests and soaks: `nan-state@SECONDS` publishes a non-finite
    /// position once, that many seconds after start.
    #[arg(long)]
    pub fault: Vec<String>,
}

/// A fault to inject at a time after start.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    NanState { at_ns: u64 },
}

fn parse_fault(s: &str) -> anyhow::Result<Fault> {
    let (kind, at) = s
        .split_once('@')
        .with_context(|| format!("fault `{s}`: expected KIND@SECONDS, e.g. nan-state@2"))?;
    let secs: f64 = at
        .trim_end_matches('s')
        .parse()
        .with_context(|| format!("fault `{s}`: `{at}` is not a number of seconds"))?;
    match kind {
        "nan-state" => Ok(Fault::NanState {
            at_ns: (secs * 1e9) as u64,
        }),
        _ => anyhow::bail!("fault `{s}`: unknown kind `{kind}` (known: nan-state)"),
    }
}

/// The device's state machine and physics, separate from the ports so it can be tested.
pub struct DeviceCore {
    model: Config,
    force_limit_n: f64,
    max_expiry_ns: u64,
    path: Path,
    samples: Vec<Vec2>,
    plant: Plant,
    tracker: Tracker,
    trial_id: u64,
    trial_start_seq: u64,
    active: bool,
    last_command: Option<DeviceCommand>,
    seq: u64,
}

impl DeviceCore {
    pub fn new(cfg: &SystemConfig) -> DeviceCore {
        let model = cfg.model();
        DeviceCore {
            plant: Plant::new(&model, Vec2::zeros(), 0),
            tracker: Tracker::new(&model.tracking),
            model,
            force_limit_n: cfg.device.force_limit_n,
            max_expiry_ns: (cfg.device.max_command_expiry_ms * 1e6) as u64,
            path: Path::with_capacity(MAX_PATH_SAMPLES),
            samples: Vec::with_capacity(MAX_PATH_SAMPLES),
            trial_id: 0,
            trial_start_seq: 0,
            active: false,
            last_command: None,
            seq: 0,
        }
    }

    /// Follows the task's trial: a new running trial restarts the patient at its path's start.
    pub fn on_trial(&mut self, t: &Trial) {
        if t.phase != phase::RUNNING {
            self.active = false;
            return;
        }
        if t.trial_id == self.trial_id && self.active {
            return;
        }
        self.samples.clear();
        self.samples
            .extend(t.samples().iter().map(|p| Vec2::new(p[0], p[1])));
        match self.path.assign_samples(&self.samples, t.length_cm) {
            Ok(()) => {
                self.plant
                    .reset(&self.model.patient, self.path.start(), t.patient_seed);
                self.tracker.reset();
                self.trial_id = t.trial_id;
                // The state published this tick is the trial's first.
                self.trial_start_seq = self.seq + 1;
                self.active = true;
            }
            Err(e) => {
                self.active = false;
                tracing::error!(
                    "trial {}: its path is not usable, patient idle: {e}",
                    t.trial_id
                );
            }
        }
    }

    pub fn on_command(&mut self, c: DeviceCommand) {
        self.last_command = Some(c);
    }

    /// The force to apply now: the newest command if fresh, finite and in force mode,
    /// clamped to the device limit; otherwise zero. Returns (force, status bits); the
    /// command applied is `last_command` when the force is not zero.
    pub fn force_now(&self, now_ns: u64) -> (Vec2, u32) {
        let Some(c) = self.last_command else {
            return (Vec2::zeros(), device_status::COMMAND_EXPIRED);
        };
        let expiry = c.expiry_ns.min(self.max_expiry_ns);
        let f = Vec2::new(c.force[0], c.force[1]);
        if now_ns.saturating_sub(c.t_ns) > expiry
            || c.mode != command_mode::FORCE
            || !(f.x.is_finite() && f.y.is_finite())
        {
            return (Vec2::zeros(), device_status::COMMAND_EXPIRED);
        }
        let (f, clamped) = saturate(f, self.force_limit_n);
        (f, if clamped { device_status::CLAMPED } else { 0 })
    }

    /// One tick: apply the force, move, and return the state to publish.
    pub fn tick(&mut self, now_ns: u64) -> DeviceState {
        let (force, mut status) = self.force_now(now_ns);
        let applied = self
            .last_command
            .filter(|_| status & device_status::COMMAND_EXPIRED == 0);
        if self.active {
            let x = self.plant.body().position;
            let proj = self.tracker.update(&self.path, x);
            self.plant.step(&proj, force);
            status |= device_status::PATIENT_ACTIVE;
        } else {
            self.plant.hold();
        }
        self.seq += 1;
        let b = self.plant.body();
        DeviceState {
            seq: self.seq,
            t_ns: now_ns,
            position: [b.position.x, b.position.y],
            velocity: [b.velocity.x, b.velocity.y],
            force: [force.x, force.y],
            trial_id: if self.active { self.trial_id } else { 0 },
            trial_start_seq: self.trial_start_seq,
            command_seq: applied.map_or(0, |c| c.seq),
            command_t_ns: applied.map_or(0, |c| c.t_ns),
            status: status | device_status::ENABLED | device_status::CALIBRATED,
            _reserved: 0,
        }
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let faults = args
        .fault
        .iter()
        .map(|f| parse_fault(f))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let cfg = SystemConfig::load_or_default(args.config.as_deref())?;
    let instance = Instance::new(&args.instance)?;
    instance.create_dirs()?;
    let signals = Signals::install().context("cannot install signal handlers")?;

    let node = ar3n_msg::node(&instance, "device")?;
    let (state_pub, state_event, cmd_sub, trial_sub, status_pub) =
        ar3n_msg::retry(ar3n_msg::OPEN_TIMEOUT, || {
            Ok((
                ar3n_msg::publisher(&ar3n_msg::device_state(&node)?, names::DEVICE_STATE)?,
                ar3n_msg::notifier(&ar3n_msg::device_state_event(&node)?, names::DEVICE_STATE)?,
                ar3n_msg::subscriber(&ar3n_msg::device_command(&node)?, names::DEVICE_COMMAND)?,
                ar3n_msg::subscriber(&ar3n_msg::trial(&node)?, names::TRIAL)?,
                ar3n_msg::publisher(&ar3n_msg::status(&node, "device")?, "ar3n/device/status")?,
            ))
        })?;

    let mut core = DeviceCore::new(&cfg);
    let granted = ar3n_rt::make_realtime("device", &cfg.device.rt);
    let mut status = StatusReporter::new(status_pub, granted);
    let mut stats = LoopStats::default();
    let heartbeat = Heartbeat::default();
    let _watchdog = ar3n_rt::spawn_watchdog(heartbeat.clone(), signals.clone());
    let period = Duration::from_secs_f64(1.0 / cfg.env.physics_hz as f64);
    let mut clock = Periodic::new(period);
    let started = monotonic_ns();
    let mut pending_faults = faults;
    ar3n_rt::notify_ready("simulated device running");
    tracing::info!(
        "device running at {} Hz on instance `{}`",
        cfg.env.physics_hz,
        instance.name()
    );

    while !signals.stop_requested() {
        let wake = clock.wait();
        stats.wake(wake.latency_ns(), wake.woke_ns, clock.period_ns());
        stats.overruns += wake.skipped;
        // A trial arrives with its path: rebuilt in place, no allocation.
        while let Ok(Some(t)) = trial_sub.receive() {
            core.on_trial(t.payload());
        }
        if let Some(c) = newest(&cmd_sub) {
            core.on_command(c);
        }
        let now = monotonic_ns();
        let mut state = core.tick(now);
        if let Some(Fault::NanState { at_ns }) = pending_faults.first().copied()
            && now - started >= at_ns
        {
            state.position[0] = f64::NAN;
            pending_faults.remove(0);
        }
        let _ = state_pub.send_copy(state);
        let _ = state_event.notify();
        stats.compute.record(monotonic_ns() - now);
        heartbeat.beat();
        status.maybe_publish(now, &stats);
    }
    ar3n_rt::notify_stopping();
    status.write_final(instance.run_dir(), "device", &stats);
    tracing::info!(
        "device stopped after {} cycles; wake latency {}",
        stats.cycles,
        ar3n_rt::describe(&stats.wake_latency.percentiles())
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command(t_ns: u64, force: [f64; 2]) -> DeviceCommand {
        DeviceCommand {
            seq: 1,
            t_ns,
            state_seq: 0,
            force,
            expiry_ns: 5_000_000,
            mode: command_mode::FORCE,
            _reserved: 0,
        }
    }

    #[test]
    fn device_enforces_its_own_limits() {
        let cfg = SystemConfig::default();
        let mut d = DeviceCore::new(&cfg);
        // No command yet: zero force.
        assert_eq!(d.force_now(1_000).0, Vec2::zeros());
        d.on_command(command(1_000_000, [10.0, 0.0]));
        let (f, st) = d.force_now(2_000_000);
        assert!((f.norm() - 3.3).abs() < 1e-12 && st & device_status::CLAMPED != 0);
        // Expired: zero force.
        let (f, st) = d.force_now(1_000_000 + 5_000_001);
        assert_eq!(f, Vec2::zeros());
        assert!(st & device_status::COMMAND_EXPIRED != 0);
        // A command asking for a longer life than the device allows is capped.
        let mut long = command(0, [1.0, 0.0]);
        long.expiry_ns = u64::MAX;
        d.on_command(long);
        assert_eq!(d.force_now(10_000_001).0, Vec2::zeros());
        // Non-finite force: zero.
        d.on_command(command(0, [f64::NAN, 0.0]));
        assert_eq!(d.force_now(1).0, Vec2::zeros());
    }

    #[test]
    fn faults_parse() {
        assert_eq!(
            parse_fault("nan-state@2").unwrap(),
            Fault::NanState {
                at_ns: 2_000_000_000
            }
        );
        assert!(parse_fault("melt@2").is_err());
        assert!(parse_fault("nan-state").is_err());
    }
}
