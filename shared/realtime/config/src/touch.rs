//! The Geomagic Touch's own section: where its vendor library is, the scale of its motion,
//! its writing plane (`[touch.plane]`, shared with every 3D device), the optional dead-man
//! rule and the motors' sustained-force limit.

use crate::device::{PlaneParams, TouchFrame};
use ar3n_core::config::ConfigError;
use serde::{Deserialize, Serialize};

/// The `[touch]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TouchParams {
    /// The HDAPI library to load; empty: `$AR3N_HD_LIB`, then the names the OpenHaptics
    /// releases install (see `docs/devices.md`).
    pub library: String,
    /// The device's name in the Touch configuration tool; empty: the default device.
    pub device_name: String,
    /// Task centimetres per device millimetre (0.1: the motion one to one).
    pub scale_cm_per_mm: f64,
    /// Force only while one of these stylus buttons is held (bit 0: button 1); 0: off.
    pub dead_man_buttons: u32,
    /// Time constant of the sustained-force average, s: while it exceeds the device's
    /// nominal continuous force, the force is limited to that.
    pub sustained_force_window_s: f64,
    /// How long to wait for calibration (the stylus in the inkwell) before giving up, s.
    pub calibration_timeout_s: f64,
    /// `[touch.plane]`: the writing plane in OpenHaptics' frame (by default the Touch's
    /// vertical plane facing the user, depth towards the user).
    pub plane: PlaneParams<TouchFrame>,
}

impl Default for TouchParams {
    fn default() -> Self {
        // Motion one to one; the motors' thermal time constant is seconds, not ms.
        TouchParams {
            scale_cm_per_mm: 0.1,
            sustained_force_window_s: 2.0,
            calibration_timeout_s: 60.0,
            library: String::new(),
            device_name: String::new(),
            dead_man_buttons: 0,
            plane: PlaneParams::default(),
        }
    }
}

impl TouchParams {
    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        self.plane.validate(origin)?;
        let bad = |key: &'static str, value: String, reason: &str| {
            Err(ConfigError::invalid(origin, key, value, reason))
        };
        let pos = |x: f64| x.is_finite() && x > 0.0;
        for (key, v) in [
            ("touch.scale_cm_per_mm", self.scale_cm_per_mm),
            (
                "touch.sustained_force_window_s",
                self.sustained_force_window_s,
            ),
            ("touch.calibration_timeout_s", self.calibration_timeout_s),
        ] {
            if !pos(v) {
                return bad(key, v.to_string(), "must be a positive finite number");
            }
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
    use crate::{Axis, DeviceKind, SystemConfig};

    #[test]
    fn the_touch_section_parses_and_refuses_what_cannot_run() {
        let c = SystemConfig::from_toml_str(
            "[device]\nkind = \"touch\"\n[touch.plane]\naxes = [\"x\", \"z\"]\nmirror_x = true\n",
            "t",
        )
        .unwrap();
        assert_eq!(c.device.kind, DeviceKind::Touch);
        assert_eq!(c.touch.plane.depth_axis(), Axis::Y);
        for (text, key) in [
            ("[touch.plane]\naxes = [\"x\", \"x\"]\n", "touch.plane.axes"),
            ("[touch]\nscale_cm_per_mm = 0\n", "touch.scale_cm_per_mm"),
            (
                "[touch.plane]\nstiffness_n_per_cm = -1\n",
                "touch.plane.stiffness_n_per_cm",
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
