//! Finding and opening OpenHaptics' library (`ar3n_device::library`), and resolving its
//! entry points.

use super::Entries;
use ar3n_device::library::{self, Vendor};
use ar3n_device::vendor_symbol;
use libloading::Library;

pub use ar3n_device::library::LoadError;

/// What to do when there is no usable library (also in `docs/devices.md`).
pub const INSTALL_HINT: &str = "install OpenHaptics for Linux (3D Systems' developer \
edition 3.4: its `install` script puts libHD.so.3.4.0 in /usr/lib with the libHD.so link) \
and the Touch device driver (libPhantomIOLib42.so in /usr/lib, GTDD_HOME=/usr/share/3DSystems), \
or point `touch.library` or AR3N_HD_LIB at libHD.so; see docs/devices.md";

/// OpenHaptics' HDAPI, as the loader names it.
pub const VENDOR: Vendor = Vendor {
    library: "OpenHaptics HDAPI library",
    is_not: "OpenHaptics' libHD (3.0 or later)",
    hint: INSTALL_HINT,
    candidates: CANDIDATES,
};

/// Where OpenHaptics releases put the library, in the order tried: the name the 3.4
/// installer links (found through the loader's path and cache), its versioned names, and
/// 3.0's /usr/lib64 location.
const CANDIDATES: &[&str] = &[
    "libHD.so",
    "libHD.so.3.4",
    "/usr/lib/libHD.so.3.4.0",
    "libHD.so.3.0",
    "/usr/lib64/libHD.so.3.0.0",
];

pub fn candidates() -> &'static [&'static str] {
    CANDIDATES
}

/// Opens `explicit`, or the first candidate that loads.
pub(super) fn open(explicit: Option<&str>) -> Result<(Library, String), LoadError> {
    library::open(explicit, VENDOR)
}

/// Resolves every entry point the driver uses, or names the first one missing.
pub(super) fn entries(lib: &Library, path: &str) -> Result<Entries, LoadError> {
    macro_rules! sym {
        ($name:literal) => {
            vendor_symbol!(lib, path, VENDOR, $name)
        };
    }
    Ok(Entries {
        init_device: sym!("hdInitDevice"),
        disable_device: sym!("hdDisableDevice"),
        get_current_device: sym!("hdGetCurrentDevice"),
        get_error: sym!("hdGetError"),
        get_error_string: sym!("hdGetErrorString"),
        get_string: sym!("hdGetString"),
        get_doublev: sym!("hdGetDoublev"),
        get_integerv: sym!("hdGetIntegerv"),
        set_doublev: sym!("hdSetDoublev"),
        enable: sym!("hdEnable"),
        disable: sym!("hdDisable"),
        begin_frame: sym!("hdBeginFrame"),
        end_frame: sym!("hdEndFrame"),
        set_scheduler_rate: sym!("hdSetSchedulerRate"),
        schedule_asynchronous: sym!("hdScheduleAsynchronous"),
        start_scheduler: sym!("hdStartScheduler"),
        stop_scheduler: sym!("hdStopScheduler"),
        unschedule: sym!("hdUnschedule"),
        check_calibration: sym!("hdCheckCalibration"),
        update_calibration: sym!("hdUpdateCalibration"),
    })
}
