//! The device boundary, as ros2_control's hardware interface: a [`Device`] reads a state
//! at a tick and takes a force to write; one generic 1 kHz loop ([`DeviceLoop`]) around it
//! owns everything a device process must do whatever the hardware is:
//!
//! - the absolute-deadline clock (the device is the system's clock master);
//! - the device side of the safety chain ([`CommandLimits`]): the newest command's expiry
//!   (a dead servo leaves no force applied), non-finite or non-force commands refused,
//!   and the force clamp, enforced whatever the servo sent;
//! - following the task's trial (which trial the states belong to, and from which tick);
//! - publishing each state and waking the servo, and the loop's status.
//!
//! The simulated device (`ar3n-device-sim`) is one implementation; a hardware driver is
//! another, and the servo, the task and every reader of states cannot tell them apart.
//! The loop never knows which device it drives, and a device never sees a port.

mod core;
mod event;
mod fault;
pub mod library;
mod limits;
pub mod plane;
mod ports;

pub use crate::core::DeviceCore;
pub use event::DeviceEvent;
pub use fault::{FaultPlan, InjectedFault, ParseFaultError};
pub use limits::{CommandLimits, Force};
pub use ports::{DeviceLoop, LoopError};

use ar3n_msg::Trial;

/// What a device reports at one tick, in the writing plane's centimetres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    pub position: [f64; 2],
    pub velocity: [f64; 2],
    /// The force the device applied in the plane, N: the one written, unless the device
    /// withheld it (a hardware fault, the dead-man rule) or limited it further.
    pub force: [f64; 2],
    /// Distance from the writing plane, cm (0 on a planar device).
    pub depth_cm: f64,
    /// Stylus buttons held (bit 0: button 1).
    pub buttons: u32,
    /// The device's own [`ar3n_msg::DeviceStatus`] bits: enabled, fault, calibrated, and
    /// (simulated) patient active. The loop adds the command bits (expired, clamped).
    pub status: ar3n_msg::DeviceStatus,
}

/// A haptic device behind the boundary.
///
/// Each tick the loop calls [`Device::write`] with the force to apply (already expired,
/// checked and clamped by the loop) and then [`Device::read`]. A simulated device
/// integrates the written force in `read`; a hardware device sends it at the end of its
/// frame, after reading the position at the frame's start. Both are called from the
/// realtime thread: no allocation, blocking or logging in either.
pub trait Device {
    /// Why the device cannot follow a trial (the loop reports it, off the realtime thread,
    /// and publishes no trial id). Must not own heap memory: it is made on the realtime
    /// thread. Hardware that follows every trial uses [`std::convert::Infallible`].
    type TrialError: std::fmt::Display + Send + 'static;

    /// The largest force this device may be commanded, N: the loop clamps to the lower of
    /// this and the configured limit.
    fn max_force_n(&self) -> f64 {
        f64::INFINITY
    }

    /// A running trial starts (a simulated patient begins tracing its path; hardware has
    /// nothing to do, the default). The trial's path arrives here in place, so this must not
    /// allocate.
    fn start_trial(&mut self, trial: &Trial) -> Result<(), Self::TrialError> {
        let _ = trial;
        Ok(())
    }

    /// The trial ended, or another is about to start.
    fn end_trial(&mut self) {}

    /// The force to apply over the coming tick, N; `None` when there is no usable command
    /// (expired, refused, none yet): then the device applies no force at all, not even
    /// forces of its own (a hardware device's virtual plane).
    fn write(&mut self, force: Option<[f64; 2]>);

    /// The state at this tick (`now_ns` on CLOCK_MONOTONIC).
    fn read(&mut self, now_ns: u64) -> Reading;
}
