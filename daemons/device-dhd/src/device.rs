//! A Force Dimension device behind the device boundary: each tick it reads the end
//! effector, maps it onto the writing plane, adds the virtual plane's spring, limits the
//! force and sets it, and watches the device's own status for forces switched off. Called
//! on the device loop's thread: no allocation, blocking or logging.

use crate::dhd::{Dhd, consts};
use ar3n_config::SystemConfig;
use ar3n_device::plane::{DriverState, DriverTick, ForceLimit, PlaneForce};
use ar3n_device::{Device, Reading};
use ar3n_msg::DeviceStatus;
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
    /// The SDK's measured loop rate stayed off the configured one (the watching thread
    /// asked the loop to stop).
    Rate,
}

impl DhdFault {
    /// The code [`Shared::fault`] holds (0: none).
    pub fn code(self) -> u32 {
        match self {
            DhdFault::ForceOff(c) => c.clamp(1, 999) as u32,
            DhdFault::Comm => 1000,
            DhdFault::Rate => 1001,
        }
    }

    pub fn from_code(code: u32) -> Option<DhdFault> {
        match code {
            0 => None,
            1000 => Some(DhdFault::Comm),
            1001 => Some(DhdFault::Rate),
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
                DhdFault::ForceOff(_) | DhdFault::Rate => DeviceStatus::DEVICE_ERROR,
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
            DhdFault::Rate => "the SDK's loop rate",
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
            DhdFault::Rate => "the SDK measured the loop far from the configured rate",
        }
    }
}

/// What the loop's thread and the watching thread share.
#[derive(Default)]
pub struct Shared {
    /// [`DhdFault::code`] of the first fault (0: none).
    pub fault: AtomicU32,
    /// Forces were asked for (the enable condition held), and the device says they are
    /// on (`DHD_STATUS_FORCE`): force is sent only then.
    pub requested: AtomicBool,
    pub enabled: AtomicBool,
    /// The watching thread asks the loop to latch [`DhdFault::Rate`].
    pub trip: AtomicBool,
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
    enable_buttons: u32,
    /// Buttons read each tick: enough for the dead-man and enable masks, and two shown.
    button_count: u32,
    force: Option<[f64; 2]>,
    /// The device is powered, connected and reports no error (`dhdGetStatus`).
    ready: bool,
    /// An enable button was seen released since start: a press counts only after one (a
    /// button held, or stuck, at start enables nothing).
    released: bool,
    requested: bool,
    enabled: bool,
    /// The newest good position and velocity (m, m/s): what a state shows after a failed
    /// read.
    last: ([f64; 3], [f64; 3]),
    fault: Option<DhdFault>,
    status: [std::ffi::c_int; consts::STATUS_LEN],
    shared: Arc<Shared>,
    ticks: u64,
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
            path: PlaneForce::new(
                &p.plane,
                scale_cm_per_mm,
                // The SDK's cap is the nominal maximum; no continuous rating is reported.
                ForceLimit::new(
                    cfg.device.force_limit_n,
                    p.max_force_n,
                    0.0,
                    1.0,
                    cfg.env.physics_dt(),
                ),
                p.dead_man_buttons,
                cfg.env.physics_dt(),
            ),
            enable_buttons: p.enable_buttons,
            button_count: (32 - masks.leading_zeros()).max(2),
            force: None,
            ready: false,
            released: false,
            requested: false,
            enabled: false,
            last: ([0.0; 3], [0.0; 3]),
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

    /// The device's own status: ready (powered, connected, no error); forces on once asked
    /// for (then force is sent), and switched off after that (a fault, named by the cause
    /// the device gives; a cause it reports while forces are on is an old one and ignored).
    fn watch_status(&mut self) {
        if !self.dhd.status(self.id, &mut self.status) {
            self.on_fault(DhdFault::Comm);
            return;
        }
        let st = &self.status;
        self.ready = st[consts::DHD_STATUS_POWER] != 0
            && st[consts::DHD_STATUS_CONNECTED] != 0
            && st[consts::DHD_STATUS_ERROR] == 0;
        let forces_on = st[consts::DHD_STATUS_FORCE] != 0;
        let cause = st[consts::DHD_STATUS_FORCEOFFCAUSE];
        if self.requested && forces_on && !self.enabled {
            self.enabled = true;
            self.shared.enabled.store(true, Ordering::Release);
        } else if self.enabled && !forces_on {
            // Off with no cause given is still off: the software's.
            self.on_fault(DhdFault::ForceOff(if cause == consts::DHD_FORCEOFF_NONE {
                consts::DHD_FORCEOFF_SOFTWARE
            } else {
                cause
            }));
        }
    }
}

/// On every exit of the loop's thread (its end, an error, a panic unwinding): zero force
/// and forces off, from the thread that was sending them.
impl Drop for DhdDevice {
    fn drop(&mut self) {
        self.dhd.set_force(self.id, [0.0; 3]);
        self.dhd.enable_force(self.id, false);
        self.shared.enabled.store(false, Ordering::Release);
    }
}

impl Device for DhdDevice {
    type TrialError = Infallible;

    fn max_force_n(&self) -> f64 {
        self.path.limit.peak_n()
    }

    fn write(&mut self, force: Option<[f64; 2]>) {
        self.force = force;
    }

    /// Reads the end effector and sets this tick's force.
    fn read(&mut self, _now_ns: u64) -> Reading {
        self.ticks += 1;
        let id = self.id;
        let (pos, vel) = match (self.dhd.position(id), self.dhd.velocity(id)) {
            (Some(p), Some(v)) => {
                self.last = (p, v);
                (p, v)
            }
            _ => {
                self.on_fault(DhdFault::Comm);
                self.last
            }
        };
        let buttons = self.dhd.buttons(id, self.button_count);
        if self.fault.is_none() {
            self.watch_status();
        }
        if self.shared.trip.load(Ordering::Acquire) {
            self.on_fault(DhdFault::Rate);
        }
        // The operator's enable condition: a press of an enable button (after it was seen
        // released), once the device is ready and nothing is wrong.
        if buttons & self.enable_buttons == 0 {
            self.released = true;
        }
        let pressed =
            self.enable_buttons == 0 || (self.released && buttons & self.enable_buttons != 0);
        if !self.requested && self.ready && self.fault.is_none() && pressed {
            if self.dhd.enable_force(id, true) < 0 {
                self.on_fault(DhdFault::Comm);
            } else {
                self.requested = true;
                self.shared.requested.store(true, Ordering::Release);
            }
        }
        let at = self
            .path
            .map
            .to_plane(pos.map(|m| m * 1e3), vel.map(|m| m * 1e3));
        let state = DriverState {
            ready: self.ready,
            enabled: self.enabled,
            fault: self.fault.map(DhdFault::status),
            command: self.force,
        };
        let DriverTick {
            mut status,
            force: f,
        } = self.path.tick(state, buttons, &at);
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
