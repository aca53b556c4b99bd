//! `ar3n patient add|list|show|session|report|export`: patients outside any study and their
//! courses of therapy (`ar3n_study::course`), a session run live through the daemons or
//! offline on the patient's virtual patient, the progress report (HTML, and PDF printed by
//! headless Chromium) and a patient's exports.

use crate::study::run::{Live, live};
use crate::up::SystemArgs;
use anyhow::{Context, bail};
use ar3n_study::admin::open_existing;
use ar3n_study::course::{self, CourseView, SlotStatus};
use chrono::NaiveDate;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct AddArgs {
    /// The database (SQLite; created if missing).
    db: PathBuf,
    /// The patient's pseudonymous code (letters, digits, `-`, `_`; at most 28).
    code: String,
    /// The session plan: `course` (assess, practise, assess), `paper` (T0–T3),
    /// `paper-short`, or a protocol file (TOML).
    #[arg(long, default_value = "course")]
    plan: String,
    /// The assistance of the plan's assisted phases (`policy`, `er`, `none`, `const:K`).
    #[arg(long, default_value = "policy")]
    assistance: String,
    /// The days of the week of the sessions.
    #[arg(long, default_value = "mon,wed,fri")]
    weekdays: String,
    /// How many weeks the course lasts.
    #[arg(long, default_value_t = 4)]
    weeks: u32,
    /// The first day of the course (YYYY-MM-DD; default: today).
    #[arg(long)]
    start: Option<String>,
    /// The virtual patient's seed (the simulated device, offline sessions); default: from
    /// the code.
    #[arg(long)]
    seed: Option<u64>,
    /// The configuration (the plan's shapes are checked against it).
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct DbArgs {
    /// The database.
    db: PathBuf,
    /// As of this day (YYYY-MM-DD; default: today).
    #[arg(long)]
    date: Option<String>,
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct ShowArgs {
    #[command(flatten)]
    at: DbArgs,
    /// The patient's code.
    code: String,
}

#[derive(clap::Args)]
pub struct SessionArgs {
    /// The database.
    db: PathBuf,
    /// The patient's code.
    code: String,
    /// As of this day (YYYY-MM-DD; default: today): the session scheduled on it runs.
    #[arg(long)]
    date: Option<String>,
    /// Hold session N (1-based) instead: a make-up of a missed one, or an interrupted one
    /// from another day.
    #[arg(long, value_name = "N")]
    slot: Option<u32>,
    /// Run on the patient's virtual patient in this process instead of through the daemons.
    #[arg(long)]
    offline: bool,
    /// Record every K-th tick (offline only; default 1).
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    sample_every: Option<u64>,
    #[command(flatten)]
    system: SystemArgs,
    /// The instance name (live sessions).
    #[arg(long, default_value = "course")]
    instance: String,
}

#[derive(clap::Args)]
pub struct ReportArgs {
    #[command(flatten)]
    show: ShowArgs,
    /// The directory to write the report into (made if missing).
    #[arg(long)]
    out: PathBuf,
    /// Only the HTML (no PDF, no Chromium needed).
    #[arg(long)]
    no_pdf: bool,
}

#[derive(clap::Args)]
pub struct ExportArgs {
    #[command(flatten)]
    show: ShowArgs,
    #[arg(long)]
    out: PathBuf,
    /// `csv`, `parquet` (with the measures) or `bids`.
    #[arg(long, value_enum, default_value = "parquet")]
    format: crate::study::export::Format,
}

fn date_or_today(d: Option<&str>) -> anyhow::Result<NaiveDate> {
    match d {
        Some(d) => Ok(course::parse_date(d)
            .map_err(|_| anyhow::anyhow!("--date `{d}` is not a date; write it as YYYY-MM-DD"))?),
        None => Ok(course::today()),
    }
}

pub fn add(a: AddArgs) -> anyhow::Result<()> {
    let cfg = crate::load_config(a.config.as_deref())?;
    let start = match &a.start {
        Some(s) => s.clone(),
        None => course::today().to_string(),
    };
    let mut store = ar3n_store::Store::open(&a.db)?;
    let (p, schedule) = course::add_patient(
        &mut store,
        &course::NewPatientRequest {
            code: &a.code,
            plan: &a.plan,
            assistance: &a.assistance,
            start: &start,
            weekdays: &a.weekdays,
            weeks: a.weeks,
            seed: a.seed,
            created_unix_ms: ar3n_rt::unix_ms(),
        },
        &cfg,
    )?;
    let slots = schedule.slots();
    println!(
        "patient {} added to {}: plan {}, {} on {} for {} weeks: {} sessions, {} to {}",
        p.code,
        a.db.display(),
        p.course.plan,
        p.course.assistance,
        p.course.weekdays,
        p.course.weeks,
        slots.len(),
        slots[0],
        slots[slots.len() - 1]
    );
    Ok(())
}

fn counts_text(v: &CourseView) -> String {
    v.counts()
        .iter()
        .filter(|(_, n)| *n > 0)
        .map(|(k, n)| format!("{n} {}", k.label()))
        .collect::<Vec<_>>()
        .join(", ")
}

pub fn list(a: DbArgs) -> anyhow::Result<()> {
    let cfg = crate::load_config(a.config.as_deref())?;
    let today = date_or_today(a.date.as_deref())?;
    let store = open_existing(&a.db)?;
    let patients = store.patients()?;
    if patients.is_empty() {
        println!(
            "no patients in {}; `ar3n patient add` adds one",
            a.db.display()
        );
        return Ok(());
    }
    println!("today ({today}):");
    let todays = course::todays_patients(&store, today, &cfg)?;
    if todays.is_empty() {
        println!("  no sessions scheduled");
    }
    for (v, slot) in &todays {
        let s = &v.slots[*slot as usize];
        println!(
            "  {:<12} session {:>2} of {}: {} ({}/{} trials)",
            v.patient.code,
            slot + 1,
            v.slots.len(),
            s.status.label(),
            s.trials_done,
            s.trials
        );
    }
    println!("patients:");
    for p in patients {
        let code = p.code.clone();
        let v = course::view(&store, &code, today, &cfg)?;
        let next = v
            .slots
            .iter()
            .find(|s| s.date >= today && s.status != SlotStatus::Done)
            .map_or("course ended".to_owned(), |s| {
                format!("next: session {} on {}", s.index + 1, s.date)
            });
        println!(
            "  {:<12} {} {} on {}: {}; {next}",
            code,
            v.patient.course.plan,
            v.patient.course.assistance,
            v.patient.course.weekdays,
            counts_text(&v)
        );
    }
    Ok(())
}

pub fn show(a: ShowArgs) -> anyhow::Result<()> {
    let cfg = crate::load_config(a.at.config.as_deref())?;
    let today = date_or_today(a.at.date.as_deref())?;
    let store = open_existing(&a.at.db)?;
    let v = course::view(&store, &a.code, today, &cfg)?;
    let c = &v.patient.course;
    println!(
        "patient {}: plan {}, assistance {}, {} for {} weeks from {} (as of {today}: {})",
        v.patient.code,
        c.plan,
        c.assistance,
        c.weekdays,
        c.weeks,
        c.start_date,
        counts_text(&v)
    );
    for s in &v.slots {
        let held = match &s.session {
            Some(h) if h.held_date != s.date.to_string() => format!(" held {}", h.held_date),
            _ => String::new(),
        };
        let trials = match s.status {
            SlotStatus::Done | SlotStatus::Interrupted => {
                format!(" {}/{} trials", s.trials_done, s.trials)
            }
            _ => String::new(),
        };
        println!(
            "  {:>2}  {} {}  {}{held}{trials}",
            s.index + 1,
            s.date,
            s.date.format("%a"),
            s.status.label()
        );
    }
    Ok(())
}

pub fn session(a: SessionArgs) -> anyhow::Result<()> {
    let sys_cfg = ar3n_config::SystemConfig::load_or_default(a.system.config.as_deref())?;
    let cfg = sys_cfg.model();
    if a.sample_every.is_some() && !a.offline {
        bail!("--sample-every is for offline sessions (a live recording keeps every tick)");
    }
    let today = date_or_today(a.date.as_deref())?;
    let mut store = open_existing(&a.db)?;
    let v = course::view(&store, &a.code, today, &cfg)?;
    let slot = v.session_slot(today, a.slot)?.clone();
    let (row, s) = course::begin_session(&mut store, &v, &slot, today, ar3n_rt::unix_ms(), &cfg)?;
    let total = s.session.runs.len();
    println!(
        "{}: session {} of {} (scheduled {}), trials {}–{total} of {} ({}), {}",
        v.patient.code,
        slot.index + 1,
        v.slots.len(),
        slot.date,
        s.first + 1,
        v.patient.course.plan,
        v.patient.course.assistance,
        if a.offline {
            "offline".to_string()
        } else {
            format!("live on instance `{}`", a.instance)
        }
    );
    if !a.offline {
        drop(store);
        return live(
            &Live {
                db: &a.db,
                instance: &a.instance,
                system: &a.system,
                personalisation: None,
                model_seed: v.patient.patient_seed,
                again: "`ar3n patient session` again (the same day, or with --slot) goes on at the next trial",
            },
            &s,
            sys_cfg,
        );
    }
    let policy = match s.uses_policy {
        true => Some(a.system.policy_or_shipped()?),
        false => None,
    };
    let mut controllers = ar3n_study::offline::simulate::Controllers::new(policy.as_deref())?;
    let end = ar3n_study::offline::course::run_session(
        &mut store,
        &v,
        &row,
        &s,
        &cfg,
        &sys_cfg.to_toml(),
        &mut controllers,
        a.sample_every.unwrap_or(1),
        ar3n_rt::unix_ms(),
        |r, rec| {
            let m = &rec.summary.metrics;
            println!(
                "  trial {:>3} {:<4} {:<10} {:<9} mean error {:.3} cm, mean |u| {:.3} N",
                rec.summary.trial_id,
                r.trial,
                r.shape.name,
                r.shown_assistance(),
                m.mean_error_cm,
                m.mean_force_n,
            );
        },
    )?;
    println!(
        "  the virtual patient's skill at the end: {:.3} (fast {:.3}, slow {:.3}), effort {:.2}",
        end.fast + end.slow,
        end.fast,
        end.slow,
        end.effort
    );
    Ok(())
}

/// The progress of the patient, measured.
fn progress(a: &ShowArgs) -> anyhow::Result<(ar3n_analysis::progress::Progress, String)> {
    let cfg = crate::load_config(a.at.config.as_deref())?;
    let today = date_or_today(a.at.date.as_deref())?;
    let store = open_existing(&a.at.db)?;
    let v = course::view(&store, &a.code, today, &cfg)?;
    let p = ar3n_analysis::progress::of_patient(&store, &v, &cfg, &Default::default())?;
    let stamp = format!(
        "As of {today}. Database {}. Software: ar3n {}.",
        a.at.db.display(),
        env!("CARGO_PKG_VERSION")
    );
    Ok((p, stamp))
}

pub fn report(a: ReportArgs) -> anyhow::Result<()> {
    let t0 = std::time::Instant::now();
    let (p, stamp) = progress(&a.show)?;
    let html = ar3n_analysis::write_patient_report(&p, &a.out, &stamp)?;
    for line in ar3n_analysis::verdict(&p) {
        println!("{line}");
    }
    println!(
        "report: {} ({:.2} s)",
        html.display(),
        t0.elapsed().as_secs_f64()
    );
    if a.no_pdf {
        return Ok(());
    }
    let pdf = a.out.join("report.pdf");
    print_pdf(&html, &pdf)?;
    println!("PDF: {}", pdf.display());
    Ok(())
}

/// Prints `html` to `pdf` in headless Chromium (by way of `report.pdf.partial`).
fn print_pdf(html: &Path, pdf: &Path) -> anyhow::Result<()> {
    let chromium = ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|b| std::process::Command::new(b).arg("--version").output().is_ok())
        .context(
            "the PDF is printed by headless Chromium, and none was found (apt-get install chromium); \
             the HTML report is written, and --no-pdf skips the PDF",
        )?;
    let tmp = pdf.with_extension("pdf.partial");
    let html = std::path::absolute(html)?;
    let out = std::process::Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-pdf-header-footer",
        ])
        .arg(format!("--print-to-pdf={}", tmp.display()))
        .arg(format!("file://{}", html.display()))
        .output()
        .with_context(|| format!("cannot run {chromium}"))?;
    let ok = std::fs::read(&tmp).is_ok_and(|b| b.starts_with(b"%PDF"));
    if !out.status.success() || !ok {
        let _ = std::fs::remove_file(&tmp);
        bail!(
            "{chromium} did not print {} to PDF ({}): {}",
            html.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        );
    }
    std::fs::rename(&tmp, pdf).with_context(|| format!("cannot write {}", pdf.display()))?;
    Ok(())
}

pub fn export(a: ExportArgs) -> anyhow::Result<()> {
    use crate::study::export::Format;
    let store = open_existing(&a.show.at.db)?;
    let p = store.patient(&a.show.code)?;
    let study = p.course.study.clone();
    let t0 = std::time::Instant::now();
    match a.format {
        Format::Bids => {
            let s =
                ar3n_export::bids::export_course(&store, &p, &a.out, env!("CARGO_PKG_VERSION"))?;
            println!(
                "BIDS-motion: {} sessions, {} recordings, {} samples → {}",
                s.participants,
                s.recordings,
                s.samples,
                s.dir.display()
            );
        }
        Format::Csv => {
            for t in store.export_csv_scoped(&a.out, false, Some(study.key))? {
                println!("{:<16} {:>9} rows → {}", t.table, t.rows, t.file.display());
            }
        }
        Format::Parquet => {
            let out = ar3n_export::study_parquet(&store, &study, false, &a.out)?;
            for t in &out {
                println!("{:<16} {:>9} rows → {}", t.table, t.rows, t.file.display());
            }
        }
    }
    println!("({:.2} s)", t0.elapsed().as_secs_f64());
    Ok(())
}
