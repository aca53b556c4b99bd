//! `ar3n study`: a study in a database — its protocol, arms and concealed allocation,
//! pseudonymous subjects, each subject's sessions run live through the daemons or offline
//! on virtual patients, its status, its unblinding and its export.
//!
//! Blinding: nothing here prints what an arm label means before `ar3n study unblind`
//! (recorded in the database with who did it); the runner reads it only to assist.

mod cohort;
mod export;
mod run;
mod sensitivity;

use anyhow::{Context, bail};
use ar3n_store::{NewStudy, Store, StudyRow};
use ar3n_study::{Allocation, Protocol};
use std::path::{Path, PathBuf};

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
    /// The arms' assistances, comma-separated (`er`, `policy`, `const:K`, `none`).
    #[arg(long, default_value = "er,policy")]
    arms: String,
    /// Seed of the allocation and of the virtual patients; default: drawn from the operating
    /// system (and never printed: it would tell the allocation).
    #[arg(long)]
    seed: Option<u64>,
    /// Subjects per balanced block (a multiple of the number of arms).
    #[arg(long, default_value_t = 4)]
    block_size: u32,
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
        Command::Sensitivity(a) => sensitivity::run(a),
    }
}

pub use ar3n_rt::unix_ms;

/// Opens an existing study database (a typo must not create an empty one).
pub fn open_existing(db: &Path) -> anyhow::Result<Store> {
    if !db.exists() {
        bail!(
            "no study database at {}; create one with `ar3n study init {} --name NAME`",
            db.display(),
            db.display()
        );
    }
    Ok(Store::open(db)?)
}

/// The study named, or the only one.
pub fn find_study(store: &Store, name: Option<&str>) -> anyhow::Result<StudyRow> {
    if let Some(n) = name {
        return Ok(store.study(n)?);
    }
    let all = store.studies()?;
    match all.len() {
        1 => Ok(all.into_iter().next().expect("one")),
        0 => bail!(
            "{} holds no study; `ar3n study init` makes one",
            store.path().display()
        ),
        _ => bail!(
            "{} holds {} studies ({}); say which with --study",
            store.path().display(),
            all.len(),
            all.iter()
                .map(|s| s.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// The protocol text: a built-in's, or a file's.
fn protocol_text(p: &str) -> anyhow::Result<(String, String)> {
    if let Some(t) = ar3n_study::builtin(p) {
        return Ok((t.to_owned(), format!("(built-in `{p}`)")));
    }
    let text = std::fs::read_to_string(p).with_context(|| {
        format!("cannot read the protocol file {p} (or use the built-in `paper` or `paper-short`)")
    })?;
    Ok((text, p.to_owned()))
}

fn init(a: InitArgs) -> anyhow::Result<()> {
    let (text, origin) = protocol_text(&a.protocol)?;
    let protocol = Protocol::parse(&text, &origin, &ar3n_core::Config::default())?;
    let arms: Vec<String> = a.arms.split(',').map(|s| s.trim().to_owned()).collect();
    for arm in &arms {
        let parsed: ar3n_types::Assistance = arm
            .parse()
            .with_context(|| format!("--arms: `{arm}` is not an assistance"))?;
        if parsed.label() != *arm {
            bail!("--arms: write `{arm}` as `{}`", parsed.label());
        }
    }
    if arms.iter().enumerate().any(|(i, x)| arms[..i].contains(x)) {
        bail!("--arms: an assistance is given twice ({})", a.arms);
    }
    if !protocol.uses_arm() {
        tracing::warn!(
            "protocol {origin} has no phase with `assistance = \"arm\"`: the arms change nothing"
        );
    }
    let seed = match a.seed {
        Some(s) => s,
        None => {
            let mut b = [0u8; 8];
            std::io::Read::read_exact(&mut std::fs::File::open("/dev/urandom")?, &mut b)
                .context("cannot read /dev/urandom for the allocation seed; give --seed")?;
            u64::from_le_bytes(b)
        }
    };
    let alloc = Allocation::new(seed, arms.len(), a.block_size).map_err(anyhow::Error::msg)?;
    let mut store = Store::open(&a.db)?;
    let key = store.create_study(&NewStudy {
        name: a.name.clone(),
        created_unix_ms: unix_ms(),
        protocol_toml: text,
        allocation_seed: seed,
        block_size: a.block_size,
        arms: alloc.label_arms(&arms),
    })?;
    let labels = store.arm_labels(key)?;
    println!(
        "study `{}` created in {}: protocol {} ({} phases), arms {} (concealed), blocks of {}",
        a.name,
        a.db.display(),
        protocol.name,
        protocol.phases.len(),
        labels.join(", "),
        a.block_size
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
    ar3n_study::check_subject_code(&code).map_err(anyhow::Error::msg)?;
    let arms = store.arm_labels(study.key)?.len();
    let alloc = Allocation::new(study.allocation_seed, arms, study.block_size)
        .map_err(anyhow::Error::msg)?;
    let s = store.enroll(&study, &code, unix_ms(), |i| {
        (alloc.arm(i), alloc.patient_seed(i))
    })?;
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
    let protocol = Protocol::parse(
        &study.protocol_toml,
        &study.name,
        &ar3n_core::Config::default(),
    )?;
    let runs = ar3n_session::Session::parse(
        &protocol.session_toml(ar3n_types::Assistance::None, 1),
        &study.name,
        None,
        &ar3n_core::Config::default(),
    )?
    .runs
    .len();
    println!(
        "study `{}` ({}): protocol {}, {} trials a subject, arms {}{}",
        study.name,
        a.db.display(),
        protocol.name,
        runs,
        store.arm_labels(study.key)?.join(", "),
        match &study.unblinded {
            Some((_, by)) => format!(", unblinded by {by}"),
            None => ", blinded".into(),
        }
    );
    let subjects = store.subjects(&study)?;
    if subjects.is_empty() {
        println!("    no subjects yet (`ar3n study enroll`)");
    }
    for s in subjects {
        let trials = store.subject_trials(s.key)?;
        let interrupted = trials.iter().filter(|t| t.interrupted).count();
        let incomplete = trials
            .iter()
            .filter(|t| !t.completeness.accounted() || t.completeness.gap_ticks > 0)
            .count();
        let next = trials.last().map_or(0, |t| t.index as usize + 1);
        println!(
            "    {:<10} arm {}  {:>3}/{} trials, {} interrupted, {} recorded incompletely{}",
            s.code,
            s.arm,
            trials.len(),
            runs,
            interrupted,
            incomplete,
            if next >= runs {
                "  — done".to_string()
            } else {
                format!("  — next: trial {}", next + 1)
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
