//! `ar3n patient session`: today's (or the given slot's) session of a patient's course, live
//! through the daemons or offline on the patient's virtual patient.

use super::{SessionArgs, date_or_today};
use crate::study::run::{Live, live};
use anyhow::bail;
use ar3n_study::admin::open_existing;
use ar3n_study::course;

pub fn session(a: SessionArgs) -> anyhow::Result<()> {
    let sys_cfg = ar3n_config::SystemConfig::load_or_default(a.system.config.as_deref())?;
    let cfg = sys_cfg.model();
    if a.sample_every.is_some() && !a.offline {
        bail!("--sample-every is for offline sessions (a live recording keeps every tick)");
    }
    let today = date_or_today(a.date.as_deref())?;
    let mut store = open_existing(&a.db)?;
    let v = course::view(&store, &a.code, today, &cfg)?;
    let slot = v.session_slot(today, a.slot)?.clone();
    let (row, s) = course::begin_session(&mut store, &v, &slot, today, ar3n_rt::unix_ms(), &cfg)?;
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
        return live(
            &Live {
                db: &a.db,
                instance: &a.instance,
                system: &a.system,
                personalisation: None,
                model_seed: v.patient.patient_seed,
                again: "`ar3n patient session` again (the same day, or with --slot) goes on at the next trial",
            },
            &s,
            sys_cfg,
        );
    }
    let policy = a.system.subject_policy(&s)?;
    let mut controllers = ar3n_study::offline::simulate::Controllers::new(policy.as_deref())?;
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
