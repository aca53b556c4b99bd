//! The report: figures as PNG files, a self-contained HTML page (the figures embedded, the
//! tables, the database's hash and the software version stamped on it), CSV tables and the
//! analysis as JSON.

mod cohort;
pub mod patient;
pub mod pdf;
mod practice;

use crate::{Analysis, AnalyzeError, Figures};
use ar3n_plot::study as fig;
use base64::Engine;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Each figure inlined as a PNG data URL with its caption: the page stands alone.
pub(crate) fn embed_figures(
    h: &mut String,
    figs: &[(PathBuf, String)],
) -> Result<(), AnalyzeError> {
    for (file, caption) in figs {
        let png = std::fs::read(file).map_err(werr)?;
        let b64 = base64::engine::general_purpose::STANDARD.encode(png);
        let _ = write!(
            h,
            "<figure><img alt=\"{cap}\" src=\"data:image/png;base64,{b64}\"><figcaption>{cap}</figcaption></figure>",
            cap = esc(caption)
        );
    }
    Ok(())
}

/// Set by the browser once every figure has decoded: what the browser tests read.
pub(crate) fn figures_shown_stamp(h: &mut String) {
    h.push_str(
        "<script>addEventListener('load',()=>{const i=[...document.images];\
         document.body.dataset.figuresShown=i.filter(x=>x.complete&&x.naturalWidth>0).length+'/'+i.length;});</script>",
    );
}

pub(crate) fn werr(e: impl std::fmt::Display) -> AnalyzeError {
    AnalyzeError::Write(e.to_string())
}

/// A figure's file and caption.
pub(crate) type Figure = (PathBuf, String);
/// A subject's panel of Fig. 6: label, times, errors, gains.
type GainPanel = (String, Vec<f64>, Vec<f64>, Vec<f64>);
/// A subject's panel of Fig. 8: label, reference, pen with force.
type TrajectoryPanel = (String, Vec<(f64, f64)>, Vec<(f64, f64, f64)>);

fn first<'a>(d: &'a crate::load::SubjectData, phase: &str) -> Option<&'a crate::load::Tracing> {
    d.tracings.iter().find(|t| t.phase == phase)
}

/// The subjects drawn in the per-subject figures: all of a small study, the first
/// `PANELS_PER_ARM` of each arm of a larger one (a cohort of hundreds).
const PANELS_PER_ARM: usize = 2;

fn panel_subjects(f: &Figures) -> Vec<&crate::load::SubjectData> {
    if f.data.len() <= 4 * PANELS_PER_ARM {
        return f.data.iter().collect();
    }
    let mut count = std::collections::BTreeMap::<&str, usize>::new();
    f.data
        .iter()
        .filter(|d| {
            let n = count.entry(d.subject.arm.as_str()).or_default();
            *n += 1;
            *n <= PANELS_PER_ARM
        })
        .collect()
}

/// The step that thins a tracing's samples to about `hz` (a cohort keeps every k-th tick).
fn thin(points: &[crate::pairing::Point], hz: f64) -> usize {
    match points {
        [a, b, ..] if b.t_s > a.t_s => ((1.0 / hz) / (b.t_s - a.t_s)).round().max(1.0) as usize,
        _ => 1,
    }
}

fn shown(f: &Figures, label: &str) -> String {
    f.labels
        .iter()
        .find(|(l, _)| l == label)
        .map_or(label.to_owned(), |(_, s)| s.clone())
}

