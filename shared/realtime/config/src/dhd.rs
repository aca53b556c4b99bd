//! The `[dhd]` section: a Force Dimension device or a Novint Falcon through Force
//! Dimension's SDK (`ar3n-device-dhd`).

use crate::ConfigError;
use crate::device::{DhdFrame, PlaneParams};
use serde::{Deserialize, Serialize};

/// The `[dhd]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DhdParams {
    /// The SDK's library to load; empty: `$AR3N_DHD_LIB`, then the names the SDK installs
    /// (see `docs/devices.md`).
    pub library: String,
    /// The device to open (`dhdOpenID`); -1: the first one found (`dhdOpen`).
    pub device_id: i32,
    /// Refuse any other device type: `falcon`, `omega.3`, `omega.6`, `omega.7`, `delta.3`,
    /// `delta.6`, `sigma.7`, `sigma.6`; empty: any (the mapping must still know its
    /// workspace, or `scale_cm_per_mm` be given).
    pub device_type: String,
    /// Task centimetres per device millimetre; 0: from the device type's workspace, so
    /// that a built-in shape fills `workspace_fill` of it (the hand never moves more than
    /// the task does: at least 0.1, one to one).
    pub scale_cm_per_mm: f64,
    /// The share of the device's workspace a built-in shape may span (scale 0).
    pub workspace_fill: f64,
    /// `dhdSetMaxForce`, N: the SDK's own cap, under ours (`device.force_limit_n`, the
    /// lower of the two applies in the driver as well).
    pub max_force_n: f64,
    /// Force only while one of these buttons is held (bit i: `dhdGetButton(i)`); 0: off.
    pub dead_man_buttons: u32,
    /// The operator's enable condition: force is switched on (`dhdEnableForce`) only once
    /// one of these buttons is pressed after it was seen released (a button held or stuck
    /// at start enables nothing); 0: as soon as the device is ready.
    pub enable_buttons: u32,
    /// How long to wait for the enable condition, s.
    pub enable_timeout_s: f64,
    /// The loop rate the SDK reports (`dhdGetComFreq`) may differ from `env.physics_hz` by
    /// this share before the driver stops.
    pub com_freq_tolerance: f64,
    /// `[dhd.plane]`: the writing plane in Force Dimension's frame (x towards the user, y
    /// to the right, z up; by default y–z, the vertical plane facing the user; the SDK's
    /// origin is the workspace's centre).
    pub plane: PlaneParams<DhdFrame>,
}

impl Default for DhdParams {
    fn default() -> Self {
        DhdParams {
            library: String::new(),
            device_id: -1,
            device_type: String::new(),
            scale_cm_per_mm: 0.0,
            workspace_fill: 0.7,
            // The paper's limit (the Touch's 3.3 N): a Falcon gives about 9 N, an omega.3
            // 12 N, far more than assistance needs.
            max_force_n: 3.3,
            dead_man_buttons: 0,
            enable_buttons: 0,
            enable_timeout_s: 60.0,
            com_freq_tolerance: 0.2,
            plane: PlaneParams::default(),
        }
    }
}

/// A device type the SDK reports (`dhdGetSystemType`), its name in `dhd.device_type`, and
/// its translational workspace across, mm, where known.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhdType {
    pub code: i32,
    pub name: &'static str,
    pub workspace_mm: Option<f64>,
}

/// The types of the SDK's header (`dhdc.h`, DHD_DEVICE_*). Workspaces: the Falcon's about
/// 10 cm and the omega family's about 16 cm across (the omega.6 and .7 share the omega.3's
/// delta base); the others' are not known here, so their scale must be configured.
pub const DHD_TYPES: &[DhdType] = &[
    DhdType {
        code: 60,
        name: "falcon",
        workspace_mm: Some(100.0),
    },
    DhdType {
        code: 33,
        name: "omega.3",
        workspace_mm: Some(160.0),
    },
    DhdType {
        code: 34,
        name: "omega.6",
        workspace_mm: Some(160.0),
    },
    DhdType {
        code: 36,
        name: "omega.6",
        workspace_mm: Some(160.0),
    },
    DhdType {
        code: 35,
        name: "omega.7",
        workspace_mm: Some(160.0),
    },
    DhdType {
        code: 37,
        name: "omega.7",
        workspace_mm: Some(160.0),
    },
    DhdType {
        code: 63,
        name: "delta.3",
        workspace_mm: None,
    },
    DhdType {
        code: 64,
        name: "delta.6",
        workspace_mm: None,
    },
    DhdType {
        code: 104,
        name: "sigma.7",
        workspace_mm: None,
    },
    DhdType {
        code: 105,
        name: "sigma.7",
        workspace_mm: None,
    },
    DhdType {
        code: 106,
        name: "sigma.6",
        workspace_mm: None,
    },
    DhdType {
        code: 107,
        name: "sigma.6",
        workspace_mm: None,
    },
];

impl DhdType {
    /// The type of an SDK code, if the table has it.
    pub fn of(code: i32) -> Option<DhdType> {
        DHD_TYPES.iter().copied().find(|t| t.code == code)
    }
}

/// A device type whose workspace is not known, with no scale configured.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "the workspace of device type {code} ({name}) is not known here: set dhd.scale_cm_per_mm \
     (task cm per device mm) in the configuration"
)]
pub struct UnknownWorkspace {
    pub code: i32,
    pub name: &'static str,
}

