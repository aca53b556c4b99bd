//! A study's administration in its database: open it (never creating one by a typo), find
//! the study, create one with its arms concealed, enrol a subject, and how far each subject
//! is. What `ar3n study init|enroll|status|unblind` and `ar3n analyze` call.

use crate::{Allocation, Protocol, ProtocolError};
use ar3n_store::{NewStudy, Store, StudyRow, SubjectRow};
use ar3n_types::Assistance;
use std::path::{Path, PathBuf};

/// Why a study could not be opened, found, created or enrolled in.
#[derive(Debug, thiserror::Error)]
pub enum AdminError {
    #[error(
        "no study database at {}; create one with `ar3n study init {} --name NAME`",
        .0.display(),
        .0.display()
    )]
    NoDatabase(PathBuf),
    #[error("{} holds no study; `ar3n study init` makes one", .0.display())]
    NoStudy(PathBuf),
    #[error("{} holds {} studies ({}); say which with --study", db.display(), names.len(), names.join(", "))]
    WhichStudy { db: PathBuf, names: Vec<String> },
    #[error(
        "cannot read the protocol file {file} (or use the built-in `paper`, `paper-short` or `course`): {source}"
    )]
    ProtocolFile {
        file: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    #[error("--arms: `{0}` is not an assistance")]
    NotAnArm(String),
    #[error("--arms: write `{given}` as `{label}`")]
    ArmSpelling { given: String, label: String },
    #[error("--arms: an assistance is given twice ({0})")]
    ArmTwice(String),
    #[error(transparent)]
    Allocation(#[from] crate::AllocationError),
    #[error(transparent)]
    Code(#[from] crate::BadSubjectCode),
    #[error("cannot read /dev/urandom for the allocation seed ({0}); give --seed")]
    Entropy(std::io::Error),
    #[error(transparent)]
    Open(#[from] ar3n_store::OpenError),
    #[error(transparent)]
    Store(#[from] ar3n_store::StoreError),
    #[error(transparent)]
    Study(#[from] ar3n_store::StudyError),
    #[error("the protocol's session: {0}")]
    Session(#[from] ar3n_session::SessionError),
}

/// Opens an existing study database (a typo must not create an empty one).
pub fn open_existing(db: &Path) -> Result<Store, AdminError> {
    if !db.exists() {
        return Err(AdminError::NoDatabase(db.to_owned()));
    }
    Ok(Store::open(db)?)
}

/// The study named, or the only one.
pub fn find_study(store: &Store, name: Option<&str>) -> Result<StudyRow, AdminError> {
    if let Some(n) = name {
        return Ok(store.study(n)?);
    }
    let mut all = store.studies()?;
    match all.len() {
        1 => Ok(all.remove(0)),
        0 => Err(AdminError::NoStudy(store.path().to_owned())),
        _ => Err(AdminError::WhichStudy {
            db: store.path().to_owned(),
            names: all.into_iter().map(|s| s.name).collect(),
        }),
    }
}

/// The protocol text and where it came from: a built-in's (`paper`, `paper-short`), or a
/// file's.
pub fn protocol_text(p: &str) -> Result<(String, String), AdminError> {
    if let Some(t) = crate::builtin(p) {
        return Ok((t.to_owned(), format!("(built-in `{p}`)")));
    }
    let text = std::fs::read_to_string(p).map_err(|source| AdminError::ProtocolFile {
        file: p.to_owned(),
        source,
    })?;
    Ok((text, p.to_owned()))
}

/// `--arms`: comma-separated assistances, each spelt as its label, none twice.
pub fn parse_arms(list: &str) -> Result<Vec<crate::Arm>, AdminError> {
    let mut arms: Vec<crate::Arm> = Vec::new();
    for given in list.split(',').map(str::trim) {
        let parsed: crate::Arm = given
            .parse()
            .map_err(|_| AdminError::NotAnArm(given.to_owned()))?;
        if parsed.label() != given {
            return Err(AdminError::ArmSpelling {
                given: given.to_owned(),
                label: parsed.label(),
            });
        }
        if arms.contains(&parsed) {
            return Err(AdminError::ArmTwice(list.to_owned()));
        }
        arms.push(parsed);
    }
    Ok(arms)
}

/// A study to create.
pub struct NewStudyRequest<'a> {
    pub name: &'a str,
    /// A built-in protocol's name or a protocol file.
    pub protocol: &'a str,
    /// `--arms` as given.
    pub arms: &'a str,
    /// The allocation seed; none: from /dev/urandom.
    pub seed: Option<u64>,
    /// Subjects per balanced block; none: [`Allocation::default_block_size`].
    pub block_size: Option<u32>,
    pub created_unix_ms: i64,
}

/// What [`create_study`] made.
pub struct CreatedStudy {
    pub protocol: Protocol,
    /// Where the protocol came from.
    pub origin: String,
    /// The concealed arm labels.
    pub labels: Vec<String>,
    /// Subjects per balanced block (as given, or the default for the arms).
    pub block_size: u32,
}

/// Creates the study in `db` (creating the database if need be): its protocol, its arms
/// concealed behind labels and its allocation.
pub fn create_study(db: &Path, r: &NewStudyRequest) -> Result<CreatedStudy, AdminError> {
    let (text, origin) = protocol_text(r.protocol)?;
    let protocol = Protocol::parse(&text, &origin, &ar3n_core::Config::default())?;
    let arms = parse_arms(r.arms)?;
    protocol.check_arms(&arms)?;
    if !protocol.uses_arm() {
        tracing::warn!(
            "protocol {origin} has no phase with `assistance = \"arm\"`: the arms change nothing"
        );
    }
    let seed = match r.seed {
        Some(s) => s,
        None => {
            let mut b = [0u8; 8];
            std::fs::File::open("/dev/urandom")
                .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut b))
                .map_err(AdminError::Entropy)?;
            u64::from_le_bytes(b)
        }
    };
    let block_size = r
        .block_size
        .unwrap_or_else(|| Allocation::default_block_size(arms.len()));
    let alloc = Allocation::new(seed, arms.len(), block_size).map_err(AdminError::Allocation)?;
    let mut store = Store::open(db)?;
    let key = store.create_study(&NewStudy {
        name: r.name.to_owned(),
        created_unix_ms: r.created_unix_ms,
        protocol_toml: text,
        allocation_seed: seed,
        block_size,
        arms: alloc.label_arms(&arms),
    })?;
    Ok(CreatedStudy {
        protocol,
        origin,
        labels: store.arm_labels(key)?,
        block_size,
    })
}

/// Enrols a subject by its pseudonymous code: the next allocation's arm and patient seed.
pub fn enroll(
    store: &mut Store,
    study: &StudyRow,
    code: &str,
    unix_ms: i64,
) -> Result<SubjectRow, AdminError> {
    crate::check_subject_code(code).map_err(AdminError::Code)?;
    let arms = store.arm_labels(study.key)?.len();
    let alloc = Allocation::new(study.allocation_seed, arms, study.block_size)
        .map_err(AdminError::Allocation)?;
    Ok(store.enroll(study, code, unix_ms, |i| {
        (alloc.arm(i), alloc.patient_seed(i))
    })?)
}

/// How far one subject is.
pub struct SubjectProgress {
    pub subject: SubjectRow,
    pub trials: usize,
    pub interrupted: usize,
    /// Trials whose recording is not accounted for tick by tick, or has gaps.
    pub incomplete: usize,
    /// The next trial's index (0-based); `>= runs`: done.
    pub next: usize,
}

/// A study's progress: the trials a subject runs, and each subject's.
pub struct StudyProgress {
    pub protocol: Protocol,
    pub runs: usize,
    pub subjects: Vec<SubjectProgress>,
}

pub fn progress(store: &Store, study: &StudyRow) -> Result<StudyProgress, AdminError> {
    let cfg = ar3n_core::Config::default();
    let protocol = Protocol::parse(&study.protocol_toml, &study.name, &cfg)?;
    let runs = ar3n_session::Session::parse(
        &protocol.session_toml(Assistance::None, 1),
        &study.name,
        None,
        &cfg,
    )?
    .runs
    .len();
    let mut subjects = Vec::new();
    for s in store.subjects(study)? {
        let trials = store.subject_trials(s.key)?;
        subjects.push(SubjectProgress {
            trials: trials.len(),
            interrupted: trials.iter().filter(|t| t.interrupted).count(),
            incomplete: trials
                .iter()
                .filter(|t| !t.completeness.accounted() || t.completeness.gap_ticks > 0)
                .count(),
            next: trials.last().map_or(0, |t| t.index as usize + 1),
            subject: s,
        });
    }
    Ok(StudyProgress {
        protocol,
        runs,
        subjects,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_db(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("ar3n-admin-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir.join("study.sqlite")
    }

    #[test]
    fn arms_are_spelt_as_their_labels_and_given_once() {
        assert_eq!(
            parse_arms("er, policy").unwrap(),
            [
                crate::Arm::Assist(Assistance::ErrorReduction),
                crate::Arm::Assist(Assistance::Policy)
            ]
        );
        assert!(matches!(parse_arms("er,bogus"), Err(AdminError::NotAnArm(a)) if a == "bogus"));
        assert!(matches!(parse_arms("er,er"), Err(AdminError::ArmTwice(_))));
    }

    #[test]
    fn a_typo_does_not_create_a_database_and_an_ambiguous_study_is_named() {
        let db = temp_db("typo");
        let Err(err) = open_existing(&db) else {
            panic!("opened a database that does not exist")
        };
        assert!(
            err.to_string().starts_with("no study database at "),
            "{err}"
        );
        assert!(!db.exists());
        for name in ["a", "b"] {
            create_study(
                &db,
                &NewStudyRequest {
                    name,
                    protocol: "paper-short",
                    arms: "er,policy",
                    seed: Some(3),
                    block_size: Some(2),
                    created_unix_ms: 1,
                },
            )
            .unwrap();
        }
        let store = open_existing(&db).unwrap();
        let err = find_study(&store, None).unwrap_err();
        assert!(
            err.to_string()
                .ends_with("holds 2 studies (a, b); say which with --study"),
            "{err}"
        );
        assert_eq!(find_study(&store, Some("b")).unwrap().name, "b");
        // Three arms and no block size: a block that fits them, not the old refused 4.
        let three = create_study(
            &db,
            &NewStudyRequest {
                name: "c",
                protocol: "paper-short",
                arms: "er,policy,none",
                seed: Some(3),
                block_size: None,
                created_unix_ms: 1,
            },
        )
        .unwrap();
        assert_eq!(three.block_size, 6);
        std::fs::remove_dir_all(db.parent().unwrap()).unwrap();
    }

    #[test]
    fn enrolment_allocates_in_blocks_and_progress_counts_nothing_run() {
        let db = temp_db("enrol");
        let created = create_study(
            &db,
            &NewStudyRequest {
                name: "s",
                protocol: "paper-short",
                arms: "er,policy",
                seed: Some(11),
                block_size: Some(2),
                created_unix_ms: 1,
            },
        )
        .unwrap();
        assert_eq!(created.labels.len(), 2);
        let mut store = open_existing(&db).unwrap();
        let study = find_study(&store, None).unwrap();
        let a = enroll(&mut store, &study, "P001", 2).unwrap();
        let b = enroll(&mut store, &study, "P002", 3).unwrap();
        // A block of two holds each arm once.
        assert_ne!(a.arm, b.arm);
        assert!(matches!(
            enroll(&mut store, &study, "", 4),
            Err(AdminError::Code(_))
        ));
        let p = progress(&store, &study).unwrap();
        assert!(p.runs > 0);
        assert_eq!(p.subjects.len(), 2);
        assert!(p.subjects.iter().all(|s| s.trials == 0 && s.next == 0));
        std::fs::remove_dir_all(db.parent().unwrap()).unwrap();
    }
}
