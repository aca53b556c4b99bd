//! What `ar3n up` says about the recording of its run.

use ar3n_store::Store;
use std::path::Path;

/// The run's trials in the database: samples, gaps by reason, whether each is accounted.
pub fn print(db: &Path, run_uid: &str) {
    println!("\nRecording ({}):", db.display());
    let trials = Store::open(db).map_err(|e| e.to_string()).and_then(|s| {
        let run = s.run_by_uid(run_uid).map_err(|e| e.to_string())?;
        match run {
            Some(r) => s.recorded_trials(r).map_err(|e| e.to_string()),
            None => Ok(Vec::new()),
        }
    });
    let trials = match trials {
        Ok(t) => t,
        Err(e) => {
            println!("    cannot read it: {e}");
            return;
        }
    };
    if trials.is_empty() {
        println!("    (no trial recorded)");
    }
    for t in &trials {
        let c = t.completeness;
        let state = match c.ticks {
            None => "no end recorded".to_string(),
            Some(_) if c.accounted() && c.gap_ticks == 0 => "complete".to_string(),
            Some(_) if c.accounted() => "incomplete, every gap counted".to_string(),
            Some(n) => format!("NOT ACCOUNTED: {n} ticks ran"),
        };
        let gaps: Vec<String> = t
            .gaps
            .iter()
            .map(|(why, n)| format!("{n} ({why})"))
            .collect();
        println!(
            "    trial {:>3} {:<18} {:>7} samples, {:>6} gap ticks: {state}{}",
            t.trial_id,
            t.name.chars().take(18).collect::<String>(),
            c.samples,
            c.gap_ticks,
            if gaps.is_empty() {
                String::new()
            } else {
                format!(" — {}", gaps.join(", "))
            }
        );
    }
}
