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
        let name = match device_name {
            "" => None,
            n => Some(CString::new(n).map_err(|_| OpenError {
                name: n.escape_debug().to_string(),
                library: hd.path().to_owned(),
                source: HdError {
                    call: "touch.device_name",
                    code: 0,
                    name: "a NUL character",
                    internal: 0,
                    message: "a device name cannot contain NUL".into(),
                },
            })?),
        };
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
        drain(&self.hd);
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
    /// The first scheduler error's code (0: none; [`PANICKED`]: the frame panicked).
    pub error: AtomicU32,
    /// The scheduler thread's SCHED_FIFO priority in effect (0: none), after the first frame.
    pub fifo: AtomicU32,
}

/// The work of one frame, besides calibration (the daemon's device loop, or the check's
/// reading).
/// `Send`: the frame moves to the scheduler's thread, which owns it while the scheduler runs.
pub trait Frame: Send {
    fn device(&mut self) -> &mut TouchDevice;
    /// Called inside the frame once calibration is done (and before, for a frame that
    /// only reads). `now_ns` on CLOCK_MONOTONIC.
    fn tick(&mut self, now_ns: u64);
    /// Every frame, calibrated or not: the callback is alive (the watchdog's heartbeat).
    fn beat(&self) {}
    /// Once, at the first frame (before calibration, not in steady state): the scheduler
    /// thread's SCHED_FIFO priority in effect (0: none).
    fn on_realtime(&mut self, _fifo_priority: u32) {}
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
    fifo_priority: u8,
}

/// Frames between calibration checks (10 Hz at 1 kHz).
const CALIBRATION_EVERY: u64 = 100;

/// Errors popped from HDAPI's stack at most per call: a library that keeps reporting must
/// not hold the callback (or a guard) forever.
const MAX_ERRORS: usize = 32;

/// Drains the library's error stack (bounded), returning the first error popped.
fn drain(hd: &Hd) -> Option<crate::hd::HDErrorInfo> {
    let first = hd.error();
    for _ in 1..MAX_ERRORS {
        if hd.error().is_none() {
            break;
        }
    }
    first
}

/// The code `Shared::error` holds when the driver's own frame panicked.
pub const PANICKED: u32 = u32::MAX;

unsafe extern "C" fn callback<F: Frame>(data: *mut c_void) -> HDCallbackCode {
    // SAFETY: `data` is the `Context<F>` that `Scheduler::start` leaked for this callback,
    // used by nothing else until the scheduler has stopped (`Scheduler::stop`).
    let ctx = unsafe { &mut *(data as *mut Context<F>) };
    // A panic must not unwind into C (that aborts, skipping every guard): it zeroes the
    // force, switches force output off and ends the callback; the main thread reports it.
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| frame(ctx)));
    outcome.unwrap_or_else(|_| {
        let hd = &*ctx.hd;
        hd.set_doubles(consts::HD_CURRENT_FORCE, &[0.0; 3]);
        hd.disable(consts::HD_FORCE_OUTPUT);
        ctx.shared.error.store(PANICKED, Ordering::Release);
        ctx.shared.done.store(true, Ordering::Release);
        consts::HD_CALLBACK_DONE
    })
}

/// One frame: calibration until done, then the frame's work, then the frame's errors.
fn frame<F: Frame>(ctx: &mut Context<F>) -> HDCallbackCode {
    let hd = &*ctx.hd;
    let h = ctx.frame.device().handle();
    let now = ar3n_rt::monotonic_ns();
    hd.begin_frame(h);
    if ctx.shared.stop.load(Ordering::Acquire) {
        hd.set_doubles(consts::HD_CURRENT_FORCE, &[0.0; 3]);
        hd.end_frame(h);
        drain(hd);
        ctx.shared.done.store(true, Ordering::Release);
        return consts::HD_CALLBACK_DONE;
    }
    let n = ctx.shared.ticks.fetch_add(1, Ordering::Relaxed);
    if n == 0 {
        let fifo = raise_this_thread(ctx.fifo_priority);
        ctx.shared.fifo.store(fifo, Ordering::Relaxed);
        ctx.frame.on_realtime(fifo);
    }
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
    // The frame's errors (HDAPI stacks them): the first latches the fault, so the next
    // frame writes zero force.
    if let Some(e) = drain(hd)
        && ctx.frame.device().on_error(e).is_some()
    {
        ctx.shared.error.store(e.error_code, Ordering::Release);
    }
    consts::HD_CALLBACK_CONTINUE
}

/// SCHED_FIFO at `priority` for the scheduler's thread, unless the vendor library already
/// made it realtime (its choice stands) or `priority` is 0. Returns the priority in effect
/// (0: not realtime, refused or not asked). A syscall, once, at the first frame.
fn raise_this_thread(priority: u8) -> u32 {
    // SAFETY: pthread_self and the sched calls only read or set this thread's policy.
    unsafe {
        let me = libc::pthread_self();
        let mut policy = 0;
        let mut param: libc::sched_param = std::mem::zeroed();
        if libc::pthread_getschedparam(me, &mut policy, &mut param) == 0
            && (policy == libc::SCHED_FIFO || policy == libc::SCHED_RR)
        {
            return param.sched_priority as u32;
        }
        if priority == 0 {
            return 0;
        }
        param.sched_priority = i32::from(priority);
        if libc::pthread_setschedparam(me, libc::SCHED_FIFO, &param) == 0 {
            u32::from(priority)
        } else {
            0
        }
    }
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
    /// `fifo_priority`: SCHED_FIFO for the scheduler's thread if the library left it at
    /// normal priority (0: leave it).
    pub fn start(
        hd: Arc<Hd>,
        frame: F,
        rate_hz: u32,
        style: i32,
        enable_force: bool,
        fifo_priority: u8,
    ) -> Result<Scheduler<F>, HdError> {
        let shared = Arc::new(Shared::default());
        let ctx = Box::into_raw(Box::new(Context {
            hd: hd.clone(),
            frame,
            shared: shared.clone(),
            enable_force,
            style,
            fifo_priority,
        }));
        hd.set_scheduler_rate(rate_hz);
        // SAFETY: `ctx` lives until `stop` has stopped the scheduler and unscheduled the
        // callback (or, if the callback never confirmed its end, forever); `F: Send`, so
        // the scheduler's thread may own it meanwhile.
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
        let confirmed = self.callback_done();
        self.hd.stop_scheduler();
        self.hd.unschedule(self.handle);
        self.hd.disable(consts::HD_FORCE_OUTPUT);
        drain(&self.hd);
        if !confirmed {
            // The callback may still be inside the library (stuck in a frame): its context
            // is left allocated rather than freed under it.
            return None;
        }
        // SAFETY: the callback returned DONE and the scheduler has stopped: it no longer
        // runs, and nothing else holds the context.
        let ctx = unsafe { Box::from_raw(ctx) };
        Some(ctx.frame)
    }
}

impl<F: Frame> Drop for Scheduler<F> {
    fn drop(&mut self) {
        self.halt();
    }
}
