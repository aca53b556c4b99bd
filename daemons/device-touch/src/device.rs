//! The Geomagic Touch behind the device boundary: inside one HD frame it reads the stylus,
//! maps it onto the writing plane, adds the virtual plane's spring, limits the force and
//! sets it. Called on the HD scheduler's thread: no allocation, blocking or logging.

use crate::hd::{HDErrorInfo, HDerror, HHD, Hd, consts};
use ar3n_config::SystemConfig;
use ar3n_device::plane::{DriverState, DriverTick, ForceLimit, PlaneForce};
use ar3n_device::{Device, Reading};
use ar3n_msg::DeviceStatus;
use std::convert::Infallible;
use std::sync::Arc;

/// What the device itself says about its force capability (read once at start).
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceInfo {
    pub model: String,
    pub serial: String,
    /// `HD_NOMINAL_MAX_FORCE` and `HD_NOMINAL_MAX_CONTINUOUS_FORCE`, N.
    pub nominal_max_force_n: f64,
    pub nominal_continuous_force_n: f64,
    /// `HD_CALIBRATION_STYLE`: the styles the device supports (bits).
    pub calibration_styles: i32,
}

impl DeviceInfo {
    pub fn read(hd: &Hd) -> DeviceInfo {
        DeviceInfo {
            model: hd.string(consts::HD_DEVICE_MODEL_TYPE),
            serial: hd.string(consts::HD_DEVICE_SERIAL_NUMBER),
            nominal_max_force_n: hd.doubles::<1>(consts::HD_NOMINAL_MAX_FORCE)[0],
            nominal_continuous_force_n: hd.doubles::<1>(consts::HD_NOMINAL_MAX_CONTINUOUS_FORCE)[0],
            calibration_styles: hd.integer(consts::HD_CALIBRATION_STYLE),
        }
    }

    /// The style to calibrate with, as OpenHaptics' examples choose it: automatic if the
    /// device can, else the inkwell, else an encoder reset.
    pub fn calibration_style(&self) -> i32 {
        [
            consts::HD_CALIBRATION_AUTO,
            consts::HD_CALIBRATION_INKWELL,
            consts::HD_CALIBRATION_ENCODER_RESET,
        ]
        .into_iter()
        .find(|s| self.calibration_styles & s != 0)
        .unwrap_or(consts::HD_CALIBRATION_AUTO)
    }
}

/// A scheduler error that holds the force at zero, each with its own status bit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HdFault {
    WarmMotors,
    ExceededForce,
    ExceededVelocity,
    CommError,
    Other(HDerror),
}

impl HdFault {
    pub fn from_code(code: HDerror) -> HdFault {
        match code {
            consts::HD_WARM_MOTORS => HdFault::WarmMotors,
            consts::HD_EXCEEDED_MAX_FORCE | consts::HD_EXCEEDED_MAX_FORCE_IMPULSE => {
                HdFault::ExceededForce
            }
            consts::HD_EXCEEDED_MAX_VELOCITY => HdFault::ExceededVelocity,
            consts::HD_COMM_ERROR | consts::HD_COMM_CONFIG_ERROR => HdFault::CommError,
            other => HdFault::Other(other),
        }
    }

    pub fn status(self) -> DeviceStatus {
        DeviceStatus::FAULT
            | match self {
                HdFault::WarmMotors => DeviceStatus::WARM_MOTORS,
                HdFault::ExceededForce => DeviceStatus::EXCEEDED_FORCE,
                HdFault::ExceededVelocity => DeviceStatus::EXCEEDED_VELOCITY,
                HdFault::CommError => DeviceStatus::COMM_ERROR,
                HdFault::Other(_) => DeviceStatus::DEVICE_ERROR,
            }
    }

    /// What the operator should know, for the log.
    pub fn describe(self) -> &'static str {
        match self {
            HdFault::WarmMotors => "the motors are too warm: let the device cool down",
            HdFault::ExceededForce => "the device's force limit was exceeded",
            HdFault::ExceededVelocity => {
                "the stylus moved faster than the device allows (was it dropped or thrown?)"
            }
            HdFault::CommError => {
                "the device stopped answering: check its USB cable and power, then restart"
            }
            HdFault::Other(_) => "the device reported an error",
        }
    }
}

/// The Touch as a [`Device`].
pub struct TouchDevice {
    hd: Arc<Hd>,
    handle: HHD,
    path: PlaneForce,
    /// The plane force to apply; `None`: no usable command, no force at all.
    force: Option<[f64; 2]>,
    calibrated: bool,
    force_enabled: bool,
    fault: Option<HdFault>,
}

