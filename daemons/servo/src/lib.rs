//! The servo: every device state gets one force command, computed by the trial's
//! assistance law (the core's, as in training) through the safety chain:
//!
//! 1. non-finite or out-of-range input (device state, gain, path) → fault → zero force;
//! 2. saturation at the servo's force limit (never above the device's);
//! 3. rate limit on force change;
//! 4. stale gain → κ ramps to zero; stale device state → zero force and fault;
//! 5. missed states and late cycles are overruns, never replayed; K in a row → fault.
//!
//! A fault holds the force at zero until the inputs have been valid for a while. The
//! steady-state cycle allocates nothing, blocks only waiting for the next state, and logs
//! nothing (see the allocation test).

use anyhow::Context;
use ar3n_config::{ServoParams, SystemConfig};
use ar3n_core::{AssistLaw, Assistant, Config, Path, Tracker, Vec2};
use ar3n_msg::iceoryx2::port::listener::Listener;
use ar3n_msg::{
    DeviceCommand, DeviceState, Instance, LoopStatus, MAX_PATH_SAMPLES, PolicyGain, Pub,
    ServoTelemetry, Sub, Svc, Trial, assist_mode, command_mode, device_status, fault, monotonic_ns,
    names, newest, phase, servo_flags,
};
use ar3n_rt::{Heartbeat, LoopStats, Signals, StatusReporter};
use std::time::Duration;

#[derive(clap::Parser, Debug)]
#[command(
    name = "ar3n-servo",
    version,
    about = "1 kHz assistance servo with the safety chain"
)]
pub struct Args {
    /// The system instance to join.
    #[arg(long, default_value = "main")]
    pub instance: String,
    /// System configuration file (TOML).
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
}

/// Largest position accepted from the device, cm: beyond any desktop device's reach.
const MAX_POSITION_CM: f64 = 100.0;

#[derive(Debug, Clone, Copy)]
struct TrialState {
    id: u64,
    mode: u32,
    kappa: f64,
    running: bool,
    valid: bool,
}

/// The servo's law and safety chain, without ports.
pub struct ServoCore {
    params: ServoParams,
    model: Config,
    period_ns: u64,
    path: Path,
    samples: Vec<Vec2>,
    tracker: Tracker,
    assistant: Assistant,
    trial: TrialState,
    kappa: f64,
    last_gain: Option<PolicyGain>,
    gain_fault: bool,
    last_task_ns: u64,
    last_state_seq: Option<u64>,
    last_position: Option<Vec2>,
    last_over_budget: bool,
    fault: u32,
    fault_clear_left: u32,
    consecutive_overruns: u32,
    seq: u64,
    pub missed_states: u64,
    pub overruns: u64,
    pub faults: u64,
}

impl ServoCore {
    pub fn new(cfg: &SystemConfig) -> ServoCore {
        let model = cfg.model();
        let limit = cfg.servo.force_limit_n.min(cfg.device.force_limit_n);
        ServoCore {
            params: cfg.servo,
            period_ns: 1_000_000_000 / model.env.physics_hz as u64,
            path: Path::with_capacity(MAX_PATH_SAMPLES),
            samples: Vec::with_capacity(MAX_PATH_SAMPLES),
            tracker: Tracker::new(&model.tracking),
            assistant: Assistant::new(
                AssistLaw::None,
                &model.assist,
                model.env.physics_hz as f64,
                limit,
            ),
            model,
            trial: TrialState {
                id: 0,
                mode: assist_mode::NONE,
                kappa: 0.0,
                running: false,
                valid: false,
            },
            kappa: 0.0,
            last_gain: None,
            gain_fault: false,
            last_task_ns: 0,
            last_state_seq: None,
            last_position: None,
            last_over_budget: false,
            fault: fault::NONE,
            fault_clear_left: 0,
            consecutive_overruns: 0,
            seq: 0,
            missed_states: 0,
            overruns: 0,
            faults: 0,
        }
    }

    pub fn fault(&self) -> u32 {
        self.fault
    }

    fn fault_clear_cycles(&self) -> u32 {
        (self.params.fault_clear_ms * 1e6 / self.period_ns as f64).ceil() as u32
    }

