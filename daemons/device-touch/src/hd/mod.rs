//! OpenHaptics' HDAPI, loaded at run time (as CHAI3D does: `dlopen` with `RTLD_LAZY |
//! RTLD_GLOBAL`), so the workspace builds and tests on machines without the vendor SDK.
//!
//! Types and signatures are those of the verbatim headers (`hdDefines.h`, `hdDevice.h`,
//! `hdScheduler.h`; see [`consts`] for where they were read). `HDAPIENTRY` and `HDCALLBACK`
//! expand to `__attribute__((stdcall))` on Linux, which GCC ignores on x86-64 (the only
//! architecture 3D Systems ships for Linux): the ABI is plain C.

pub mod consts;
mod load;

pub use load::{INSTALL_HINT, LoadError, candidates};

use std::ffi::{CStr, c_char, c_ulong, c_void};

#[allow(clippy::upper_case_acronyms)]
pub type HHD = u32;
pub type HDenum = u32;
pub type HDerror = u32;
pub type HDint = i32;
pub type HDushort = u16;
pub type HDCallbackCode = u32;
pub type HDSchedulerHandle = c_ulong;
/// `HDCallbackCode (HDCALLBACK *HDSchedulerCallback)(void *pUserData)`.
pub type SchedulerCallback = unsafe extern "C" fn(*mut c_void) -> HDCallbackCode;

/// `HDErrorInfo`, returned by value from `hdGetError` (three 4-byte fields).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HDErrorInfo {
    pub error_code: HDerror,
    pub internal_error_code: i32,
    pub hhd: HHD,
}

/// The entry points the driver uses, resolved once from the loaded library.
#[derive(Clone, Copy)]
pub(crate) struct Entries {
    pub init_device: unsafe extern "C" fn(*const c_char) -> HHD,
    pub disable_device: unsafe extern "C" fn(HHD),
    pub get_current_device: unsafe extern "C" fn() -> HHD,
    pub get_error: unsafe extern "C" fn() -> HDErrorInfo,
    pub get_error_string: unsafe extern "C" fn(HDerror) -> *const c_char,
    pub get_string: unsafe extern "C" fn(HDenum) -> *const c_char,
    pub get_doublev: unsafe extern "C" fn(HDenum, *mut f64),
    pub get_integerv: unsafe extern "C" fn(HDenum, *mut HDint),
    pub set_doublev: unsafe extern "C" fn(HDenum, *const f64),
    pub enable: unsafe extern "C" fn(HDenum),
    pub disable: unsafe extern "C" fn(HDenum),
    pub begin_frame: unsafe extern "C" fn(HHD),
    pub end_frame: unsafe extern "C" fn(HHD),
    pub set_scheduler_rate: unsafe extern "C" fn(c_ulong),
    pub schedule_asynchronous:
        unsafe extern "C" fn(SchedulerCallback, *mut c_void, HDushort) -> HDSchedulerHandle,
    pub start_scheduler: unsafe extern "C" fn(),
    pub stop_scheduler: unsafe extern "C" fn(),
    pub unschedule: unsafe extern "C" fn(HDSchedulerHandle),
    pub check_calibration: unsafe extern "C" fn() -> HDenum,
    pub update_calibration: unsafe extern "C" fn(HDenum),
}

/// The loaded library. Every wrapper passes plain values, or buffers at least as large as
/// the parameter it asks for (16 values: `HD_CURRENT_TRANSFORM`'s size, the largest), so
/// they are safe to call whenever the library is HDAPI; none allocates.
pub struct Hd {
    e: Entries,
    path: String,
    // Last: unloaded after everything that could still call into it.
    _lib: libloading::Library,
}

/// A call the device refused, with the library's own words.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{call} failed: {name} (0x{code:04x}, internal {internal}): {message}")]
pub struct HdError {
    pub call: &'static str,
    pub code: HDerror,
    pub name: &'static str,
    pub internal: i32,
    pub message: String,
}

const VALUES: usize = 16;

impl Hd {
    /// Loads the library at `explicit` (`touch.library` or `$AR3N_HD_LIB`), or the first
    /// of [`candidates`] that loads.
    pub fn load(explicit: Option<&str>) -> Result<Hd, LoadError> {
        let (lib, path) = load::open(explicit)?;
        let e = load::entries(&lib, &path)?;
        Ok(Hd { e, path, _lib: lib })
    }

    /// Where the library was loaded from.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// The oldest error on the library's stack, if any (popped). Allocation-free.
    #[inline]
    pub fn error(&self) -> Option<HDErrorInfo> {
        // SAFETY: no arguments; returns a plain struct by value.
        let e = unsafe { (self.e.get_error)() };
        (e.error_code != consts::HD_SUCCESS).then_some(e)
    }

