//! `ar3n-device-sim`: stands in for the Geomagic Touch and its driver.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    ar3n_rt::init_logging();
    let args = ar3n_device_sim::Args::parse();
    match ar3n_device_sim::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::FAILURE
        }
    }
}