    /// The task showed it is alive (an error history, or a trial message).
    pub fn on_task_alive(&mut self, now_ns: u64) {
        self.last_task_ns = now_ns;
    }

    /// A new or changed trial: rebuilds the path in place and selects the law.
    pub fn on_trial(&mut self, t: &Trial, now_ns: u64) {
        self.last_task_ns = now_ns;
        let same = t.trial_id == self.trial.id;
        self.trial.running = t.phase == phase::RUNNING;
        if same {
            return;
        }
        self.trial.id = t.trial_id;
        self.trial.mode = t.mode;
        self.trial.kappa = t.kappa;
        self.tracker.reset();
        self.assistant.reset();
        self.kappa = 0.0;
        if t.phase != phase::RUNNING {
            self.trial.valid = false;
            return;
        }
        self.samples.clear();
        self.samples
            .extend(t.samples().iter().map(|p| Vec2::new(p[0], p[1])));
        let law = match t.mode {
            assist_mode::NONE => Some(AssistLaw::None),
            assist_mode::ER
                if t.er_zone_cm.is_finite()
                    && t.er_zone_cm >= 0.0
                    && t.er_gain_n_per_cm.is_finite()
                    && t.er_gain_n_per_cm >= 0.0 =>
            {
                Some(AssistLaw::ErrorReduction {
                    zone_cm: t.er_zone_cm,
                    gain_n_per_cm: t.er_gain_n_per_cm,
                })
            }
            assist_mode::CONSTANT if (0.0..=1.0).contains(&t.kappa) => {
                Some(AssistLaw::proportional(&self.model.assist))
            }
            assist_mode::POLICY => Some(AssistLaw::proportional(&self.model.assist)),
            _ => None,
        };
        self.trial.valid = match law {
            Some(law) => {
                self.assistant.set_law(law);
                self.path.assign_samples(&self.samples, t.length_cm).is_ok()
            }
            None => false,
        };
    }

    /// A gain from the policy. A non-finite or out-of-range one is a fault.
    pub fn on_gain(&mut self, g: PolicyGain) {
        if g.kappa.is_finite() && (0.0..=1.0).contains(&g.kappa) {
            self.last_gain = Some(g);
        } else {
            self.gain_fault = true;
            self.last_gain = None;
        }
    }

    /// Marks that the previous cycle's compute time was over budget.
    pub fn set_over_budget(&mut self, over: bool) {
        self.last_over_budget = over;
    }

    fn latch(&mut self, code: u32) {
        if self.fault == fault::NONE {
            self.faults += 1;
        }
        self.fault = code;
        self.fault_clear_left = self.fault_clear_cycles();
    }

