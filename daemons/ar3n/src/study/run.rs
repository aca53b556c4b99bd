//! `ar3n study run`: one subject's protocol, from the next trial it has not done, live
//! through the daemons (the recorder writing into the study database) or offline on the
//! subject's virtual patient into the same tables.

use super::{find_study, open_existing, unix_ms};
use crate::up::{self, SystemArgs};
use anyhow::bail;
use ar3n_store::Store;

#[derive(clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    study: super::StudyArgs,
    /// The subject's code (not with --cohort).
    #[arg(required_unless_present = "cohort", conflicts_with = "cohort")]
    subject: Option<String>,
    /// Run on the subject's virtual patient in this process, as fast as the core allows,
    /// instead of through the daemons.
    #[arg(long)]
    offline: bool,
    /// Enrol N virtual subjects in every arm (the same N patients in each; codes V001-A, …)
    /// and run those not done, offline on every core.
    #[arg(long, value_name = "N", requires = "offline")]
    cohort: Option<u32>,
    /// Record every K-th tick (default: 1 for a subject, 20 for a cohort: a 100-subject
    /// cohort at 1 kHz would take gigabytes). Offline runs only.
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    sample_every: Option<u64>,
    /// Simulation threads for a cohort (default: the machine's cores).
    #[arg(long)]
    threads: Option<usize>,
    #[command(flatten)]
    system: SystemArgs,
    /// The instance name (live runs).
    #[arg(long, default_value = "study")]
    instance: String,
    /// How a `personalised` arm's policy is fine-tuned and gated (TOML,
    /// `ar3n_personal::Settings`; default: sized for the protocol's 120 s break).
    #[arg(long, value_name = "FILE")]
    personalisation: Option<std::path::PathBuf>,
    /// An experiment (docs/personalisation.md): over every policy run of the cohort, a gain
    /// scale chosen within each session by Thompson sampling over blocks of decisions
    /// (`ar3n_core::online`); its settings from FILE (TOML: scales, block_decisions, …) or
    /// the configuration's `[online]`. The configuration's `policy.online_scale = true` turns
    /// it on for every run, live (in the policy daemon) and offline, without this flag.
    #[arg(long, value_name = "FILE", requires = "cohort")]
    online_scale: Option<Option<std::path::PathBuf>>,
}

pub(super) type Prepared = ar3n_study::SubjectSession;

fn prepare(
    store: &Store,
    a: &RunArgs,
    code: &str,
    cfg: &ar3n_core::Config,
) -> anyhow::Result<Prepared> {
    let study = find_study(store, a.study.study.as_deref())?;
    Ok(ar3n_study::SubjectSession::prepare(
        store, study, code, cfg,
    )?)
}

pub fn run(a: RunArgs) -> anyhow::Result<()> {
    let sys_cfg = ar3n_config::SystemConfig::load_or_default(a.system.config.as_deref())?;
    if a.offline {
        // The virtual patient is the configured one: a ceiling it cannot be held under is
        // refused before the session, as the simulated device's is live.
        sys_cfg.refuse_unheld_ceiling(&crate::config_origin(a.system.config.as_deref()))?;
    }
    if a.sample_every.is_some() && !a.offline {
        anyhow::bail!("--sample-every is for offline runs (a live recording keeps every tick)");
    }
    if let Some(n) = a.cohort {
        let o = a.system.options();
        let policy = o.policy_file(ar3n_study::PolicyKind::Generalist);
        let teach = o.policy_file(ar3n_study::PolicyKind::Teach);
        let settings = ar3n_personal::Settings::load(a.personalisation.as_deref())?;
        let cfg = sys_cfg.model();
        let config_toml = sys_cfg.to_toml();
        let plan = ar3n_study::offline::cohort::CohortPlan {
            subjects: n,
            sample_every: a.sample_every.unwrap_or(20),
            threads: a
                .threads
                .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
            config_toml: &config_toml,
            cfg: &cfg,
            policy: policy.map_err(Into::into),
            teach: teach.map_err(Into::into),
            clock: super::cohort::CLOCK,
            personalisation: &settings,
            online: match &a.online_scale {
                None => sys_cfg.online_layer(),
                Some(None) => Some(sys_cfg.online.clone()),
                Some(Some(f)) => Some(ar3n_core::online::OnlineParams::load(Some(f))?),
            },
        };
        return super::cohort::run(&a.study.db, a.study.study.as_deref(), plan);
    }
    let code = a.subject.clone().expect("clap: a subject unless --cohort");
    let cfg = sys_cfg.model();
    let store = open_existing(&a.study.db)?;
    let p = prepare(&store, &a, &code, &cfg)?;
    let total = p.session.runs.len();
    if p.first >= total {
        println!(
            "{} has done all {total} trials of `{}`",
            p.subject.code, p.study.name
        );
        return Ok(());
    }
    let how = if a.offline {
        "offline".to_string()
    } else {
        format!("live on instance `{}`", a.instance)
    };
    println!(
        "{}: trials {}–{total} of `{}` ({}), arm {}, {how}",
        p.subject.code,
        p.first + 1,
        p.study.name,
        p.protocol.name,
        p.subject.arm
    );
    store.log_event(
        p.study.key,
        unix_ms(),
        &format!(
            "{}: session from trial {} ({how})",
            p.subject.code,
            p.first + 1
        ),
    )?;
    drop(store);
    if a.offline {
        let given = super::offline::Offline {
            db: &a.study.db,
            system: &a.system,
            sample_every: a.sample_every,
            personalisation: a.personalisation.as_deref(),
        };
        super::offline::subject(&given, &p, &cfg, &sys_cfg)
    } else {
        let model_seed = p.subject.patient_seed;
        live(
            &Live {
                db: &a.study.db,
                instance: &a.instance,
                system: &a.system,
                personalisation: a.personalisation.as_deref(),
                model_seed,
                again: "`ar3n study run` again goes on at the next trial",
            },
            &p,
            sys_cfg,
        )
    }
}

/// What a live session runs with: `ar3n study run`'s or a course's (`ar3n patient session`).
pub struct Live<'a> {
    pub db: &'a std::path::Path,
    pub instance: &'a str,
    pub system: &'a SystemArgs,
    pub personalisation: Option<&'a std::path::Path>,
    /// The simulated device's virtual patient (`PatientParams::for_subject`).
    pub model_seed: u64,
    /// What to do after a stop, for the message.
    pub again: &'a str,
}

/// Through the daemons (`ar3n_live`), then the summaries and what was recorded; blinded
/// trials are never named in what this prints.
pub fn live(a: &Live, p: &Prepared, sys_cfg: ar3n_config::SystemConfig) -> anyhow::Result<()> {
    // Read for every subject (a bad file must not stop only the personalised arm's).
    let settings = ar3n_personal::Settings::load(a.personalisation)?;
    let ran = ar3n_live::LiveSession {
        db: a.db,
        instance: a.instance,
        system: &a.system.options(),
        settings: &settings,
        model_seed: a.model_seed,
    }
    .run(p, sys_cfg, &mut ar3n_live::Quiet)?;
    up::print_summaries(&ran.summaries);
    crate::recording::print(&ran.db, &ran.run_uid);
    if let Some(f) = ran.failure {
        bail!("the session stopped: {f}; {}", a.again);
    }
    if let Some(e) = ran.break_failed {
        bail!("the session ran, but the break's preparation could not be recorded: {e}");
    }
    Ok(())
}
