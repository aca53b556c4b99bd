//! `ar3n patient session`: today's (or the given slot's) session of a patient's course, live
//! through the daemons or offline on the patient's virtual patient.

use super::{SessionArgs, date_or_today};
use crate::study::run::{Live, live};
use anyhow::bail;
use ar3n_study::admin::open_existing;
use ar3n_study::course;

pub fn session(a: SessionArgs) -> anyhow::Result<()> {
    let sys_cfg = ar3n_config::SystemConfig::load_or_default(a.system.config.as_deref())?;
    if a.offline {
        sys_cfg.refuse_unheld_ceiling(&crate::config_origin(a.system.config.as_deref()))?;
    }
    let cfg = sys_cfg.model();
    if a.sample_every.is_some() && !a.offline {
        bail!("--sample-every is for offline sessions (a live recording keeps every tick)");
    }
    let today = date_or_today(a.date.as_deref())?;
    let mut store = open_existing(&a.db)?;
    let v = course::view(&store, &a.code, today, &cfg)?;
    let slot = v.session_slot(today, a.slot)?.clone();
    let (row, s) = course::begin_session(&mut store, &v, &slot, today, ar3n_rt::unix_ms(), &cfg)?;
    if s.course_refit && a.sample_every.is_some_and(|k| k > 1) {
        bail!(
            "--sample-every: a personalised course refits the patient from its sessions' \
             unassisted trials, which need every tick; leave it out"
        );
    }
    // A `personalised` course: the policy of this session, chosen from the sessions before.
    let refitted = match s.course_refit {
        false => None,
        true => {
            let settings = ar3n_personal::Settings::load(a.personalisation.as_deref())?;
            let generalist_file = a.system.policy_or_shipped()?;
            let generalist = std::fs::read(&generalist_file)?;
            let teach = a.system.teach_if_any()?;
            let p = ar3n_study::personal::Personaliser {
                generalist: &generalist,
                settings: &settings,
                cfg: &cfg,
            };
            let t0 = std::time::Instant::now();
            let (bytes, now) = ar3n_study::refit::before_session(
                &mut store,
                &v,
                &row,
                &s,
                &p,
                teach.as_deref(),
                ar3n_rt::unix_ms(),
            )?;
            let d = store
                .personalisation_for(s.subject.key, 0)?
                .expect("before_session records a decision");
            println!(
                "policy of this session: {} ({})",
                match (d.personalised, d.reason) {
                    (true, None) => "personalised".to_owned(),
                    // The caveat says "personalised, although …".
                    (true, Some(r)) => r,
                    (false, r) => format!(
                        "the generalist: {}",
                        r.unwrap_or_else(|| "no reason recorded".into())
                    ),
                },
                match now {
                    true => format!("decided now, {:.1} s", t0.elapsed().as_secs_f64()),
                    false => "the decision recorded when the session began".into(),
                }
            );
            Some(bytes)
        }
    };
    let total = s.session.runs.len();
    println!(
        "{}: session {} of {} (scheduled {}), trials {}–{total} of {} ({}), {}",
        v.patient.code,
        slot.index + 1,
        v.slots.len(),
        slot.date,
        s.first + 1,
        v.patient.course.plan,
        v.patient.course.assistance,
        if a.offline {
            "offline".to_string()
        } else {
            format!("live on instance `{}`", a.instance)
        }
    );
    if !a.offline {
        drop(store);
        // The refitted policy as the file the policy daemon starts with.
        let mut system = a.system.clone();
        if let Some(bytes) = &refitted {
            let inst = ar3n_msg::Instance::new(&a.instance)?;
            inst.create_dirs()?;
            // The patient's and the session's own name: another session's file on this
            // instance (a daemon restarted reloads its path) is never overwritten.
            let file = inst.run_dir().join(format!(
                "course-{}-s{:02}.onnx",
                v.patient.code,
                slot.index + 1
            ));
            ar3n_policy::write_file(&file, bytes)?;
            system.policy = Some(file);
        }
        return live(
            &Live {
                db: &a.db,
                instance: &a.instance,
                system: &system,
                personalisation: None,
                model_seed: v.patient.patient_seed,
                again: "`ar3n patient session` again (the same day, or with --slot) goes on at the next trial",
            },
            &s,
            sys_cfg,
        );
    }
    let policy = a.system.subject_policy(&s)?;
    let mut controllers = ar3n_study::offline::simulate::Controllers::new(policy.as_deref())?
        .with_online(sys_cfg.online_layer());
    if let Some(bytes) = &refitted {
        controllers.swap_policy(bytes)?;
    }
    let end = ar3n_study::offline::course::run_session(
        &mut store,
        &v,
        &row,
        &s,
        &cfg,
        &sys_cfg.to_toml(),
        &mut controllers,
        a.sample_every.unwrap_or(1),
        ar3n_rt::unix_ms(),
        |r, rec| {
            let m = &rec.summary.metrics;
            println!(
                "  trial {:>3} {:<4} {:<10} {:<9} mean error {:.3} cm, mean |u| {:.3} N",
                rec.summary.trial_id,
                r.trial,
                r.shape.name,
                r.shown_assistance(),
                m.mean_error_cm,
                m.mean_force_n,
            );
        },
    )?;
    println!(
        "  the virtual patient's skill at the end: {:.3} (fast {:.3}, slow {:.3}), effort {:.2}",
        end.fast + end.slow,
        end.fast,
        end.slow,
        end.effort
    );
    Ok(())
}
