//! `ar3n study run --offline`: one subject's protocol on their virtual patient, in this
//! process, into the tables the recorder fills.

use super::unix_ms;
use crate::up::SystemArgs;
use ar3n_store::Store;
use ar3n_study::offline::record::{begin_offline_run, subject_model, write_trial};
use ar3n_study::offline::simulate::{self, Controllers};

/// What `ar3n study run --offline` was given.
pub(super) struct Offline<'a> {
    pub db: &'a std::path::Path,
    pub system: &'a SystemArgs,
    pub sample_every: Option<u64>,
    pub personalisation: Option<&'a std::path::Path>,
}

/// On the subject's virtual patient, tick by tick into the same tables the recorder
/// fills; every tick is recorded (nothing can be lost in one process).
pub(super) fn subject(
    a: &Offline,
    p: &ar3n_study::SubjectSession,
    cfg: &ar3n_core::Config,
    sys_cfg: &ar3n_config::SystemConfig,
) -> anyhow::Result<()> {
    let mut store = Store::open(a.db)?;
    let run = begin_offline_run(&mut store, &sys_cfg.to_toml(), p.subject.key, unix_ms())?;
    let session_id = unix_ms() as u64;
    let policy = a.system.subject_policy(p)?;
    let mut controllers = Controllers::new(policy.as_deref())?.with_online(sys_cfg.online_layer());
    let base = cfg;
    let cfg = subject_model(cfg, &p.subject);
    let every = a.sample_every.unwrap_or(1);
    let settings = ar3n_personal::Settings::load(a.personalisation)?;
    let generalist = match &policy {
        Some(f) => std::fs::read(f)?,
        None => Vec::new(),
    };
    let personaliser = ar3n_study::personal::Personaliser {
        generalist: &generalist,
        settings: &settings,
        cfg: base,
    };
    let at = p.personalise_before().map(|k| k.max(p.first));
    let store = std::cell::RefCell::new(store);
    Ok(simulate::subject_with(
        &p.session,
        p.first,
        &cfg,
        &mut controllers,
        &p.keep_every(every),
        |i, c| {
            if at != Some(i) {
                return Ok(());
            }
            let (bytes, _) = ar3n_study::personal::at_break(
                &mut store.borrow_mut(),
                &p.study,
                &p.subject,
                i,
                &personaliser,
                unix_ms(),
            )?;
            c.swap_policy(&bytes)
        },
        |rec| {
            let mut store = store.borrow_mut();
            let r = &p.session.runs[rec.run];
            let m = &rec.summary.metrics;
            println!(
                "  trial {:>3} {:<4} {:<10} {:<9} mean error {:.3} cm, mean |u| {:.3} N, {} ticks",
                rec.summary.trial_id,
                r.trial,
                r.shape.name,
                r.shown_assistance(),
                m.mean_error_cm,
                m.mean_force_n,
                rec.summary.ticks
            );
            write_trial(
                &mut store,
                run,
                session_id,
                r,
                &rec,
                p.keep_every(every)(rec.run),
            )
        },
    )?)
}
