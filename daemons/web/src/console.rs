//! The console's work off the async side: the study database (studies, subjects, a
//! subject's next session written as the task's session file), the policy directory and
//! activation. Blinding holds: arms are shown by label, never by assistance.

use anyhow::{Context, bail};
use ar3n_config::SystemConfig;
use ar3n_store::Store;
use ar3n_study::SubjectSession;
use serde_json::{Value, json};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Clone)]
pub struct Console {
    /// The study database (the recorder's).
    pub db: Option<PathBuf>,
    pub run_dir: PathBuf,
    pub policies_dir: PathBuf,
    pub cfg: SystemConfig,
    pub instance: ar3n_msg::Instance,
    /// How a `personalised` arm's break and a personalised course's refit fine-tune and gate
    /// (`web.personalisation`).
    pub settings: std::sync::Arc<ar3n_personal::Settings>,
}

/// A subject's session, ready for the task.
pub struct Prepared {
    pub file: PathBuf,
    pub first: usize,
    pub subject: i64,
    /// The session's name on the screens.
    pub origin: String,
    pub message: String,
    /// What the session runs beside the active policy (for the keeper, `session_policy`).
    pub policy: Option<SessionPolicy>,
}

use crate::session_policy::{Persisted, SessionPolicy};
use ar3n_rt::unix_ms;

/// The console starts sessions on the daemons as they run, so it cannot set the device's
/// mapping as `ar3n study run` does: a protocol that mirrors the device (the paper's) is
/// refused on a hardware device that runs unmirrored. The simulated patient sees the
/// task's own coordinates and has nothing to mirror.
fn mapping_for(p: &ar3n_study::Protocol, cfg: &SystemConfig, study: &str) -> anyhow::Result<()> {
    let kind = cfg.device.kind;
    let Some(mirrored) = kind.mirrored(cfg) else {
        return Ok(());
    };
    let (device, section) = (kind.info().title, kind.info().section.unwrap_or("device"));
    if p.mirror && !mirrored {
        bail!(
            "`{study}`'s protocol mirrors the device (x and depth), and this {device} runs \
             unmirrored: set mirror_x = true and mirror_depth = true under [{section}.plane] in the \
             configuration and restart the system, or run the subject with `ar3n study run`, \
             which sets them"
        );
    }
    Ok(())
}

/// A study with a `teach` arm starts every subject (whatever its arm, so that the
/// daemons look the same for every arm) from a copy of its policy files under one name,
/// which only the runner does: every subject of such a study (the refusal the same for
/// every arm) is run with `ar3n study run`.
fn runnable_here(needs_runner: bool, study: &str) -> anyhow::Result<()> {
    if needs_runner {
        bail!(
            "`{study}` has an arm whose policy file the console cannot load under the study's \
             one name: run its subjects with `ar3n study run`"
        );
    }
    Ok(())
}

/// The learning-aware policy shipped beside `generalist` (`policies/ar3n-teach.onnx` beside
/// `policies/ar3n-default.onnx`), if it is there.
fn teach_beside(generalist: &std::path::Path) -> Option<Vec<u8>> {
    let name = std::path::Path::new(ar3n_study::PolicyKind::Teach.shipped()).file_name()?;
    std::fs::read(generalist.parent()?.join(name)).ok()
}

