//! `ar3n patient add|list|show|session|report|export`: patients outside any study and their
//! courses of therapy (`ar3n_study::course`), a session run live through the daemons or
//! offline on the patient's virtual patient, the progress report (HTML, and PDF printed by
//! headless Chromium) and a patient's exports.

mod args;
mod session;

pub use args::{AddArgs, DbArgs, ExportArgs, ReportArgs, SessionArgs, ShowArgs};
pub use session::session;

use ar3n_study::admin::open_existing;
use ar3n_study::course::{self, CourseView, SlotStatus};
use chrono::NaiveDate;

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
    ar3n_analysis::print_pdf(&html, &pdf)?;
    println!("PDF: {}", pdf.display());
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
                s.sessions,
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