impl DhdParams {
    /// Task centimetres per device millimetre for a device of `code` spanning a shape of
    /// `shape_cm`, or why there is none (the key to set).
    pub fn scale_for(&self, code: i32, shape_cm: f64) -> Result<f64, UnknownWorkspace> {
        if self.scale_cm_per_mm > 0.0 {
            return Ok(self.scale_cm_per_mm);
        }
        match DhdType::of(code).and_then(|t| t.workspace_mm.map(|w| (t, w))) {
            Some((_, w)) => Ok((shape_cm / (self.workspace_fill * w)).max(0.1)),
            None => Err(UnknownWorkspace {
                code,
                name: DhdType::of(code).map_or("unknown", |t| t.name),
            }),
        }
    }

    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        self.plane.validate(origin)?;
        let bad = |key: &'static str, value: String, reason: &str| {
            Err(ConfigError::invalid(origin, key, value, reason))
        };
        if !self.device_type.is_empty() && !DHD_TYPES.iter().any(|t| t.name == self.device_type) {
            let mut names: Vec<&str> = DHD_TYPES.iter().map(|t| t.name).collect();
            names.dedup();
            return bad(
                "dhd.device_type",
                self.device_type.clone(),
                &format!("must be empty (any) or one of {}", names.join(", ")),
            );
        }
        if self.device_id < -1 || self.device_id > 127 {
            return bad(
                "dhd.device_id",
                self.device_id.to_string(),
                "must be -1 (the first device) or a device index 0–127",
            );
        }
        let pos = |x: f64| x.is_finite() && x > 0.0;
        let non_neg = |x: f64| x.is_finite() && x >= 0.0;
        for (key, v, ok, why) in [
            (
                "dhd.scale_cm_per_mm",
                self.scale_cm_per_mm,
                non_neg(self.scale_cm_per_mm),
                "must be ≥ 0 (0: from the device type's workspace)",
            ),
            (
                "dhd.workspace_fill",
                self.workspace_fill,
                pos(self.workspace_fill) && self.workspace_fill <= 1.0,
                "must be in (0, 1]",
            ),
            (
                "dhd.max_force_n",
                self.max_force_n,
                pos(self.max_force_n),
                "must be a positive finite number",
            ),
            (
                "dhd.enable_timeout_s",
                self.enable_timeout_s,
                pos(self.enable_timeout_s),
                "must be a positive finite number",
            ),
            (
                "dhd.com_freq_tolerance",
                self.com_freq_tolerance,
                pos(self.com_freq_tolerance) && self.com_freq_tolerance < 1.0,
                "must be in (0, 1)",
            ),
        ] {
            if !ok {
                return bad(key, v.to_string(), why);
            }
        }
        for (key, v) in [
            ("dhd.dead_man_buttons", self.dead_man_buttons),
            ("dhd.enable_buttons", self.enable_buttons),
        ] {
            if v > 0xffff {
                return bad(key, v.to_string(), "the SDK reads 16 buttons: bits 0–15");
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Axis, DeviceKind, SystemConfig};

    #[test]
    fn the_dhd_section_parses_scales_by_device_type_and_refuses_what_cannot_run() {
        let c = SystemConfig::from_toml_str(
            "[device]\nkind = \"dhd\"\n[dhd]\ndevice_type = \"falcon\"\n",
            "t",
        )
        .unwrap();
        assert_eq!(c.device.kind, DeviceKind::Dhd);
        assert_eq!(c.dhd.plane.depth_axis(), Axis::X);
        // A 10 cm shape in 70 % of a Falcon's 100 mm: 10 / 70 cm per mm; an omega.3's
        // 160 mm would need less than the task's own motion, so it moves one to one.
        assert!((c.dhd.scale_for(60, 10.0).unwrap() - 10.0 / 70.0).abs() < 1e-12);
        assert_eq!(c.dhd.scale_for(33, 10.0).unwrap(), 0.1);
        let e = c.dhd.scale_for(104, 10.0).unwrap_err().to_string();
        assert!(
            e.contains("dhd.scale_cm_per_mm") && e.contains("sigma.7"),
            "{e}"
        );
        let given = DhdParams {
            scale_cm_per_mm: 0.25,
            ..DhdParams::default()
        };
        assert_eq!(given.scale_for(104, 10.0).unwrap(), 0.25);
        for (text, key) in [
            ("[dhd.plane]\naxes = [\"y\", \"y\"]\n", "dhd.plane.axes"),
            ("[dhd]\ndevice_type = \"omega\"\n", "dhd.device_type"),
            ("[dhd]\ndevice_id = -2\n", "dhd.device_id"),
            ("[dhd]\nworkspace_fill = 1.5\n", "dhd.workspace_fill"),
            ("[dhd]\nmax_force_n = 0\n", "dhd.max_force_n"),
            ("[dhd]\ncom_freq_tolerance = 1\n", "dhd.com_freq_tolerance"),
            ("[dhd]\nenable_buttons = 65536\n", "dhd.enable_buttons"),
        ] {
            let e = SystemConfig::from_toml_str(text, "t")
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{text}: {e}");
        }
        assert_eq!("dhd".parse(), Ok(DeviceKind::Dhd));
        assert_eq!(DeviceKind::Dhd.binary(), "ar3n-device-dhd");
    }
}
