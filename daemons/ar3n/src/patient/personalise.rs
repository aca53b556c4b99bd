//! `ar3n patient personalise`: the generalist fine-tuned to a fitted patient and gated
//! (`ar3n-personal`).

use super::PersonaliseArgs;
use anyhow::Context;
use std::path::PathBuf;

pub(super) fn personalise(a: PersonaliseArgs) -> anyhow::Result<()> {
    use ar3n_core::{Shape, Split};
    let cfg = crate::load_config(a.config.as_deref())?;
    let text = std::fs::read_to_string(&a.fit)
        .with_context(|| format!("cannot read the fit {}", a.fit.display()))?;
    let fitted: ar3n_study::profile::SubjectProfile =
        serde_json::from_str(&text).with_context(|| {
            format!(
                "{} is not a fit written by `ar3n patient fit`",
                a.fit.display()
            )
        })?;
    let settings = ar3n_personal::Settings::load(a.settings.as_deref())?;
    let generalist = std::fs::read(&a.policy)
        .with_context(|| format!("cannot read the generalist {}", a.policy.display()))?;
    let standard = ar3n_personal::standard_population(&cfg);
    let world = ar3n_personal::World {
        cfg: &cfg,
        standard: &standard,
        train_shapes: &Shape::split(Split::Train, &cfg)?,
        test_shapes: &Shape::split(Split::Test, &cfg)?,
    };
    let out = match a.out {
        Some(o) => o,
        None => {
            // The code comes from a file: a path is made of it only if it is a code.
            ar3n_study::check_subject_code(&fitted.subject)?;
            PathBuf::from(format!("{}.personal.onnx", fitted.subject))
        }
    };
    let o = ar3n_personal::personalise(&generalist, &fitted.profile, &world, &settings, a.seed);
    let card = out.with_extension("card.json");
    ar3n_policy::write_file(&card, serde_json::to_string_pretty(&o.card)?.as_bytes())
        .with_context(|| format!("cannot write {}", card.display()))?;
    println!(
        "fine-tune: {} s ({} steps, on the fitted patient and {} draws)",
        (o.card.fine_tune_s * 10.0).round() / 10.0,
        settings.sac.steps,
        settings.train_draws
    );
    if let Some(g) = &o.card.gate {
        let row = |what: &str, c: &ar3n_stats::PairedComparison| {
            println!(
                "  {what:<34} {:+.4} [{:+.4}, {:+.4}] n = {}",
                c.mean_difference, c.ci.low, c.ci.high, c.n
            );
        };
        println!(
            "gate ({:.1} s): reward per decision, paired, Holm-corrected",
            g.wall_s
        );
        row("over the generalist, fitted", &g.fitted);
        row("over the generalist, draws", &g.draws);
        row("over ER, standard population", &g.against_er);
        row("over ER, fitted patient", &g.fitted_against_er);
        row(
            "generalist over ER, fitted patient",
            &g.generalist_fitted_against_er,
        );
        let e = &g.envelope;
        for (what, b) in [
            ("peak force (N)", e.peak_force_n),
            ("mean κ̇²", e.kappa_rate_sq),
            ("onset error (cm)", e.onset_error_cm),
        ] {
            // An onset of ∞: assistance never switched on.
            let v = |x: f64| match x.is_finite() {
                true => format!("{x:.4}"),
                false => "never".into(),
            };
            println!(
                "  {what:<34} {} against {}{}",
                v(b.candidate),
                v(b.generalist),
                if b.within { "" } else { "  OUTSIDE" }
            );
        }
        for w in &g.warnings {
            println!("  warning: {w}");
        }
    }
    match &o.decision {
        ar3n_personal::Decision::Personalised => {
            let bytes = o.policy(&generalist);
            ar3n_policy::write_file(&out, bytes)
                .with_context(|| format!("cannot write {}", out.display()))?;
            println!(
                "personalised: wrote {} and {}",
                out.display(),
                card.display()
            );
        }
        ar3n_personal::Decision::Generalist { reason } => {
            println!("the generalist stays: {reason}\nwrote {}", card.display());
        }
    }
    Ok(())
}
