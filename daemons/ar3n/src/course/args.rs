//! The arguments of `ar3n patient`'s commands.

use crate::up::SystemArgs;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct AddArgs {
    /// The database (SQLite; created if missing).
    pub(crate) db: PathBuf,
    /// The patient's pseudonymous code (letters, digits, `-`, `_`; at most 28).
    pub(crate) code: String,
    /// The session plan: `course` (assess, practise, assess), `paper` (T0–T3),
    /// `paper-short`, or a protocol file (TOML).
    #[arg(long, default_value = "course")]
    pub(crate) plan: String,
    /// The assistance of the plan's assisted phases (`policy`, `personalised`: the policy
    /// refitted and gated before every session, `teach`: the learning-aware policy, `er`,
    /// `er:Z`, `none`, `const:K`, `emken`, `tunnel:W`, `fade:K0:R`).
    #[arg(long, default_value = "policy")]
    pub(crate) assistance: String,
    /// The days of the week of the sessions.
    #[arg(long, default_value = "mon,wed,fri")]
    pub(crate) weekdays: String,
    /// How many weeks the course lasts.
    #[arg(long, default_value_t = 4)]
    pub(crate) weeks: u32,
    /// The first day of the course (YYYY-MM-DD; default: today).
    #[arg(long)]
    pub(crate) start: Option<String>,
    /// The virtual patient's seed (the simulated device, offline sessions); default: from
    /// the code.
    #[arg(long)]
    pub(crate) seed: Option<u64>,
    /// The configuration (the plan's shapes are checked against it).
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct DbArgs {
    /// The database.
    pub(crate) db: PathBuf,
    /// As of this day (YYYY-MM-DD; default: today).
    #[arg(long)]
    pub(crate) date: Option<String>,
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct ShowArgs {
    #[command(flatten)]
    pub(crate) at: DbArgs,
    /// The patient's code.
    pub(crate) code: String,
}

#[derive(clap::Args)]
pub struct SessionArgs {
    /// The database.
    pub(crate) db: PathBuf,
    /// The patient's code.
    pub(crate) code: String,
    /// As of this day (YYYY-MM-DD; default: today): the session scheduled on it runs.
    #[arg(long)]
    pub(crate) date: Option<String>,
    /// Hold session N (1-based) instead: a make-up of a missed one, or an interrupted one
    /// from another day.
    #[arg(long, value_name = "N")]
    pub(crate) slot: Option<u32>,
    /// Run on the patient's virtual patient in this process instead of through the daemons.
    #[arg(long)]
    pub(crate) offline: bool,
    /// Record every K-th tick (offline only; default 1).
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    pub(crate) sample_every: Option<u64>,
    #[command(flatten)]
    pub(crate) system: SystemArgs,
    /// The instance name (live sessions).
    #[arg(long, default_value = "course")]
    pub(crate) instance: String,
    /// How a `personalised` course's refit before the session fine-tunes and gates (TOML,
    /// `ar3n_personal::Settings`; default: sized for the protocol's 120 s break).
    #[arg(long, value_name = "FILE")]
    pub(crate) personalisation: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct ReportArgs {
    #[command(flatten)]
    pub(crate) show: ShowArgs,
    /// The directory to write the report into (made if missing).
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Only the HTML (no PDF, no Chromium needed).
    #[arg(long)]
    pub(crate) no_pdf: bool,
}

#[derive(clap::Args)]
pub struct ExportArgs {
    #[command(flatten)]
    pub(crate) show: ShowArgs,
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// `csv`, `parquet` (with the measures) or `bids`.
    #[arg(long, value_enum, default_value = "parquet")]
    pub(crate) format: crate::study::export::Format,
}
