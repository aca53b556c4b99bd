//! `ar3n device`: bring-up of a hardware device.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Open the Geomagic Touch, print its model, serial, maximum forces, calibration state
    /// and live positions with no force, and close it.
    Check(CheckArgs),
}

#[derive(clap::Args)]
pub struct CheckArgs {
    /// System configuration file (TOML): its `[touch]` section (library, device name,
    /// mapping onto the writing plane).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// How long to show live positions, s.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
}

pub fn run(cmd: Command) -> anyhow::Result<()> {
    match cmd {
        Command::Check(a) => {
            let cfg = ar3n_config::SystemConfig::load_or_default(a.config.as_deref())?;
            let stop = Arc::new(AtomicBool::new(false));
            signal_hook::flag::register(signal_hook::consts::SIGINT, stop.clone())?;
            signal_hook::flag::register(signal_hook::consts::SIGTERM, stop.clone())?;
            ar3n_device_touch::check::run(&cfg, a.seconds, &stop, &mut std::io::stdout())
        }
    }
}
