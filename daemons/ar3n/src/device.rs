//! `ar3n device`: bring-up of a hardware device.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Open the device, print what it says about itself (the Touch: model, serial, maximum
    /// forces, calibration state; a Force Dimension device: type, name, serial, workspace
    /// and mapping) and live positions with no force, and close it.
    Check(CheckArgs),
}

#[derive(clap::Args)]
pub struct CheckArgs {
    /// System configuration file (TOML): its `[touch]` or `[dhd]` section (library,
    /// device, mapping onto the writing plane).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Which device: `touch` (OpenHaptics) or `dhd` (Force Dimension's SDK); default: the
    /// configuration's `device.kind` if it is one of them, else `touch`.
    #[arg(long)]
    pub device: Option<ar3n_config::DeviceKind>,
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
            let kind = a.device.unwrap_or(match cfg.device.kind {
                ar3n_config::DeviceKind::Dhd => ar3n_config::DeviceKind::Dhd,
                _ => ar3n_config::DeviceKind::Touch,
            });
            let out = &mut std::io::stdout();
            match kind {
                ar3n_config::DeviceKind::Touch => {
                    ar3n_device_touch::check::run(&cfg, a.seconds, &stop, out)
                }
                ar3n_config::DeviceKind::Dhd => {
                    ar3n_device_dhd::check::run(&cfg, a.seconds, &stop, out)
                }
                ar3n_config::DeviceKind::Sim => anyhow::bail!(
                    "--device sim: the simulated device has nothing to check; give `touch` or `dhd`"
                ),
            }
        }
    }
}
