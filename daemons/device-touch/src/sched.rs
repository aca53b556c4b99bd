//! The device opened, and the 1 kHz work run in the HD scheduler's callback, with guards
//! that leave zero force, force output disabled and the scheduler stopped on every exit
//! path (a return, an error, a panic unwinding through `run`).

use crate::device::TouchDevice;
use crate::hd::{HDCallbackCode, HDSchedulerHandle, HHD, Hd, HdError, consts};
use std::ffi::{CString, c_void};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};

/// The opened device: disabled again when dropped.
pub struct Opened {
    hd: Arc<Hd>,
    handle: HHD,
}

/// `hdInitDevice` failed: the library's words and the usual causes.
#[derive(Debug, thiserror::Error)]
#[error(
    "cannot open the haptic device `{name}` through {library}: {source}. Is the Touch \
plugged in and powered, configured with Touch_Setup (the device name, or the default \
device), and can this user open it (group dialout for /dev/ttyACM0; see docs/devices.md)?"
)]
pub struct OpenError {
    name: String,
    library: String,
    source: HdError,
}

impl Opened {
    pub fn open(hd: Arc<Hd>, device_name: &str) -> Result<Opened, OpenError> {
        let name = (!device_name.is_empty()).then(|| CString::new(device_name).unwrap_or_default());
        let shown = if device_name.is_empty() {
            "default"
        } else {
            device_name
        };
        let handle = hd
            .init_device(name.as_deref())
            .map_err(|source| OpenError {
                name: shown.to_owned(),
                library: hd.path().to_owned(),
                source,
            })?;
        Ok(Opened { hd, handle })
    }

    pub fn handle(&self) -> HHD {
        self.handle
    }

    pub fn hd(&self) -> &Arc<Hd> {
        &self.hd
    }
}

impl Drop for Opened {
    fn drop(&mut self) {
        self.hd.disable(consts::HD_FORCE_OUTPUT);
        self.hd.disable_device(self.handle);
        while self.hd.error().is_some() {}
    }
}

/// What the callback and the thread that started it share.
#[derive(Default)]
pub struct Shared {
    stop: AtomicBool,
    done: AtomicBool,
    pub ticks: AtomicU64,
    /// The newest `hdCheckCalibration` answer (0 before the first).
    pub calibration: AtomicU32,
    pub calibrated: AtomicBool,
    /// The first scheduler error's code (0: none).
    pub error: AtomicU32,
}

/// The work of one frame, besides calibration (the daemon's device loop, or the check's
/// reading).
pub trait Frame {
    fn device(&mut self) -> &mut TouchDevice;
    /// Called inside the frame once calibration is done (and before, for a frame that
    /// only reads). `now_ns` on CLOCK_MONOTONIC.
    fn tick(&mut self, now_ns: u64);
    /// Every frame, calibrated or not: the callback is alive (the watchdog's heartbeat).
    fn beat(&self) {}
    /// Ticks before calibration too (the check shows positions while it waits).
    fn before_calibration(&self) -> bool {
        false
    }
}

struct Context<F: Frame> {
    hd: Arc<Hd>,
    frame: F,
    shared: Arc<Shared>,
    enable_force: bool,
    style: i32,
}

/// Frames between calibration checks (10 Hz at 1 kHz).
const CALIBRATION_EVERY: u64 = 100;