    /// One cycle for a new device state.
    pub fn step(&mut self, s: &DeviceState, now_ns: u64) -> (DeviceCommand, ServoTelemetry) {
        // 5. Overruns: a seq gap means states were skipped (never replayed).
        let mut overrun = self.last_over_budget;
        if let Some(prev) = self.last_state_seq
            && s.seq > prev + 1
        {
            self.missed_states += s.seq - prev - 1;
            overrun = true;
        }
        self.last_state_seq = Some(s.seq);
        if overrun {
            self.overruns += 1;
            self.consecutive_overruns += 1;
        } else {
            self.consecutive_overruns = 0;
        }

        // 1. Inputs.
        let x = Vec2::new(s.position[0], s.position[1]);
        let v = Vec2::new(s.velocity[0], s.velocity[1]);
        let state_ok =
            x.iter().chain(v.iter()).all(|c| c.is_finite()) && x.norm() < MAX_POSITION_CM;
        let task_alive =
            now_ns.saturating_sub(self.last_task_ns) as f64 <= self.params.task_stale_ms * 1e6;
        let running =
            self.trial.running && self.trial.id != 0 && s.trial_id == self.trial.id && task_alive;
        let mut now_fault = fault::NONE;
        if !state_ok {
            now_fault = fault::NON_FINITE_STATE;
        } else if s.status & device_status::FAULT != 0 {
            now_fault = fault::DEVICE_FAULT;
        } else if std::mem::take(&mut self.gain_fault) {
            now_fault = fault::NON_FINITE_GAIN;
        } else if self.trial.running && self.trial.id != 0 && !self.trial.valid {
            now_fault = fault::BAD_TRIAL;
        } else if self.consecutive_overruns >= self.params.max_consecutive_overruns {
            now_fault = fault::OVERRUNS;
        }
        if now_fault != fault::NONE {
            self.latch(now_fault);
        } else if self.fault != fault::NONE {
            self.fault_clear_left = self.fault_clear_left.saturating_sub(1);
            if self.fault_clear_left == 0 {
                self.fault = fault::NONE;
            }
        }

        let mut flags = 0;
        // 4. κ, with the stale-gain ramp in policy mode.
        let mut gain_age_ns = 0;
        let mut policy_id = 0;
        let dt = self.period_ns as f64 * 1e-9;
        self.kappa = match self.trial.mode {
            assist_mode::CONSTANT => self.trial.kappa,
            assist_mode::POLICY => {
                let fresh = self.last_gain.filter(|g| {
                    now_ns.saturating_sub(g.t_ns) as f64 <= self.params.gain_stale_ms * 1e6
                });
                if let Some(g) = self.last_gain {
                    gain_age_ns = now_ns.saturating_sub(g.t_ns);
                    policy_id = g.policy_id;
                }
                match fresh {
                    Some(g) => g.kappa,
                    None => {
                        flags |= servo_flags::STALE_GAIN;
                        (self.kappa - self.params.kappa_ramp_per_s * dt).max(0.0)
                    }
                }
            }
            _ => 0.0,
        };

        let mut proj = None;
        if running && self.trial.valid && state_ok {
            proj = Some(self.tracker.update(&self.path, x));
        }
        // 2–3. The law with saturation and rate limit, or zero.
        let (force, gain, mode) = match proj {
            Some(p) if self.fault == fault::NONE => {
                let c = self.assistant.command(self.kappa, x, &p);
                if c.saturated {
                    flags |= servo_flags::CLAMPED;
                }
                (c.force, c.gain_n_per_cm, command_mode::FORCE)
            }
            _ => {
                self.assistant.set_last(Vec2::zeros());
                (Vec2::zeros(), 0.0, command_mode::ZERO)
            }
        };
        if self.fault != fault::NONE {
            flags |= servo_flags::FAULT;
        }
        if !running {
            flags |= servo_flags::NO_TRIAL;
        }
        if self.trial.running && !task_alive {
            flags |= servo_flags::STALE_TASK;
        }
        let moved = match self.last_position {
            Some(p) if state_ok => (x - p).norm(),
            _ => 0.0,
        };
        self.last_position = state_ok.then_some(x);
        self.seq += 1;
        let cmd = DeviceCommand {
            seq: self.seq,
            t_ns: now_ns,
            state_seq: s.seq,
            force: [force.x, force.y],
            expiry_ns: (self.params.command_expiry_ms * 1e6) as u64,
            mode,
            _reserved: 0,
        };
        let p = proj.unwrap_or(ar3n_core::Projection {
            s: self.tracker.progress(),
            point: x,
            tangent: Vec2::new(1.0, 0.0),
            normal: Vec2::new(0.0, 1.0),
            error: 0.0,
        });
        let tel = ServoTelemetry {
            seq: self.seq,
            t_ns: now_ns,
            state_seq: s.seq,
            state_t_ns: s.t_ns,
            trial_id: if running { self.trial.id } else { 0 },
            trial_start_seq: s.trial_start_seq,
            position: s.position,
            target: [p.point.x, p.point.y],
            error_cm: p.error,
            progress_cm: self.tracker.progress(),
            kappa: self.kappa,
            gain_n_per_cm: gain,
            force: [force.x, force.y],
            moved_cm: moved,
            flags,
            fault: self.fault,
            policy_id,
            wake_latency_ns: now_ns.saturating_sub(s.t_ns),
            compute_ns: 0,
            state_to_command_ns: 0,
            gain_age_ns,
            missed_states: self.missed_states,
            overruns: self.overruns,
        };
        (cmd, tel)
    }