/// Fig. 6: error and κ over the first training tracing, at 50 Hz.
fn fig6(f: &Figures, training: &str, out: &Path) -> Result<Figure, AnalyzeError> {
    let series: Vec<GainPanel> = panel_subjects(f)
        .into_iter()
        .filter_map(|d| {
            let t = first(d, training)?;
            let pts: Vec<_> = t.points.iter().step_by(thin(&t.points, 50.0)).collect();
            Some((
                format!(
                    "{} · arm {} · {}",
                    d.subject.code,
                    shown(f, &d.subject.arm),
                    t.shape
                ),
                pts.iter().map(|p| p.t_s).collect(),
                pts.iter().map(|p| p.error_cm).collect(),
                pts.iter()
                    .map(|p| if f.blinded { p.force_n } else { p.kappa })
                    .collect(),
            ))
        })
        .collect();
    let panels: Vec<fig::GainError> = series
        .iter()
        .map(|(l, t, e, k)| fig::GainError {
            label: l,
            t_s: t,
            error_cm: e,
            kappa: k,
            second: if f.blinded { "‖u‖ (N)" } else { "κ" },
        })
        .collect();
    let file = out.join("fig6-gain-and-error.png");
    let title = if f.blinded {
        format!("Force and tracking error during {training} (first shape; κ hidden while blinded)")
    } else {
        format!("Gain κ and tracking error during {training} (first shape)")
    };
    fig::gain_and_error(&file, &title, &panels).map_err(werr)?;
    let caption = if f.blinded {
        format!(
            "Fig. 6: the applied force and the tracking error over each subject's first {training} tracing (the gain κ would tell the arm: it is shown once the study is unblinded)."
        )
    } else {
        format!(
            "Fig. 6: the gain κ and the tracking error over each subject's first {training} tracing (κ is the policy's or the constant's; error reduction has none: its assistance is a rule on the error, its force is in Fig. 8)."
        )
    };
    Ok((file, caption))
}

/// Fig. 8: trajectories with the applied force.
fn fig8(f: &Figures, training: &str, out: &Path) -> Result<Figure, AnalyzeError> {
    let traj: Vec<TrajectoryPanel> = panel_subjects(f)
        .into_iter()
        .filter_map(|d| {
            let t = first(d, training)?;
            Some((
                format!("{} · arm {}", d.subject.code, shown(f, &d.subject.arm)),
                t.reference
                    .iter()
                    .step_by(thin(&t.points, 100.0))
                    .copied()
                    .collect(),
                t.points
                    .iter()
                    .step_by(thin(&t.points, 50.0))
                    .map(|p| (p.x, p.y, p.force_n))
                    .collect(),
            ))
        })
        .collect();
    let fmax = traj
        .iter()
        .flat_map(|(_, _, p)| p.iter().map(|q| q.2))
        .fold(0.0f64, f64::max);
    let panels: Vec<fig::ForcedTrajectory> = traj
        .iter()
        .map(|(l, r, p)| fig::ForcedTrajectory {
            label: l,
            reference: r,
            pen: p,
        })
        .collect();
    let file = out.join("fig8-trajectories-force.png");
    let title =
        format!("{training}: trajectories, applied force as colour and size (max {fmax:.2} N)");
    fig::trajectories_with_force(&file, &title, &panels, fmax).map_err(werr)?;
    Ok((
        file,
        format!(
            "Fig. 8: each subject's first {training} tracing against the reference (grey), coloured from blue (no force) to red ({fmax:.2} N)."
        ),
    ))
}

/// The applied force per arm during training.
fn force_per_arm(f: &Figures, training: &str, out: &Path) -> Result<Figure, AnalyzeError> {
    let groups: Vec<(&str, Vec<f64>)> = f
        .labels
        .iter()
        .map(|(label, shown)| {
            let v = f
                .data
                .iter()
                .filter(|d| &d.subject.arm == label)
                .flat_map(|d| d.tracings.iter().filter(|t| t.phase == training))
                .flat_map(|t| t.points.iter().step_by(10).map(|p| p.force_n))
                .collect();
            (shown.as_str(), v)
        })
        .collect();
    let file = out.join("force-per-arm.png");
    let title = format!("Applied assistive force during {training}, per arm");
    fig::histograms(&file, &title, "‖u‖ (N)", &groups, 40).map_err(werr)?;
    Ok((
        file,
        format!(
            "The distribution of the applied assistive force over every {training} sample, per arm."
        ),
    ))
}

