//! `ar3n study export`: every table as CSV or Parquet, or the recordings as BIDS-motion, for pandas, polars and R, masked until
//! the study is unblinded ([`ar3n_store::Store::export_to`] says how); Parquet also carries
//! the movement-quality measures of every trial and stroke (`ar3n study measures`).

use super::{find_study, open_existing};
use std::path::PathBuf;

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Csv,
    Parquet,
    /// BIDS-motion: a dataset directory (`--out` must not exist yet).
    Bids,
}

#[derive(clap::Args)]
pub struct ExportArgs {
    #[command(flatten)]
    study: super::StudyArgs,
    /// The directory to write the files into (made if missing).
    #[arg(long)]
    out: PathBuf,
    /// `csv` (a file per table), `parquet` (a file per table, and the measures) or `bids`
    /// (BIDS-motion: a recording per trial).
    #[arg(long, value_enum, default_value = "csv")]
    format: Format,
}

pub fn run(a: ExportArgs) -> anyhow::Result<()> {
    let store = open_existing(&a.study.db)?;
    let study = find_study(&store, a.study.study.as_deref())?;
    let blinded = study.unblinded.is_none();
    let t0 = std::time::Instant::now();
    if a.format == Format::Bids {
        let s = ar3n_export::bids::export_study(&store, &study, &a.out, env!("CARGO_PKG_VERSION"))?;
        println!(
            "BIDS-motion: {} participants, {} recordings, {} samples → {} ({:.2} s)",
            s.participants,
            s.recordings,
            s.samples,
            s.dir.display(),
            t0.elapsed().as_secs_f64()
        );
        if blinded {
            println!("(blinded: a blinded trial's kappa channel is left out)");
        }
        return Ok(());
    }
    let written = match a.format {
        Format::Bids => unreachable!("written above"),
        Format::Csv => store.export_csv_scoped(&a.out, blinded, Some(study.key))?,
        Format::Parquet => ar3n_export::study_parquet(&store, &study, blinded, &a.out)?,
    };
    for t in &written {
        println!("{:<16} {:>9} rows → {}", t.table, t.rows, t.file.display());
    }
    println!("({:.2} s)", t0.elapsed().as_secs_f64());
    if blinded {
        println!(
            "(blinded: a blinded trial's assistance is its arm label, its κ left out; no arms table)"
        );
    }
    Ok(())
}
