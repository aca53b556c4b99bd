//! A subject's patient profile: its recorded trials read from the study database and
//! fitted by `ar3n-ident`, with the hash of the data it was fitted to. What `ar3n patient
//! fit` writes.

use ar3n_core::{Config, Shape};
use ar3n_ident::{Profile, TrialInput};
use ar3n_store::{Store, StudyRow, SubjectTrial};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    #[error("study `{study}` has no subject `{code}`")]
    NoSubject { study: String, code: String },
    #[error("subject {code} has no recorded trial{}", if .asked.is_empty() { String::new() } else { format!(" among {:?}", .asked) })]
    NoTrials { code: String, asked: Vec<u32> },
    #[error(
        "trial {trial} ({shape}) was kept at every {every}th tick: a fit needs every tick; record it with `--sample-every 1` or leave it out with --trials"
    )]
    Thinned {
        trial: u32,
        shape: String,
        every: u64,
    },
    #[error("trial {trial}: its shape `{shape}` is not a built-in one: {source}")]
    Shape {
        trial: u32,
        shape: String,
        source: ar3n_core::ShapeError,
    },
    #[error(transparent)]
    Store(#[from] ar3n_store::StoreError),
    #[error("subject {code}: {source}")]
    Fit {
        code: String,
        source: ar3n_ident::IdentError,
    },
}

/// A fitted profile and what it was fitted to.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SubjectProfile {
    pub subject: String,
    /// The trials fitted (1-based, as `ar3n study status` counts them).
    pub trials: Vec<u32>,
    /// SHA-256 of every fitted sample's tick, position and applied force, in order.
    pub data_sha256: String,
    pub profile: Profile,
}

/// Fits `code`'s patient to its recorded trials (`trials`, 1-based; empty: all), with the
/// dynamics, rates and tracker of `cfg` (the configuration the trials were recorded with).
pub fn fit_subject(
    store: &Store,
    study: &StudyRow,
    code: &str,
    trials: &[u32],
    cfg: &Config,
) -> Result<SubjectProfile, ProfileError> {
    let subject = store
        .subjects(study)?
        .into_iter()
        .find(|s| s.code == code)
        .ok_or_else(|| ProfileError::NoSubject {
            study: study.name.clone(),
            code: code.to_owned(),
        })?;
    let chosen: Vec<SubjectTrial> = store
        .subject_trials(subject.key)?
        .into_iter()
        .filter(|t| trials.is_empty() || trials.contains(&(t.index + 1)))
        .collect();
    if chosen.is_empty() {
        return Err(ProfileError::NoTrials {
            code: code.to_owned(),
            asked: trials.to_vec(),
        });
    }
    let mut loaded = Vec::new();
    for t in &chosen {
        if t.completeness.sample_every > 1 {
            return Err(ProfileError::Thinned {
                trial: t.index + 1,
                shape: t.shape.clone(),
                every: t.completeness.sample_every,
            });
        }
        let shape = Shape::builtin(&t.shape, cfg).map_err(|source| ProfileError::Shape {
            trial: t.index + 1,
            shape: t.shape.clone(),
            source,
        })?;
        loaded.push((shape, store.samples(t.trial)?));
    }
    let trials = chosen.iter().map(|t| t.index + 1).collect();
    fit_recorded(code, trials, &loaded, cfg)
}

/// Fits `code`'s patient to trials already in memory (`trials` their 1-based numbers; each
/// its shape and every tick's sample): what [`fit_subject`] does after reading them, and what
/// a cohort's worker does with the trials it has just simulated.
pub fn fit_recorded(
    code: &str,
    trials: Vec<u32>,
    loaded: &[(Shape, Vec<(u64, ar3n_types::Sample)>)],
    cfg: &Config,
) -> Result<SubjectProfile, ProfileError> {
    let mut hash = Sha256::new();
    for (_, samples) in loaded {
        for (tick, s) in samples {
            hash.update(tick.to_le_bytes());
            for v in s.position.iter().chain(&s.applied) {
                hash.update(v.to_le_bytes());
            }
        }
    }
    let inputs: Vec<TrialInput> = loaded
        .iter()
        .map(|(shape, samples)| TrialInput { shape, samples })
        .collect();
    let profile = ar3n_ident::identify(&inputs, cfg).map_err(|source| ProfileError::Fit {
        code: code.to_owned(),
        source,
    })?;
    Ok(SubjectProfile {
        subject: code.to_owned(),
        trials,
        data_sha256: format!("{:x}", hash.finalize()),
        profile,
    })
}

