//! The constants of Force Dimension's SDK header (`dhdc.h`, SDK 3.7–3.10: read from the
//! header as published; see docs/devices.md).

/// `dhdEnableForce` values.
pub const DHD_ON: u8 = 1;
pub const DHD_OFF: u8 = 0;

/// `dhdSetForce`'s non-error return: a motor was clipped (the force asked for is beyond
/// what the device can give in this pose).
pub const DHD_MOTOR_SATURATED: i32 = 2;

/// `dhdGetStatus`'s array: `DHD_MAX_STATUS` is 16 in SDK 3.7 and grew since, so the
/// driver passes a buffer this large (a newer SDK writes no further than its own count).
pub const STATUS_LEN: usize = 32;
pub const DHD_STATUS_POWER: usize = 0;
pub const DHD_STATUS_CONNECTED: usize = 1;
pub const DHD_STATUS_FORCE: usize = 5;
pub const DHD_STATUS_ERROR: usize = 9;
pub const DHD_STATUS_FORCEOFFCAUSE: usize = 14;

/// Causes of the device's FORCE OFF state, at `DHD_STATUS_FORCEOFFCAUSE`.
pub const DHD_FORCEOFF_NONE: i32 = 0;
pub const DHD_FORCEOFF_BUTTON: i32 = 1;
pub const DHD_FORCEOFF_VELOCITY: i32 = 2;
pub const DHD_FORCEOFF_WATCHDOG: i32 = 3;
pub const DHD_FORCEOFF_SOFTWARE: i32 = 4;
pub const DHD_FORCEOFF_USBDISCN: i32 = 5;
pub const DHD_FORCEOFF_DEADMAN: i32 = 6;

/// `dhdGetButton` reads buttons 0–15 (`DHD_MAX_BUTTONS`).
pub const MAX_BUTTONS: u32 = 16;

/// The "default device" of the header's C++ default arguments (`char ID = -1`), passed
/// explicitly from Rust.
pub const DEFAULT_ID: i8 = -1;
