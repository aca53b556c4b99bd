//! BIDS-motion (the BIDS specification's motion modality, 1.9 on): a study's recordings in
//! the layout biomechanics and neuroscience groups archive and validate.
//!
//! ```text
//! DIR/dataset_description.json   Name, BIDSVersion, DatasetType, GeneratedBy
//! DIR/participants.tsv (.json)   participant_id, group (the arm's label, never its meaning)
//! DIR/README
//! DIR/sub-<code>/motion/sub-<code>_task-tracing_tracksys-haptic_acq-<shape>_run-<trial>_motion.tsv
//!                                 (no header; a column per channel; missing ticks as n/a rows)
//!                        …_channels.tsv   name, component, type, tracked_point, units, …
//!                        …_motion.json    TaskName, SamplingFrequency, channel counts, …
//! ```
//!
//! A patient's course (`export_course`) is one participant with a BIDS session per session
//! held: `DIR/sub-<patient>/ses-<NN>/motion/sub-<patient>_ses-<NN>_…`, and
//! `sub-<patient>_sessions.tsv` with the day each was held.
//!
//! Labels are the codes with everything but letters and digits removed (BIDS allows only
//! those); two codes that would become one label are refused. The whole dataset is written
//! into `DIR.partial` and renamed to `DIR` when complete: a failed export leaves no half
//! dataset. Until the study is unblinded, a blinded trial's κ channel is left out (as the
//! CSV export leaves it out) and its description says only "the subject's arm".

use ar3n_store::{Store, StoreError, StudyRow};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The specification version the files follow (motion entered BIDS in 1.9.0).
pub const BIDS_VERSION: &str = "1.10.0";

/// What an export wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct BidsSummary {
    pub dir: PathBuf,
    pub participants: usize,
    /// A course's sessions (BIDS `ses-NN` directories); 0 for a study (no sessions level).
    pub sessions: usize,
    pub recordings: usize,
    pub samples: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum BidsError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("{0} exists already: give --out a new directory (a BIDS export is written whole)")]
    Exists(PathBuf),
    #[error(
        "subject codes `{0}` and `{1}` both become the BIDS label `{2}` (only letters and digits are kept); rename one"
    )]
    LabelCollision(String, String, String),
    #[error("subject code `{0}` has no letter or digit to make a BIDS label of")]
    NoLabel(String),
    #[error("reading the patient's course: {0}")]
    Course(Box<ar3n_store::CourseError>),
    #[error("cannot write {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

fn label(s: &str) -> String {
    s.chars().filter(char::is_ascii_alphanumeric).collect()
}

struct Writer {
    root: PathBuf,
}

impl Writer {
    fn put(&self, rel: &str, text: &str) -> Result<(), BidsError> {
        let path = self.root.join(rel);
        let io = |source| BidsError::Io {
            path: path.clone(),
            source,
        };
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(io)?;
        }
        std::fs::write(&path, text).map_err(io)
    }
}

/// One channel of the motion file.
struct Channel {
    name: &'static str,
    component: &'static str,
    kind: &'static str,
    tracked_point: &'static str,
    units: &'static str,
    description: &'static str,
}

const fn ch(
    name: &'static str,
    component: &'static str,
    kind: &'static str,
    tracked_point: &'static str,
    units: &'static str,
    description: &'static str,
) -> Channel {
    Channel {
        name,
        component,
        kind,
        tracked_point,
        units,
        description,
    }
}

const CHANNELS: [Channel; 11] = [
    ch(
        "latency",
        "n/a",
        "LATENCY",
        "n/a",
        "s",
        "time from the trial's first sample",
    ),
    ch(
        "pen_x",
        "x",
        "POS",
        "pen",
        "cm",
        "the stylus tip, in the shape's plane",
    ),
    ch(
        "pen_y",
        "y",
        "POS",
        "pen",
        "cm",
        "the stylus tip, in the shape's plane",
    ),
    ch(
        "target_x",
        "x",
        "POS",
        "target",
        "cm",
        "the nearest point of the path ahead",
    ),
    ch(
        "target_y",
        "y",
        "POS",
        "target",
        "cm",
        "the nearest point of the path ahead",
    ),
    ch(
        "error",
        "n/a",
        "MISC",
        "pen",
        "cm",
        "distance of the pen from the path",
    ),
    ch(
        "progress",
        "n/a",
        "MISC",
        "pen",
        "cm",
        "arc length of the path covered",
    ),
    ch(
        "force_x",
        "x",
        "MISC",
        "pen",
        "N",
        "force the device applied (after its limits)",
    ),
    ch(
        "force_y",
        "y",
        "MISC",
        "pen",
        "N",
        "force the device applied (after its limits)",
    ),
    ch(
        "kappa",
        "n/a",
        "MISC",
        "n/a",
        "n/a",
        "the assistance gain in [0, 1]",
    ),
    ch(
        "flags",
        "n/a",
        "MISC",
        "n/a",
        "n/a",
        "the servo's flags for the tick (bit field)",
    ),
];