/// What a console request can fail on, by kind: the API answers each with its own status
/// (`http::ApiError`).
#[derive(Debug, thiserror::Error)]
pub enum ConsoleError {
    /// The request names something that cannot be (a path for a policy name).
    #[error("{0}")]
    BadRequest(String),
    /// What it names is not there (a study, a subject, a policy file, the database).
    #[error("{0}")]
    NotFound(String),
    /// It cannot be done now or here (a subject who is done, a mapping that does not fit).
    #[error("{0}")]
    Refused(String),
    /// A part of the system the request needs is not there (the bridge to the daemons).
    #[error("{0}")]
    Unavailable(String),
    /// Something failed that the operator did not ask for (the database, the disk).
    #[error(transparent)]
    Internal(#[from] anyhow::Error),
}

impl From<ar3n_store::StudyError> for ConsoleError {
    fn from(e: ar3n_store::StudyError) -> Self {
        use ar3n_store::StudyError as E;
        match e {
            E::NoStudy { .. } | E::NoSubject { .. } | E::NoArm { .. } => {
                ConsoleError::NotFound(e.to_string())
            }
            // A file a newer version wrote: the station's software must be updated.
            E::Db(_) | E::UnknownArm { .. } => ConsoleError::Internal(e.into()),
            E::Exists(_) | E::SubjectExists { .. } | E::Blinded(_) | E::Unblinded(_) => {
                ConsoleError::Refused(e.to_string())
            }
        }
    }
}

impl From<ar3n_study::SubjectSessionError> for ConsoleError {
    fn from(e: ar3n_study::SubjectSessionError) -> Self {
        use ar3n_study::SubjectSessionError as E;
        match e {
            E::Store(e) => e.into(),
            // The database, or a study whose own protocol, arm or session does not load.
            E::Sql(_) | E::Protocol(_) | E::Session(_) => ConsoleError::Internal(e.into()),
        }
    }
}

/// A course request's failure, by kind.
fn course_error(e: ar3n_study::course::CourseAdminError) -> ConsoleError {
    use ar3n_store::CourseError as C;
    use ar3n_study::course::CourseAdminError as E;
    match e {
        E::Course(C::NoPatient { .. }) => ConsoleError::NotFound(e.to_string()),
        E::NoneToday { .. } | E::SlotDone { .. } | E::NotYet { .. } | E::NoSlot { .. } => {
            ConsoleError::Refused(e.to_string())
        }
        // The database, or what the console never sends (adding a patient): its detail to
        // the log.
        E::Course(C::Db(_) | C::PatientExists { .. } | C::SlotHeld { .. } | C::Study(_))
        | E::Store(_)
        | E::Schedule(_)
        | E::Admin(_)
        | E::Protocol(_)
        | E::Session(_)
        | E::Assistance(_)
        | E::Code(_)
        | E::CodeTooLong { .. } => ConsoleError::Internal(e.into()),
    }
}

impl Console {
    fn store(&self) -> Result<Store, ConsoleError> {
        let Some(db) = &self.db else {
            return Err(ConsoleError::NotFound(
                "no study database: start ar3n-web with --db (ar3n up --db FILE)".into(),
            ));
        };
        if !db.is_file() {
            return Err(ConsoleError::NotFound(format!(
                "no study database at {}: `ar3n study init {}` makes one",
                db.display(),
                db.display()
            )));
        }
        Store::open(db).map_err(|e| ConsoleError::Internal(e.into()))
    }

    /// Every study with its subjects: code, arm label, trials done of the protocol's.
    pub fn studies(&self) -> Result<Value, ConsoleError> {
        let store = match self.store() {
            Ok(s) => s,
            Err(e) => return Ok(json!({"studies": [], "problem": format!("{e:#}")})),
        };
        let model = self.cfg.model();
        let mut out = Vec::new();
        for study in store.studies().context("reading the studies")? {
            let mut subjects = Vec::new();
            for s in store.subjects(&study).context("reading the subjects")? {
                let p = SubjectSession::prepare(&store, study.clone(), &s.code, &model)?;
                subjects.push(json!({
                    "code": s.code, "arm": s.arm,
                    "done": p.first, "trials": p.session.runs.len(),
                }));
            }
            let protocol = ar3n_study::Protocol::parse(&study.protocol_toml, &study.name, &model)
                .context("reading a study's protocol")?;
            out.push(json!({"name": study.name, "protocol": protocol.name, "subjects": subjects}));
        }
        Ok(json!({"studies": out}))
    }

    /// Subject `code`'s next session, written to the run directory.
    /// The session's trials as a file for the task daemon, in the run directory.
    fn write_session_file(&self, p: &SubjectSession) -> Result<std::path::PathBuf, ConsoleError> {
        let file = self.run_dir.join(format!(
            "console-session-{}-{}.toml",
            p.subject.code,
            unix_ms()
        ));
        std::fs::write(&file, &p.session_text)
            .with_context(|| format!("cannot write the session file {}", file.display()))?;
        Ok(file)
    }

    /// A session's own policy may still be the active one (`session_policy::Pending`): no
    /// subject starts on it.
    fn refuse_while_restore_pending(&self) -> Result<(), ConsoleError> {
        match crate::session_policy::Pending::read(&self.instance) {
            Some(p) => Err(ConsoleError::Refused(p.refusal())),
            None => Ok(()),
        }
    }