impl TouchDevice {
    pub fn new(hd: Arc<Hd>, handle: HHD, cfg: &SystemConfig, info: &DeviceInfo) -> TouchDevice {
        let t = &cfg.touch;
        TouchDevice {
            hd,
            handle,
            path: PlaneForce::new(
                &t.plane,
                t.scale_cm_per_mm,
                ForceLimit::new(
                    cfg.device.force_limit_n,
                    info.nominal_max_force_n,
                    info.nominal_continuous_force_n,
                    t.sustained_force_window_s,
                    cfg.env.physics_dt(),
                ),
                t.dead_man_buttons,
                cfg.env.physics_dt(),
            ),
            force: None,
            calibrated: false,
            force_enabled: false,
            fault: None,
        }
    }

    pub fn handle(&self) -> HHD {
        self.handle
    }

    pub fn calibrated(&self) -> bool {
        self.calibrated
    }

    /// Calibration is done; with `enable`, force output is switched on (in this frame).
    pub fn set_calibrated(&mut self, enable: bool) {
        self.calibrated = true;
        if enable && self.fault.is_none() {
            self.hd.enable(consts::HD_FORCE_OUTPUT);
            self.force_enabled = true;
        }
    }

    /// A scheduler error: force stays at zero from the next frame on, and force output is
    /// switched off. Returns the fault if it is the first.
    pub fn on_error(&mut self, e: HDErrorInfo) -> Option<HdFault> {
        let first = self.fault.is_none();
        let f = HdFault::from_code(e.error_code);
        if first {
            self.fault = Some(f);
            self.hd.set_doubles(consts::HD_CURRENT_FORCE, &[0.0; 3]);
            self.hd.disable(consts::HD_FORCE_OUTPUT);
            self.force_enabled = false;
        }
        first.then_some(f)
    }
}

impl Device for TouchDevice {
    type TrialError = Infallible;

    fn max_force_n(&self) -> f64 {
        self.path.limit.peak_n()
    }

    fn write(&mut self, force: Option<[f64; 2]>) {
        self.force = force;
    }

    /// Reads the stylus and sets this frame's force (the HD frame is open around it).
    fn read(&mut self, _now_ns: u64) -> Reading {
        let hd = &*self.hd;
        let pos = hd.doubles::<3>(consts::HD_CURRENT_POSITION);
        let vel = hd.doubles::<3>(consts::HD_CURRENT_VELOCITY);
        let buttons = hd.integer(consts::HD_CURRENT_BUTTONS) as u32;
        let at = self.path.map.to_plane(pos, vel);
        let state = DriverState {
            ready: self.calibrated,
            enabled: self.force_enabled,
            fault: self.fault.map(HdFault::status),
            command: self.force,
        };
        let DriverTick { status, force: f } = self.path.tick(state, buttons, &at);
        hd.set_doubles(consts::HD_CURRENT_FORCE, &f.device);
        Reading {
            position: at.position,
            velocity: at.velocity,
            force: f.plane,
            depth_cm: at.depth,
            buttons,
            status,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_scheduler_error_has_its_own_status_and_words() {
        let all = [
            (consts::HD_WARM_MOTORS, DeviceStatus::WARM_MOTORS),
            (consts::HD_EXCEEDED_MAX_FORCE, DeviceStatus::EXCEEDED_FORCE),
            (
                consts::HD_EXCEEDED_MAX_VELOCITY,
                DeviceStatus::EXCEEDED_VELOCITY,
            ),
            (consts::HD_COMM_ERROR, DeviceStatus::COMM_ERROR),
            (consts::HD_DEVICE_FAULT, DeviceStatus::DEVICE_ERROR),
        ];
        for (code, bit) in all {
            let f = HdFault::from_code(code);
            assert_eq!(f.status(), DeviceStatus::FAULT | bit, "{code:#x}");
            assert!(!f.describe().is_empty());
        }
        let info = DeviceInfo {
            model: "Touch".into(),
            serial: "1".into(),
            nominal_max_force_n: 3.3,
            nominal_continuous_force_n: 0.88,
            calibration_styles: consts::HD_CALIBRATION_INKWELL
                | consts::HD_CALIBRATION_ENCODER_RESET,
        };
        assert_eq!(info.calibration_style(), consts::HD_CALIBRATION_INKWELL);
    }
}
