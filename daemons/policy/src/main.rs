//! `ar3n-policy`: policy inference with hot-swap.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    ar3n_rt::init_logging();
    let args = ar3n_policy_daemon::Args::parse();
    match ar3n_policy_daemon::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::FAILURE
        }
    }
}
