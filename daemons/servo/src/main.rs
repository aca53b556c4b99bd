//! `ar3n-servo`: the 1 kHz assistance servo.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    ar3n_rt::init_logging();
    let args = ar3n_servo::Args::parse();
    match ar3n_servo::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::FAILURE
        }
    }
}
