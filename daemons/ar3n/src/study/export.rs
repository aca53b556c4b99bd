//! `ar3n study export`: every table as CSV, for pandas and R, masked until the study is
//! unblinded ([`ar3n_store::Store::export_csv`] says how).

use super::{find_study, open_existing};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct ExportArgs {
    #[command(flatten)]
    study: super::StudyArgs,
    /// The directory to write the CSV files into.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: ExportArgs) -> anyhow::Result<()> {
    let store = open_existing(&a.study.db)?;
    let study = find_study(&store, a.study.study.as_deref())?;
    let blinded = study.unblinded.is_none();
    for t in store.export_csv(&a.out, blinded)? {
        println!("{:<14} {:>9} rows → {}", t.table, t.rows, t.file.display());
    }
    if blinded {
        println!(
            "(blinded: a blinded trial's assistance is its arm label, its κ left out; no arms table)"
        );
    }
    Ok(())
}
