//! A Force Dimension device behind the device boundary: each tick it reads the end
//! effector, maps it onto the writing plane, adds the virtual plane's spring, limits the
//! force and sets it, and watches the device's own status for forces switched off. Called
//! on the device loop's thread: no allocation, blocking or logging.

use crate::dhd::{Dhd, consts};
use ar3n_config::{DhdParams, SystemConfig};
use ar3n_device::plane::{ForceLimit, PlaneForce, PlaneMap, PlaneSpring};
use ar3n_device::{Device, Reading};
use ar3n_msg::{DeviceStatus, Trial};
use std::convert::Infallible;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};

/// Why forces are off and stay off: the device's own causes, and a call that failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DhdFault {
    /// `DHD_FORCEOFF_*` (1–6, or another the SDK added).
    ForceOff(i32),
    /// A call failed: the SDK lost the device.
    Comm,
}

impl DhdFault {
    /// The code [`Shared::fault`] holds (0: none).
    pub fn code(self) -> u32 {
        match self {
            DhdFault::ForceOff(c) => c.clamp(1, 999) as u32,
            DhdFault::Comm => 1000,
        }
    }

    pub fn from_code(code: u32) -> Option<DhdFault> {
        match code {
            0 => None,
            1000 => Some(DhdFault::Comm),
            c => Some(DhdFault::ForceOff(c as i32)),
        }
    }

    pub fn status(self) -> DeviceStatus {
        DeviceStatus::FAULT
            | match self {
                DhdFault::ForceOff(consts::DHD_FORCEOFF_BUTTON) => DeviceStatus::FORCE_BUTTON,
                DhdFault::ForceOff(consts::DHD_FORCEOFF_VELOCITY) => {
                    DeviceStatus::EXCEEDED_VELOCITY
                }
                DhdFault::ForceOff(consts::DHD_FORCEOFF_WATCHDOG) => DeviceStatus::WATCHDOG,
                DhdFault::ForceOff(consts::DHD_FORCEOFF_SOFTWARE) => DeviceStatus::SOFTWARE_OFF,
                DhdFault::ForceOff(consts::DHD_FORCEOFF_USBDISCN) | DhdFault::Comm => {
                    DeviceStatus::COMM_ERROR
                }
                DhdFault::ForceOff(consts::DHD_FORCEOFF_DEADMAN) => DeviceStatus::DEAD_MAN,
                DhdFault::ForceOff(_) => DeviceStatus::DEVICE_ERROR,
            }
    }

    /// The cause's name, as the SDK's header spells it.
    pub fn name(self) -> &'static str {
        match self {
            DhdFault::ForceOff(consts::DHD_FORCEOFF_BUTTON) => "DHD_FORCEOFF_BUTTON",
            DhdFault::ForceOff(consts::DHD_FORCEOFF_VELOCITY) => "DHD_FORCEOFF_VELOCITY",
            DhdFault::ForceOff(consts::DHD_FORCEOFF_WATCHDOG) => "DHD_FORCEOFF_WATCHDOG",
            DhdFault::ForceOff(consts::DHD_FORCEOFF_SOFTWARE) => "DHD_FORCEOFF_SOFTWARE",
            DhdFault::ForceOff(consts::DHD_FORCEOFF_USBDISCN) => "DHD_FORCEOFF_USBDISCN",
            DhdFault::ForceOff(consts::DHD_FORCEOFF_DEADMAN) => "DHD_FORCEOFF_DEADMAN",
            DhdFault::ForceOff(_) => "an unknown force-off cause",
            DhdFault::Comm => "a failed SDK call",
        }
    }

    /// What the operator should know and do.
    pub fn describe(self) -> &'static str {
        match self {
            DhdFault::ForceOff(consts::DHD_FORCEOFF_BUTTON) => {
                "the force button on the device was pressed"
            }
            DhdFault::ForceOff(consts::DHD_FORCEOFF_VELOCITY) => {
                "the handle moved faster than the device's velocity threshold (was it dropped \
                 or thrown?)"
            }
            DhdFault::ForceOff(consts::DHD_FORCEOFF_WATCHDOG) => {
                "the device's watchdog expired: the host did not refresh it in time (a stalled \
                 machine, or another program holding the device)"
            }
            DhdFault::ForceOff(consts::DHD_FORCEOFF_SOFTWARE) => {
                "software switched the forces off (another program using the SDK?)"
            }
            DhdFault::ForceOff(consts::DHD_FORCEOFF_USBDISCN) => {
                "the USB cable was disconnected: check it and the power"
            }
            DhdFault::ForceOff(consts::DHD_FORCEOFF_DEADMAN) => {
                "the dead-man sensor released: the handle was let go"
            }
            DhdFault::ForceOff(_) => "the device switched its forces off",
            DhdFault::Comm => "the SDK lost the device: check its USB cable and power",
        }
    }
}

