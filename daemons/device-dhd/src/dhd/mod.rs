//! Force Dimension's SDK (`libdhd`), loaded at run time so the workspace builds and tests
//! on machines without it. The functions are `extern "C"` on Linux; the header's C++
//! default arguments (`char ID = -1`) are passed explicitly. Every wrapper takes plain
//! values or buffers of the size the SDK writes, and none allocates: they are called from
//! the device loop's thread.

pub mod consts;

use ar3n_device::library::{self, LoadError, Vendor};
use ar3n_device::vendor_symbol;
use std::ffi::{CStr, c_char, c_double, c_int, c_uchar, c_ushort};

/// What to do when there is no usable library (also in `docs/devices.md`).
pub const INSTALL_HINT: &str = "install Force Dimension's SDK for Linux (sdk-3.x: copy \
lib/release/lin-x86_64-gcc/libdhd.so.3.x to /usr/local/lib with the libdhd.so link, run \
ldconfig, and add the udev rule for the device's USB id), or point `dhd.library` or \
AR3N_DHD_LIB at libdhd.so; see docs/devices.md";

/// Force Dimension's SDK, as the loader names it.
pub const VENDOR: Vendor = Vendor {
    library: "Force Dimension SDK library (libdhd)",
    is_not: "Force Dimension's libdhd (3.7 or later)",
    hint: INSTALL_HINT,
    candidates: &[
        "libdhd.so",
        "libdhd.so.3",
        "/usr/local/lib/libdhd.so",
        "/usr/lib/libdhd.so",
    ],
};

/// The entry points the driver uses, resolved once from the loaded library (prototypes
/// of `dhdc.h`; `char` is `c_char`, signed on x86-64 Linux).
#[derive(Clone, Copy)]
struct Entries {
    open: unsafe extern "C" fn() -> c_int,
    open_id: unsafe extern "C" fn(c_char) -> c_int,
    close: unsafe extern "C" fn(c_char) -> c_int,
    get_system_type: unsafe extern "C" fn(c_char) -> c_int,
    get_system_name: unsafe extern "C" fn(c_char) -> *const c_char,
    get_serial_number: unsafe extern "C" fn(*mut c_ushort, c_char) -> c_int,
    get_position:
        unsafe extern "C" fn(*mut c_double, *mut c_double, *mut c_double, c_char) -> c_int,
    get_linear_velocity:
        unsafe extern "C" fn(*mut c_double, *mut c_double, *mut c_double, c_char) -> c_int,
    set_force: unsafe extern "C" fn(c_double, c_double, c_double, c_char) -> c_int,
    enable_force: unsafe extern "C" fn(c_uchar, c_char) -> c_int,
    set_max_force: unsafe extern "C" fn(c_double, c_char) -> c_int,
    get_status: unsafe extern "C" fn(*mut c_int, c_char) -> c_int,
    get_com_freq: unsafe extern "C" fn(c_char) -> c_double,
    get_button: unsafe extern "C" fn(c_int, c_char) -> c_int,
    error_get_last_str: unsafe extern "C" fn() -> *const c_char,
}

/// The loaded library.
pub struct Dhd {
    e: Entries,
    path: String,
    // Last: unloaded after everything that could still call into it.
    _lib: libloading::Library,
}

/// A call the SDK refused, with its own words.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{call} failed ({code}): {message}")]
pub struct DhdError {
    pub call: &'static str,
    pub code: i32,
    pub message: String,
}

impl Dhd {
    /// Loads the library at `explicit` (`dhd.library` or `$AR3N_DHD_LIB`), or the first of
    /// the SDK's names that loads.
    pub fn load(explicit: Option<&str>) -> Result<Dhd, LoadError> {
        let (lib, path) = library::open(explicit, VENDOR)?;
        macro_rules! sym {
            ($name:literal) => {
                vendor_symbol!(lib, path, VENDOR, $name)
            };
        }
        let e = Entries {
            open: sym!("dhdOpen"),
            open_id: sym!("dhdOpenID"),
            close: sym!("dhdClose"),
            get_system_type: sym!("dhdGetSystemType"),
            get_system_name: sym!("dhdGetSystemName"),
            get_serial_number: sym!("dhdGetSerialNumber"),
            get_position: sym!("dhdGetPosition"),
            get_linear_velocity: sym!("dhdGetLinearVelocity"),
            set_force: sym!("dhdSetForce"),
            enable_force: sym!("dhdEnableForce"),
            set_max_force: sym!("dhdSetMaxForce"),
            get_status: sym!("dhdGetStatus"),
            get_com_freq: sym!("dhdGetComFreq"),
            get_button: sym!("dhdGetButton"),
            error_get_last_str: sym!("dhdErrorGetLastStr"),
        };
        Ok(Dhd { e, path, _lib: lib })
    }

