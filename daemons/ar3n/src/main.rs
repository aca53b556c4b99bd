//! `ar3n`: the AR3n-rt command line.

mod simulate;

use anyhow::Context;
use ar3n_core::Config;
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "ar3n",
    version,
    about = "AR3n-rt: assist-as-needed haptic assistance with a learned gain"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run controllers on the virtual patient offline and compare them.
    Simulate(simulate::Args),
    /// Print the effective model configuration (defaults, or a file merged over them) as TOML.
    Config {
        /// Model configuration file (TOML).
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

/// Loads the model configuration, or the defaults when no file is given.
pub fn load_config(file: Option<&std::path::Path>) -> anyhow::Result<Config> {
    match file {
        Some(f) => Config::load(f).context("the model configuration is not usable"),
        None => Ok(Config::default()),
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate(args) => simulate::run(args),
        Command::Config { config } => {
            load_config(config.as_deref()).map(|c| print!("{}", c.to_toml()))
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
