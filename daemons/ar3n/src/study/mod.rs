//! `ar3n study`: a study in a database — its protocol, arms and concealed allocation,
//! pseudonymous subjects, each subject's sessions run live through the daemons or offline
//! on virtual patients, its status, its unblinding and its export.
//!
//! Blinding: nothing here prints what an arm label means before `ar3n study unblind`
//! (recorded in the database with who did it); the runner reads it only to assist.

mod cohort;
pub mod export;
mod measures;
mod offline;
pub mod run;
mod sensitivity;

use anyhow::bail;
use ar3n_study::admin;
use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Create a study: its protocol, its arms (concealed behind labels) and its allocation.
    Init(InitArgs),
    /// Enrol a subject by a pseudonymous code; prints the arm label allocated.
    Enroll(SubjectArgs),
    /// Run a subject's protocol (live through the daemons, or `--offline` on a virtual
    /// patient); goes on at the next trial after a crash or an interruption.
    Run(run::RunArgs),
    /// Subjects, their arm labels and how far each is, with the recording's completeness.
    Status(StudyArgs),
    /// Reveal what the arm labels mean (recorded, with who did it).
    Unblind(UnblindArgs),
    /// Write every table as CSV (blinded columns masked until unblinding).
    Export(export::ExportArgs),
    /// Movement-quality measures of every trial and stroke (SPARC, log dimensionless jerk,
    /// path-length ratio, speed, assistance received) as CSV; κ masked until unblinding.
    Measures(measures::Args),
    /// A virtual cohort's sensitivity: every arm over a grid of learning and slacking
    /// scales, each cell's T1→T3 changes stored for `ar3n analyze`.
    Sensitivity(sensitivity::Args),
}

#[derive(clap::Args)]
pub struct StudyArgs {
    /// The study database (SQLite).
    pub db: PathBuf,
    /// The study's name (may be left out when the database holds one study).
    #[arg(long)]
    pub study: Option<String>,
}

#[derive(clap::Args)]
pub struct InitArgs {
    /// The study database (SQLite; created if missing).
    db: PathBuf,
    /// The study's name.
    #[arg(long)]
    name: String,
    /// The protocol: `paper` (T0–T3, the four test shapes, two-minute breaks),
    /// `paper-short`, or a protocol file (TOML).
    #[arg(long, default_value = "paper")]
    protocol: String,
    /// The arms' assistances, comma-separated (`er`, `er:Z`, `policy`, `const:K`, `none`,
    /// `emken`, `tunnel:W`, `fade:K0:R`, `personalised`, `teach`: the learning-aware
    /// policy).
    #[arg(long, default_value = "er,policy")]
    arms: String,
    /// Seed of the allocation and of the virtual patients; default: drawn from the operating
    /// system (and never printed: it would tell the allocation).
    #[arg(long)]
    seed: Option<u64>,
    /// Subjects per balanced block (a multiple of the number of arms); default: the smallest
    /// multiple of the arms that is at least 4 (6 for three arms).
    #[arg(long)]
    block_size: Option<u32>,
}

#[derive(clap::Args)]
pub struct SubjectArgs {
    #[command(flatten)]
    study: StudyArgs,
    /// The subject's pseudonymous code (e.g. S01).
    #[arg(required_unless_present = "cohort", conflicts_with = "cohort")]
    subject: Option<String>,
    /// Enrol N virtual subjects in every arm instead (V001-A, …; the same patients in each
    /// arm), as `ar3n study run --offline --cohort N` does, without running them.
    #[arg(long, value_name = "N")]
    cohort: Option<u32>,
}

#[derive(clap::Args)]
pub struct UnblindArgs {
    #[command(flatten)]
    study: StudyArgs,
    /// Who unblinds (recorded).
    #[arg(long)]
    by: String,
}

pub fn run(cmd: Command) -> anyhow::Result<()> {
    match cmd {
        Command::Init(a) => init(a),
        Command::Enroll(a) => enroll(a),
        Command::Run(a) => run::run(a),
        Command::Status(a) => status(a),
        Command::Unblind(a) => unblind(a),
        Command::Export(a) => export::run(a),
        Command::Measures(a) => measures::run(a),
        Command::Sensitivity(a) => sensitivity::run(a),
    }
}

pub use ar3n_rt::unix_ms;
pub use ar3n_study::admin::{find_study, open_existing};

fn init(a: InitArgs) -> anyhow::Result<()> {
    let created = admin::create_study(
        &a.db,
        &admin::NewStudyRequest {
            name: &a.name,
            protocol: &a.protocol,
            arms: &a.arms,
            seed: a.seed,
            block_size: a.block_size,
            created_unix_ms: unix_ms(),
        },
    )?;
    println!(
        "study `{}` created in {}: protocol {} ({} phases), arms {} (concealed), blocks of {}",
        a.name,
        a.db.display(),
        created.protocol.name,
        created.protocol.phases.len(),
        created.labels.join(", "),
        created.block_size
    );
    Ok(())
}

fn enroll(a: SubjectArgs) -> anyhow::Result<()> {
    let mut store = open_existing(&a.study.db)?;
    let study = find_study(&store, a.study.study.as_deref())?;
    if let Some(n) = a.cohort {
        let new = ar3n_study::offline::cohort::enroll(&mut store, &study, n, unix_ms())?;
        println!(
            "{new} virtual subjects enrolled in `{}` ({n} per arm, the same patients in every arm)",
            study.name
        );
        return Ok(());
    }
    let code = a.subject.expect("clap: a subject unless --cohort");
    let s = admin::enroll(&mut store, &study, &code, unix_ms())?;
    println!(
        "{} enrolled in `{}` as subject {}: arm {}",
        s.code,
        study.name,
        s.allocation_index + 1,
        s.arm
    );
    Ok(())
}

fn status(a: StudyArgs) -> anyhow::Result<()> {
    let store = open_existing(&a.db)?;
    let study = find_study(&store, a.study.as_deref())?;
    let p = admin::progress(&store, &study)?;
    println!(
        "study `{}` ({}): protocol {}, {} trials a subject, arms {}{}",
        study.name,
        a.db.display(),
        p.protocol.name,
        p.runs,
        store.arm_labels(study.key)?.join(", "),
        match &study.unblinded {
            Some((_, by)) => format!(", unblinded by {by}"),
            None => ", blinded".into(),
        }
    );
    if p.subjects.is_empty() {
        println!("    no subjects yet (`ar3n study enroll`)");
    }
    for s in &p.subjects {
        println!(
            "    {:<10} arm {}  {:>3}/{} trials, {} interrupted, {} recorded incompletely{}",
            s.subject.code,
            s.subject.arm,
            s.trials,
            p.runs,
            s.interrupted,
            s.incomplete,
            if s.next >= p.runs {
                "  — done".to_string()
            } else {
                format!("  — next: trial {}", s.next + 1)
            }
        );
    }
    Ok(())
}

fn unblind(a: UnblindArgs) -> anyhow::Result<()> {
    if a.by.trim().is_empty() {
        bail!("--by: say who unblinds (it is recorded)");
    }
    let mut store = open_existing(&a.study.db)?;
    let study = find_study(&store, a.study.study.as_deref())?;
    let arms = store.unblind(&study, a.by.trim(), unix_ms())?;
    println!(
        "study `{}` unblinded by {} (recorded):",
        study.name,
        a.by.trim()
    );
    for (label, assistance) in arms {
        println!("    arm {label}: {assistance}");
    }
    Ok(())
}