/// Fig. 9: before and after per subject, and the change per arm.
fn fig9(a: &Analysis, out: &Path) -> Result<[Figure; 2], AnalyzeError> {
    let bars: Vec<fig::PairBars> = a
        .subjects
        .iter()
        .map(|s| fig::PairBars {
            label: &s.code,
            before: (s.before_mean_cm, s.before_sd_cm),
            after: (s.after_mean_cm, s.after_sd_cm),
            p: s.test.map(|t| t.p),
        })
        .collect();
    let (b, af) = (&a.options.before, &a.options.after);
    let top = out.join("fig9-before-after.png");
    let title = format!("Tracking error {b} and {af} per subject (mean ± sd)");
    fig::before_after_bars(&top, &title, &bars).map_err(werr)?;
    let changes: Vec<(&str, Vec<f64>)> = a
        .arms
        .iter()
        .map(|arm| {
            let c = a.subjects.iter().filter(|s| s.arm == arm.arm);
            (arm.arm.as_str(), c.map(|s| s.change_pct).collect())
        })
        .collect();
    let bottom = out.join("fig9-change-per-arm.png");
    let title = format!("Change in tracking error {b} → {af} per arm");
    fig::change_boxes(&bottom, &title, &changes).map_err(werr)?;
    Ok([
        (top, "Fig. 9 (top): each subject's mean error before and after, with the p-value of the paired test at matched arc length (red: p < 0.05).".into()),
        (bottom, "Fig. 9 (bottom): the percent change of each subject's mean error, per arm (box: quartiles and median; dots: subjects).".into()),
    ])
}

/// Draws the figures into `out`; their files, with captions.
fn figures(a: &Analysis, f: &Figures, out: &Path) -> Result<Vec<Figure>, AnalyzeError> {
    let training = &a.options.training;
    let mut files = vec![
        fig6(f, training, out)?,
        fig8(f, training, out)?,
        force_per_arm(f, training, out)?,
    ];
    files.extend(fig9(a, out)?);
    Ok(files)
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("—".into(), |x| format!("{x:.digits$}"))
}

/// A p-value for the tables: four decimals, or `<0.0001`.
pub(crate) fn p_str(p: Option<f64>) -> String {
    match p {
        Some(p) if p < 1e-4 => "<0.0001".into(),
        Some(p) => format!("{p:.4}"),
        None => "—".into(),
    }
}

pub(crate) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn csv(out: &Path, name: &str, header: &str, rows: &[String]) -> Result<(), AnalyzeError> {
    let mut s = format!("{header}\n");
    for r in rows {
        s.push_str(r);
        s.push('\n');
    }
    std::fs::write(out.join(name), s).map_err(werr)
}

/// Writes `report.html`, the figures, `subjects.csv`, `arms.csv`, `between.csv` and
/// `analysis.json` into `out`; the HTML file's path.
fn head(a: &Analysis) -> String {
    let (b, af) = (&a.options.before, &a.options.after);
    let mut h = String::new();
    let _ = write!(
        h,
        "<!doctype html><html lang=en><head><meta charset=utf-8><title>Study {study}</title>\
         <style>body{{font-family:sans-serif;max-width:1200px;margin:2em auto;color:#222}}\
         table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #bbb;padding:4px 8px;text-align:right}}\
         th{{background:#eee}}td:first-child,th:first-child{{text-align:left}}img{{max-width:100%;border:1px solid #ddd}}\
         .stamp{{color:#555;font-size:90%}} .sig{{color:#c00;font-weight:bold}}</style></head><body>\
         <h1>Study “{study}”</h1><p class=stamp>Protocol: {protocol}. {blind}<br>Database SHA-256: <code>{hash}</code><br>\
         Software: {sw}. Pairs: the error at the same arc-length position of the same shape, every {step} cm, in {b} and {af} \
         (matched places have matched difficulty; the thinning reduces, but does not remove, the dependence between neighbouring samples).</p>",
        study = esc(&a.study),
        protocol = esc(&a.protocol),
        blind = if a.blinded {
            "Blinded: arms are shown by label."
        } else {
            "Unblinded: arms show their assistance."
        },
        hash = a.db_sha256,
        sw = esc(&a.software),
        step = a.options.pair_every_cm,
    );
    h
}

