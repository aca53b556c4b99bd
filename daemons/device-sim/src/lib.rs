//! The simulated device: a [`Device`] whose end effector is the core's point mass, moved
//! by the written force and by the virtual patient tracing the trial's path. The generic
//! device loop (`ar3n-device`) around it is the system's 1 kHz clock master and enforces
//! the device side of the safety chain, exactly as it does for a hardware driver.

use ar3n_core::{Config, Path, PathError, Plant, Tracker, Vec2};
use ar3n_daemon::{CommonArgs, Started};
use ar3n_device::{CommandLimits, Device, DeviceLoop, FaultPlan, InjectedFault, Reading};
use ar3n_msg::{DeviceStatus, MAX_PATH_SAMPLES, Trial};
use std::time::Duration;

#[derive(clap::Parser, Debug)]
#[command(
    name = "ar3n-device-sim",
    version,
    about = "Simulated haptic device (1 kHz clock master)"
)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Fault injection for tests and soaks: `nan-state@SECONDS` publishes a non-finite
    /// position once, that many seconds after start.
    #[arg(long)]
    pub fault: Vec<InjectedFault>,
}

/// The simulated end effector and patient.
pub struct SimDevice {
    model: Config,
    path: Path,
    samples: Vec<Vec2>,
    plant: Plant,
    tracker: Tracker,
    active: bool,
    force: Vec2,
}

impl SimDevice {
    pub fn new(model: Config) -> SimDevice {
        SimDevice {
            plant: Plant::new(
                &model.patient,
                model.dynamics,
                model.env.physics_hz as f64,
                Vec2::zeros(),
                0,
            ),
            tracker: Tracker::new(&model.tracking),
            model,
            path: Path::with_capacity(MAX_PATH_SAMPLES),
            samples: Vec::with_capacity(MAX_PATH_SAMPLES),
            active: false,
            force: Vec2::zeros(),
        }
    }
}

impl Device for SimDevice {
    type TrialError = PathError;

    /// The patient starts at the path's start; the path is rebuilt in place.
    fn start_trial(&mut self, t: &Trial) -> Result<(), PathError> {
        self.samples.clear();
        self.samples
            .extend(t.samples().iter().map(|p| Vec2::new(p[0], p[1])));
        match self.path.assign_samples(&self.samples, t.length_cm) {
            Ok(()) => {
                self.plant
                    .reset(&self.model.patient, self.path.start(), t.patient_seed);
                self.tracker.reset();
                self.active = true;
                Ok(())
            }
            Err(e) => {
                self.active = false;
                Err(e)
            }
        }
    }

    fn end_trial(&mut self) {
        self.active = false;
    }

    fn write(&mut self, force: Option<[f64; 2]>) {
        let [x, y] = force.unwrap_or_default();
        self.force = Vec2::new(x, y);
    }

    /// Integrates one physics tick under the written force (and the patient's, in a trial).
    fn read(&mut self, _now_ns: u64) -> Reading {
        let mut status = DeviceStatus::ENABLED | DeviceStatus::CALIBRATED;
        if self.active {
            let x = self.plant.body().position;
            let proj = self.tracker.update(&self.path, x);
            self.plant.step(&proj, self.force);
            status |= DeviceStatus::PATIENT_ACTIVE;
        } else {
            self.plant.hold();
        }
        let b = self.plant.body();
        Reading {
            position: [b.position.x, b.position.y],
            velocity: [b.velocity.x, b.velocity.y],
            force: [self.force.x, self.force.y],
            depth_cm: 0.0,
            buttons: 0,
            status,
        }
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let s = Started::new(&args.common)?;
    let period = Duration::from_secs_f64(1.0 / s.cfg.env.physics_hz as f64);
    let mut device = DeviceLoop::new(
        &s.instance,
        SimDevice::new(s.cfg.model()),
        CommandLimits::from_config(&s.cfg.device),
        period,
        FaultPlan::new(args.fault),
    )?;
    // After the ports exist: their shared memory is mapped, and locked with the rest.
    device.set_granted(ar3n_daemon::make_realtime("device", &s.cfg.device.rt));
    ar3n_rt::notify_ready("simulated device running");
    tracing::info!(
        "device running at {} Hz on instance `{}`",
        s.cfg.env.physics_hz,
        s.instance.name()
    );
    let status = device.run(&s.signals, &s.heartbeat);
    ar3n_rt::notify_stopping();
    tracing::info!(
        "device stopped after {} cycles; wake latency {}",
        status.cycles,
        status.wake_latency.describe()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use ar3n_config::SystemConfig;
    use ar3n_device::DeviceCore;
    use ar3n_msg::Phase;

    #[test]
    fn the_simulated_patient_traces_the_trial_and_holds_between_trials() {
        let cfg = SystemConfig::default();
        let model = cfg.model();
        let shape = ar3n_core::Shape::builtin("circle", &model).unwrap();
        let pts: Vec<[f64; 2]> = shape.path.points().iter().map(|p| [p.x, p.y]).collect();
        let mut t = Trial::idle(1);
        t.set_path(&shape.name, &pts, shape.path.length()).unwrap();
        t.trial_id = 3;
        t.patient_seed = 11;
        t.phase = Phase::Running as u32;
        let mut d = DeviceCore::new(
            SimDevice::new(model),
            CommandLimits::from_config(&cfg.device),
        );
        assert!(d.on_trial(&t).is_none());
        let first = d.tick(0);
        assert_eq!(first.trial_id, 3);
        assert!(first.status().contains(DeviceStatus::PATIENT_ACTIVE));
        for i in 1..500 {
            d.tick(i * 1_000_000);
        }
        let later = d.tick(500_000_000);
        assert_ne!(
            later.position, first.position,
            "the patient moves along the path"
        );
        t.phase = Phase::Done as u32;
        d.on_trial(&t);
        let a = d.tick(501_000_000);
        let b = d.tick(502_000_000);
        assert_eq!(a.position, b.position, "no trial: the device holds");
        assert!(!b.status().contains(DeviceStatus::PATIENT_ACTIVE));
        // A path the core cannot use is refused and the device stays idle.
        let mut bad = Trial::idle(2);
        bad.set_path("dot", &[[0.0, 0.0], [0.0, 0.0]], 0.0).unwrap();
        bad.trial_id = 4;
        bad.phase = Phase::Running as u32;
        assert!(d.on_trial(&bad).is_some());
        assert_eq!(d.tick(503_000_000).trial_id, 0);
    }
}
