//! A patient's progress over a course: every session's movement-quality measures
//! (`ar3n-measures`) against the day it was held, each with a straight-line trend (its
//! slope per week, the slope's 95 % interval and the test of a zero slope), and the
//! assistance received against the patient's error, so that "the assistance fades as the
//! patient improves" can be seen or refuted.
//!
//! Which trials: the patient's own movement (error, smoothness, speed) is measured on the
//! plan's unassisted trials (the assessments: T1 and T3 in the paper's plan), where the
//! device does not move the pen for them; a plan without any uses every trial, and says so.
//! The assistance received (force impulse, time with assistance on, mean κ) is measured on
//! the assisted trials. A session's value is the mean over its measured trials; a session
//! begun and not finished counts with the trials it has, and is marked.

use ar3n_measures::{MeasureParams, Measures, measure_trial};
use ar3n_stats::{StatsError, Trend, linear_trend};
use ar3n_store::{Store, StoreError};
use ar3n_study::course::{CourseAdminError, CourseView, SlotStatus};
use ar3n_types::Assistance;
use serde::Serialize;

/// A measure followed over the course.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Measure {
    pub key: &'static str,
    pub name: &'static str,
    pub unit: &'static str,
    /// Which way is better (−1: lower is better, +1: higher, 0: neither).
    pub better: i8,
    /// Read from the assisted trials (the assistance received), or the unassisted.
    pub assisted: bool,
}

pub const MEASURES: [Measure; 11] = [
    m("error_cm", "tracing error", "cm", -1, false),
    m("sparc", "SPARC", "", 1, false),
    m("ldlj", "log dimensionless jerk", "", 1, false),
    m("path_length_ratio", "path-length ratio", "", -1, false),
    m("movement_time_s", "movement time", "s", 0, false),
    m("mean_speed_cm_s", "mean speed", "cm/s", 0, false),
    m("peak_speed_cm_s", "peak speed", "cm/s", 0, false),
    m("speed_peaks", "speed peaks", "", -1, false),
    m(
        "force_impulse_ns",
        "assistance: force impulse",
        "N·s",
        0,
        true,
    ),
    m(
        "assisted_fraction",
        "assistance: time on",
        "fraction",
        0,
        true,
    ),
    m("mean_kappa", "assistance: mean κ", "", 0, true),
];

const fn m(
    key: &'static str,
    name: &'static str,
    unit: &'static str,
    better: i8,
    assisted: bool,
) -> Measure {
    Measure {
        key,
        name,
        unit,
        better,
        assisted,
    }
}

fn value(m: &Measure, x: &Measures) -> Option<f64> {
    let v = match m.key {
        "error_cm" => Some(x.error_cm),
        "sparc" => x.sparc,
        "ldlj" => x.ldlj,
        "path_length_ratio" => x.path_length_ratio,
        "movement_time_s" => Some(x.movement_time_s),
        "mean_speed_cm_s" => Some(x.mean_speed_cm_s),
        "peak_speed_cm_s" => Some(x.peak_speed_cm_s),
        "speed_peaks" => Some(x.speed_peaks as f64),
        "force_impulse_ns" => Some(x.force_impulse_ns),
        "assisted_fraction" => {
            (x.movement_time_s > 0.0).then(|| (x.assisted_s / x.movement_time_s).min(1.0))
        }
        "mean_kappa" => x.mean_kappa,
        _ => None,
    };
    v.filter(|v| v.is_finite())
}

/// One session held (or begun).
#[derive(Debug, Clone, Serialize)]
pub struct SessionPoint {
    /// 1-based.
    pub session: u32,
    pub scheduled: String,
    pub held: String,
    /// Days from the course's start to the day held.
    pub day: f64,
    pub status: SlotStatus,
    pub trials_measured: usize,
    pub trials_unmeasured: usize,
    /// Each of [`MEASURES`], the session's mean (none where no trial had it).
    pub values: Vec<Option<f64>>,
}

/// A result as `{"Ok": …}`, or `{"Err": "its words"}` (as it was serialised before the error
/// was typed).
fn ok_or_words<T: Serialize, S: serde::Serializer>(
    r: &Result<T, StatsError>,
    s: S,
) -> Result<S::Ok, S::Error> {
    match r {
        Ok(t) => s.serialize_newtype_variant("Result", 0, "Ok", t),
        Err(e) => s.serialize_newtype_variant("Result", 1, "Err", &e.to_string()),
    }
}

/// A measure's trend over the sessions, per week.
#[derive(Debug, Clone, Serialize)]
pub struct MeasureTrend {
    pub measure: Measure,
    /// Or why there is none (too few sessions, no spread), shown as its words.
    #[serde(serialize_with = "ok_or_words")]
    pub trend: Result<WeeklyTrend, StatsError>,
}

/// A trend with its slope per week (the fit is over days).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct WeeklyTrend {
    pub per_week: f64,
    pub ci95_per_week: (f64, f64),
    pub p: f64,
    pub n: usize,
    pub fit: Trend,
}

impl WeeklyTrend {
    fn of(t: Trend) -> WeeklyTrend {
        WeeklyTrend {
            per_week: 7.0 * t.slope,
            ci95_per_week: (7.0 * t.ci95.0, 7.0 * t.ci95.1),
            p: t.p,
            n: t.n,
            fit: t,
        }
    }

    /// "falling", "rising" or "no resolved trend" (by the slope's 95 % interval).
    pub fn direction(&self) -> &'static str {
        if self.fit.falls() {
            "falling"
        } else if self.fit.rises() {
            "rising"
        } else {
            "no resolved trend"
        }
    }
}

