//! A patient's progress report: a self-contained HTML page (the figures embedded, so it can
//! be mailed or printed; `ar3n patient report` prints it to PDF in headless Chromium), the
//! sessions and trends as CSV and the whole as JSON. The console's patient page shows the
//! same page.

use super::{esc, werr};
use crate::AnalyzeError;
use crate::progress::{MEASURES, Progress};
use ar3n_plot::progress as fig;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn num(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "–".to_owned(), |v| format!("{v:.digits$}"))
}

/// A p-value as a report prints it: three decimals, or "< 0.001".
fn p_text(p: f64) -> String {
    if p < 0.001 {
        "< 0.001".into()
    } else {
        format!("= {p:.3}")
    }
}

/// A trend read against which way is better: "improving", "worsening" or "".
fn reading(better: i8, direction: &str) -> &'static str {
    match (better, direction) {
        (-1, "falling") | (1, "rising") => "improving",
        (-1, "rising") | (1, "falling") => "worsening",
        _ => "",
    }
}

fn digits(unit: &str) -> usize {
    match unit {
        "cm" | "fraction" => 3,
        "N·s" | "s" | "cm/s" => 2,
        _ => 3,
    }
}

/// What the error and the assistance did, in one sentence each, and whether the
/// assistance fades as the patient improves.
pub fn verdict(p: &Progress) -> Vec<String> {
    let mut out = Vec::new();
    let dir = |key: &str| {
        p.trend(key)
            .and_then(|t| t.trend.as_ref().ok())
            .map(|t| (t.direction(), *t))
    };
    let line = |name: &str, unit: &str, key: &str| match dir(key) {
        Some((d, t)) => format!(
            "{name}: {d} ({:+.4} {unit}/week, 95 % CI [{:+.4}, {:+.4}], p {}, {} sessions).",
            t.per_week,
            t.ci95_per_week.0,
            t.ci95_per_week.1,
            p_text(t.p),
            t.n
        ),
        None => format!("{name}: too few sessions for a trend (three are needed)."),
    };
    out.push(line("Tracing error (unassisted trials)", "cm", "error_cm"));
    if p.no_assisted_trials {
        out.push("The plan has no assisted trials: there is no assistance to fade.".into());
        return out;
    }
    out.push(line(
        "Assistance received (force impulse per assisted trial)",
        "N·s",
        "force_impulse_ns",
    ));
    let verdict = match (dir("error_cm"), dir("force_impulse_ns")) {
        (Some(("falling", _)), Some(("falling", _))) => {
            "The assistance fades as the patient improves: both the error and the assistance fall."
        }
        (Some(("falling", _)), Some(_)) => {
            "The patient improves, but the assistance has not (yet) resolvably faded."
        }
        (Some(_), Some(("falling", _))) => {
            "The assistance falls, but the patient's error has not resolvably fallen."
        }
        (Some(_), Some(_)) => "Neither the error nor the assistance has a resolved fall.",
        _ => "Too few sessions to say whether the assistance fades as the patient improves.",
    };
    out.push(verdict.into());
    out
}

/// Writes `report.html`, its figures, `sessions.csv`, `trends.csv` and `progress.json`
/// into `out` (each written under a temporary name and renamed, so a reader never sees
/// half a file); the HTML file's path. `stamp` is printed under the title (the database's
/// hash, the software).
pub fn write_patient_report(
    p: &Progress,
    out: &Path,
    stamp: &str,
) -> Result<PathBuf, AnalyzeError> {
    std::fs::create_dir_all(out)
        .map_err(|e| AnalyzeError::Write(format!("cannot create {}: {e}", out.display())))?;
    let html = patient_page(p, out, stamp, "")?;
    let page = out.join("report.html");
    write_atomic(&page, html.as_bytes())?;
    write_atomic(&out.join("sessions.csv"), sessions_csv(p).as_bytes())?;
    write_atomic(&out.join("trends.csv"), trends_csv(p).as_bytes())?;
    let json = serde_json::to_string_pretty(p).map_err(werr)?;
    write_atomic(&out.join("progress.json"), json.as_bytes())?;
    Ok(page)
}