unsafe extern "C" fn callback<F: Frame>(data: *mut c_void) -> HDCallbackCode {
    // SAFETY: `data` is the `Context<F>` that `Scheduler::start` leaked for this callback,
    // used by nothing else until the scheduler has stopped (`Scheduler::stop`).
    let ctx = unsafe { &mut *(data as *mut Context<F>) };
    let hd = &*ctx.hd;
    let h = ctx.frame.device().handle();
    let now = ar3n_rt::monotonic_ns();
    hd.begin_frame(h);
    if ctx.shared.stop.load(Ordering::Acquire) {
        hd.set_doubles(consts::HD_CURRENT_FORCE, &[0.0; 3]);
        hd.end_frame(h);
        while hd.error().is_some() {}
        ctx.shared.done.store(true, Ordering::Release);
        return consts::HD_CALLBACK_DONE;
    }
    let n = ctx.shared.ticks.fetch_add(1, Ordering::Relaxed);
    ctx.frame.beat();
    let calibrated = ctx.frame.device().calibrated();
    if !calibrated && n.is_multiple_of(CALIBRATION_EVERY) {
        let c = hd.check_calibration();
        ctx.shared.calibration.store(c, Ordering::Relaxed);
        match c {
            consts::HD_CALIBRATION_OK => {
                ctx.frame.device().set_calibrated(ctx.enable_force);
                ctx.shared.calibrated.store(true, Ordering::Release);
            }
            consts::HD_CALIBRATION_NEEDS_UPDATE => hd.update_calibration(ctx.style),
            _ => {}
        }
    }
    if calibrated || ctx.frame.before_calibration() {
        ctx.frame.tick(now);
    } else {
        hd.set_doubles(consts::HD_CURRENT_FORCE, &[0.0; 3]);
    }
    hd.end_frame(h);
    // Errors of this frame (HDAPI stacks them): the first latches the fault, so the next
    // frame writes zero force.
    while let Some(e) = hd.error() {
        if ctx.frame.device().on_error(e).is_some() {
            ctx.shared.error.store(e.error_code, Ordering::Release);
        }
    }
    consts::HD_CALLBACK_CONTINUE
}

/// The callback scheduled and the scheduler running; stopped and unscheduled when stopped
/// or dropped.
pub struct Scheduler<F: Frame> {
    hd: Arc<Hd>,
    handle: HDSchedulerHandle,
    ctx: Option<*mut Context<F>>,
    pub shared: Arc<Shared>,
}

impl<F: Frame> Scheduler<F> {
    /// Schedules `frame` at the highest priority and starts the scheduler at `rate_hz`.
    /// `enable_force`: switch force output on once calibrated (the check never does).
    pub fn start(
        hd: Arc<Hd>,
        frame: F,
        rate_hz: u32,
        style: i32,
        enable_force: bool,
    ) -> Result<Scheduler<F>, HdError> {
        let shared = Arc::new(Shared::default());
        let ctx = Box::into_raw(Box::new(Context {
            hd: hd.clone(),
            frame,
            shared: shared.clone(),
            enable_force,
            style,
        }));
        hd.set_scheduler_rate(rate_hz);
        // SAFETY: `ctx` lives until `stop` has stopped the scheduler and unscheduled the
        // callback. The frame holds iceoryx2 ports, which are not `Send`: they are moved to
        // the scheduler's thread whole (node and ports together, no handle left here) and
        // used by the callback alone, one frame at a time, until `stop` takes them back.
        let handle = unsafe {
            hd.schedule_asynchronous(
                callback::<F>,
                ctx as *mut c_void,
                consts::HD_MAX_SCHEDULER_PRIORITY,
            )
        };
        let mut s = Scheduler {
            hd: hd.clone(),
            handle,
            ctx: Some(ctx),
            shared,
        };
        hd.check("hdScheduleAsynchronous")?;
        hd.start_scheduler();
        if let Err(e) = hd.check("hdStartScheduler") {
            s.halt();
            return Err(e);
        }
        Ok(s)
    }

    /// Has the callback stopped on its own (the library ended it)?
    pub fn callback_done(&self) -> bool {
        self.shared.done.load(Ordering::Acquire)
    }

    /// Zero force in a last frame, the scheduler stopped, the callback unscheduled; the
    /// frame handed back.
    pub fn stop(mut self) -> Option<F> {
        self.halt()
    }

    fn halt(&mut self) -> Option<F> {
        let ctx = self.ctx.take()?;
        self.shared.stop.store(true, Ordering::Release);
        // The callback zeroes the force and returns DONE at its next frame (1 ms); a
        // scheduler that no longer runs it is stopped all the same after 100 ms.
        let deadline = std::time::Instant::now() + std::time::Duration::from_millis(100);
        while !self.callback_done() && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        self.hd.stop_scheduler();
        self.hd.unschedule(self.handle);
        self.hd.disable(consts::HD_FORCE_OUTPUT);
        while self.hd.error().is_some() {}
        // SAFETY: the scheduler has stopped: the callback no longer runs.
        let ctx = unsafe { Box::from_raw(ctx) };
        Some(ctx.frame)
    }
}

impl<F: Frame> Drop for Scheduler<F> {
    fn drop(&mut self) {
        self.halt();
    }
}