/// Writes `study`'s recordings as a BIDS-motion dataset in `dir` (which must not exist).
pub fn export_study(
    store: &Store,
    study: &StudyRow,
    dir: &Path,
    software_version: &str,
) -> Result<BidsSummary, BidsError> {
    export_with(store, study, None, dir, software_version)
}

/// A patient's course: one participant (`sub-<patient>`), each session held a BIDS session
/// (`ses-01` for the course's first slot, …) with `sub-<patient>_sessions.tsv` giving the
/// day each was held.
pub fn export_course(
    store: &Store,
    patient: &ar3n_store::PatientRow,
    dir: &Path,
    software_version: &str,
) -> Result<BidsSummary, BidsError> {
    export_with(
        store,
        &patient.course.study,
        Some(patient),
        dir,
        software_version,
    )
}

fn export_with(
    store: &Store,
    study: &StudyRow,
    course: Option<&ar3n_store::PatientRow>,
    dir: &Path,
    software_version: &str,
) -> Result<BidsSummary, BidsError> {
    if dir.exists() {
        return Err(BidsError::Exists(dir.to_owned()));
    }
    let partial = dir.with_extension("partial");
    let _ = std::fs::remove_dir_all(&partial);
    let w = Writer {
        root: partial.clone(),
    };
    let written = write_all(store, study, course, &w, software_version);
    match written {
        Ok(mut s) => {
            std::fs::rename(&partial, dir).map_err(|source| BidsError::Io {
                path: dir.to_owned(),
                source,
            })?;
            s.dir = dir.to_owned();
            Ok(s)
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&partial);
            Err(e)
        }
    }
}

