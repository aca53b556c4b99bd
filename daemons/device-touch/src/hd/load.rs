//! Finding and opening the vendor library, and resolving its entry points, with one error
//! that says what to install and where.

use super::Entries;
use libloading::Library;
use std::path::Path;

/// What to do when there is no usable library (also in `docs/devices.md`).
pub const INSTALL_HINT: &str = "install OpenHaptics for Linux (3D Systems' developer \
edition 3.4: its `install` script puts libHD.so.3.4.0 in /usr/lib with the libHD.so link) \
and the Touch device driver (libPhantomIOLib42.so in /usr/lib, GTDD_HOME=/usr/share/3DSystems), \
or point `touch.library` or AR3N_HD_LIB at libHD.so; see docs/devices.md";

/// The library could not be used.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// No library file where it was looked for.
    #[error("no OpenHaptics HDAPI library found (tried {tried}): {INSTALL_HINT}")]
    NotFound { tried: String },
    /// A file that is there but does not load (not a library, wrong architecture, or one
    /// of its own dependencies is missing).
    #[error("{path} does not load ({reason}): {INSTALL_HINT}")]
    NotLoadable { path: String, reason: String },
    /// A library without an entry point the driver needs: not libHD, or too old.
    #[error(
        "{path} has no `{symbol}`: it is not OpenHaptics' libHD (3.0 or later); {INSTALL_HINT}"
    )]
    MissingSymbol { path: String, symbol: &'static str },
}

/// Where OpenHaptics releases put the library, in the order tried: the name the 3.4
/// installer links (found through the loader's path and cache), its versioned names, and
/// 3.0's /usr/lib64 location.
pub fn candidates() -> &'static [&'static str] {
    &[
        "libHD.so",
        "libHD.so.3.4",
        "/usr/lib/libHD.so.3.4.0",
        "libHD.so.3.0",
        "/usr/lib64/libHD.so.3.0.0",
    ]
}

fn open_one(name: &str) -> Result<Library, String> {
    // RTLD_LAZY | RTLD_GLOBAL, as CHAI3D opens it: libHD loads the device driver's own
    // library, which resolves symbols against it.
    let flags = libc::RTLD_LAZY | libc::RTLD_GLOBAL;
    // SAFETY: loading a shared library runs its initialisers; HDAPI's only set up state.
    unsafe { libloading::os::unix::Library::open(Some(name), flags) }
        .map(Library::from)
        .map_err(|e| e.to_string())
}

/// Opens `explicit`, or the first candidate that loads.
pub(super) fn open(explicit: Option<&str>) -> Result<(Library, String), LoadError> {
    if let Some(path) = explicit {
        if !Path::new(path).exists() {
            return Err(LoadError::NotFound {
                tried: path.to_owned(),
            });
        }
        return open_one(path)
            .map(|l| (l, path.to_owned()))
            .map_err(|reason| LoadError::NotLoadable {
                path: path.to_owned(),
                reason,
            });
    }
    let mut tried = Vec::new();
    for name in candidates() {
        match open_one(name) {
            Ok(lib) => return Ok((lib, (*name).to_owned())),
            // A file that exists but fails is worth its own message.
            Err(reason) if name.starts_with('/') && Path::new(name).exists() => {
                return Err(LoadError::NotLoadable {
                    path: (*name).to_owned(),
                    reason,
                });
            }
            Err(_) => tried.push(*name),
        }
    }
    Err(LoadError::NotFound {
        tried: tried.join(", "),
    })
}

/// Resolves every entry point the driver uses, or names the first one missing.
pub(super) fn entries(lib: &Library, path: &str) -> Result<Entries, LoadError> {
    macro_rules! sym {
        ($name:literal) => {{
            // SAFETY: the symbol's type is the verbatim header's prototype (see `Entries`);
            // the pointer is used only while `lib` stays loaded (`Hd` owns both).
            match unsafe { lib.get(concat!($name, "\0").as_bytes()) } {
                Ok(s) => *s,
                Err(_) => {
                    return Err(LoadError::MissingSymbol {
                        path: path.to_owned(),
                        symbol: $name,
                    });
                }
            }
        }};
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