fn subjects_table(a: &Analysis, h: &mut String) -> Vec<String> {
    let (b, af) = (&a.options.before, &a.options.after);
    let _ = write!(
        *h,
        "<h2>Subjects: {b} against {af}</h2><table><tr><th>subject</th><th>arm</th><th>{b} mean ± sd (cm)</th>\
         <th>{af} mean ± sd (cm)</th><th>change (%)</th><th>pairs</th><th>Shapiro–Wilk p (differences)</th><th>test</th>\
         <th>statistic</th><th>p</th><th>d<sub>z</sub></th><th>mean κ in training</th><th>mean force in training (N)</th>\
         <th>trials (interrupted)</th><th>gap ticks</th></tr>"
    );
    let mut subject_rows = Vec::new();
    for s in &a.subjects {
        let p = s.test.map(|t| t.p);
        let sig = p.is_some_and(|p| p < 0.05);
        let _ = write!(
            *h,
            "<tr><td>{}</td><td>{}</td><td>{:.3} ± {:.3}</td><td>{:.3} ± {:.3}</td><td>{:+.1}</td><td>{}</td><td>{}</td><td>{}</td>\
             <td>{}</td><td{}>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{} ({})</td><td>{}{}</td></tr>",
            esc(&s.code),
            esc(&s.arm),
            s.before_mean_cm,
            s.before_sd_cm,
            s.after_mean_cm,
            s.after_sd_cm,
            s.change_pct,
            s.pairs,
            opt(s.shapiro_p, 3),
            s.test.map_or("—", |t| t.test),
            opt(s.test.map(|t| t.statistic), 3),
            if sig { " class=sig" } else { "" },
            p_str(p),
            opt(s.cohen_dz, 2),
            opt(s.training_mean_kappa, 3),
            opt(s.training_mean_force_n, 3),
            s.trials,
            s.interrupted,
            s.gap_ticks,
            if s.unaccounted > 0 {
                format!(" ({} unaccounted)", s.unaccounted)
            } else {
                String::new()
            }
        );
        subject_rows.push(format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            s.code,
            s.arm,
            s.before_mean_cm,
            s.before_sd_cm,
            s.after_mean_cm,
            s.after_sd_cm,
            s.change_pct,
            s.pairs,
            opt(s.shapiro_p, 6),
            s.test.map_or("", |t| t.test),
            opt(s.test.map(|t| t.statistic), 6),
            opt(p, 8),
            opt(s.cohen_dz, 4),
            opt(s.training_mean_kappa, 4),
            opt(s.training_mean_force_n, 4),
            s.interrupted,
            s.gap_ticks
        ));
    }
    h.push_str("</table>");
    subject_rows
}

fn arms_table(a: &Analysis, h: &mut String) -> Vec<String> {
    let _ = write!(
        *h,
        "<h2>Arms</h2><table><tr><th>arm</th><th>subjects</th><th>mean change (%)</th><th>95 % CI (%)</th>\
         <th>Shapiro–Wilk p</th><th>improved significantly</th></tr>"
    );
    let mut arm_rows = Vec::new();
    for r in &a.arms {
        let ci = r
            .ci95_pct
            .map_or("—".into(), |(lo, hi)| format!("{lo:+.1} … {hi:+.1}"));
        let _ = write!(
            *h,
            "<tr><td>{}</td><td>{}</td><td>{:+.1}</td><td>{ci}</td><td>{}</td><td>{} of {}</td></tr>",
            esc(&r.arm),
            r.subjects,
            r.mean_change_pct,
            opt(r.shapiro_p, 3),
            r.improved,
            r.subjects
        );
        arm_rows.push(format!(
            "{},{},{},{},{},{},{}",
            r.arm,
            r.subjects,
            r.mean_change_pct,
            opt(r.ci95_pct.map(|c| c.0), 4),
            opt(r.ci95_pct.map(|c| c.1), 4),
            opt(r.shapiro_p, 6),
            r.improved
        ));
    }
    h.push_str("</table>");
    arm_rows
}

fn between_text(a: &Analysis, h: &mut String) -> Vec<String> {
    let mut between_rows = Vec::new();
    if !a.between.is_empty() {
        h.push_str("<h2>Between the arms</h2>");
    }
    for bt in &a.between {
        let ci = bt
            .ci95_pct
            .map_or("—".into(), |(lo, hi)| format!("{lo:+.1} … {hi:+.1}"));
        let _ = write!(
            *h,
            "<p>{} against {}: {} (chosen by Shapiro–Wilk on each arm's changes), statistic {:.3}, \
             p = {}{}; difference in mean change {:+.1} percentage points (Welch 95 % CI {ci}); Hedges' g {:.2}.</p>",
            esc(&bt.arms.0),
            esc(&bt.arms.1),
            bt.test.test,
            bt.test.statistic,
            p_str(Some(bt.test.p)),
            if a.between.len() > 1 {
                format!(
                    " (Holm-corrected over {} pairs: {})",
                    a.between.len(),
                    p_str(Some(bt.p_holm))
                )
            } else {
                String::new()
            },
            bt.difference_pct,
            bt.hedges_g
        );
        between_rows.push(format!(
            "{},{},{},{},{},{},{},{},{},{}",
            bt.arms.0,
            bt.arms.1,
            bt.test.test,
            bt.test.statistic,
            bt.test.p,
            bt.p_holm,
            bt.difference_pct,
            opt(bt.ci95_pct.map(|c| c.0), 4),
            opt(bt.ci95_pct.map(|c| c.1), 4),
            bt.hedges_g
        ));
    }
    between_rows
}

