//! `ar3n`: the AR3n-rt command line.

mod analyze;
mod bench;
mod course;
mod device;
mod eval;
mod offline;
mod patient;
mod policy;
mod recording;
mod simulate;
mod soak;
mod status;
mod study;
mod train;
mod up;

use anyhow::Context;
use ar3n_core::Config;
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

// Training allocates and frees thousands of small tensors per update; mimalloc makes
// that measurably cheaper than glibc's allocator (docs/training.md).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

pub use ar3n_system::DEFAULT_POLICY;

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
    /// Start the whole system (device, servo, policy, task) and run a session.
    Up(up::Args),
    /// Measure loop timing beside cyclictest, hot-swap, inference, environment and training speed.
    Bench(bench::Args),
    /// Run the whole system for a long time under a schedule of faults; report and check it.
    Soak(soak::Args),
    /// Keep THREADS cores busy for SECONDS (the soak's CPU load).
    #[command(hide = true)]
    Burn {
        #[arg(long, default_value_t = 2)]
        threads: usize,
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
    },
    /// Bring-up of a hardware device (`ar3n device check`).
    #[command(subcommand)]
    Device(device::Command),
    /// Show what a running instance is doing.
    Status(status::Args),
    /// Activate or list policy files; write an example policy.
    #[command(subcommand)]
    Policy(policy::Command),
    /// Run controllers on the virtual patient offline and compare them.
    Simulate(simulate::Args),
    /// Train a policy with SAC on the virtual patient and export it as ONNX.
    Train(train::Args),
    /// Compare a policy with no assistance, constant gains, ER and Emken's rule (the paper's
    /// simulation).
    Eval(eval::Args),
    /// A study: protocol, blinded arms, subjects, sessions live or offline, export.
    #[command(subcommand)]
    Study(study::Command),
    /// The paper's analysis of a study database: an HTML report with figures, CSV tables.
    Analyze(analyze::Args),
    /// Patients and their courses of therapy (add, list, show, session, report, export);
    /// a study subject's patient identified (`fit`) and personalised.
    #[command(subcommand)]
    Patient(patient::Command),
    /// Print the effective configuration (defaults, or a file merged over them) as TOML.
    Config {
        /// Model configuration file (TOML).
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

/// Where a configuration came from, for messages.
pub(crate) fn config_origin(file: Option<&std::path::Path>) -> String {
    file.map_or_else(
        || "the default configuration".to_owned(),
        |p| p.display().to_string(),
    )
}

/// Loads the model configuration, or the defaults when no file is given.
/// The model's part of the system configuration file, so one file serves every command.
pub fn load_config(file: Option<&std::path::Path>) -> anyhow::Result<Config> {
    ar3n_config::SystemConfig::load_or_default(file)
        .map(|c| c.model())
        .context("the configuration is not usable")
}

/// The error and its causes, each cause once: a typed error that names its source in its
/// own words is not followed by the source's words again.
fn error_text(e: &anyhow::Error) -> String {
    let mut text = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !text.contains(&c) {
            text.push_str(": ");
            text.push_str(&c);
        }
    }
    text
}

fn main() -> ExitCode {
    ar3n_daemon::init_logging();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Up(args) => up::run(args),
        Command::Status(args) => status::run(args),
        Command::Soak(args) => soak::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Burn { threads, seconds } => {
            soak::burn(threads, seconds);
            Ok(())
        }
        Command::Policy(cmd) => policy::run(cmd),
        Command::Simulate(args) => simulate::run(args),
        Command::Train(args) => train::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Patient(cmd) => patient::run(cmd),
        Command::Device(cmd) => device::run(cmd),
        Command::Study(cmd) => study::run(cmd),
        Command::Analyze(args) => analyze::run(args),
        Command::Config { config } => ar3n_config::SystemConfig::load_or_default(config.as_deref())
            .context("the configuration is not usable")
            .map(|c| print!("{}", c.to_toml())),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_text(&e));
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    #[derive(Debug, thiserror::Error)]
    #[error("cannot read {file}: {source}")]
    struct Named {
        file: &'static str,
        source: std::io::Error,
    }

    #[test]
    fn a_cause_already_in_the_words_is_not_repeated_and_others_are_added() {
        let named = Named {
            file: "a.toml",
            source: std::io::Error::other("gone"),
        };
        let e = anyhow::Error::new(named).context("the configuration");
        assert_eq!(
            super::error_text(&e),
            "the configuration: cannot read a.toml: gone"
        );
        let e = anyhow::Error::new(std::io::Error::other("gone")).context("reading");
        assert_eq!(super::error_text(&e), "reading: gone");
    }
}