    pub fn prepare(&self, study: &str, code: &str) -> Result<Prepared, ConsoleError> {
        self.refuse_while_restore_pending()?;
        let store = self.store()?;
        let row = store.study(study)?;
        let p = SubjectSession::prepare(&store, row, code, &self.cfg.model())?;
        let total = p.session.runs.len();
        if p.done() {
            return Err(ConsoleError::Refused(format!(
                "{code} has done all {total} trials of `{study}`"
            )));
        }
        mapping_for(&p.protocol, &self.cfg, study)
            .and_then(|()| runnable_here(p.uses_teach, study))
            .map_err(|e| ConsoleError::Refused(format!("{e:#}")))?;
        let file = self.write_session_file(&p)?;
        // Last before the start: a policy it activates is never left behind by a failure.
        let policy = match p.study_personalised {
            true => Some(self.personalised_study(&p)?),
            false => None,
        };
        store
            .log_event(
                p.study.key,
                unix_ms(),
                &format!("{code}: session from trial {} (console)", p.first + 1),
            )
            .context("recording the session's start")?;
        Ok(Prepared {
            file,
            first: p.first,
            subject: p.subject.key.0,
            origin: p.session.origin.clone(),
            message: format!(
                "{code}: trials {}–{total} of `{study}`, arm {}",
                p.first + 1,
                p.subject.arm
            ),
            policy,
        })
    }

    /// The policy the console's sessions start from: the one a finished session's keeper
    /// is to activate again, else the one active now.
    fn generalist(&self) -> Result<(PathBuf, Vec<u8>), ConsoleError> {
        let run_dir = self.instance.run_dir();
        let pending = Persisted::read(&self.instance).and_then(|p| p.restore);
        let named = pending
            .or_else(|| {
                let t = std::fs::read_to_string(run_dir.join(ar3n_msg::ACTIVE_POLICY_FILE)).ok()?;
                (!t.trim().is_empty()).then(|| PathBuf::from(t.trim()))
            })
            .ok_or_else(|| {
                ConsoleError::Refused(
                    "no policy is active on this instance: the session's policy is chosen \
                     against the active one (the generalist); activate one first"
                        .into(),
                )
            })?;
        let bytes = std::fs::read(&named).map_err(|e| {
            ConsoleError::Refused(format!(
                "cannot read the active policy {}: {e}; activate a policy file that exists",
                named.display()
            ))
        })?;
        Ok((named, bytes))
    }

    fn limits(&self) -> ar3n_policy::Limits {
        ar3n_policy::Limits {
            max_file_bytes: self.cfg.policy.max_file_bytes,
            max_inference_us: self.cfg.policy.max_inference_us,
        }
    }

    /// Writes `bytes` into the run directory as `name` and activates it on the policy daemon
    /// (before the session starts: its answer is waited for).
    fn activate_for_session(&self, name: &str, bytes: &[u8]) -> Result<PathBuf, ConsoleError> {
        let file = self.instance.run_dir().join(name);
        ar3n_policy::write_file(&file, bytes)
            .with_context(|| format!("cannot write the session's policy {}", file.display()))?;
        ar3n_daemon::request_activation(&file, &self.instance, Duration::from_secs(10)).map_err(
            |e| {
                let _ = std::fs::remove_file(&file);
                ConsoleError::Refused(format!("the session's policy: {e:#}"))
            },
        )?;
        Ok(file)
    }

    fn live_break(
        &self,
        db: &std::path::Path,
        study: ar3n_store::StudyRow,
        subject: ar3n_store::SubjectRow,
        k: usize,
        break_s: f64,
        generalist: Vec<u8>,
    ) -> Result<ar3n_study::personal::LiveBreak, ConsoleError> {
        Ok(ar3n_study::personal::LiveBreak::new(
            &std::path::absolute(db).context("resolving the study database")?,
            study,
            subject,
            k,
            break_s,
            &self.instance.policy_dir(&self.cfg.policy.dir),
            self.limits(),
            generalist,
            (*self.settings).clone(),
            self.cfg.model(),
        ))
    }

