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
//!
//! Learning against burden (issue 35): the practice's share of time above the clinical
//! error ceiling (`assist.ceiling_cm`) is a measure of the assisted trials, and the course's
//! [`Fading`] compares how fast the assistance and the error fall (Emken et al. 2007: the
//! assistance must fade faster than the patient improves, or it takes over the learning).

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

pub const MEASURES: [Measure; 12] = [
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
    m(
        "above_ceiling",
        "practice above the ceiling",
        "fraction",
        -1,
        true,
    ),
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

/// Measure `m` of a trial: `x` its movement measures, `above` its share of samples with
/// the error above the ceiling.
fn value(m: &Measure, x: &Measures, above: Option<f64>) -> Option<f64> {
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
        "above_ceiling" => above,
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
    /// A `personalised` course's decision for this session (issue 36): none for a course
    /// of one fixed assistance.
    pub policy: Option<SessionPolicy>,
}

/// The policy a session of a `personalised` course ran, why, and the gate's figures (a
/// course is unblinded: all of it is shown).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SessionPolicy {
    pub personalised: bool,
    /// What ran: `generalist`, `personalised` (the fine-tune) or `learning-aware` (the
    /// refit's learning gate chose `ar3n-teach`).
    pub chosen: String,
    /// The learning gate's skill kept, learning-aware − the policy otherwise run, per
    /// learning model (its name, mean, 95 % interval); empty when it was not asked.
    pub learning: Vec<(String, f64, f64, f64)>,
    /// Why the generalist stayed, or the personalised decision's caveat.
    pub reason: Option<String>,
    /// How many unassisted trials of the earlier sessions were fitted.
    pub fitted_trials: usize,
    /// The gate's paired comparisons on the fitted patient, reward per decision (mean, 95 %
    /// interval): the fine-tuned candidate over the generalist and over ER, and the
    /// generalist over ER; none when the gate did not run.
    pub over_generalist: Option<(f64, f64, f64)>,
    pub over_er_fitted: Option<(f64, f64, f64)>,
    pub generalist_over_er_fitted: Option<(f64, f64, f64)>,
    /// The first 12 hex digits of the file run.
    pub policy_sha256: String,
}

impl SessionPolicy {
    fn of(p: ar3n_store::Personalisation) -> SessionPolicy {
        let card: serde_json::Value = serde_json::from_str(&p.card_json).unwrap_or_default();
        let cmp = |k: &str| {
            let c = &card["gate"][k];
            Some((
                c["mean_difference"].as_f64()?,
                c["ci"]["low"].as_f64()?,
                c["ci"]["high"].as_f64()?,
            ))
        };
        let learning = card["learning_gate"]["models"]
            .as_array()
            .map(|models| {
                models
                    .iter()
                    .filter_map(|m| {
                        let l = &m["learned"];
                        Some((
                            m["response"].as_str()?.to_owned(),
                            l["mean_difference"].as_f64()?,
                            l["ci"]["low"].as_f64()?,
                            l["ci"]["high"].as_f64()?,
                        ))
                    })
                    .collect()
            })
            .unwrap_or_default();
        let chosen = match (card["chosen"].as_str(), p.personalised) {
            (Some(c), _) => c.to_owned(),
            (None, true) => "personalised".to_owned(),
            (None, false) => "generalist".to_owned(),
        };
        SessionPolicy {
            personalised: p.personalised,
            chosen,
            learning,
            reason: p.reason,
            fitted_trials: p.fitted_trials.len(),
            over_generalist: cmp("fitted"),
            over_er_fitted: cmp("fitted_against_er"),
            generalist_over_er_fitted: cmp("generalist_fitted_against_er"),
            policy_sha256: p.policy_sha256.chars().take(12).collect(),
        }
    }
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
    /// The clinical error ceiling the practice's burden is read against, cm.
    pub ceiling_cm: f64,
    /// How fast the assistance fades against how fast the error falls, once three sessions
    /// have both.
    pub fading: Option<Fading>,
}

/// The course's rates of change, each the log-linear least-squares slope of the sessions'
/// means over the day held, as a percentage per week (−10: a tenth less each week).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Fading {
    /// The unassisted tracing error's, with its 95 % interval.
    pub error_pct_per_week: f64,
    pub error_ci95_pct_per_week: (f64, f64),
    /// The assistance received's (force impulse per assisted trial), with its interval.
    pub assistance_pct_per_week: f64,
    pub assistance_ci95_pct_per_week: (f64, f64),
    /// The practice's mean share of time above the ceiling over the sessions, %.
    pub burden_pct: f64,
    /// Emken et al. 2007's condition, on the point estimates: the assistance falls, and
    /// faster than the error.
    pub assistance_fades_faster: bool,
    pub sessions: usize,
}