/// What the loop's thread and the watching thread share.
#[derive(Default)]
pub struct Shared {
    /// [`DhdFault::code`] of the first fault (0: none).
    pub fault: AtomicU32,
    /// Forces are enabled (the enable condition held, no fault).
    pub enabled: AtomicBool,
    /// The refresh rate the SDK measures, Hz, as f64 bits (0 before the first reading),
    /// and how many readings there have been.
    pub com_freq_hz: AtomicU64,
    pub com_freq_readings: AtomicU64,
    /// Ticks run, and ticks whose force a motor clipped (`DHD_MOTOR_SATURATED`).
    pub ticks: AtomicU64,
    pub saturated: AtomicU64,
}

impl Shared {
    pub fn com_freq_hz(&self) -> f64 {
        f64::from_bits(self.com_freq_hz.load(Ordering::Relaxed))
    }
}

/// Ticks between readings of the SDK's measured rate (1 s at 1 kHz).
const COM_FREQ_EVERY: u64 = 1000;

/// A Force Dimension device as a [`Device`].
pub struct DhdDevice {
    dhd: Arc<Dhd>,
    id: i8,
    path: PlaneForce,
    dead_man: u32,
    enable_buttons: u32,
    /// Buttons read each tick: enough for the dead-man and enable masks, and two shown.
    button_count: u32,
    force: Option<[f64; 2]>,
    enabled: bool,
    fault: Option<DhdFault>,
    status: [std::ffi::c_int; consts::STATUS_LEN],
    shared: Arc<Shared>,
    ticks: u64,
}

/// The mapping of `p` at `scale_cm_per_mm` (device millimetres; the driver reads metres).
pub fn plane_map(p: &DhdParams, scale_cm_per_mm: f64) -> PlaneMap {
    PlaneMap::new(
        p.plane_axes,
        scale_cm_per_mm,
        p.origin_mm,
        p.mirror_x,
        p.mirror_depth,
    )
}

impl DhdDevice {
    /// The device `id` of `dhd`, mapped at `scale_cm_per_mm`.
    pub fn new(
        dhd: Arc<Dhd>,
        id: i8,
        cfg: &SystemConfig,
        scale_cm_per_mm: f64,
        shared: Arc<Shared>,
    ) -> DhdDevice {
        let p = &cfg.dhd;
        let masks = p.dead_man_buttons | p.enable_buttons;
        DhdDevice {
            dhd,
            id,
            path: PlaneForce {
                map: plane_map(p, scale_cm_per_mm),
                spring: PlaneSpring::new(
                    p.plane_stiffness_n_per_cm,
                    p.plane_damping_n_s_per_cm,
                    p.plane_max_force_n,
                    cfg.env.physics_dt(),
                ),
                // The SDK's cap is the nominal maximum; no continuous rating is reported.
                limit: ForceLimit::new(
                    cfg.device.force_limit_n,
                    p.max_force_n,
                    0.0,
                    1.0,
                    cfg.env.physics_dt(),
                ),
            },
            dead_man: p.dead_man_buttons,
            enable_buttons: p.enable_buttons,
            button_count: (32 - masks.leading_zeros()).max(2),
            force: None,
            enabled: false,
            fault: None,
            status: [0; consts::STATUS_LEN],
            shared,
            ticks: 0,
        }
    }

    /// Latches the first fault: zero force now, forces disabled, the cause shared.
    fn on_fault(&mut self, f: DhdFault) {
        if self.fault.is_some() {
            return;
        }
        self.fault = Some(f);
        self.dhd.set_force(self.id, [0.0; 3]);
        self.dhd.enable_force(self.id, false);
        self.enabled = false;
        self.shared.enabled.store(false, Ordering::Release);
        self.shared.fault.store(f.code(), Ordering::Release);
    }

    /// The device's own status: forces it switched off (with the cause) once enabled.
    fn watch_status(&mut self) {
        if !self.dhd.status(self.id, &mut self.status) {
            self.on_fault(DhdFault::Comm);
            return;
        }
        let cause = self.status[consts::DHD_STATUS_FORCEOFFCAUSE];
        let forces_on = self.status[consts::DHD_STATUS_FORCE] != 0;
        if self.enabled && (!forces_on || cause != consts::DHD_FORCEOFF_NONE) {
            // Off with no cause given is still off: the software's.
            self.on_fault(DhdFault::ForceOff(if cause == consts::DHD_FORCEOFF_NONE {
                consts::DHD_FORCEOFF_SOFTWARE
            } else {
                cause
            }));
        }
    }
}

