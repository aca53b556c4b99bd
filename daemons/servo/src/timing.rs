//! The servo's timing constants, converted from the configuration's milliseconds once.

use ar3n_config::ServoParams;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoTiming {
    /// One device period, ns.
    pub period_ns: u64,
    /// The life of each command, ns.
    pub command_expiry_ns: u64,
    /// No device state for this long: stale device, ns.
    pub state_timeout_ns: u64,
    /// A gain older than this is stale, ns.
    pub gain_stale_ns: u64,
    /// No sign of the task for this long ends the assistance, ns.
    pub task_stale_ns: u64,
    /// A cycle computing longer than this is an overrun, ns.
    pub budget_ns: u64,
    /// Cycles of valid inputs that clear a fault.
    pub fault_clear_cycles: u32,
    /// How far κ falls per cycle while the gain is stale.
    pub kappa_ramp_per_cycle: f64,
}

impl ServoTiming {
    pub fn new(p: &ServoParams, physics_hz: u32) -> ServoTiming {
        let period_ns = 1_000_000_000 / physics_hz as u64;
        let ms = |v: f64| (v * 1e6) as u64;
        ServoTiming {
            period_ns,
            command_expiry_ns: ms(p.command_expiry_ms),
            state_timeout_ns: ms(p.state_timeout_ms),
            gain_stale_ns: ms(p.gain_stale_ms),
            task_stale_ns: ms(p.task_stale_ms),
            budget_ns: (p.compute_budget_us * 1e3) as u64,
            fault_clear_cycles: (p.fault_clear_ms * 1e6 / period_ns as f64).ceil() as u32,
            kappa_ramp_per_cycle: p.kappa_ramp_per_s * (period_ns as f64 * 1e-9),
        }
    }
}
