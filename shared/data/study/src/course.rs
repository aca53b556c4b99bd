//! Courses of therapy: a patient's schedule of sessions (weekdays over weeks from a start
//! date), each day's slot and what became of it (done, interrupted, missed, today,
//! planned), today's patients, and which session "today's session" is. The tables are
//! `ar3n-store`'s (`Store::add_patient`, `course_sessions`); a session's trials are those of
//! the course study's subject that holds it, so a session runs as a study subject's does
//! ([`crate::SubjectSession`]).
//!
//! Which session runs: the slot scheduled today; on another day a missed slot only when
//! asked for by number (a make-up, recorded with the day it was held). A slot begun and not
//! finished goes on at its next trial when started again.

use crate::admin::{AdminError, protocol_text};
use ar3n_store::{CourseSessionRow, NewPatient, PatientRow, Store};
use chrono::{Datelike, Duration, NaiveDate, Weekday};

/// A course may not run longer than this (a typo in `--weeks`, not a course).
pub const MAX_WEEKS: u32 = 104;

/// Why a schedule is impossible.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScheduleError {
    #[error("--start `{0}` is not a date; write it as YYYY-MM-DD (e.g. 2027-01-04)")]
    Date(String),
    #[error("--weekdays: `{0}` is not a weekday; write mon, tue, wed, thu, fri, sat or sun")]
    Weekday(String),
    #[error("--weekdays: {0} is given twice (one session a day)")]
    WeekdayTwice(String),
    #[error("--weekdays: a course needs at least one weekday")]
    NoWeekdays,
    #[error("--weeks {0}: a course lasts 1 to {MAX_WEEKS} weeks")]
    Weeks(u32),
}

/// When a course's sessions are: every listed weekday for `weeks` weeks from `start`.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    pub start: NaiveDate,
    pub weekdays: Vec<Weekday>,
    pub weeks: u32,
}

/// `mon` or `monday`, in any case.
fn weekday(s: &str) -> Option<Weekday> {
    let given = s.trim().to_ascii_lowercase();
    [
        Weekday::Mon,
        Weekday::Tue,
        Weekday::Wed,
        Weekday::Thu,
        Weekday::Fri,
        Weekday::Sat,
        Weekday::Sun,
    ]
    .into_iter()
    .find(|&w| given == full_name(w) || given == full_name(w)[..3])
}

fn full_name(w: Weekday) -> &'static str {
    match w {
        Weekday::Mon => "monday",
        Weekday::Tue => "tuesday",
        Weekday::Wed => "wednesday",
        Weekday::Thu => "thursday",
        Weekday::Fri => "friday",
        Weekday::Sat => "saturday",
        Weekday::Sun => "sunday",
    }
}

/// A date as the tables write it.
pub fn parse_date(s: &str) -> Result<NaiveDate, ScheduleError> {
    NaiveDate::parse_from_str(s.trim(), "%Y-%m-%d").map_err(|_| ScheduleError::Date(s.to_owned()))
}

/// Today, on this machine's local calendar (a session is a day's).
pub fn today() -> NaiveDate {
    chrono::Local::now().date_naive()
}

impl Schedule {
    pub fn parse(start: &str, weekdays: &str, weeks: u32) -> Result<Schedule, ScheduleError> {
        let start = parse_date(start)?;
        let mut days: Vec<Weekday> = Vec::new();
        for w in weekdays.split(',').filter(|w| !w.trim().is_empty()) {
            let d = weekday(w).ok_or_else(|| ScheduleError::Weekday(w.trim().to_owned()))?;
            if days.contains(&d) {
                return Err(ScheduleError::WeekdayTwice(full_name(d).to_owned()));
            }
            days.push(d);
        }
        if days.is_empty() {
            return Err(ScheduleError::NoWeekdays);
        }
        if weeks == 0 || weeks > MAX_WEEKS {
            return Err(ScheduleError::Weeks(weeks));
        }
        days.sort_by_key(|d| d.num_days_from_monday());
        Ok(Schedule {
            start,
            weekdays: days,
            weeks,
        })
    }

    /// The weekdays as stored (`mon,wed,fri`).
    pub fn weekdays_text(&self) -> String {
        self.weekdays
            .iter()
            .map(|d| d.to_string().to_ascii_lowercase())
            .collect::<Vec<_>>()
            .join(",")
    }

    /// Every session's date, in order: the listed weekdays of the `weeks` weeks (7 days
    /// each) from `start`, `start` itself counted if it is one of them.
    pub fn slots(&self) -> Vec<NaiveDate> {
        (0..7 * self.weeks as i64)
            .map(|d| self.start + Duration::days(d))
            .filter(|d| self.weekdays.contains(&d.weekday()))
            .collect()
    }
}