    /// Where the library was loaded from.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// The SDK's words for its newest error (allocates: not for the loop).
    pub fn last_error(&self) -> String {
        // SAFETY: no arguments; a C string owned by the SDK (or null).
        let p = unsafe { (self.e.error_get_last_str)() };
        if p.is_null() {
            return "no message".into();
        }
        // SAFETY: a NUL-terminated string the SDK keeps until its next error.
        unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
    }

    fn check(&self, call: &'static str, code: c_int) -> Result<c_int, DhdError> {
        if code < 0 {
            Err(DhdError {
                call,
                code,
                message: self.last_error(),
            })
        } else {
            Ok(code)
        }
    }

    /// Opens the device `id` (`dhdOpenID`), or the first one found (`-1`: `dhdOpen`);
    /// its ID.
    pub fn open(&self, id: i32) -> Result<i8, DhdError> {
        // SAFETY: plain values.
        let r = unsafe {
            if id < 0 {
                (self.e.open)()
            } else {
                (self.e.open_id)(id as c_char)
            }
        };
        self.check(if id < 0 { "dhdOpen" } else { "dhdOpenID" }, r)
            .map(|i| i as i8)
    }

    pub fn close(&self, id: i8) -> i32 {
        // SAFETY: an ID the SDK gave us.
        unsafe { (self.e.close)(id) }
    }

    pub fn system_type(&self, id: i8) -> Result<i32, DhdError> {
        // SAFETY: a plain value.
        let r = unsafe { (self.e.get_system_type)(id) };
        self.check("dhdGetSystemType", r)
    }

    pub fn system_name(&self, id: i8) -> String {
        // SAFETY: a plain value; a static C string (or null).
        let p = unsafe { (self.e.get_system_name)(id) };
        if p.is_null() {
            return "unknown".into();
        }
        // SAFETY: NUL-terminated, owned by the SDK.
        unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
    }

    pub fn serial(&self, id: i8) -> Option<u16> {
        let mut sn: c_ushort = 0;
        // SAFETY: a valid out-pointer.
        let r = unsafe { (self.e.get_serial_number)(&mut sn, id) };
        (r >= 0).then_some(sn)
    }

    /// The end effector's position, m; `None` when the call failed.
    #[inline]
    pub fn position(&self, id: i8) -> Option<[f64; 3]> {
        let (mut x, mut y, mut z) = (0.0, 0.0, 0.0);
        // SAFETY: valid out-pointers.
        let r = unsafe { (self.e.get_position)(&mut x, &mut y, &mut z, id) };
        (r >= 0).then_some([x, y, z])
    }

    /// The end effector's velocity, m/s; `None` when the call failed.
    #[inline]
    pub fn velocity(&self, id: i8) -> Option<[f64; 3]> {
        let (mut x, mut y, mut z) = (0.0, 0.0, 0.0);
        // SAFETY: valid out-pointers.
        let r = unsafe { (self.e.get_linear_velocity)(&mut x, &mut y, &mut z, id) };
        (r >= 0).then_some([x, y, z])
    }

    /// Sets the force, N: the SDK's return (negative: failed; `DHD_MOTOR_SATURATED`: a
    /// motor was clipped).
    #[inline]
    pub fn set_force(&self, id: i8, f: [f64; 3]) -> i32 {
        // SAFETY: plain values.
        unsafe { (self.e.set_force)(f[0], f[1], f[2], id) }
    }

    #[inline]
    pub fn enable_force(&self, id: i8, on: bool) -> i32 {
        let v = if on { consts::DHD_ON } else { consts::DHD_OFF };
        // SAFETY: plain values.
        unsafe { (self.e.enable_force)(v, id) }
    }

    pub fn set_max_force(&self, id: i8, n: f64) -> Result<(), DhdError> {
        // SAFETY: plain values.
        let r = unsafe { (self.e.set_max_force)(n, id) };
        self.check("dhdSetMaxForce", r).map(|_| ())
    }

    /// The status array (`DHD_STATUS_*` indices); `false` when the call failed.
    #[inline]
    pub fn status(&self, id: i8, out: &mut [c_int; consts::STATUS_LEN]) -> bool {
        // SAFETY: a buffer larger than the SDK's DHD_MAX_STATUS.
        unsafe { (self.e.get_status)(out.as_mut_ptr(), id) >= 0 }
    }

    /// The refresh rate the SDK measures, kHz.
    #[inline]
    pub fn com_freq_khz(&self, id: i8) -> f64 {
        // SAFETY: a plain value.
        unsafe { (self.e.get_com_freq)(id) }
    }

    /// Buttons 0..`count` as bits (bit i: button i held). A button the device does not
    /// have (the SDK refuses its index) reads as not held: a device with fewer buttons is
    /// not a lost device, and a missing button can only withhold force (dead-man) or never
    /// enable it.
    #[inline]
    pub fn buttons(&self, id: i8, count: u32) -> u32 {
        let mut bits = 0;
        for i in 0..count.min(consts::MAX_BUTTONS) {
            // SAFETY: plain values.
            if unsafe { (self.e.get_button)(i as c_int, id) } > 0 {
                bits |= 1 << i;
            }
        }
        bits
    }
}