    /// A session's break taken up again after a restart (`session_policy`): none when the
    /// session has none or its decision is already recorded; with the study's key.
    pub fn break_again(
        &self,
        p: &Persisted,
        left_s: Option<f64>,
    ) -> anyhow::Result<(
        Option<ar3n_study::personal::LiveBreak>,
        Option<ar3n_store::StudyKey>,
    )> {
        let store = Store::open(&p.db)?;
        let study = store.study(&p.study)?;
        let key = study.key;
        let Some((k, break_s)) = p.brk else {
            return Ok((None, Some(key)));
        };
        let subject = store
            .subjects(&study)?
            .into_iter()
            .find(|s| s.code == p.code)
            .with_context(|| format!("no subject {} in `{}`", p.code, p.study))?;
        if store.personalisation_for(subject.key, k as u32)?.is_some() {
            return Ok((None, Some(key)));
        }
        let generalist_file = p
            .restore
            .clone()
            .context("a personalised session without the generalist to restore")?;
        let generalist = std::fs::read(&generalist_file)
            .with_context(|| format!("reading the generalist {}", generalist_file.display()))?;
        // In the break already: what is left of it is the preparation's time.
        let break_s = left_s.unwrap_or(break_s);
        let b = self
            .live_break(&p.db, study, subject, k, break_s, generalist)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok((Some(b), Some(key)))
    }

    /// A subject of a study with a `personalised` arm: the break that prepares the arm's
    /// phase (every subject's, so that the console shows the same for every arm), and for a
    /// personalised subject the preparation itself, or (resumed at or after the break) the
    /// decision recorded then, or made now, activated before the session starts.
    fn personalised_study(&self, p: &SubjectSession) -> Result<SessionPolicy, ConsoleError> {
        let arm_from = p.session.runs.iter().position(|r| r.blinded);
        let prepares_after = arm_from.filter(|&k| k > 0 && p.first < k).map(|k| k as u64);
        let mut sp = SessionPolicy {
            subject: p.subject.key.0 as u64,
            code: p.subject.code.clone(),
            study: p.study.key,
            study_name: p.study.name.clone(),
            db: self.db.clone().expect("prepared from the database"),
            prepares_after,
            brk: None,
            brk_at: None,
            restore: None,
            installed: Vec::new(),
        };
        let Some(k) = p.personalise_before() else {
            return Ok(sp);
        };
        let (generalist_file, generalist) = self.generalist()?;
        let model = self.cfg.model();
        sp.restore = Some(generalist_file);
        if p.first < k {
            let break_s = self
                .cfg
                .task
                .pause_after_s(p.session.runs[k - 1].break_after_s);
            sp.brk = Some(self.live_break(
                &sp.db,
                p.study.clone(),
                p.subject.clone(),
                k,
                break_s,
                generalist,
            )?);
            sp.brk_at = Some((k, break_s));
            return Ok(sp);
        }
        let mut store = self.store()?;
        let personaliser = ar3n_study::personal::Personaliser {
            generalist: &generalist,
            settings: &self.settings,
            cfg: &model,
        };
        let (bytes, _) = ar3n_study::personal::at_break(
            &mut store,
            &p.study,
            &p.subject,
            k,
            &personaliser,
            unix_ms(),
        )
        .map_err(|e| ConsoleError::Internal(e.into()))?;
        // Under one name for every resumed subject.
        sp.installed
            .push(self.activate_for_session("console-session-policy.onnx", &bytes)?);
        Ok(sp)
    }

    /// Today's patients (a session scheduled today, and what became of it) and every
    /// patient's course so far: the start page.
    pub fn patients(&self) -> Result<Value, ConsoleError> {
        let store = match self.store() {
            Ok(s) => s,
            Err(e) => return Ok(json!({"today": [], "patients": [], "problem": format!("{e:#}")})),
        };
        let model = self.cfg.model();
        let today = ar3n_study::course::today();
        let mut todays = Vec::new();
        for (v, slot) in
            ar3n_study::course::todays_patients(&store, today, &model).map_err(course_error)?
        {
            let s = &v.slots[slot as usize];
            todays.push(json!({
                "code": v.patient.code, "session": slot + 1, "sessions": v.slots.len(),
                "status": s.status.label(), "done": s.trials_done, "trials": s.trials,
            }));
        }
        let mut all = Vec::new();
        for p in store.patients().map_err(|e| course_error(e.into()))? {
            let v = ar3n_study::course::view_of(&store, p, today, &model).map_err(course_error)?;
            let counts: serde_json::Map<String, Value> = v
                .counts()
                .iter()
                .map(|(k, n)| (k.label().to_owned(), json!(n)))
                .collect();
            all.push(json!({
                "code": v.patient.code, "plan": v.patient.course.plan,
                "assistance": v.patient.course.assistance.label(), "weekdays": v.patient.course.weekdays,
                "counts": counts,
            }));
        }
        Ok(json!({"date": today.to_string(), "today": todays, "patients": all}))
    }