impl Fading {
    fn of(sessions: &[SessionPoint]) -> Option<Fading> {
        let (e, f, b) = (
            measure_index("error_cm")?,
            measure_index("force_impulse_ns")?,
            measure_index("above_ceiling")?,
        );
        let rows: Vec<(f64, f64, f64)> = sessions
            .iter()
            .filter_map(|s| {
                let (err, imp) = s.values[e].zip(s.values[f])?;
                (err > 0.0 && imp > 0.0).then_some((s.day / 7.0, err.ln(), imp.ln()))
            })
            .collect();
        if rows.len() < 3 {
            return None;
        }
        let weeks: Vec<f64> = rows.iter().map(|r| r.0).collect();
        let pct = |slope: f64| 100.0 * (slope.exp() - 1.0);
        let rate = |y: Vec<f64>| {
            linear_trend(&weeks, &y)
                .ok()
                .map(|t| (pct(t.slope), (pct(t.ci95.0), pct(t.ci95.1))))
        };
        let (error_pct_per_week, error_ci95_pct_per_week) =
            rate(rows.iter().map(|r| r.1).collect())?;
        let (assistance_pct_per_week, assistance_ci95_pct_per_week) =
            rate(rows.iter().map(|r| r.2).collect())?;
        let burden: Vec<f64> = sessions.iter().filter_map(|s| s.values[b]).collect();
        Some(Fading {
            error_pct_per_week,
            error_ci95_pct_per_week,
            assistance_pct_per_week,
            assistance_ci95_pct_per_week,
            burden_pct: 100.0 * burden.iter().sum::<f64>() / burden.len().max(1) as f64,
            assistance_fades_faster: assistance_pct_per_week < 0.0
                && assistance_pct_per_week < error_pct_per_week,
            sessions: rows.len(),
        })
    }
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
            let above = (!samples.is_empty()).then(|| {
                let n = samples
                    .iter()
                    .filter(|(_, x)| x.error_cm > cfg.assist.ceiling_cm)
                    .count();
                n as f64 / samples.len() as f64
            });
            measured += 1;
            let assisted = assisted_run(t.index);
            for (k, m) in MEASURES.iter().enumerate() {
                let counts = if m.assisted {
                    assisted
                } else {
                    !assisted || !any_unassisted
                };
                if counts && let Some(v) = value(m, &tm.trial, above) {
                    own[k].push(v);
                }
            }
        }
        let policy = store
            .personalisation_for(row.subject, 0)?
            .map(SessionPolicy::of);
        sessions.push(SessionPoint {
            policy,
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
    let fading = Fading::of(&sessions);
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
        ceiling_cm: cfg.assist.ceiling_cm,
        fading,
    })
}

impl Progress {
    pub fn trend(&self, key: &str) -> Option<&MeasureTrend> {
        self.trends.iter().find(|t| t.measure.key == key)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn session(week: f64, error: f64, impulse: f64, above: f64) -> SessionPoint {
        let mut values = vec![None; MEASURES.len()];
        values[measure_index("error_cm").unwrap()] = Some(error);
        values[measure_index("force_impulse_ns").unwrap()] = Some(impulse);
        values[measure_index("above_ceiling").unwrap()] = Some(above);
        SessionPoint {
            session: 1,
            scheduled: String::new(),
            held: String::new(),
            day: 7.0 * week,
            status: SlotStatus::Done,
            trials_measured: 1,
            trials_unmeasured: 0,
            values,
            policy: None,
        }
    }

    /// An error falling a tenth a week and an assistance halving a week: −10 % and −50 %
    /// exactly (log-linear), so the assistance fades faster; the reverse does not.
    #[test]
    fn fading_compares_the_weekly_rates_of_the_assistance_and_the_error() {
        let s: Vec<SessionPoint> = (0..4)
            .map(|w| {
                let w = w as f64;
                session(w, 0.8 * 0.9f64.powf(w), 2.0 * 0.5f64.powf(w), 0.01 * w)
            })
            .collect();
        let f = Fading::of(&s).unwrap();
        assert!((f.error_pct_per_week + 10.0).abs() < 1e-9, "{f:?}");
        assert!((f.assistance_pct_per_week + 50.0).abs() < 1e-9, "{f:?}");
        assert!((f.burden_pct - 1.5).abs() < 1e-9, "{f:?}");
        assert!(f.assistance_fades_faster && f.sessions == 4);
        let slow: Vec<SessionPoint> = (0..4)
            .map(|w| {
                let w = w as f64;
                session(w, 0.8 * 0.5f64.powf(w), 2.0 * 0.9f64.powf(w), 0.0)
            })
            .collect();
        assert!(!Fading::of(&slow).unwrap().assistance_fades_faster);
        assert_eq!(Fading::of(&s[..2]), None);
    }
}