/// What became of a slot, as of a day.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SlotStatus {
    /// Every trial of the plan recorded, none interrupted.
    Done,
    /// Begun and not finished (stopped, a fault, or ended early); started again, it goes
    /// on at its next trial.
    Interrupted,
    /// Its day has passed and it was not begun.
    Missed,
    /// Scheduled today, not begun.
    Today,
    /// Its day is to come.
    Planned,
}

impl SlotStatus {
    pub fn label(self) -> &'static str {
        match self {
            SlotStatus::Done => "done",
            SlotStatus::Interrupted => "interrupted",
            SlotStatus::Missed => "missed",
            SlotStatus::Today => "today",
            SlotStatus::Planned => "planned",
        }
    }
}

/// One slot of a course.
#[derive(Debug, Clone, PartialEq)]
pub struct Slot {
    /// 0-based; shown 1-based.
    pub index: u32,
    pub date: NaiveDate,
    pub status: SlotStatus,
    pub session: Option<CourseSessionRow>,
    /// Trials recorded whole (not interrupted) of the plan's `trials`.
    pub trials_done: usize,
    pub trials: usize,
}

/// A patient's course as of `today`.
#[derive(Debug, Clone)]
pub struct CourseView {
    pub patient: PatientRow,
    pub schedule: Schedule,
    pub slots: Vec<Slot>,
}