    /// Patient `code`'s session of today, begun (or gone on with), written to the run
    /// directory.
    pub fn prepare_course(&self, code: &str) -> Result<Prepared, ConsoleError> {
        self.refuse_while_restore_pending()?;
        use ar3n_study::course;
        let mut store = self.store()?;
        let model = self.cfg.model();
        let today = course::today();
        let v = course::view(&store, code, today, &model).map_err(course_error)?;
        let slot = v.session_slot(today, None).map_err(course_error)?.clone();
        // Refused before the session is begun (nothing recorded as begun).
        if v.patient.course.assistance == ar3n_study::Arm::Teach {
            return Err(ConsoleError::Refused(format!(
                "{code}'s course runs the learning-aware policy file, which the console does \
                 not load: run the session with `ar3n patient session`"
            )));
        }
        let generalist = match v.patient.course.assistance == ar3n_study::Arm::Personalised {
            true => Some(self.generalist()?),
            false => None,
        };
        let (row, p) = course::begin_session(&mut store, &v, &slot, today, unix_ms(), &model)
            .map_err(course_error)?;
        let total = p.session.runs.len();
        mapping_for(&p.protocol, &self.cfg, &v.patient.course.plan)
            .map_err(|e| ConsoleError::Refused(format!("{e:#}")))?;
        // A personalised course: this session's policy, chosen from the sessions before
        // (recorded once; a session gone on with runs the decision it began with).
        let policy = match generalist {
            Some((generalist_file, generalist)) if p.course_refit => {
                let personaliser = ar3n_study::personal::Personaliser {
                    generalist: &generalist,
                    settings: &self.settings,
                    cfg: &model,
                };
                // The learning-aware policy where it exists: shipped beside the generalist.
                let teach = teach_beside(&generalist_file);
                let (bytes, _) = ar3n_study::refit::before_session(
                    &mut store,
                    &v,
                    &row,
                    &p,
                    &personaliser,
                    teach.as_deref(),
                    unix_ms(),
                )
                .map_err(|e| ConsoleError::Internal(e.into()))?;
                let name = format!("course-{}-s{:02}.onnx", v.patient.code, slot.index + 1);
                Some(SessionPolicy {
                    subject: p.subject.key.0 as u64,
                    code: p.subject.code.clone(),
                    study: p.study.key,
                    study_name: p.study.name.clone(),
                    db: self.db.clone().expect("prepared from the database"),
                    prepares_after: None,
                    brk: None,
                    brk_at: None,
                    installed: vec![self.activate_for_session(&name, &bytes)?],
                    restore: Some(generalist_file),
                })
            }
            _ => None,
        };
        let file = self.write_session_file(&p)?;
        Ok(Prepared {
            file,
            first: p.first,
            subject: p.subject.key.0,
            origin: p.session.origin.clone(),
            message: format!(
                "{code}: session {} of {}, trials {}–{total} ({})",
                slot.index + 1,
                v.slots.len(),
                p.first + 1,
                v.patient.course.assistance
            ),
            policy,
        })
    }

