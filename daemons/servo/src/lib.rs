//! The servo: every device state gets one force command, computed by the trial's
//! assistance law (the core's, as in training) through the safety chain:
//!
//! 1. non-finite or out-of-range input (device state, gain, path) → fault → zero force;
//! 2. saturation at the servo's force limit (never above the device's);
//! 3. rate limit on force change;
//! 4. stale gain → κ ramps to zero; stale device state → zero force and fault;
//! 5. missed states and late cycles are overruns, never replayed; K in a row → fault.
//!
//! A fault holds the force at zero until the inputs have been valid for a while.
//!
//! - [`safety`]: the chain (checks, latch, overruns, stale-gain ramp), apart from
//! - [`law`]: the trial's path, tracker and the core's assistance law;
//! - [`core`]: one cycle of both, building the command and the telemetry;
//! - [`ports`]: the ports, the wait for each state, status and fault reports.
//!
//! The steady-state cycle allocates nothing, blocks only waiting for the next state, and
//! logs nothing: fault transitions go to a log thread through a lock-free ring, status
//! percentiles are computed by the status thread (see the allocation test).

pub mod core;
pub mod law;
pub mod ports;
pub mod safety;
pub mod timing;

pub use crate::core::{Output, ServoCore};
pub use ports::{Cycle, Servo, ServoError};

use ar3n_daemon::{CommonArgs, Started};

#[derive(clap::Parser, Debug)]
#[command(
    name = "ar3n-servo",
    version,
    about = "1 kHz assistance servo with the safety chain"
)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let s = Started::new(&args.common)?;
    let mut servo = Servo::new(&s.instance, &s.cfg)?;
    // After the ports exist: their shared memory is mapped, and locked with the rest.
    servo.set_granted(ar3n_daemon::make_realtime("servo", &s.cfg.servo.rt));
    ar3n_rt::notify_ready("servo running");
    tracing::info!("servo running on instance `{}`", s.instance.name());
    while !s.signals.stop_requested() {
        servo.cycle();
        s.heartbeat.beat();
    }
    ar3n_rt::notify_stopping();
    let missed = servo.core().missed_states();
    let status = servo.finish();
    tracing::info!(
        "servo stopped after {} cycles, {} overruns, {missed} missed states; state-to-command {}",
        status.cycles,
        status.overruns,
        status.latency.describe()
    );
    Ok(())
}

#[cfg(test)]
mod tests;