    /// `Err` with the library's message if `call` left an error (not for the callback).
    pub fn check(&self, call: &'static str) -> Result<(), HdError> {
        match self.error() {
            None => Ok(()),
            Some(e) => Err(HdError {
                call,
                code: e.error_code,
                name: consts::error_name(e.error_code),
                internal: e.internal_error_code,
                message: self.error_string(e.error_code),
            }),
        }
    }

    pub fn error_string(&self, code: HDerror) -> String {
        // SAFETY: a plain code in; a static C string (or null) out.
        cstr(unsafe { (self.e.get_error_string)(code) })
    }

    /// Opens the device by its configured name (`None`: `HD_DEFAULT_DEVICE`).
    pub fn init_device(&self, name: Option<&CStr>) -> Result<HHD, HdError> {
        let p = name.map_or(std::ptr::null(), CStr::as_ptr);
        // SAFETY: a NUL-terminated string that outlives the call, or null.
        let h = unsafe { (self.e.init_device)(p) };
        self.check("hdInitDevice")?;
        if h == consts::HD_INVALID_HANDLE {
            return Err(HdError {
                call: "hdInitDevice",
                code: 0,
                name: "HD_INVALID_HANDLE",
                internal: 0,
                message: "the library returned no device".into(),
            });
        }
        Ok(h)
    }

    pub fn disable_device(&self, h: HHD) {
        // SAFETY: a handle the library gave us.
        unsafe { (self.e.disable_device)(h) }
    }

    pub fn current_device(&self) -> HHD {
        // SAFETY: no arguments.
        unsafe { (self.e.get_current_device)() }
    }

    pub fn string(&self, param: HDenum) -> String {
        // SAFETY: a plain enum in; a C string owned by the library (or null) out.
        cstr(unsafe { (self.e.get_string)(param) })
    }

    /// The first `N` values of a double parameter.
    #[inline]
    pub fn doubles<const N: usize>(&self, param: HDenum) -> [f64; N] {
        let mut buf = [0.0f64; VALUES];
        // SAFETY: the buffer holds more values than any parameter has.
        unsafe { (self.e.get_doublev)(param, buf.as_mut_ptr()) };
        std::array::from_fn(|i| buf[i])
    }

    #[inline]
    pub fn integer(&self, param: HDenum) -> i32 {
        let mut buf = [0i32; VALUES];
        // SAFETY: as for `doubles`.
        unsafe { (self.e.get_integerv)(param, buf.as_mut_ptr()) };
        buf[0]
    }

    #[inline]
    pub fn set_doubles(&self, param: HDenum, values: &[f64; 3]) {
        // SAFETY: the parameters the driver sets (HD_CURRENT_FORCE) take three values.
        unsafe { (self.e.set_doublev)(param, values.as_ptr()) }
    }

    pub fn enable(&self, cap: HDenum) {
        // SAFETY: a plain enum.
        unsafe { (self.e.enable)(cap) }
    }

    pub fn disable(&self, cap: HDenum) {
        // SAFETY: a plain enum.
        unsafe { (self.e.disable)(cap) }
    }

    #[inline]
    pub fn begin_frame(&self, h: HHD) {
        // SAFETY: a handle the library gave us.
        unsafe { (self.e.begin_frame)(h) }
    }

    #[inline]
    pub fn end_frame(&self, h: HHD) {
        // SAFETY: as above.
        unsafe { (self.e.end_frame)(h) }
    }

    pub fn set_scheduler_rate(&self, hz: u32) {
        // SAFETY: a plain value.
        unsafe { (self.e.set_scheduler_rate)(hz as c_ulong) }
    }

    /// # Safety
    /// `data` must stay valid, and only `callback` may use it, until the scheduler has
    /// stopped and the callback is unscheduled.
    pub unsafe fn schedule_asynchronous(
        &self,
        callback: SchedulerCallback,
        data: *mut c_void,
        priority: HDushort,
    ) -> HDSchedulerHandle {
        // SAFETY: the caller keeps `data` alive as documented.
        unsafe { (self.e.schedule_asynchronous)(callback, data, priority) }
    }

    pub fn start_scheduler(&self) {
        // SAFETY: no arguments.
        unsafe { (self.e.start_scheduler)() }
    }

    pub fn stop_scheduler(&self) {
        // SAFETY: no arguments.
        unsafe { (self.e.stop_scheduler)() }
    }

    pub fn unschedule(&self, h: HDSchedulerHandle) {
        // SAFETY: a handle the library gave us.
        unsafe { (self.e.unschedule)(h) }
    }

    #[inline]
    pub fn check_calibration(&self) -> HDenum {
        // SAFETY: no arguments.
        unsafe { (self.e.check_calibration)() }
    }

    #[inline]
    pub fn update_calibration(&self, style: i32) {
        // SAFETY: a plain value.
        unsafe { (self.e.update_calibration)(style as HDenum) }
    }
}

fn cstr(p: *const c_char) -> String {
    if p.is_null() {
        return String::new();
    }
    // SAFETY: the library returns NUL-terminated strings it owns.
    unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
}
