//! `ar3n analyze`: the paper's analysis of a study database, as a self-contained HTML
//! report with CSV tables (`ar3n-analysis`).

use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The study database.
    db: PathBuf,
    /// Where to write `report.html`, the figures and the CSV tables.
    #[arg(long)]
    out: PathBuf,
    /// The study (may be left out when the database holds one).
    #[arg(long)]
    study: Option<String>,
    /// The phase before training.
    #[arg(long, default_value = "T1")]
    before: String,
    /// The phase after training.
    #[arg(long, default_value = "T3")]
    after: String,
    /// The training phase (its gain, error and force figures).
    #[arg(long, default_value = "T2")]
    training: String,
    /// Arc-length spacing of the matched pairs, cm.
    #[arg(long, default_value_t = 0.5)]
    pair_every_cm: f64,
    /// The clinical error ceiling, cm: practice's burden is its time above it (default: 1,
    /// `assist.ceiling_cm`'s default; the analysis reads no configuration).
    #[arg(long, default_value_t = ar3n_core::AssistParams::default().ceiling_cm)]
    ceiling_cm: f64,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if !(a.pair_every_cm.is_finite() && a.pair_every_cm > 0.0) {
        anyhow::bail!("--pair-every-cm must be positive, got {}", a.pair_every_cm);
    }
    if !(a.ceiling_cm.is_finite() && a.ceiling_cm > 0.0) {
        anyhow::bail!("--ceiling-cm must be positive, got {}", a.ceiling_cm);
    }
    let store = crate::study::open_existing(&a.db)?;
    let study = crate::study::find_study(&store, a.study.as_deref())?;
    let protocol = ar3n_study::Protocol::parse(
        &study.protocol_toml,
        &study.name,
        &ar3n_core::Config::default(),
    )?;
    let hash = ar3n_analysis::db_hash(&store)?;
    let opt = ar3n_analysis::Options {
        before: a.before,
        after: a.after,
        training: a.training,
        pair_every_cm: a.pair_every_cm,
        ceiling_cm: a.ceiling_cm,
    };
    let (analysis, figures) = ar3n_analysis::analyze(&store, &study, &protocol.name, hash, &opt)?;
    let html = ar3n_analysis::write_report(&analysis, &figures, &a.out)?;
    println!(
        "{:<10} {:<14} {:>9} {:>9} {:>8} {:>6}  {:<22} {:>8}",
        "subject", "arm", "T1 cm", "T3 cm", "change%", "pairs", "test", "p"
    );
    for s in &analysis.subjects {
        println!(
            "{:<10} {:<14} {:>9.3} {:>9.3} {:>+8.1} {:>6}  {:<22} {:>8}",
            s.code,
            s.arm,
            s.before_mean_cm,
            s.after_mean_cm,
            s.change_pct,
            s.pairs,
            s.test.map_or("—", |t| t.test),
            s.test.map_or("—".into(), |t| format!("{:.4}", t.p))
        );
    }
    for r in &analysis.arms {
        println!(
            "arm {:<14} n = {}, mean change {:+.1} % (95 % CI {}), {} improved significantly",
            r.arm,
            r.subjects,
            r.mean_change_pct,
            r.ci95_pct
                .map_or("—".into(), |(l, h)| format!("{l:+.1} … {h:+.1}")),
            r.improved
        );
    }
    for p in &analysis.practice {
        println!(
            "practice {:<14} above {} cm {:.1} % of the time, error {:.3} cm, force {:.3} N, Σ Δκ² {:.4}/s, force rate {:.1} N/s rms",
            p.arm,
            analysis.options.ceiling_cm,
            p.above_ceiling_pct,
            p.mean_error_cm,
            p.mean_force_n,
            p.kappa_change_sq_per_s,
            p.force_rate_rms_n_per_s
        );
    }
    for b in &analysis.between {
        println!(
            "between {} and {}: {}, p = {:.4} (Holm {:.4}), difference {:+.1} points (95 % CI {}), Hedges' g {:.2}",
            b.arms.0,
            b.arms.1,
            b.test.test,
            b.test.p,
            b.p_holm,
            b.difference_pct,
            b.ci95_pct
                .map_or("—".into(), |(l, h)| format!("{l:+.1} … {h:+.1}")),
            b.hedges_g
        );
    }
    for p in &analysis.cohort.power {
        let at4 = p
            .points
            .iter()
            .find(|q| q.n == 4)
            .map_or(f64::NAN, |q| q.power);
        println!(
            "power {} − {}: {:.2} at 4 per arm; 80 % at {} per arm (normal approximation: {})",
            p.arms.0,
            p.arms.1,
            at4,
            p.n80.map_or("more than 100".into(), |n| n.to_string()),
            p.n80_normal
                .map_or("—".into(), |n| format!("{:.0}", n.ceil()))
        );
    }
    for n in &analysis.notes {
        println!("note: {n}");
    }
    println!(
        "report: {} (database SHA-256 {})",
        html.display(),
        analysis.db_sha256
    );
    Ok(())
}
