//! A fake OpenHaptics HDAPI library (`libar3n_fake_hd.so`) for tests: the same C symbols
//! and calling conventions as libHD, loaded by the driver through its real loader. It has
//! its own scheduler thread at the configured rate, a stylus moved by the core's virtual
//! patient tracing the system's trials (read from the trial topic, as a patient reads the
//! screen), and the faults `AR3N_FAKE_HD` asks for (see [`world::Scenario`]). What a test
//! must see from inside the device (the force set after a fault, force output switched
//! off, the scheduler stopped) goes to `$AR3N_FAKE_HD_LOG`.
//!
//! Not a driver: it may lock and log as it likes; the driver's callback may not.

#![allow(non_snake_case, clippy::missing_safety_doc)]

mod world;

use ar3n_device_touch::hd::{HDErrorInfo, HDSchedulerHandle, SchedulerCallback, consts};
use std::ffi::{c_char, c_ulong, c_void};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};
use world::{World, log};

static WORLD: Mutex<Option<World>> = Mutex::new(None);
static RUNNING: AtomicBool = AtomicBool::new(false);
static RATE_HZ: AtomicU64 = AtomicU64::new(1000);
static NEXT_HANDLE: AtomicU64 = AtomicU64::new(1);
static THREAD: Mutex<Option<std::thread::JoinHandle<()>>> = Mutex::new(None);

#[derive(Clone, Copy)]
struct Slot {
    callback: SchedulerCallback,
    data: usize,
    handle: HDSchedulerHandle,
}

static SLOTS: Mutex<[Option<Slot>; 8]> = Mutex::new([None; 8]);

fn world() -> MutexGuard<'static, Option<World>> {
    WORLD.lock().unwrap_or_else(|e| e.into_inner())
}

fn with<T>(f: impl FnOnce(&mut World) -> T) -> T {
    f(world().get_or_insert_with(World::new))
}

#[unsafe(no_mangle)]
pub extern "C" fn hdInitDevice(_name: *const c_char) -> u32 {
    with(|w| {
        if w.scenario.init_fails {
            w.errors.push(HDErrorInfo {
                error_code: consts::HD_COMM_ERROR,
                internal_error_code: -1,
                hhd: consts::HD_INVALID_HANDLE,
            });
            log("init failed");
            consts::HD_INVALID_HANDLE
        } else {
            log("device initialised");
            1
        }
    })
}

#[unsafe(no_mangle)]
pub extern "C" fn hdDisableDevice(_h: u32) {
    with(|w| w.force_enabled = false);
    log("device disabled");
}

#[unsafe(no_mangle)]
pub extern "C" fn hdGetCurrentDevice() -> u32 {
    1
}

#[unsafe(no_mangle)]
pub extern "C" fn hdGetError() -> HDErrorInfo {
    with(|w| {
        if w.errors.is_empty() {
            HDErrorInfo {
                error_code: consts::HD_SUCCESS,
                internal_error_code: 0,
                hhd: 1,
            }
        } else {
            w.errors.remove(0)
        }
    })
}

#[unsafe(no_mangle)]
pub extern "C" fn hdGetErrorString(code: u32) -> *const c_char {
    let s: &'static [u8] = match code {
        consts::HD_COMM_ERROR => b"Communication error (fake)\0",
        consts::HD_EXCEEDED_MAX_VELOCITY => b"Exceeded max velocity (fake)\0",
        consts::HD_WARM_MOTORS => b"Motors are warm (fake)\0",
        consts::HD_EXCEEDED_MAX_FORCE => b"Exceeded max force (fake)\0",
        _ => b"Error (fake)\0",
    };
    s.as_ptr().cast()
}

#[unsafe(no_mangle)]
pub extern "C" fn hdGetString(param: u32) -> *const c_char {
    let s: &'static [u8] = match param {
        consts::HD_DEVICE_MODEL_TYPE => b"Touch (fake HDAPI)\0",
        consts::HD_DEVICE_SERIAL_NUMBER => b"FAKE-0001\0",
        _ => b"\0",
    };
    s.as_ptr().cast()
}

#[unsafe(no_mangle)]
pub unsafe extern "C" fn hdGetDoublev(param: u32, out: *mut f64) {
    let values: ([f64; 3], usize) = with(|w| match param {
        consts::HD_CURRENT_POSITION => (w.pos_mm, 3),
        consts::HD_CURRENT_VELOCITY => (w.vel_mm_s, 3),
        consts::HD_NOMINAL_MAX_FORCE => ([w.scenario.max_force_n, 0.0, 0.0], 1),
        consts::HD_NOMINAL_MAX_CONTINUOUS_FORCE => ([w.scenario.continuous_n, 0.0, 0.0], 1),
        _ => ([0.0; 3], 0),
    });
    for (i, v) in values.0.iter().take(values.1).enumerate() {
        // SAFETY: HDAPI's contract: the caller's buffer holds the parameter's values.
        unsafe { *out.add(i) = *v };
    }
}