/// `bytes` into `path` by way of `path.partial`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), AnalyzeError> {
    let tmp = path.with_extension(format!(
        "{}.partial",
        path.extension().and_then(|e| e.to_str()).unwrap_or("")
    ));
    std::fs::write(&tmp, bytes)
        .and_then(|_| std::fs::rename(&tmp, path))
        .map_err(|e| AnalyzeError::Write(format!("{}: {e}", path.display())))
}

/// The page (the figures drawn into `fig_dir`, embedded), with `extra` HTML after the
/// title (the console's controls).
pub fn patient_page(
    p: &Progress,
    fig_dir: &Path,
    stamp: &str,
    extra: &str,
) -> Result<String, AnalyzeError> {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!doctype html><html lang=en><head><meta charset=utf-8><title>Patient {code}: progress</title>\
         <style>body{{font-family:sans-serif;max-width:1200px;margin:2em auto;color:#222}}\
         table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #bbb;padding:3px 7px;text-align:right}}\
         th{{background:#eee}}td:first-child,th:first-child{{text-align:left}}img{{max-width:100%;border:1px solid #ddd}}\
         .stamp{{color:#555;font-size:90%}} .missed{{color:#a00}} .interrupted{{color:#a60}} .verdict{{font-size:110%}}\
         .improving{{color:#1a7f37}} .worsening{{color:#b00}} .wide{{overflow-x:auto}} .wide table{{font-size:85%}}\
         .wide td:nth-child(-n+3){{white-space:nowrap}}\
         @media print{{body{{margin:0;max-width:none;font-size:10pt}}table{{font-size:7.5pt}}.wide{{overflow:visible}}.wide table{{font-size:6pt}}td,th{{padding:2px 4px}}figure,table{{break-inside:avoid}}.noprint{{display:none}}}}\
         </style></head><body><h1>Patient {code}: progress over the course</h1>{extra}\
         <p class=stamp>Plan {plan}; assistance {assist}; {wd} for {weeks} weeks from {start} ({slots} sessions).<br>{stamp}</p>",
        code = esc(&p.patient),
        plan = esc(&p.plan),
        assist = esc(&p.assistance),
        wd = esc(&p.weekdays),
        weeks = p.weeks,
        start = esc(&p.start_date),
        slots = p.slots,
        stamp = esc(stamp),
    );
    let counts: Vec<String> = p
        .counts
        .iter()
        .map(|(k, n)| format!("{n} {}", k.label()))
        .collect();
    let _ = write!(h, "<p>Sessions: {}.</p>", counts.join(", "));
    h.push_str("<div class=verdict>");
    for v in verdict(p) {
        let _ = write!(h, "<p>{}</p>", esc(&v));
    }
    h.push_str("</div>");
    learning_against_burden(&mut h, p);
    if p.own_from_all_trials {
        h.push_str(
            "<p><em>The plan has no unassisted trials: the patient's own measures are over every \
             trial, assisted ones included (the device's help lowers them).</em></p>",
        );
    }
    // Trends.
    h.push_str(
        "<h2>Trends</h2><p>Least-squares line of each session's mean over the day it was held; \
         the slope per week with its 95 % interval, and the two-sided p of a zero slope (t-test, \
         sessions − 2 degrees of freedom). Movement measures are from the unassisted trials, the \
         assistance from the assisted ones.</p><table><tr><th>measure</th><th>sessions</th>\
         <th>slope per week</th><th>95 % CI</th><th>p</th><th>trend</th><th>better is</th><th>reading</th></tr>",
    );
    for t in &p.trends {
        let m = &t.measure;
        let better = match m.better {
            -1 => "lower",
            1 => "higher",
            _ => "–",
        };
        match &t.trend {
            Ok(w) => {
                let d = digits(m.unit) + 1;
                let _ = write!(
                    h,
                    "<tr><td>{} {}</td><td>{}</td><td>{:+.d$}</td><td>[{:+.d$}, {:+.d$}]</td><td>{:.4}</td><td>{}</td><td>{better}</td><td class={r}>{r}</td></tr>",
                    esc(m.name),
                    unit(m.unit),
                    w.n,
                    w.per_week,
                    w.ci95_per_week.0,
                    w.ci95_per_week.1,
                    w.p,
                    w.direction(),
                    r = reading(m.better, w.direction())
                );
            }
            Err(e) => {
                let _ = write!(
                    h,
                    "<tr><td>{} {}</td><td colspan=5>{}</td><td>{better}</td><td></td></tr>",
                    esc(m.name),
                    unit(m.unit),
                    esc(&e.to_string())
                );
            }
        }
    }
    h.push_str("</table>");
    if let Ok(t) = &p.assistance_vs_error {
        let _ = write!(
            h,
            "<p>Assistance against error, session by session: {:+.3} N·s per cm of error (95 % CI \
             [{:+.3}, {:+.3}], p {}, r = {:.2}, {} sessions); a positive slope is assistance that \
             follows the need.</p>",
            t.slope,
            t.ci95.0,
            t.ci95.1,
            p_text(t.p),
            t.r,
            t.n
        );
    }
    // Sessions.
    h.push_str("<h2>Sessions</h2><div class=wide><table><tr><th>session</th><th>scheduled</th><th>held</th><th>status</th><th>trials measured</th>");
    for m in MEASURES {
        let _ = write!(h, "<th>{} {}</th>", esc(m.name), unit(m.unit));
    }
    h.push_str("</tr>");
    for s in &p.sessions {
        let _ = write!(
            h,
            "<tr class={st}><td>{}</td><td>{}</td><td>{}</td><td>{st}</td><td>{}{}</td>",
            s.session,
            s.scheduled,
            s.held,
            s.trials_measured,
            if s.trials_unmeasured > 0 {
                format!(" ({} not measurable)", s.trials_unmeasured)
            } else {
                String::new()
            },
            st = s.status.label()
        );
        for (m, v) in MEASURES.iter().zip(&s.values) {
            let _ = write!(h, "<td>{}</td>", num(*v, digits(m.unit)));
        }
        h.push_str("</tr>");
    }
    h.push_str("</table></div>");
    policy_by_session(&mut h, p);
    if !p.missed.is_empty() {
        let list: Vec<String> = p
            .missed
            .iter()
            .map(|(n, d)| format!("session {n} ({d})"))
            .collect();
        let _ = write!(h, "<p class=missed>Missed: {}.</p>", esc(&list.join(", ")));
    }
    // Figures.
    let figs = figures(p, fig_dir)?;
    h.push_str("<h2>Figures</h2>");
    super::embed_figures(&mut h, &figs)?;
    h.push_str(
        "<p class=stamp>Measures: docs/measures.md (SPARC: Balasubramanian et al. 2015; log \
         dimensionless jerk: Balasubramanian et al. 2012; strokes between stops of the pen).</p>",
    );
    super::figures_shown_stamp(&mut h);
    h.push_str("</body></html>\n");
    Ok(h)
}

/// A `personalised` course's decision before each session: the policy run, why, and the
/// gate's figures.
fn policy_by_session(h: &mut String, p: &Progress) {
    if p.sessions.iter().all(|s| s.policy.is_none()) {
        return;
    }
    h.push_str(
        "<h2>Policy by session</h2><p>Before each session the patient was refitted from the \
         unassisted trials of every session before it, the generalist fine-tuned to the fit and \
         gated; the session ran what the gate decided. The gate's figures are reward per \
         decision, paired on the fitted patient's episodes, with their 95 % intervals (the \
         candidate: the fine-tuned policy the gate judged). Where the learning-aware policy \
         exists, the learning gate then asked whether it leaves the fitted patient more \
         learned than the policy otherwise run, under each learning model: its figures are \
         the skill kept after a virtual session, paired, Holm-corrected.</p>\
         <table><tr><th>session</th><th>policy run</th><th>trials fitted</th>\
         <th>candidate over the generalist</th><th>candidate over ER</th><th>generalist over ER</th>\
         <th>learning-aware over it, skill kept</th><th>why</th><th>file</th></tr>",
    );
    let cmp = |c: Option<(f64, f64, f64)>| {
        c.map_or_else(
            || "–".to_owned(),
            |(m, lo, hi)| format!("{m:+.4} [{lo:+.4}, {hi:+.4}]"),
        )
    };
    for s in &p.sessions {
        let Some(d) = &s.policy else { continue };
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td style=\"text-align:left\">{}</td><td><code>{}</code></td></tr>",
            s.session,
            esc(&d.chosen),
            d.fitted_trials,
            cmp(d.over_generalist),
            cmp(d.over_er_fitted),
            cmp(d.generalist_over_er_fitted),
            match d.learning.is_empty() {
                true => "–".to_owned(),
                false => d
                    .learning
                    .iter()
                    .map(|(m, v, lo, hi)| format!("{}: {v:+.4} [{lo:+.4}, {hi:+.4}]", esc(m)))
                    .collect::<Vec<_>>()
                    .join("<br>"),
            },
            esc(d.reason.as_deref().unwrap_or("the gate passed it")),
            esc(&d.policy_sha256),
        );
    }
    h.push_str("</table>");
}

/// What the patient kept against what the practice cost them, and whether the assistance
/// fades faster than the error falls (Emken et al. 2007).
fn learning_against_burden(h: &mut String, p: &Progress) {
    if p.no_assisted_trials {
        return;
    }
    let _ = write!(
        h,
        "<h2>Learning against burden</h2><p>Learning is how fast the unassisted error falls; \
         the burden is the share of practice time with the error above the clinical ceiling of \
         {} cm (assist.ceiling_cm); the assistance is the force impulse of the assisted \
         trials. Rates are log-linear fits over the days held.</p>",
        p.ceiling_cm
    );
    let Some(f) = &p.fading else {
        h.push_str("<p>Three sessions with assisted and unassisted trials are needed.</p>");
        return;
    };
    let _ = write!(
        h,
        "<table><tr><th>over {} sessions</th><th>per week</th><th>95 % CI</th></tr>\
         <tr><td>unassisted error (learning)</td><td>{:+.1} %</td><td>[{:+.1}, {:+.1}] %</td></tr>\
         <tr><td>assistance received</td><td>{:+.1} %</td><td>[{:+.1}, {:+.1}] %</td></tr>\
         <tr><td>practice above the ceiling (burden), mean</td><td>{:.1} % of the time</td><td></td></tr></table>\
         <p class=verdict>By the point estimates: {}</p>",
        f.sessions,
        f.error_pct_per_week,
        f.error_ci95_pct_per_week.0,
        f.error_ci95_pct_per_week.1,
        f.assistance_pct_per_week,
        f.assistance_ci95_pct_per_week.0,
        f.assistance_ci95_pct_per_week.1,
        f.burden_pct,
        if f.assistance_fades_faster {
            "the assistance fades faster than the error falls (Emken et al. 2007's condition): \
             the patient, not the device, takes over the task."
        } else {
            "the assistance does not fade faster than the error falls (Emken et al. 2007's \
             condition is not met): the device keeps doing part of what the patient could \
             learn to do."
        }
    );
}

fn unit(u: &str) -> String {
    if u.is_empty() {
        String::new()
    } else {
        format!("({})", esc(u))
    }
}

fn figures(p: &Progress, dir: &Path) -> Result<Vec<(PathBuf, String)>, AnalyzeError> {
    std::fs::create_dir_all(dir).map_err(werr)?;
    let mut out = Vec::new();
    let notes: Vec<String> = p
        .trends
        .iter()
        .map(|t| match &t.trend {
            Ok(w) => format!(
                "{:+.4}/week [{:+.4}, {:+.4}], p {}",
                w.per_week,
                w.ci95_per_week.0,
                w.ci95_per_week.1,
                p_text(w.p)
            ),
            Err(_) => "no trend (too few sessions)".into(),
        })
        .collect();
    let points: Vec<Vec<(f64, f64, bool)>> = (0..MEASURES.len())
        .map(|k| {
            p.sessions
                .iter()
                .filter_map(|s| {
                    s.values[k]
                        .map(|v| (s.day, v, s.status == ar3n_study::course::SlotStatus::Done))
                })
                .collect()
        })
        .collect();
    let y_descs: Vec<String> = MEASURES
        .iter()
        .map(|m| {
            if m.unit.is_empty() {
                m.name.to_owned()
            } else {
                format!("{} ({})", m.name, m.unit)
            }
        })
        .collect();
    for (own, file, title) in [
        (
            true,
            "progress-movement.png",
            "The patient's movement, unassisted trials, by session",
        ),
        (
            false,
            "progress-assistance.png",
            "The assistance received, assisted trials, by session",
        ),
    ] {
        let panels: Vec<fig::TrendPanel> = MEASURES
            .iter()
            .enumerate()
            .filter(|(k, m)| m.assisted != own && !points[*k].is_empty())
            .map(|(k, m)| fig::TrendPanel {
                title: m.name,
                y_desc: &y_descs[k],
                points: &points[k],
                line: p.trends[k]
                    .trend
                    .as_ref()
                    .ok()
                    .map(|w| (w.fit.intercept, w.fit.slope)),
                note: &notes[k],
            })
            .collect();
        if panels.is_empty() {
            continue;
        }
        let path = dir.join(file);
        fig::trend_panels(&path, &format!("{} — {title}", p.patient), &panels).map_err(werr)?;
        out.push((
            path,
            format!("{title}: each session's mean against the day held, with the least-squares line (hollow: a session not finished)."),
        ));
    }
    let (e, f) = (
        crate::progress::measure_index("error_cm").expect("a measure"),
        crate::progress::measure_index("force_impulse_ns").expect("a measure"),
    );
    let pts: Vec<(f64, f64, u32)> = p
        .sessions
        .iter()
        .filter_map(|s| s.values[e].zip(s.values[f]).map(|(x, y)| (x, y, s.session)))
        .collect();
    if !pts.is_empty() && !p.no_assisted_trials {
        let path = dir.join("progress-assistance-error.png");
        fig::assistance_against_error(
            &path,
            &format!("{} — assistance against error, by session", p.patient),
            &pts,
            p.assistance_vs_error
                .as_ref()
                .ok()
                .map(|t| (t.intercept, t.slope)),
            "tracing error, unassisted trials (cm)",
            "force impulse per assisted trial (N·s)",
        )
        .map_err(werr)?;
        out.push((
            path,
            "Assistance received against the patient's error, each point a session (its number beside it): \
             assistance that follows the need falls with the error, down and to the left."
                .into(),
        ));
    }
    Ok(out)
}

fn sessions_csv(p: &Progress) -> String {
    let mut s = String::from("session,scheduled,held,day,status,trials_measured,trials_unmeasured");
    for m in MEASURES {
        s.push(',');
        s.push_str(m.key);
    }
    s.push('\n');
    for x in &p.sessions {
        let _ = write!(
            s,
            "{},{},{},{},{},{},{}",
            x.session,
            x.scheduled,
            x.held,
            x.day,
            x.status.label(),
            x.trials_measured,
            x.trials_unmeasured
        );
        for v in &x.values {
            s.push(',');
            if let Some(v) = v {
                let _ = write!(s, "{v}");
            }
        }
        s.push('\n');
    }
    s
}

fn trends_csv(p: &Progress) -> String {
    let mut s = String::from("measure,unit,sessions,slope_per_week,ci95_lo,ci95_hi,p,direction\n");
    for t in &p.trends {
        match &t.trend {
            Ok(w) => {
                let _ = writeln!(
                    s,
                    "{},{},{},{},{},{},{},{}",
                    t.measure.key,
                    t.measure.unit,
                    w.n,
                    w.per_week,
                    w.ci95_per_week.0,
                    w.ci95_per_week.1,
                    w.p,
                    w.direction()
                );
            }
            Err(_) => {
                let _ = writeln!(
                    s,
                    "{},{},,,,,,too few sessions",
                    t.measure.key, t.measure.unit
                );
            }
        }
    }
    s
}