impl Device for DhdDevice {
    type TrialError = Infallible;

    fn max_force_n(&self) -> f64 {
        self.path.limit.peak_n()
    }

    fn start_trial(&mut self, _: &Trial) -> Result<(), Infallible> {
        Ok(())
    }

    fn write(&mut self, force: Option<[f64; 2]>) {
        self.force = force;
    }

    /// Reads the end effector and sets this tick's force.
    fn read(&mut self, _now_ns: u64) -> Reading {
        self.ticks += 1;
        let id = self.id;
        let (pos, vel, buttons) = match (
            self.dhd.position(id),
            self.dhd.velocity(id),
            self.dhd.buttons(id, self.button_count),
        ) {
            (Some(p), Some(v), Some(b)) => (p, v, b),
            _ => {
                self.on_fault(DhdFault::Comm);
                ([0.0; 3], [0.0; 3], 0)
            }
        };
        if self.fault.is_none() {
            self.watch_status();
        }
        // The operator's enable condition, once the device is open and nothing is wrong.
        if !self.enabled
            && self.fault.is_none()
            && (self.enable_buttons == 0 || buttons & self.enable_buttons != 0)
        {
            if self.dhd.enable_force(id, true) < 0 {
                self.on_fault(DhdFault::Comm);
            } else {
                self.enabled = true;
                self.shared.enabled.store(true, Ordering::Release);
            }
        }
        let at = self
            .path
            .map
            .to_plane(pos.map(|m| m * 1e3), vel.map(|m| m * 1e3));
        let mut status = DeviceStatus::CALIBRATED;
        if self.enabled {
            status |= DeviceStatus::ENABLED;
        }
        if let Some(f) = self.fault {
            status |= f.status();
        }
        let dead = self.dead_man != 0 && buttons & self.dead_man == 0;
        if dead {
            status |= DeviceStatus::DEAD_MAN;
        }
        let usable = self.force.filter(|_| self.enabled && !dead);
        let f = self.path.apply(usable, &at);
        if f.limited {
            status |= DeviceStatus::CLAMPED;
        }
        // Zero force is still sent when disabled: the SDK's watchdog wants its refresh.
        match self.dhd.set_force(id, f.device) {
            r if r < 0 => self.on_fault(DhdFault::Comm),
            consts::DHD_MOTOR_SATURATED => {
                status |= DeviceStatus::CLAMPED;
                self.shared.saturated.fetch_add(1, Ordering::Relaxed);
            }
            _ => {}
        }
        if self.ticks.is_multiple_of(COM_FREQ_EVERY) {
            let hz = self.dhd.com_freq_khz(id) * 1e3;
            self.shared
                .com_freq_hz
                .store(hz.to_bits(), Ordering::Relaxed);
            self.shared
                .com_freq_readings
                .fetch_add(1, Ordering::Release);
        }
        self.shared.ticks.store(self.ticks, Ordering::Relaxed);
        Reading {
            position: at.position,
            velocity: at.velocity,
            // What was sent; after a fault the device applies none.
            force: if self.fault.is_some() {
                [0.0; 2]
            } else {
                f.plane
            },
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
    fn each_force_off_cause_has_its_own_status_name_and_words() {
        let all = [
            (consts::DHD_FORCEOFF_BUTTON, DeviceStatus::FORCE_BUTTON),
            (
                consts::DHD_FORCEOFF_VELOCITY,
                DeviceStatus::EXCEEDED_VELOCITY,
            ),
            (consts::DHD_FORCEOFF_WATCHDOG, DeviceStatus::WATCHDOG),
            (consts::DHD_FORCEOFF_SOFTWARE, DeviceStatus::SOFTWARE_OFF),
            (consts::DHD_FORCEOFF_USBDISCN, DeviceStatus::COMM_ERROR),
            (consts::DHD_FORCEOFF_DEADMAN, DeviceStatus::DEAD_MAN),
        ];
        for (cause, bit) in all {
            let f = DhdFault::ForceOff(cause);
            assert_eq!(f.status(), DeviceStatus::FAULT | bit, "{cause}");
            assert!(f.name().starts_with("DHD_FORCEOFF_") && !f.describe().is_empty());
            assert_eq!(DhdFault::from_code(f.code()), Some(f));
        }
        assert_eq!(
            DhdFault::from_code(DhdFault::Comm.code()),
            Some(DhdFault::Comm)
        );
        assert_eq!(DhdFault::from_code(0), None);
        assert_eq!(
            DhdFault::ForceOff(9).status(),
            DeviceStatus::FAULT | DeviceStatus::DEVICE_ERROR
        );
    }
}