/// The `personalised` arm's decisions (unblinded studies only): which subjects ran a
/// personalised policy, the gate's lower bounds, and why the generalist stayed for the others.
fn personalised_section(a: &Analysis, h: &mut String) {
    if a.personalisations.is_empty() {
        return;
    }
    let used = a.personalisations.iter().filter(|p| p.personalised).count();
    let _ = write!(
        h,
        "<h2>Personalised policies</h2><p>{used} of {} decisions ran a personalised policy; the \
         others kept the generalist, for the reason given. A personalised policy is used only when its \
         gate's lower bounds (reward per decision, paired, Holm-corrected) are above zero over the \
         generalist on the subject's fitted patient and on draws of the fit's uncertainty, and over ER \
         on the standard population, and it stays inside the generalist's safety envelope \
         (docs/personalisation.md).</p><table><tr><th>subject</th><th>before trial</th><th>policy</th>\
         <th>over the generalist, fitted (low)</th><th>over the generalist, draws (low)</th>\
         <th>over ER (low)</th><th>fine-tune s</th><th>why the generalist stayed</th></tr>",
        a.personalisations.len()
    );
    for p in &a.personalisations {
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            esc(&p.subject),
            p.before_trial,
            if p.personalised {
                "personalised"
            } else {
                "generalist"
            },
            opt(p.fitted_low, 4),
            opt(p.draws_low, 4),
            opt(p.er_low, 4),
            opt(p.fine_tune_s, 1),
            esc(p.reason.as_deref().unwrap_or(""))
        );
    }
    h.push_str("</table>");
}

pub fn write_report(a: &Analysis, f: &Figures, out: &Path) -> Result<PathBuf, AnalyzeError> {
    std::fs::create_dir_all(out).map_err(werr)?;
    let figs = figures(a, f, out)?;
    let mut h = head(a);
    let subject_rows = subjects_table(a, &mut h);
    let arm_rows = arms_table(a, &mut h);
    let between_rows = between_text(a, &mut h);
    let practice_rows = practice::table(a, &mut h);
    let mut figs = figs;
    figs.extend(cohort::report(a, out, &mut h)?);
    personalised_section(a, &mut h);
    for n in &a.notes {
        let _ = write!(h, "<p><em>{}</em></p>", esc(n));
    }
    h.push_str("<h2>Figures</h2>");
    embed_figures(&mut h, &figs)?;
    figures_shown_stamp(&mut h);
    h.push_str("</body></html>\n");
    let html = out.join("report.html");
    std::fs::write(&html, h).map_err(werr)?;
    csv(
        out,
        "subjects.csv",
        "subject,arm,before_mean_cm,before_sd_cm,after_mean_cm,after_sd_cm,change_pct,pairs,shapiro_p,test,statistic,p,cohen_dz,training_mean_kappa,training_mean_force_n,interrupted,gap_ticks",
        &subject_rows,
    )?;
    csv(
        out,
        "arms.csv",
        "arm,subjects,mean_change_pct,ci95_lo,ci95_hi,shapiro_p,improved",
        &arm_rows,
    )?;
    csv(
        out,
        "between.csv",
        "arm_a,arm_b,test,statistic,p,p_holm,difference_pct,ci95_lo,ci95_hi,hedges_g",
        &between_rows,
    )?;
    csv(
        out,
        "practice.csv",
        "arm,subjects,learning_change_pct,above_ceiling_pct,above_ci95_lo,above_ci95_hi,mean_error_cm,mean_force_n,kappa_change_sq_per_s,force_rate_rms_n_per_s",
        &practice_rows,
    )?;
    std::fs::write(
        out.join("analysis.json"),
        serde_json::to_string_pretty(a).map_err(werr)?,
    )
    .map_err(werr)?;
    Ok(html)
}