#[unsafe(no_mangle)]
pub unsafe extern "C" fn hdGetIntegerv(param: u32, out: *mut i32) {
    let v = with(|w| match param {
        consts::HD_CURRENT_BUTTONS => w.scenario.buttons,
        consts::HD_CALIBRATION_STYLE => consts::HD_CALIBRATION_INKWELL,
        _ => 0,
    });
    // SAFETY: as for hdGetDoublev.
    unsafe { *out = v };
}

#[unsafe(no_mangle)]
pub unsafe extern "C" fn hdSetDoublev(param: u32, values: *const f64) {
    if param == consts::HD_CURRENT_FORCE {
        // SAFETY: HD_CURRENT_FORCE takes three values.
        let f = unsafe { [*values, *values.add(1), *values.add(2)] };
        with(|w| w.force = f);
    }
}

#[unsafe(no_mangle)]
pub extern "C" fn hdEnable(cap: u32) {
    if cap == consts::HD_FORCE_OUTPUT {
        with(|w| {
            w.force_enabled = true;
            let calibrated = w.check_calibration_quiet();
            log(&format!(
                "force output enabled at frame {} ({})",
                w.frames,
                if calibrated {
                    "calibrated"
                } else {
                    "NOT CALIBRATED"
                }
            ));
        });
    }
}

#[unsafe(no_mangle)]
pub extern "C" fn hdDisable(cap: u32) {
    if cap == consts::HD_FORCE_OUTPUT {
        with(|w| w.force_enabled = false);
        log("force output disabled");
    }
}

#[unsafe(no_mangle)]
pub extern "C" fn hdBeginFrame(_h: u32) {}

#[unsafe(no_mangle)]
pub extern "C" fn hdEndFrame(_h: u32) {}

#[unsafe(no_mangle)]
pub extern "C" fn hdSetSchedulerRate(hz: c_ulong) {
    #[allow(clippy::unnecessary_cast)] // c_ulong is u32 on 32-bit targets
    RATE_HZ.store(hz as u64, Ordering::Relaxed);
}

#[unsafe(no_mangle)]
pub extern "C" fn hdScheduleAsynchronous(
    callback: SchedulerCallback,
    data: *mut c_void,
    _priority: u16,
) -> HDSchedulerHandle {
    let handle = NEXT_HANDLE.fetch_add(1, Ordering::Relaxed) as HDSchedulerHandle;
    let mut slots = SLOTS.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(free) = slots.iter_mut().find(|s| s.is_none()) {
        *free = Some(Slot {
            callback,
            data: data as usize,
            handle,
        });
    }
    handle
}

#[unsafe(no_mangle)]
pub extern "C" fn hdUnschedule(handle: HDSchedulerHandle) {
    let mut slots = SLOTS.lock().unwrap_or_else(|e| e.into_inner());
    for s in slots.iter_mut() {
        if s.is_some_and(|s| s.handle == handle) {
            *s = None;
        }
    }
}

#[unsafe(no_mangle)]
pub extern "C" fn hdStartScheduler() {
    if RUNNING.swap(true, Ordering::AcqRel) {
        return;
    }
    with(|_| ());
    let t = std::thread::Builder::new()
        .name("fake-hd-scheduler".into())
        .spawn(scheduler)
        .expect("the fake scheduler thread starts");
    *THREAD.lock().unwrap_or_else(|e| e.into_inner()) = Some(t);
    log("scheduler started");
}

#[unsafe(no_mangle)]
pub extern "C" fn hdStopScheduler() {
    RUNNING.store(false, Ordering::Release);
    if let Some(t) = THREAD.lock().unwrap_or_else(|e| e.into_inner()).take() {
        let _ = t.join();
    }
    log("scheduler stopped");
}

#[unsafe(no_mangle)]
pub extern "C" fn hdCheckCalibration() -> u32 {
    with(World::check_calibration)
}

#[unsafe(no_mangle)]
pub extern "C" fn hdUpdateCalibration(_style: u32) {
    with(World::update_calibration)
}

/// The scheduler thread: every period, each scheduled callback, then the world's tick.
fn scheduler() {
    let trials = world::TrialFeed::open();
    let period = 1_000_000_000 / RATE_HZ.load(Ordering::Relaxed).max(1);
    let mut next = ar3n_rt::monotonic_ns() + period;
    while RUNNING.load(Ordering::Acquire) {
        ar3n_rt::sleep_until(next);
        next += period;
        let slots = *SLOTS.lock().unwrap_or_else(|e| e.into_inner());
        for s in slots.iter().flatten() {
            // SAFETY: the driver scheduled this callback with this data.
            let code = unsafe { (s.callback)(s.data as *mut c_void) };
            if code == consts::HD_CALLBACK_DONE {
                hdUnschedule(s.handle);
            }
        }
        with(|w| {
            if let Some(feed) = &trials {
                feed.drain(|t| w.on_trial(t));
            }
            w.step();
        });
    }
}
