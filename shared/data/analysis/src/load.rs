//! Reading a study's subjects and their recorded trials from the database.

use crate::pairing::Point;
use ar3n_store::{Store, StoreError, StudyRow, SubjectRow};

/// One recorded trial: its protocol phase, shape, and samples within the ticks it ran.
#[derive(Debug, Clone)]
pub struct Tracing {
    pub index: u32,
    pub phase: String,
    pub shape: String,
    pub interrupted: bool,
    pub accounted: bool,
    pub gap_ticks: u64,
    pub points: Vec<Point>,
    /// The reference path as traced (the desired points), cm.
    pub reference: Vec<(f64, f64)>,
}

pub struct SubjectData {
    pub subject: SubjectRow,
    pub tracings: Vec<Tracing>,
}

pub fn subjects(store: &Store, study: &StudyRow) -> Result<Vec<SubjectData>, StoreError> {
    let mut out = Vec::new();
    for subject in store.subjects(study)? {
        let mut tracings = Vec::new();
        for t in store.subject_trials(subject.key)? {
            let samples = store.samples(t.trial)?;
            let t0 = samples.first().map_or(0, |(_, s)| s.t_ns);
            let points = samples
                .iter()
                .map(|(_, s)| Point {
                    t_s: s.t_ns.saturating_sub(t0) as f64 * 1e-9,
                    x: s.position[0],
                    y: s.position[1],
                    error_cm: s.error_cm,
                    progress_cm: s.progress_cm,
                    kappa: s.kappa,
                    force_n: (s.applied[0] * s.applied[0] + s.applied[1] * s.applied[1]).sqrt(),
                    force: s.applied,
                })
                .collect();
            let reference = samples
                .iter()
                .map(|(_, s)| (s.desired[0], s.desired[1]))
                .collect();
            tracings.push(Tracing {
                index: t.index,
                phase: t.name,
                shape: t.shape,
                interrupted: t.interrupted,
                accounted: t.completeness.accounted(),
                gap_ticks: t.completeness.gap_ticks,
                points,
                reference,
            });
        }
        out.push(SubjectData { subject, tracings });
    }
    Ok(out)
}