    /// No device state within the timeout: zero force, and a fault once states had come.
    pub fn stale(&mut self, now_ns: u64) -> (DeviceCommand, ServoTelemetry) {
        if self.last_state_seq.is_some() {
            self.latch(fault::STALE_DEVICE);
        }
        self.assistant.set_last(Vec2::zeros());
        self.seq += 1;
        let cmd = DeviceCommand {
            seq: self.seq,
            t_ns: now_ns,
            state_seq: self.last_state_seq.unwrap_or(0),
            force: [0.0; 2],
            expiry_ns: (self.params.command_expiry_ms * 1e6) as u64,
            mode: command_mode::ZERO,
            _reserved: 0,
        };
        let tel = ServoTelemetry {
            seq: self.seq,
            t_ns: now_ns,
            state_seq: self.last_state_seq.unwrap_or(0),
            state_t_ns: 0,
            trial_id: 0,
            trial_start_seq: 0,
            position: [0.0; 2],
            target: [0.0; 2],
            error_cm: 0.0,
            progress_cm: self.tracker.progress(),
            kappa: self.kappa,
            gain_n_per_cm: 0.0,
            force: [0.0; 2],
            moved_cm: 0.0,
            flags: servo_flags::STALE_DEVICE
                | servo_flags::NO_TRIAL
                | if self.fault != fault::NONE {
                    servo_flags::FAULT
                } else {
                    0
                },
            fault: self.fault,
            policy_id: 0,
            wake_latency_ns: 0,
            compute_ns: 0,
            state_to_command_ns: 0,
            gain_age_ns: 0,
            missed_states: self.missed_states,
            overruns: self.overruns,
        };
        (cmd, tel)
    }
}

/// The servo with its ports: one [`Servo::cycle`] per device state.
pub struct Servo {
    core: ServoCore,
    listener: Listener<Svc>,
    state_sub: Sub<DeviceState>,
    trial_sub: Sub<Trial>,
    hist_sub: Sub<ar3n_msg::ErrorHistory>,
    gain_sub: Sub<PolicyGain>,
    cmd_pub: Pub<DeviceCommand>,
    tel_pub: Pub<ServoTelemetry>,
    status: StatusReporter,
    pub stats: LoopStats,
    timeout: Duration,
    budget_ns: u64,
    last_state_rx_ns: u64,
    // Kept alive for the ports.
    _node: ar3n_msg::iceoryx2::node::Node<Svc>,
}

/// What one cycle did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Cycle {
    /// A device state was answered.
    Answered,
    /// No state within the timeout: zero force published.
    Stale,
    /// Woken without a new state (a spurious or drained event).
    Idle,
}

impl Servo {
    pub fn new(
        instance: &Instance,
        cfg: &SystemConfig,
        granted: ar3n_rt::RtGranted,
    ) -> anyhow::Result<Servo> {
        let node = ar3n_msg::node(instance, "servo")?;
        let (listener, state_sub, trial_sub, hist_sub, gain_sub, cmd_pub, tel_pub, status_pub) =
            ar3n_msg::retry(ar3n_msg::OPEN_TIMEOUT, || {
                Ok((
                    ar3n_msg::listener(&ar3n_msg::device_state_event(&node)?, names::DEVICE_STATE)?,
                    ar3n_msg::subscriber(&ar3n_msg::device_state(&node)?, names::DEVICE_STATE)?,
                    ar3n_msg::subscriber(&ar3n_msg::trial(&node)?, names::TRIAL)?,
                    ar3n_msg::subscriber(&ar3n_msg::error_history(&node)?, names::ERROR_HISTORY)?,
                    ar3n_msg::subscriber(&ar3n_msg::gain(&node)?, names::GAIN)?,
                    ar3n_msg::publisher(&ar3n_msg::device_command(&node)?, names::DEVICE_COMMAND)?,
                    ar3n_msg::publisher(&ar3n_msg::telemetry(&node)?, names::TELEMETRY)?,
                    ar3n_msg::publisher::<LoopStatus>(
                        &ar3n_msg::status(&node, "servo")?,
                        "ar3n/servo/status",
                    )?,
                ))
            })?;
        Ok(Servo {
            core: ServoCore::new(cfg),
            listener,
            state_sub,
            trial_sub,
            hist_sub,
            gain_sub,
            cmd_pub,
            tel_pub,
            status: StatusReporter::new(status_pub, granted),
            stats: LoopStats::default(),
            timeout: Duration::from_secs_f64(cfg.servo.state_timeout_ms * 1e-3),
            budget_ns: (cfg.servo.compute_budget_us * 1e3) as u64,
            last_state_rx_ns: monotonic_ns(),
            _node: node,
        })
    }

