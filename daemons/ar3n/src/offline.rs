//! The arguments `ar3n simulate` and `ar3n eval` share: the episode plan, the model, and
//! where to write the results.

use std::path::PathBuf;

#[derive(clap::Args)]
pub struct OfflineArgs {
    /// Episodes per controller (and per shape set); every controller gets the same
    /// patients, episode i on shape i mod (number of shapes).
    #[arg(long, default_value_t = 50)]
    pub episodes: usize,
    /// Seed of the episode plan: the same seed gives the same patients to every controller.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Model configuration file (TOML); defaults are the paper's values.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Write every metric, per controller and per episode (and, for `eval`, the tests), as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write PNG plots (the paper's Fig. 4 and Fig. 5) under this directory.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}
