//! `ar3n soak`: the whole system under fire, headless, with a report and invariants
//! (`ar3n_soak`); the options parsed into its parameters.

use crate::up::SystemArgs;
use std::path::PathBuf;
use std::time::Duration;

pub use ar3n_soak::burn;

/// `--policy` as this command uses it.
const POLICY_HELP: &str =
    "The policy to start with (a copy of it is the swap partner); default: the shipped one";

#[derive(clap::Args)]
#[command(mut_arg("policy", |a| a.help(POLICY_HELP)))]
#[command(mut_arg("faults", |a| a.help(faults_help())))]
pub struct Args {
    #[command(flatten)]
    system: SystemArgs,
    /// How long to run (e.g. `10m`, `1h`).
    #[arg(long, value_parser = humantime::parse_duration, default_value = "10m")]
    duration: Duration,
    /// Length of one report window.
    #[arg(long, value_parser = humantime::parse_duration, default_value = "30s")]
    window: Duration,
    /// Time from one fault's recovery to the next fault.
    #[arg(long, value_parser = humantime::parse_duration, default_value = "20s")]
    fault_every: Duration,
    /// Interval between policy swaps.
    #[arg(long, value_parser = humantime::parse_duration, default_value = "45s")]
    swap_every: Duration,
    /// How long the policy daemon stays stopped (SIGSTOP) before SIGCONT.
    #[arg(long, value_parser = humantime::parse_duration, default_value = "1s")]
    stop_for: Duration,
    /// How long the CPU-load fault keeps every core busy.
    #[arg(long, value_parser = humantime::parse_duration, default_value = "15s")]
    load_for: Duration,
    /// The faults to rotate through ([`faults_help`]: from the soak's own list).
    #[arg(long)]
    faults: Option<String>,
    /// Where to write `soak.json`, `summary.txt`, the sessions' summaries and the recording
    /// (`recording.sqlite`).
    #[arg(long, default_value = "soak-report")]
    out: PathBuf,
    /// Session file run in a loop; default: policy, ER and constant-gain trials.
    #[arg(long)]
    session: Option<PathBuf>,
    /// The instance name.
    #[arg(long, default_value = "soak")]
    instance: String,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    ar3n_soak::run(ar3n_soak::SoakParams {
        system: a.system.options(),
        duration: a.duration,
        window: a.window,
        fault_every: a.fault_every,
        swap_every: a.swap_every,
        stop_for: a.stop_for,
        load_for: a.load_for,
        faults: a.faults,
        out: a.out,
        session: a.session,
        instance: a.instance,
        burner: std::env::current_exe()?,
    })?;
    Ok(())
}

/// `--faults`' help, from the soak's own list of faults (so that it cannot leave one out).
fn faults_help() -> String {
    let names: Vec<&str> = ar3n_soak::FaultKind::ALL.iter().map(|k| k.name()).collect();
    format!(
        "The faults to rotate through, comma-separated (default: all, in this order): {} \
         (kill-recorder-loaded: the recorder killed during a CPU load)",
        names.join(", ")
    )
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_faults_help_lists_every_fault_the_soak_runs() {
        use clap::Args as _;
        let mut cmd = super::Args::augment_args(clap::Command::new("soak"));
        let help = cmd.render_help().to_string();
        for k in ar3n_soak::FaultKind::ALL {
            assert!(
                help.contains(k.name()),
                "{} missing from:\n{help}",
                k.name()
            );
        }
        assert!(help.contains("kill-web") && help.contains("stop-web"));
    }
}