#[derive(Debug, thiserror::Error)]
pub enum CourseAdminError {
    #[error(transparent)]
    Schedule(#[from] ScheduleError),
    #[error(transparent)]
    Course(#[from] ar3n_store::CourseError),
    #[error(transparent)]
    Admin(#[from] AdminError),
    #[error(transparent)]
    Store(#[from] ar3n_store::StoreError),
    #[error(transparent)]
    Protocol(#[from] crate::ProtocolError),
    #[error(transparent)]
    Session(#[from] crate::SubjectSessionError),
    #[error(
        "--assistance `{0}` is not an assistance (write policy, personalised, teach, er, er:Z, \
         none, const:K, emken, tunnel:W or fade:K0:R)"
    )]
    Assistance(String),
    #[error("the patient code: {0}")]
    Code(#[from] crate::BadSubjectCode),
    /// Its sessions are `CODE-s01`…, subject codes of at most 32.
    #[error("the patient code: `{code}` is {len} characters; a patient's code has at most 28")]
    CodeTooLong { code: String, len: usize },
    #[error("{code}'s course has no session {slot} (it has {slots})")]
    NoSlot {
        code: String,
        slot: u32,
        slots: usize,
    },
    #[error("{code}'s session {slot} is done already ({date})")]
    SlotDone {
        code: String,
        slot: u32,
        date: NaiveDate,
    },
    #[error("{code}'s session {slot} is on {date}, not yet (today is {today})")]
    NotYet {
        code: String,
        slot: u32,
        date: NaiveDate,
        today: NaiveDate,
    },
    #[error(
        "{code} has no session scheduled on {today} ({next}); a missed session is held as a make-up \
         with --slot N"
    )]
    NoneToday {
        code: String,
        today: NaiveDate,
        next: String,
    },
}

/// A patient to add.
pub struct NewPatientRequest<'a> {
    pub code: &'a str,
    pub plan: &'a str,
    pub assistance: &'a str,
    pub start: &'a str,
    pub weekdays: &'a str,
    pub weeks: u32,
    /// The virtual patient's seed (default: from the code, so a re-created database gives
    /// the same patient).
    pub seed: Option<u64>,
    pub created_unix_ms: i64,
}

/// Checks and adds a patient with their course (the database is created if missing).
pub fn add_patient(
    store: &mut Store,
    r: &NewPatientRequest,
    cfg: &ar3n_core::Config,
) -> Result<(PatientRow, Schedule), CourseAdminError> {
    crate::check_subject_code(r.code).map_err(CourseAdminError::Code)?;
    if r.code.len() > 28 {
        // Its sessions are `CODE-s01`…: subject codes of at most 32.
        return Err(CourseAdminError::CodeTooLong {
            code: r.code.to_owned(),
            len: r.code.len(),
        });
    }
    let schedule = Schedule::parse(r.start, r.weekdays, r.weeks)?;
    let arm: crate::Arm = r
        .assistance
        .parse()
        .map_err(|_| CourseAdminError::Assistance(r.assistance.to_owned()))?;
    let (text, _) = protocol_text(r.plan)?;
    // The plan must make a session (every phase's shapes and assistance known).
    crate::Protocol::parse(&text, r.plan, cfg)?.check_arms(&[arm])?;
    let seed = r.seed.unwrap_or_else(|| code_seed(r.code));
    let p = store.add_patient(&NewPatient {
        code: r.code.to_owned(),
        created_unix_ms: r.created_unix_ms,
        patient_seed: seed,
        plan: r.plan.to_owned(),
        protocol_toml: text,
        assistance: arm,
        start_date: schedule.start.to_string(),
        weekdays: schedule.weekdays_text(),
        weeks: schedule.weeks,
    })?;
    Ok((p, schedule))
}

/// A seed from a code (FNV-1a): the same code, the same virtual patient.
fn code_seed(code: &str) -> u64 {
    code.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// A session's own seed (its noise), from the patient's and the slot.
pub fn session_seed(patient_seed: u64, slot: u32) -> u64 {
    let mut z = patient_seed ^ (slot as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The patient's course as of `today`.
pub fn view(
    store: &Store,
    code: &str,
    today: NaiveDate,
    cfg: &ar3n_core::Config,
) -> Result<CourseView, CourseAdminError> {
    let patient = store.patient(code)?;
    view_of(store, patient, today, cfg)
}

pub fn view_of(
    store: &Store,
    patient: PatientRow,
    today: NaiveDate,
    cfg: &ar3n_core::Config,
) -> Result<CourseView, CourseAdminError> {
    let c = &patient.course;
    let schedule = Schedule::parse(&c.start_date, &c.weekdays, c.weeks)?;
    let protocol = crate::Protocol::parse(&c.study.protocol_toml, &c.plan, cfg)?;
    let trials = plan_trials(&protocol, &c.plan, cfg)?;
    let held = store.course_sessions(&patient)?;
    let mut slots = Vec::new();
    for (i, date) in schedule.slots().into_iter().enumerate() {
        let session = held.iter().find(|s| s.slot == i as u32).cloned();
        let (status, done) = match &session {
            Some(s) => {
                let recorded = store.subject_trials(s.subject)?;
                let done = recorded.iter().filter(|t| !t.interrupted).count();
                let status = if done >= trials {
                    SlotStatus::Done
                } else {
                    SlotStatus::Interrupted
                };
                (status, done)
            }
            None if date < today => (SlotStatus::Missed, 0),
            None if date == today => (SlotStatus::Today, 0),
            None => (SlotStatus::Planned, 0),
        };
        slots.push(Slot {
            index: i as u32,
            date,
            status,
            session,
            trials_done: done,
            trials,
        });
    }
    Ok(CourseView {
        patient,
        schedule,
        slots,
    })
}

/// How many trials a session of the plan has.
fn plan_trials(
    protocol: &crate::Protocol,
    plan: &str,
    cfg: &ar3n_core::Config,
) -> Result<usize, CourseAdminError> {
    let text = protocol.session_toml(ar3n_types::Assistance::None, 0);
    let s = ar3n_session::Session::parse(&text, plan, None, cfg)
        .map_err(crate::SubjectSessionError::from)?;
    Ok(s.runs.len())
}

/// Every patient with a session scheduled on `today`, with that slot (whatever became of
/// it): the console's start page.
pub fn todays_patients(
    store: &Store,
    today: NaiveDate,
    cfg: &ar3n_core::Config,
) -> Result<Vec<(CourseView, u32)>, CourseAdminError> {
    let mut out = Vec::new();
    for p in store.patients()? {
        let v = view_of(store, p, today, cfg)?;
        if let Some(s) = v.slots.iter().find(|s| s.date == today) {
            let i = s.index;
            out.push((v, i));
        }
    }
    Ok(out)
}

impl CourseView {
    /// The slot "today's session" runs: `asked` (1-based, a make-up of a missed slot or an
    /// interrupted one), or the slot scheduled `today` (begun or not, if not done).
    pub fn session_slot(
        &self,
        today: NaiveDate,
        asked: Option<u32>,
    ) -> Result<&Slot, CourseAdminError> {
        let code = &self.patient.code;
        let slot =
            match asked {
                Some(n) => self.slots.get((n as usize).wrapping_sub(1)).ok_or(
                    CourseAdminError::NoSlot {
                        code: code.clone(),
                        slot: n,
                        slots: self.slots.len(),
                    },
                )?,
                None => match self.slots.iter().find(|s| s.date == today) {
                    Some(s) => s,
                    None => {
                        let next = self.slots.iter().find(|s| s.date > today).map_or_else(
                            || "the course has ended".to_owned(),
                            |s| format!("the next is session {} on {}", s.index + 1, s.date),
                        );
                        return Err(CourseAdminError::NoneToday {
                            code: code.clone(),
                            today,
                            next,
                        });
                    }
                },
            };
        if slot.status == SlotStatus::Done {
            return Err(CourseAdminError::SlotDone {
                code: code.clone(),
                slot: slot.index + 1,
                date: slot.date,
            });
        }
        if slot.date > today {
            return Err(CourseAdminError::NotYet {
                code: code.clone(),
                slot: slot.index + 1,
                date: slot.date,
                today,
            });
        }
        Ok(slot)
    }

    /// How many slots are in each state.
    pub fn counts(&self) -> [(SlotStatus, usize); 5] {
        use SlotStatus::*;
        [Done, Interrupted, Missed, Today, Planned]
            .map(|k| (k, self.slots.iter().filter(|s| s.status == k).count()))
    }
}

/// Begins (or, begun before, goes on with) the session of `slot` on `today`, and prepares
/// it as its subject's session: the runner's input.
pub fn begin_session(
    store: &mut Store,
    view: &CourseView,
    slot: &Slot,
    today: NaiveDate,
    unix_ms: i64,
    cfg: &ar3n_core::Config,
) -> Result<(CourseSessionRow, crate::SubjectSession), CourseAdminError> {
    let row = match &slot.session {
        Some(s) => s.clone(),
        None => store.begin_course_session(
            &view.patient,
            slot.index,
            &slot.date.to_string(),
            &today.to_string(),
            session_seed(view.patient.patient_seed, slot.index),
            unix_ms,
        )?,
    };
    let mut s = crate::SubjectSession::prepare(
        store,
        view.patient.course.study.clone(),
        &row.subject_code,
        cfg,
    )?;
    // A `personalised` course chooses each session's policy before it (from the sessions
    // before), not in a break within it.
    if s.personalised {
        s.personalised = false;
        s.study_personalised = false;
        s.course_refit = true;
    }
    store.log_event(
        view.patient.course.study.key,
        unix_ms,
        &format!(
            "session {} (scheduled {}) {} on {today} from trial {}",
            slot.index + 1,
            slot.date,
            if slot.session.is_some() {
                "resumed"
            } else {
                "begun"
            },
            s.first + 1
        ),
    )?;
    Ok((row, s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_schedule_lists_its_weekdays_for_its_weeks() {
        // 2027-01-04 is a Monday.
        let s = Schedule::parse("2027-01-04", "mon,wed,fri", 4).unwrap();
        let d = s.slots();
        assert_eq!(d.len(), 12);
        assert_eq!(d[0].to_string(), "2027-01-04");
        assert_eq!(d[1].to_string(), "2027-01-06");
        assert_eq!(d[11].to_string(), "2027-01-29");
        // Starting on a Thursday: the first session is that Friday, and the course still
        // spans 4 weeks of days (to Wednesday 2027-02-03).
        let s = Schedule::parse("2027-01-07", "Friday, mon, wed", 4).unwrap();
        assert_eq!(s.weekdays_text(), "mon,wed,fri");
        let d = s.slots();
        assert_eq!((d.len(), d[0].to_string()), (12, "2027-01-08".into()));
        assert_eq!(d[11].to_string(), "2027-02-03");
    }

    #[test]
    fn impossible_schedules_say_why() {
        assert_eq!(
            Schedule::parse("2027-02-30", "mon", 2),
            Err(ScheduleError::Date("2027-02-30".into()))
        );
        assert_eq!(
            Schedule::parse("2027-01-04", "mon,moon", 2),
            Err(ScheduleError::Weekday("moon".into()))
        );
        assert_eq!(
            Schedule::parse("2027-01-04", "mon,Monday", 2),
            Err(ScheduleError::WeekdayTwice("monday".into()))
        );
        assert_eq!(
            Schedule::parse("2027-01-04", " , ", 2),
            Err(ScheduleError::NoWeekdays)
        );
        assert_eq!(
            Schedule::parse("2027-01-04", "mon", 0),
            Err(ScheduleError::Weeks(0))
        );
        assert_eq!(
            Schedule::parse("2027-01-04", "mon", 500),
            Err(ScheduleError::Weeks(500))
        );
        assert!(ScheduleError::Weeks(0).to_string().contains("1 to 104"));
    }

    #[test]
    fn session_seeds_differ_by_slot_and_patient() {
        let a: Vec<u64> = (0..12).map(|s| session_seed(7, s)).collect();
        let mut b = a.clone();
        b.sort();
        b.dedup();
        assert_eq!(b.len(), 12);
        assert_ne!(session_seed(8, 0), a[0]);
        assert_eq!(code_seed("P01"), code_seed("P01"));
        assert_ne!(code_seed("P01"), code_seed("P02"));
    }
}