    pub fn core(&self) -> &ServoCore {
        &self.core
    }

    /// Records what the realtime set-up granted, for the status reports.
    pub fn set_granted(&mut self, granted: ar3n_rt::RtGranted) {
        self.status.set_granted(granted);
    }

    /// Status reports published so far.
    pub fn status_reports(&self) -> u64 {
        self.status.published()
    }

    /// Waits for the next device state (at most the state timeout) and answers it.
    pub fn cycle(&mut self) -> Cycle {
        // Wait until the state timeout's deadline, not a full timeout from now, and with a
        // precise timer: the soak measured 10.7–11.2 ms to zero force for a 5 ms timeout
        // with `Listener::timed_wait` (jiffy-rounded) from now.
        let timeout_ns = self.timeout.as_nanos() as u64;
        let left = (self.last_state_rx_ns + timeout_ns).saturating_sub(monotonic_ns());
        ar3n_msg::wait_event(
            &self.listener,
            Duration::from_nanos(left.clamp(50_000, timeout_ns)),
        );
        let now = monotonic_ns();
        while let Ok(Some(t)) = self.trial_sub.receive() {
            self.core.on_trial(t.payload(), now);
        }
        if newest(&self.hist_sub).is_some() {
            self.core.on_task_alive(now);
        }
        if let Some(g) = newest(&self.gain_sub) {
            self.core.on_gain(g);
        }
        let outcome = match newest(&self.state_sub) {
            Some(s) => {
                self.last_state_rx_ns = now;
                let (cmd, mut tel) = self.core.step(&s, now);
                let _ = self.cmd_pub.send_copy(cmd);
                let sent = monotonic_ns();
                tel.compute_ns = sent - now;
                tel.state_to_command_ns = sent.saturating_sub(s.t_ns);
                let _ = self.tel_pub.send_copy(tel);
                // Wake latency: from the device's publish to this wake-up.
                let period = self.core.period_ns;
                self.stats.wake(tel.wake_latency_ns, now, period);
                self.stats.compute.record(tel.compute_ns);
                self.stats.latency.record(tel.state_to_command_ns);
                self.core.set_over_budget(tel.compute_ns > self.budget_ns);
                Cycle::Answered
            }
            None if now.saturating_sub(self.last_state_rx_ns) >= self.timeout.as_nanos() as u64 => {
                let (cmd, tel) = self.core.stale(now);
                let _ = self.cmd_pub.send_copy(cmd);
                let _ = self.tel_pub.send_copy(tel);
                self.last_state_rx_ns = now;
                Cycle::Stale
            }
            None => Cycle::Idle,
        };
        self.stats.overruns = self.core.overruns;
        self.stats.faults = self.core.faults;
        self.status.maybe_publish(now, &self.stats);
        outcome
    }

