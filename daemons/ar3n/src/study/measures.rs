//! `ar3n study measures`: the movement-quality measures of every recorded trial and stroke
//! (`ar3n_measures`: how strokes are found and gaps treated), as two CSV tables.

use super::{find_study, open_existing};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    study: super::StudyArgs,
    /// The directory to write `trial_measures.csv` and `stroke_measures.csv` into.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let store = open_existing(&a.study.db)?;
    let study = find_study(&store, a.study.study.as_deref())?;
    let t0 = std::time::Instant::now();
    let rows = ar3n_analysis::measures::of_study(&store, &study, &Default::default())?;
    let took = t0.elapsed();
    let tables = ar3n_analysis::measures::tables(&rows);
    let files = ar3n_analysis::measures::write_csv(&tables, &a.out).map_err(|e| {
        anyhow::anyhow!(
            "could not write the measures into {}: {e}; give --out a directory you can write",
            a.out.display()
        )
    })?;
    let failed: Vec<_> = rows.iter().filter(|r| r.measures.is_err()).collect();
    let strokes: usize = rows
        .iter()
        .filter_map(|r| r.measures.as_ref().ok())
        .map(|m| m.strokes.len())
        .sum();
    println!(
        "{} trials ({} strokes) of `{}` measured in {:.2} s → {}, {}",
        rows.len(),
        strokes,
        study.name,
        took.as_secs_f64(),
        files[0].display(),
        files[1].display()
    );
    for r in &failed {
        if let Err(e) = &r.measures {
            println!("  {} trial {}: not measured: {e}", r.subject, r.trial);
        }
    }
    if study.unblinded.is_none() {
        println!("(blinded: a blinded trial's mean κ is left out)");
    }
    Ok(())
}
