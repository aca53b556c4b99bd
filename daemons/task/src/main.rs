//! `ar3n-task`: the task (game state) daemon.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    ar3n_rt::init_logging();
    let args = ar3n_task::Args::parse();
    match ar3n_task::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::FAILURE
        }
    }
}
