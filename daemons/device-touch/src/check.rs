//! `ar3n device check`: bring-up without force. Opens the device, prints what it says about
//! itself, runs the scheduler with force output off, and prints the calibration state and
//! live positions in the task's plane until the time is up.

use crate::device::{DeviceInfo, TouchDevice};
use crate::hd::consts;
use crate::sched::{Frame, Scheduler};
use ar3n_config::SystemConfig;
use ar3n_device::{Device, Reading};
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The check's frame: the device read with force off, the newest reading kept.
struct ReadFrame {
    device: TouchDevice,
    newest: Arc<Mutex<Option<Reading>>>,
}

impl Frame for ReadFrame {
    fn device(&mut self) -> &mut TouchDevice {
        &mut self.device
    }

    fn tick(&mut self, now_ns: u64) {
        self.device.write(None);
        let r = self.device.read(now_ns);
        // Never waits: a reading the printer holds is simply replaced at the next frame.
        if let Ok(mut slot) = self.newest.try_lock() {
            *slot = Some(r);
        }
    }

    fn before_calibration(&self) -> bool {
        true
    }
}

fn calibration_words(c: u32) -> &'static str {
    match c {
        consts::HD_CALIBRATION_OK => "calibrated",
        consts::HD_CALIBRATION_NEEDS_UPDATE => "needs an update (in progress)",
        consts::HD_CALIBRATION_NEEDS_MANUAL_INPUT => "put the stylus in the inkwell",
        0 => "not checked yet",
        _ => "unknown",
    }
}

/// Runs the check for `seconds`, printing to `out`; stops early when `stop` is set.
pub fn run(
    cfg: &SystemConfig,
    seconds: f64,
    stop: &AtomicBool,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    let (dev, info) = crate::open(&cfg.touch)?;
    print_info(out, dev.hd().path(), &info)?;
    let touch = TouchDevice::new(dev.hd().clone(), dev.handle(), cfg, &info);
    let newest = Arc::new(Mutex::new(None));
    let frame = ReadFrame {
        device: touch,
        newest: newest.clone(),
    };
    // Force output is never enabled.
    let sched = Scheduler::start(
        dev.hd().clone(),
        frame,
        cfg.env.physics_hz,
        info.calibration_style(),
        false,
        0,
    )?;
    let start = Instant::now();
    let mut result = Ok(());
    while start.elapsed().as_secs_f64() < seconds && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(200));
        if let Err(e) = crate::fault(&dev, &sched) {
            result = Err(e);
            break;
        }
        let c = sched.shared.calibration.load(Ordering::Relaxed);
        let r = *newest.lock().unwrap_or_else(|e| e.into_inner());
        match r {
            Some(r) => writeln!(
                out,
                "{:5.1} s  x {:7.2} cm  y {:7.2} cm  depth {:6.2} cm  buttons {:02b}  calibration: {}",
                start.elapsed().as_secs_f64(),
                r.position[0],
                r.position[1],
                r.depth_cm,
                r.buttons,
                calibration_words(c)
            )?,
            None => writeln!(out, "no reading yet; calibration: {}", calibration_words(c))?,
        }
    }
    let ticks = sched.shared.ticks.load(Ordering::Relaxed);
    drop(sched.stop());
    drop(dev);
    writeln!(
        out,
        "{ticks} frames at {} Hz with no force; scheduler stopped, device closed",
        cfg.env.physics_hz
    )?;
    result
}

fn print_info(out: &mut dyn Write, path: &str, info: &DeviceInfo) -> std::io::Result<()> {
    writeln!(out, "library      {path}")?;
    writeln!(out, "model        {}", info.model)?;
    writeln!(out, "serial       {}", info.serial)?;
    writeln!(
        out,
        "max force    {:.2} N (nominal)",
        info.nominal_max_force_n
    )?;
    writeln!(
        out,
        "continuous   {:.2} N (nominal)",
        info.nominal_continuous_force_n
    )?;
    writeln!(
        out,
        "calibration  styles {:03b}, using {}",
        info.calibration_styles,
        match info.calibration_style() {
            consts::HD_CALIBRATION_AUTO => "auto",
            consts::HD_CALIBRATION_INKWELL => "inkwell",
            _ => "encoder reset",
        }
    )
}