/// A patient's progress.
#[derive(Debug, Clone, Serialize)]
pub struct Progress {
    pub patient: String,
    pub plan: String,
    pub assistance: String,
    pub start_date: String,
    pub weekdays: String,
    pub weeks: u32,
    pub slots: usize,
    pub counts: Vec<(SlotStatus, usize)>,
    pub sessions: Vec<SessionPoint>,
    /// Sessions whose day passed without them: (session, scheduled day).
    pub missed: Vec<(u32, String)>,
    pub trends: Vec<MeasureTrend>,
    /// The assistance received (force impulse per assisted trial) over the unassisted error,
    /// session by session: a positive slope is assistance that follows the need.
    #[serde(serialize_with = "ok_or_words")]
    pub assistance_vs_error: Result<Trend, StatsError>,
    /// The plan has no unassisted trials: the patient's own measures are over every trial.
    pub own_from_all_trials: bool,
    /// The plan has no assisted trials (nothing to fade).
    pub no_assisted_trials: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum ProgressError {
    #[error(transparent)]
    Course(Box<CourseAdminError>),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("the course's plan: {0}")]
    Plan(String),
}

impl From<CourseAdminError> for ProgressError {
    fn from(e: CourseAdminError) -> Self {
        ProgressError::Course(Box::new(e))
    }
}

/// Index of a measure in [`MEASURES`].
pub fn measure_index(key: &str) -> Option<usize> {
    MEASURES.iter().position(|m| m.key == key)
}

/// The progress of `view`'s patient from the sessions recorded.
pub fn of_patient(
    store: &Store,
    view: &CourseView,
    cfg: &ar3n_core::Config,
    p: &MeasureParams,
) -> Result<Progress, ProgressError> {
    let course = &view.patient.course;
    let protocol = ar3n_study::Protocol::parse(&course.study.protocol_toml, &course.plan, cfg)
        .map_err(|e| ProgressError::Plan(e.to_string()))?;
    let assistance: Assistance = course.assistance.assistance();
    let session = ar3n_session::Session::parse(
        &protocol.session_toml(assistance, 0),
        &course.plan,
        None,
        cfg,
    )
    .map_err(|e| ProgressError::Plan(e.to_string()))?;
    let assisted_run = |i: u32| {
        session
            .runs
            .get(i as usize)
            .is_some_and(|r| r.assistance != Assistance::None)
    };
    let any_unassisted = (0..session.runs.len() as u32).any(|i| !assisted_run(i));
    let any_assisted = (0..session.runs.len() as u32).any(assisted_run);
    let start = view.schedule.start;
    let mut sessions = Vec::new();
    for slot in &view.slots {
        let Some(row) = &slot.session else { continue };
        let held = ar3n_study::course::parse_date(&row.held_date)
            .map_err(|e| ProgressError::Plan(e.to_string()))?;
        let mut own: Vec<Vec<f64>> = vec![Vec::new(); MEASURES.len()];
        let (mut measured, mut unmeasured) = (0, 0);
        for t in store.subject_trials(row.subject)? {
            let samples = store.samples(t.trial)?;
            let Ok(tm) = measure_trial(&samples, 1000.0, false, p) else {
                unmeasured += 1;
                continue;
            };
            measured += 1;
            let assisted = assisted_run(t.index);
            for (k, m) in MEASURES.iter().enumerate() {
                let counts = if m.assisted {
                    assisted
                } else {
                    !assisted || !any_unassisted
                };
                if counts && let Some(v) = value(m, &tm.trial) {
                    own[k].push(v);
                }
            }
        }
        sessions.push(SessionPoint {
            session: slot.index + 1,
            scheduled: slot.date.to_string(),
            held: row.held_date.clone(),
            day: (held - start).num_days() as f64,
            status: slot.status,
            trials_measured: measured,
            trials_unmeasured: unmeasured,
            values: own
                .iter()
                .map(|v| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64))
                .collect(),
        });
    }
    let series = |k: usize| -> (Vec<f64>, Vec<f64>) {
        sessions
            .iter()
            .filter_map(|s| s.values[k].map(|v| (s.day, v)))
            .unzip()
    };
    let trends = MEASURES
        .iter()
        .enumerate()
        .map(|(k, m)| {
            let (x, y) = series(k);
            MeasureTrend {
                measure: *m,
                trend: linear_trend(&x, &y).map(WeeklyTrend::of),
            }
        })
        .collect();
    let (e, f) = (
        measure_index("error_cm").expect("a measure"),
        measure_index("force_impulse_ns").expect("a measure"),
    );
    let (err, imp): (Vec<f64>, Vec<f64>) = sessions
        .iter()
        .filter_map(|s| s.values[e].zip(s.values[f]))
        .unzip();
    Ok(Progress {
        patient: view.patient.code.clone(),
        plan: course.plan.clone(),
        assistance: course.assistance.label(),
        start_date: course.start_date.clone(),
        weekdays: course.weekdays.clone(),
        weeks: course.weeks,
        slots: view.slots.len(),
        counts: view.counts().to_vec(),
        sessions,
        missed: view
            .slots
            .iter()
            .filter(|s| s.status == SlotStatus::Missed)
            .map(|s| (s.index + 1, s.date.to_string()))
            .collect(),
        trends,
        assistance_vs_error: linear_trend(&err, &imp),
        own_from_all_trials: !any_unassisted,
        no_assisted_trials: !any_assisted,
    })
}

impl Progress {
    pub fn trend(&self, key: &str) -> Option<&MeasureTrend> {
        self.trends.iter().find(|t| t.measure.key == key)
    }
}
