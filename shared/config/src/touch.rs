//! Which device the system drives, and the Geomagic Touch's own section: where its vendor
//! library is, how its 3D workspace maps onto the task's writing plane, the virtual plane
//! that holds the pen on it, and the optional dead-man rule.

use ar3n_core::config::ConfigError;
use serde::{Deserialize, Serialize};

/// The device process `ar3n up` starts (`device.kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeviceKind {
    /// `ar3n-device-sim`: the core's physics and virtual patient.
    #[default]
    Sim,
    /// `ar3n-device-touch`: a Geomagic Touch through OpenHaptics' HDAPI.
    Touch,
    /// `ar3n-device-dhd`: a Force Dimension device (omega, sigma, delta, lambda) or a
    /// Novint Falcon through Force Dimension's SDK (`[dhd]`).
    Dhd,
}

impl DeviceKind {
    /// The daemon binary that drives this kind.
    pub fn binary(self) -> &'static str {
        match self {
            DeviceKind::Sim => "ar3n-device-sim",
            DeviceKind::Touch => "ar3n-device-touch",
            DeviceKind::Dhd => "ar3n-device-dhd",
        }
    }
}

impl std::str::FromStr for DeviceKind {
    type Err = String;
    fn from_str(s: &str) -> Result<DeviceKind, String> {
        match s {
            "sim" => Ok(DeviceKind::Sim),
            "touch" => Ok(DeviceKind::Touch),
            "dhd" => Ok(DeviceKind::Dhd),
            _ => Err(format!(
                "unknown device `{s}`: expected `sim`, `touch` or `dhd`"
            )),
        }
    }
}

/// A device axis, in the device's own frame: for OpenHaptics x to the user's right, y up, z
/// towards the user; for Force Dimension's SDK x towards the user, y to the right, z up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    X,
    Y,
    Z,
}

impl Axis {
    /// The axis neither of `plane` names: the plane's depth.
    pub fn depth_of(plane: [Axis; 2]) -> Axis {
        [Axis::X, Axis::Y, Axis::Z]
            .into_iter()
            .find(|a| !plane.contains(a))
            .unwrap_or(Axis::Z)
    }

    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }
}

/// The `[touch]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TouchParams {
    /// The HDAPI library to load; empty: `$AR3N_HD_LIB`, then the names the OpenHaptics
    /// releases install (see `docs/devices.md`).
    pub library: String,
    /// The device's name in the Touch configuration tool; empty: the default device.
    pub device_name: String,
    /// The device axes that make the task's x and y; the third is the depth axis.
    pub plane_axes: [Axis; 2],
    /// Task centimetres per device millimetre (0.1: the motion one to one).
    pub scale_cm_per_mm: f64,
    /// The device point (mm) at the task's origin.
    pub origin_mm: [f64; 3],
    /// Mirror the task's x (the paper's study mirrored the robot's motion to make the task
    /// harder) and the depth axis.
    pub mirror_x: bool,
    pub mirror_depth: bool,
    /// The virtual plane: a spring and damper along the depth axis, N/cm and N·s/cm.
    pub plane_stiffness_n_per_cm: f64,
    pub plane_damping_n_s_per_cm: f64,
    /// The most the virtual plane pushes, N (inside the device's force limit).
    pub plane_max_force_n: f64,
    /// Force only while one of these stylus buttons is held (bit 0: button 1); 0: off.
    pub dead_man_buttons: u32,
    /// Time constant of the sustained-force average, s: while it exceeds the device's
    /// nominal continuous force, the force is limited to that.
    pub sustained_force_window_s: f64,
    /// How long to wait for calibration (the stylus in the inkwell) before giving up, s.
    pub calibration_timeout_s: f64,
}

impl Default for TouchParams {
    fn default() -> Self {
        TouchParams {
            library: String::new(),
            device_name: String::new(),
            // The Touch's vertical plane facing the user; depth towards the user.
            plane_axes: [Axis::X, Axis::Y],
            scale_cm_per_mm: 0.1,
            origin_mm: [0.0; 3],
            mirror_x: false,
            mirror_depth: false,
            // 0.2 N/mm: well inside the Touch's rendered stiffness (~1 N/mm) at 1 kHz.
            plane_stiffness_n_per_cm: 2.0,
            plane_damping_n_s_per_cm: 0.02,
            plane_max_force_n: 1.0,
            dead_man_buttons: 0,
            sustained_force_window_s: 2.0,
            calibration_timeout_s: 60.0,
        }
    }
}