    /// Patient `code`'s progress page: the report's, with the console's controls.
    pub fn patient_page(&self, code: &str) -> Result<String, ConsoleError> {
        let store = self.store()?;
        let model = self.cfg.model();
        let today = ar3n_study::course::today();
        let v = ar3n_study::course::view(&store, code, today, &model).map_err(course_error)?;
        let p = ar3n_analysis::progress::of_patient(&store, &v, &model, &Default::default())
            .map_err(|e| ConsoleError::Internal(e.into()))?;
        let figs = self
            .run_dir
            .join(format!("console-figures-{}", v.patient.code));
        let esc = |s: &str| {
            s.replace('&', "&amp;")
                .replace('<', "&lt;")
                .replace('"', "&quot;")
        };
        let today_slot = v.slots.iter().find(|s| s.date == today);
        let start = match today_slot {
            Some(s) if s.status != ar3n_study::course::SlotStatus::Done => format!(
                "<button class=start id=start-course data-code=\"{c}\">Start today's session ({n} of {all})</button>",
                c = esc(&v.patient.code),
                n = s.index + 1,
                all = v.slots.len()
            ),
            Some(_) => "<span>Today's session is done.</span>".into(),
            None => "<span>No session today.</span>".into(),
        };
        let extra = format!(
            "<p class=noprint><a href=\"/console\">← console</a> {start} <span id=message></span></p>\
             <script>const b=document.getElementById('start-course');if(b)b.onclick=async()=>{{\
             const r=await fetch('/api/patients/'+encodeURIComponent(b.dataset.code)+'/start',{{method:'POST',credentials:'same-origin'}});\
             const j=await r.json();document.getElementById('message').textContent=j.message||j.error;\
             if(r.ok)location.href='/console';}};</script>"
        );
        let stamp = format!(
            "As of {today}; the console of instance `{}`.",
            self.instance.name()
        );
        ar3n_analysis::patient_page(&p, &figs, &stamp, &extra)
            .map_err(|e| ConsoleError::Internal(e.into()))
    }

    /// The policy files (`*.onnx`) of the policy directory.
    pub fn policies(&self) -> Result<Value, ConsoleError> {
        let mut files: Vec<String> = match std::fs::read_dir(&self.policies_dir) {
            Ok(d) => d
                .flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.ends_with(".onnx"))
                .collect(),
            Err(e) => {
                return Ok(
                    json!({"files": [], "dir": self.policies_dir.display().to_string(),
                    "problem": format!("cannot read {}: {e}", self.policies_dir.display())}),
                );
            }
        };
        files.sort();
        Ok(json!({"files": files, "dir": self.policies_dir.display().to_string()}))
    }

    /// Activates `name` of the policy directory (a name, never a path).
    pub fn activate(&self, name: &str) -> Result<String, ConsoleError> {
        if name.contains('/') || name.contains("..") || !name.ends_with(".onnx") {
            return Err(ConsoleError::BadRequest(format!(
                "`{name}`: name a .onnx file of the policy directory"
            )));
        }
        let file = self.policies_dir.join(name);
        if !file.is_file() {
            return Err(ConsoleError::NotFound(format!(
                "no policy {} in {}",
                name,
                self.policies_dir.display()
            )));
        }
        // The policy daemon refusing the file (it does not load, or fails its checks) is
        // the operator's to see; a daemon that does not answer, too.
        let (_, message) =
            ar3n_daemon::request_activation(&file, &self.instance, Duration::from_secs(10))
                .map_err(|e| ConsoleError::Refused(format!("{e:#}")))?;
        tracing::info!("console: policy {name} activated");
        Ok(message)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ar3n_config::DeviceKind;

    #[test]
    fn a_study_with_a_teach_arm_is_sent_to_the_runner_without_naming_the_arm() {
        runnable_here(false, "s").unwrap();
        let e = format!("{:#}", runnable_here(true, "s").unwrap_err());
        assert!(e.contains("ar3n study run"), "{e}");
        assert!(!e.contains("teach"), "the refusal names the arm: {e}");
    }

    #[test]
    fn a_mirrored_protocol_is_refused_on_an_unmirrored_touch_only() {
        let cfg = SystemConfig::default();
        let model = cfg.model();
        let paper = ar3n_study::builtin("paper").unwrap();
        let p = ar3n_study::Protocol::parse(paper, "paper", &model).unwrap();
        assert!(p.mirror);
        // The simulated device: nothing to mirror.
        mapping_for(&p, &cfg, "s").unwrap();
        let mut touch = cfg.clone();
        touch.device.kind = DeviceKind::Touch;
        let e = format!("{:#}", mapping_for(&p, &touch, "s").unwrap_err());
        assert!(
            e.contains("mirror_x = true") && e.contains("ar3n study run"),
            "{e}"
        );
        touch.touch.plane.mirror_x = true;
        touch.touch.plane.mirror_depth = true;
        mapping_for(&p, &touch, "s").unwrap();
        // A protocol that does not mirror runs on an unmirrored Touch.
        let plain = paper.replacen("mirror = true", "mirror = false", 1);
        let q = ar3n_study::Protocol::parse(&plain, "plain", &model).unwrap();
        touch.touch.plane.mirror_x = false;
        mapping_for(&q, &touch, "s").unwrap();
    }
}