    pub fn write_final(&self, run_dir: &std::path::Path) {
        self.status.write_final(run_dir, "servo", &self.stats);
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = SystemConfig::load_or_default(args.config.as_deref())?;
    let instance = Instance::new(&args.instance)?;
    instance.create_dirs()?;
    let signals = Signals::install().context("cannot install signal handlers")?;
    let mut servo = Servo::new(&instance, &cfg, ar3n_rt::RtGranted::default())?;
    // After the ports exist: their shared memory is mapped, and locked with the rest.
    let granted = ar3n_rt::make_realtime("servo", &cfg.servo.rt);
    servo.set_granted(granted);
    let heartbeat = Heartbeat::default();
    let _watchdog = ar3n_rt::spawn_watchdog(heartbeat.clone(), signals.clone());
    ar3n_rt::notify_ready("servo running");
    tracing::info!("servo running on instance `{}`", instance.name());
    let mut last_fault = fault::NONE;
    while !signals.stop_requested() {
        servo.cycle();
        heartbeat.beat();
        // Logging stays off the steady state: only on a fault's transitions.
        let f = servo.core().fault();
        if f != last_fault {
            if f == fault::NONE {
                tracing::info!("servo fault cleared");
            } else {
                tracing::warn!("servo fault: {}; force held at zero", fault::describe(f));
            }
            last_fault = f;
        }
    }
    ar3n_rt::notify_stopping();
    servo.write_final(instance.run_dir());
    let s = &servo.stats;
    tracing::info!(
        "servo stopped after {} cycles, {} overruns, {} missed states; state-to-command {}",
        s.cycles,
        s.overruns,
        servo.core().missed_states,
        ar3n_rt::describe(&s.latency.percentiles())
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(seq: u64, x: [f64; 2], trial_id: u64) -> DeviceState {
        DeviceState {
            seq,
            t_ns: seq * 1_000_000,
            position: x,
            velocity: [0.0; 2],
            force: [0.0; 2],
            trial_id,
            trial_start_seq: 1,
            command_seq: 0,
            command_t_ns: 0,
            status: device_status::ENABLED,
            _reserved: 0,
        }
    }

    fn trial(mode: u32, kappa: f64) -> Trial {
        let cfg = Config::default();
        let shape = ar3n_core::Shape::builtin("circle", &cfg).unwrap();
        let mut t = Trial::idle(1);
        t.set_shape(&shape).unwrap();
        t.trial_id = 7;
        t.phase = phase::RUNNING;
        t.mode = mode;
        t.kappa = kappa;
        t.er_zone_cm = 0.3;
        t.er_gain_n_per_cm = 3.0;
        t
    }

    fn servo() -> ServoCore {
        // A task that never goes stale, unless a test says otherwise.
        let mut cfg = SystemConfig::default();
        cfg.servo.task_stale_ms = 1e9;
        ServoCore::new(&cfg)
    }

    #[test]
    fn a_silent_task_ends_the_assistance() {
        let mut s = ServoCore::new(&SystemConfig::default());
        s.on_trial(&trial(assist_mode::CONSTANT, 1.0), 0);
        let (cmd, _) = s.step(&state(1, [5.4, 0.0], 7), 100_000_000);
        assert_ne!(cmd.force, [0.0, 0.0]);
        s.on_task_alive(150_000_000);
        let (cmd, _) = s.step(&state(2, [5.4, 0.0], 7), 340_000_000);
        assert_ne!(cmd.force, [0.0, 0.0]);
        // 200 ms without a history: the task is gone.
        let (cmd, tel) = s.step(&state(3, [5.4, 0.0], 7), 350_000_001);
        assert_eq!(cmd.force, [0.0, 0.0]);
        assert!(tel.flags & servo_flags::STALE_TASK != 0 && tel.flags & servo_flags::NO_TRIAL != 0);
        assert_eq!(tel.fault, fault::NONE);
    }

    #[test]
    fn constant_gain_pulls_toward_the_path() {
        let mut s = servo();
        s.on_trial(&trial(assist_mode::CONSTANT, 0.5), 0);
        // Circle of radius 5 starting at (5, 0): 0.4 cm outside.
        let (cmd, tel) = s.step(&state(1, [5.4, 0.0], 7), 1_000_000);
        assert_eq!(cmd.mode, command_mode::FORCE);
        assert!((tel.error_cm - 0.4).abs() < 1e-3);
        assert!((cmd.force[0] + 0.6).abs() < 1e-3, "{:?}", cmd.force);
        assert_eq!(tel.flags & servo_flags::FAULT, 0);
    }

    #[test]
    fn nan_state_faults_to_zero_force_and_clears_after_valid_inputs() {
        let mut s = servo();
        s.on_trial(&trial(assist_mode::CONSTANT, 1.0), 0);
        let (cmd, tel) = s.step(&state(1, [f64::NAN, 0.0], 7), 1_000_000);
        assert_eq!(cmd.force, [0.0, 0.0]);
        assert_eq!(cmd.mode, command_mode::ZERO);
        assert_eq!(tel.fault, fault::NON_FINITE_STATE);
        // Valid states: still zero until fault_clear_ms (500 cycles) have passed.
        for seq in 2..=500 {
            let (cmd, _) = s.step(&state(seq, [5.4, 0.0], 7), seq * 1_000_000);
            assert_eq!(cmd.force, [0.0, 0.0], "cycle {seq}");
        }
        let (cmd, tel) = s.step(&state(501, [5.4, 0.0], 7), 501_000_000);
        assert_eq!(tel.fault, fault::NONE);
        // The force comes back through the rate limit, not as a step.
        assert!(
            cmd.force[0] < 0.0 && cmd.force[0] >= -1.0 - 1e-12,
            "{:?}",
            cmd.force
        );
        assert_eq!(s.faults, 1);
    }

    #[test]
    fn bad_gain_and_bad_path_fault() {
        let mut s = servo();
        s.on_trial(&trial(assist_mode::POLICY, 0.0), 0);
        s.on_gain(PolicyGain {
            seq: 1,
            t_ns: 1_000_000,
            history_seq: 1,
            history_t_ns: 0,
            kappa: f64::NAN,
            policy_id: 9,
        });
        let (_, tel) = s.step(&state(1, [5.4, 0.0], 7), 1_000_000);
        assert_eq!(tel.fault, fault::NON_FINITE_GAIN);

        let mut s = servo();
        let mut t = trial(assist_mode::CONSTANT, 0.5);
        t.samples[3] = [f64::NAN, 0.0];
        s.on_trial(&t, 0);
        let (cmd, tel) = s.step(&state(1, [5.4, 0.0], 7), 1_000_000);
        assert_eq!(tel.fault, fault::BAD_TRIAL);
        assert_eq!(cmd.force, [0.0, 0.0]);
    }

    #[test]
    fn stale_gain_ramps_kappa_to_zero() {
        let mut s = servo();
        s.on_trial(&trial(assist_mode::POLICY, 0.0), 0);
        s.on_gain(PolicyGain {
            seq: 1,
            t_ns: 0,
            history_seq: 1,
            history_t_ns: 0,
            kappa: 0.8,
            policy_id: 9,
        });
        let (_, tel) = s.step(&state(1, [5.4, 0.0], 7), 10_000_000);
        assert_eq!(tel.kappa, 0.8);
        assert_eq!(tel.policy_id, 9);
        // 60 ms later the gain is stale: κ falls by 2 per second, 0.002 per cycle.
        let mut k = 0.8;
        for seq in 2..=500u64 {
            let (_, tel) = s.step(&state(seq, [5.4, 0.0], 7), 60_000_001 + seq * 1_000_000);
            assert!(tel.flags & servo_flags::STALE_GAIN != 0);
            assert!(tel.kappa <= k && tel.kappa >= 0.0);
            k = tel.kappa;
        }
        assert_eq!(k, 0.0);
    }

    #[test]
    fn consecutive_overruns_fault_and_stale_device_zeroes() {
        let mut s = servo();
        s.on_trial(&trial(assist_mode::CONSTANT, 0.5), 0);
        let mut seq = 1;
        s.step(&state(seq, [5.4, 0.0], 7), 0);
        // Five cycles in a row each skip a state.
        for _ in 0..5 {
            seq += 2;
            s.step(&state(seq, [5.4, 0.0], 7), seq * 1_000_000);
        }
        assert_eq!(s.fault(), fault::OVERRUNS);
        assert_eq!(s.missed_states, 5);
        let (cmd, tel) = s.stale(100_000_000);
        assert_eq!(cmd.mode, command_mode::ZERO);
        assert_eq!(tel.fault, fault::STALE_DEVICE);
        assert!(tel.flags & servo_flags::STALE_DEVICE != 0);
    }

    #[test]
    fn no_trial_or_other_trial_means_no_force() {
        let mut s = servo();
        s.on_trial(&trial(assist_mode::CONSTANT, 1.0), 0);
        let (cmd, tel) = s.step(&state(1, [5.4, 0.0], 8), 0);
        assert_eq!(cmd.force, [0.0, 0.0]);
        assert!(tel.flags & servo_flags::NO_TRIAL != 0);
    }
}