impl TouchParams {
    /// The depth axis: the one the plane does not use.
    pub fn depth_axis(&self) -> Axis {
        Axis::depth_of(self.plane_axes)
    }

    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        let bad = |key: &'static str, value: String, reason: &str| {
            Err(ConfigError::Invalid {
                origin: origin.to_owned(),
                key,
                value,
                reason: reason.to_owned(),
            })
        };
        if self.plane_axes[0] == self.plane_axes[1] {
            return bad(
                "touch.plane_axes",
                format!("{:?}", self.plane_axes),
                "must name two different axes (\"x\", \"y\" or \"z\")",
            );
        }
        let pos = |x: f64| x.is_finite() && x > 0.0;
        let non_neg = |x: f64| x.is_finite() && x >= 0.0;
        for (key, v, ok, why) in [
            (
                "touch.scale_cm_per_mm",
                self.scale_cm_per_mm,
                pos(self.scale_cm_per_mm),
                "must be a positive finite number",
            ),
            (
                "touch.plane_stiffness_n_per_cm",
                self.plane_stiffness_n_per_cm,
                non_neg(self.plane_stiffness_n_per_cm),
                "must be ≥ 0 (0: no virtual plane)",
            ),
            (
                "touch.plane_damping_n_s_per_cm",
                self.plane_damping_n_s_per_cm,
                non_neg(self.plane_damping_n_s_per_cm),
                "must be ≥ 0",
            ),
            (
                "touch.plane_max_force_n",
                self.plane_max_force_n,
                non_neg(self.plane_max_force_n),
                "must be ≥ 0",
            ),
            (
                "touch.sustained_force_window_s",
                self.sustained_force_window_s,
                pos(self.sustained_force_window_s),
                "must be a positive finite number",
            ),
            (
                "touch.calibration_timeout_s",
                self.calibration_timeout_s,
                pos(self.calibration_timeout_s),
                "must be a positive finite number",
            ),
        ] {
            if !ok {
                return bad(key, v.to_string(), why);
            }
        }
        if self.origin_mm.iter().any(|x| !x.is_finite()) {
            return bad(
                "touch.origin_mm",
                format!("{:?}", self.origin_mm),
                "must be finite",
            );
        }
        if self.dead_man_buttons > 0b11 {
            return bad(
                "touch.dead_man_buttons",
                self.dead_man_buttons.to_string(),
                "the Touch has two buttons: 0 (off), 1, 2 or 3",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SystemConfig;

    #[test]
    fn the_touch_section_parses_and_refuses_what_cannot_run() {
        let c = SystemConfig::from_toml_str(
            "[device]\nkind = \"touch\"\n[touch]\nplane_axes = [\"x\", \"z\"]\nmirror_x = true\n",
            "t",
        )
        .unwrap();
        assert_eq!(c.device.kind, DeviceKind::Touch);
        assert_eq!(c.touch.depth_axis(), Axis::Y);
        for (text, key) in [
            ("[touch]\nplane_axes = [\"x\", \"x\"]\n", "touch.plane_axes"),
            ("[touch]\nscale_cm_per_mm = 0\n", "touch.scale_cm_per_mm"),
            (
                "[touch]\nplane_stiffness_n_per_cm = -1\n",
                "touch.plane_stiffness_n_per_cm",
            ),
            ("[touch]\ndead_man_buttons = 4\n", "touch.dead_man_buttons"),
        ] {
            let e = SystemConfig::from_toml_str(text, "t")
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{text}: {e}");
        }
        let e = SystemConfig::from_toml_str("[device]\nkind = \"omega\"\n", "t").unwrap_err();
        assert!(e.to_string().contains("omega"), "{e}");
        assert_eq!("touch".parse(), Ok(DeviceKind::Touch));
        assert_eq!(DeviceKind::Touch.binary(), "ar3n-device-touch");
    }
}