#[cfg(all(test, feature = "offline"))]
mod tests {
    use super::*;
    use crate::admin::{NewStudyRequest, create_study, enroll, find_study, open_existing};
    use crate::offline::record::{begin_offline_run, subject_model, write_trial};
    use crate::offline::simulate::{self, Controllers};

    #[test]
    fn a_virtual_subject_s_own_patient_is_recovered_from_its_study_database() {
        let dir = std::env::temp_dir().join(format!("ar3n-profile-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let db = dir.join("study.sqlite");
        create_study(
            &db,
            &NewStudyRequest {
                name: "p",
                protocol: "paper",
                arms: "er,const:0.5",
                seed: Some(2),
                block_size: Some(2),
                created_unix_ms: 1,
            },
        )
        .unwrap();
        let mut store = open_existing(&db).unwrap();
        let study = find_study(&store, None).unwrap();
        enroll(&mut store, &study, "S01", 2).unwrap();
        let cfg = Config::default();
        let p = crate::SubjectSession::prepare(&store, study.clone(), "S01", &cfg).unwrap();
        let run = begin_offline_run(&mut store, "# test\n", p.subject.key, 3).unwrap();
        let model = subject_model(&cfg, &p.subject);
        let mut controllers = Controllers::new(None).unwrap();
        simulate::subject(&p.session, 0, &model, &mut controllers, 1, |rec| {
            write_trial(&mut store, run, 7, &p.session.runs[rec.run], &rec, 1)
        })
        .unwrap();
        let fitted = fit_subject(&store, &study, "S01", &[], &cfg).unwrap();
        let (got, truth) = (&fitted.profile, &model.patient);
        eprintln!(
            "{} trials, {} draws: λ_T {:?} (true {}), λ_N {:?} (true {}), λ_W [{:?}, {:?}] (true [{}, {}])",
            fitted.trials.len(),
            got.draws,
            got.lambda_t,
            truth.lambda_t,
            got.lambda_n,
            truth.lambda_n,
            got.lambda_w_min,
            got.lambda_w_max,
            truth.lambda_w_min,
            truth.lambda_w_max
        );
        assert_eq!(fitted.trials.len(), p.session.runs.len());
        assert!((got.lambda_n.value - truth.lambda_n).abs() < 1e-3);
        assert!((got.lambda_t.value - truth.lambda_t).abs() < 0.1);
        assert!((got.lambda_w_min.value - truth.lambda_w_min).abs() < 0.15);
        assert!((got.lambda_w_max.value - truth.lambda_w_max).abs() < 0.15);
        assert_eq!(fitted.data_sha256.len(), 64);
        // The same data, the same profile and hash; a subset of trials, another hash.
        let again = fit_subject(&store, &study, "S01", &[], &cfg).unwrap();
        assert_eq!(again.data_sha256, fitted.data_sha256);
        assert_eq!(again.profile, fitted.profile);
        let some = fit_subject(&store, &study, "S01", &[1, 2, 3, 4, 5, 6], &cfg);
        if let Ok(s) = &some {
            assert_ne!(s.data_sha256, fitted.data_sha256);
        }
        let e = fit_subject(&store, &study, "S09", &[], &cfg).unwrap_err();
        assert_eq!(e.to_string(), "study `p` has no subject `S09`");
        let e = fit_subject(&store, &study, "S01", &[99], &cfg).unwrap_err();
        assert!(matches!(e, ProfileError::NoTrials { .. }), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