fn write_all(
    store: &Store,
    study: &StudyRow,
    course: Option<&ar3n_store::PatientRow>,
    w: &Writer,
    software_version: &str,
) -> Result<BidsSummary, BidsError> {
    let masked = study.unblinded.is_none();
    let subjects = store.subjects(study)?;
    // A course's sessions: subject → its session label and the day it was held.
    let sessions: Vec<(ar3n_store::SubjectKey, String, String)> = match course {
        Some(p) => store
            .course_sessions(p)
            .map_err(|e| BidsError::Course(Box::new(e)))?
            .into_iter()
            .map(|s| (s.subject, format!("{:02}", s.slot + 1), s.held_date))
            .collect(),
        None => Vec::new(),
    };
    let session_of = |k: ar3n_store::SubjectKey| {
        sessions
            .iter()
            .find(|(s, _, _)| *s == k)
            .map(|(_, l, _)| l.clone())
    };
    let mut labels: Vec<(String, String)> = Vec::new();
    for s in &subjects {
        if let Some(p) = course {
            // Every session is the one participant's.
            labels.push((s.code.clone(), label(&p.code)));
            continue;
        }
        let l = label(&s.code);
        if l.is_empty() {
            return Err(BidsError::NoLabel(s.code.clone()));
        }
        if let Some((other, _)) = labels.iter().find(|(_, x)| *x == l) {
            return Err(BidsError::LabelCollision(other.clone(), s.code.clone(), l));
        }
        labels.push((s.code.clone(), l));
    }
    let description = serde_json::json!({
        "Name": format!("AR3n study `{}`", study.name),
        "BIDSVersion": BIDS_VERSION,
        "DatasetType": "raw",
        "GeneratedBy": [{
            "Name": "ar3n",
            "Version": software_version,
            "Description": "ar3n study export --format bids",
        }],
    });
    w.put(
        "dataset_description.json",
        &serde_json::to_string_pretty(&description).expect("JSON"),
    )?;
    let mut participants = String::from("participant_id\tgroup\n");
    match course {
        Some(p) => {
            let l = label(&p.code);
            if l.is_empty() {
                return Err(BidsError::NoLabel(p.code.clone()));
            }
            let _ = writeln!(participants, "sub-{l}\tcourse ({})", p.course.assistance);
            let mut tsv = String::from("session_id\tacq_time\n");
            for (_, ses, held) in &sessions {
                let _ = writeln!(tsv, "ses-{ses}\t{held}T00:00:00");
            }
            w.put(&format!("sub-{l}/sub-{l}_sessions.tsv"), &tsv)?;
        }
        None => {
            for (s, (_, l)) in subjects.iter().zip(&labels) {
                let _ = writeln!(participants, "sub-{l}\t{}", s.arm);
            }
        }
    }
    w.put("participants.tsv", &participants)?;
    w.put(
        "participants.json",
        &serde_json::to_string_pretty(&serde_json::json!({
            "group": {
                "Description": "the study arm's label (what it means is in the study database, revealed by `ar3n study unblind`)"
            }
        }))
        .expect("JSON"),
    )?;
    w.put(
        "README",
        &format!(
            "AR3n-rt study `{}`: subjects tracing handwriting shapes with a stylus on a haptic \
             device that may assist them. One recording per trial (run = the protocol's trial \
             number, acq = the shape). Positions in cm in the shape's plane; forces in N. \
             {}\n",
            study.name,
            if masked {
                "The study is still blinded: a blinded trial's assistance gain (kappa) is left out."
            } else {
                "The study has been unblinded."
            }
        ),
    )?;
    let mut recordings = 0;
    let mut total = 0;
    for (s, (_, l)) in subjects.iter().zip(&labels) {
        for t in store.subject_trials(s.key)? {
            let samples = store.samples(t.trial)?;
            if samples.is_empty() {
                continue;
            }
            let hide_kappa = masked && t.blinded;
            let channels: Vec<&Channel> = CHANNELS
                .iter()
                .filter(|c| !(hide_kappa && c.name == "kappa"))
                .collect();
            let every = t.completeness.sample_every.max(1);
            let fs = 1000.0 / every as f64;
            let (dir_ses, name_ses) = match session_of(s.key) {
                Some(ses) => (format!("/ses-{ses}"), format!("_ses-{ses}")),
                None => (String::new(), String::new()),
            };
            let base = format!(
                "sub-{l}{dir_ses}/motion/sub-{l}{name_ses}_task-tracing_tracksys-haptic_acq-{}_run-{:02}",
                label(&t.shape),
                t.index + 1
            );
            let mut tsv = String::with_capacity(samples.len() * 96);
            let t0 = samples[0].0;
            let mut expect = t0;
            for (tick, x) in &samples {
                // Missing ticks (a gap) as rows of n/a, so that row i is i / fs after the first.
                while expect < *tick {
                    let _ = writeln!(tsv, "{}", vec!["n/a"; channels.len()].join("\t"));
                    expect += every;
                }
                expect = tick + every;
                let values = [
                    (tick - t0) as f64 / 1000.0,
                    x.position[0],
                    x.position[1],
                    x.desired[0],
                    x.desired[1],
                    x.error_cm,
                    x.progress_cm,
                    x.applied[0],
                    x.applied[1],
                    x.kappa,
                    f64::from(x.flags),
                ];
                let row: Vec<String> = CHANNELS
                    .iter()
                    .zip(values)
                    .filter(|(c, _)| !(hide_kappa && c.name == "kappa"))
                    .map(|(_, v)| format!("{v}"))
                    .collect();
                let _ = writeln!(tsv, "{}", row.join("\t"));
            }
            w.put(&format!("{base}_motion.tsv"), &tsv)?;
            let mut ctsv = String::from(
                "name\tcomponent\ttype\ttracked_point\tunits\tsampling_frequency\tdescription\n",
            );
            for c in &channels {
                let _ = writeln!(
                    ctsv,
                    "{}\t{}\t{}\t{}\t{}\t{fs}\t{}",
                    c.name, c.component, c.kind, c.tracked_point, c.units, c.description
                );
            }
            w.put(&format!("{base}_channels.tsv"), &ctsv)?;
            let count = |k: &str| channels.iter().filter(|c| c.kind == k).count();
            let duration = (samples[samples.len() - 1].0 - t0 + every) as f64 / 1000.0;
            let json = serde_json::json!({
                "TaskName": "tracing",
                "TaskDescription": format!(
                    "trace the {} shape with the stylus (protocol phase {}{})",
                    t.shape,
                    t.name,
                    if hide_kappa { ", under the subject's arm" } else { "" }
                ),
                "SamplingFrequency": fs,
                "SamplingFrequencyEffective": fs,
                "RecordingDuration": duration,
                "TrackingSystemName": "haptic device",
                "MotionChannelCount": channels.len(),
                "POSChannelCount": count("POS"),
                // The spec's schema now spells it MiscChannelCount (MISC… deprecated); the
                // validator that runs here (bids-validator 1.15, .ci/bids-validate) refuses
                // that spelling and accepts this one, which the current one still reads.
                "MISCChannelCount": count("MISC"),
                "LATENCYChannelCount": count("LATENCY"),
                "TrackedPointsCount": 2,
                "MissingValues": "n/a",
                "SoftwareVersions": software_version,
            });
            w.put(
                &format!("{base}_motion.json"),
                &serde_json::to_string_pretty(&json).expect("JSON"),
            )?;
            recordings += 1;
            total += samples.len() as u64;
        }
    }
    Ok(BidsSummary {
        dir: w.root.clone(),
        participants: if course.is_some() { 1 } else { subjects.len() },
        sessions: sessions.len(),
        recordings,
        samples: total,
    })
}
