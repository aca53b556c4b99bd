//! The offline cohort run for Python (`ar3n_gym.cohort`): the study `ar3n study init` would
//! create, its cohort run as `ar3n study run --offline --cohort N` runs it, unblinded, and the
//! analysis `ar3n analyze` makes of it — the same library calls, with the interpreter
//! released. The study lives in a database file the caller names (a Ray point gives it a
//! temporary directory), so what a point simulated can be opened and reported afterwards.

use crate::bad;
use ar3n_study::admin::{self, NewStudyRequest};
use ar3n_study::offline::cohort::{self as offline, CohortPlan};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use std::path::{Path, PathBuf};

/// The study's name in the database.
const STUDY: &str = "cohort";

/// Runs a virtual cohort of `subjects` per arm of `arms` (`ar3n study init --arms`) under
/// `protocol` on the model of `config_file` with `config` (JSON) over it, into a new database
/// `db`; returns JSON text: `arms` (label → assistance), `given_arms` (the assistances in
/// the order given), `analysis` (`ar3n analyze --json`'s
/// content: per-arm changes, the between-arm tests, the power curves and the paired
/// comparison on the same patients), `sessions` and `wall_s`.
#[pyfunction]
#[pyo3(signature = (db, *, subjects, arms="policy,er", protocol="paper", seed=1,
                    config_file=None, config=None, policy_file=None,
                    teach_policy_file=None, sample_every=20, threads=1, before="T1",
                    after="T3"))]
#[allow(clippy::too_many_arguments)]
pub fn cohort(
    py: Python<'_>,
    db: PathBuf,
    subjects: u32,
    arms: &str,
    protocol: &str,
    seed: u64,
    config_file: Option<&str>,
    config: Option<&str>,
    policy_file: Option<PathBuf>,
    teach_policy_file: Option<PathBuf>,
    sample_every: u64,
    threads: usize,
    before: &str,
    after: &str,
) -> PyResult<String> {
    if subjects == 0 {
        return Err(bad("subjects: give at least 1 subject per arm"));
    }
    if sample_every == 0 {
        return Err(bad("sample_every: give 1 (every tick) or more"));
    }
    if db.exists() {
        return Err(bad(format!(
            "{}: already exists; a cohort is run into a new database (give another path)",
            db.display()
        )));
    }
    let Prepared { cfg, given } = prepare(
        arms,
        protocol,
        config_file,
        config,
        [policy_file.as_deref(), teach_policy_file.as_deref()],
        (before, after),
    )?;
    let n_arms = given.len() as u32;
    let policy = policy_file.ok_or_else(|| NO_POLICY.into());
    let teach = teach_policy_file.ok_or_else(|| NO_TEACH_POLICY.into());
    let settings = ar3n_personal::Settings::default();
    let config_toml = cfg.to_toml();
    let plan = CohortPlan {
        subjects,
        sample_every,
        threads: threads.max(1),
        config_toml: &config_toml,
        cfg: &cfg,
        policy,
        teach,
        clock: ar3n_rt::unix_ms,
        personalisation: &settings,
        online: None,
    };
    let request = NewStudyRequest {
        name: STUDY,
        protocol,
        arms,
        seed: Some(seed),
        // One subject of every arm a block: the cohort enrols whole blocks.
        block_size: Some(n_arms),
        created_unix_ms: ar3n_rt::unix_ms(),
    };
    let opt = ar3n_analysis::Options {
        before: before.to_owned(),
        after: after.to_owned(),
        ..Default::default()
    };
    let out = py.detach(|| run(&db, &request, &plan, &opt, &given).map_err(|e| e.to_string()));
    out.map_err(PyRuntimeError::new_err)
}

/// The shipped policy, named where a policy is asked for and none was given.
const NO_POLICY: &str = "an arm runs the policy and no policy_file was given \
                         (the shipped one is policies/ar3n-default.onnx)";
const NO_TEACH_POLICY: &str = "an arm is `teach` and no teach_policy_file was given \
                               (the shipped one is policies/ar3n-teach.onnx)";

/// What a cohort is run with, checked.
struct Prepared {
    cfg: ar3n_core::Config,
    /// The arms' assistances, in the order given.
    given: Vec<ar3n_study::Arm>,
}

/// The model, the arms, the protocol (its phases `before` and `after` among them) and the
/// policy file, each checked by the parser the CLI uses.
fn prepare(
    arms: &str,
    protocol: &str,
    config_file: Option<&str>,
    config: Option<&str>,
    [policy_file, teach_file]: [Option<&Path>; 2],
    (before, after): (&str, &str),
) -> PyResult<Prepared> {
    let cfg = crate::work::model(config_file, config)?;
    let given = admin::parse_arms(arms).map_err(|e| bad(format!("arms: {e}")))?;
    if given.len() < 2 {
        return Err(bad(format!(
            "arms: {arms:?} is one arm; a cohort compares two or more (e.g. \"policy,er\")"
        )));
    }
    let (text, origin) =
        admin::protocol_text(protocol).map_err(|e| bad(format!("protocol: {e}")))?;
    let p = ar3n_study::Protocol::parse(&text, &origin, &cfg).map_err(bad)?;
    p.check_arms(&given)
        .map_err(|e| bad(format!("arms: {e}")))?;
    for phase in [before, after] {
        if !p.phases.iter().any(|x| x.name == phase) {
            let names: Vec<&str> = p.phases.iter().map(|x| x.name.as_str()).collect();
            return Err(bad(format!(
                "no phase {phase:?} in protocol {origin} (its phases: {})",
                names.join(", ")
            )));
        }
    }
    use ar3n_study::PolicyKind;
    for (kind, file, key, none) in [
        (
            PolicyKind::Generalist,
            policy_file,
            "policy_file",
            NO_POLICY,
        ),
        (
            PolicyKind::Teach,
            teach_file,
            "teach_policy_file",
            NO_TEACH_POLICY,
        ),
    ] {
        let needed = given.iter().any(|a| a.policy_kind() == Some(kind));
        match file {
            Some(f) if !f.is_file() => {
                return Err(bad(format!(
                    "{key}: {} is not a file (the shipped one is {})",
                    f.display(),
                    kind.shipped()
                )));
            }
            None if needed => return Err(bad(none)),
            _ => {}
        }
    }
    Ok(Prepared { cfg, given })
}

/// Checks what [`cohort`] would be given without running it (raises `ValueError` naming
/// the argument); returns the arms' assistances in the order given (JSON text).
#[pyfunction]
#[pyo3(signature = (*, arms="policy,er", protocol="paper", config_file=None, config=None,
                    policy_file=None, teach_policy_file=None, before="T1", after="T3"))]
#[allow(clippy::too_many_arguments)]
pub fn check_cohort(
    arms: &str,
    protocol: &str,
    config_file: Option<&str>,
    config: Option<&str>,
    policy_file: Option<PathBuf>,
    teach_policy_file: Option<PathBuf>,
    before: &str,
    after: &str,
) -> PyResult<String> {
    let p = prepare(
        arms,
        protocol,
        config_file,
        config,
        [policy_file.as_deref(), teach_policy_file.as_deref()],
        (before, after),
    )?;
    let labels: Vec<String> = p.given.iter().map(|a| a.label()).collect();
    serde_json::to_string(&labels).map_err(bad)
}

fn run(
    db: &Path,
    request: &NewStudyRequest,
    plan: &CohortPlan,
    opt: &ar3n_analysis::Options,
    given: &[ar3n_study::Arm],
) -> Result<String, Box<dyn std::error::Error + Send + Sync>> {
    let created = admin::create_study(db, request)?;
    let mut store = admin::open_existing(db)?;
    let study = admin::find_study(&store, Some(STUDY))?;
    let sessions = offline::sessions(&mut store, &study, plan)?;
    let policy = offline::policy_for(&sessions, plan)?;
    let t0 = std::time::Instant::now();
    offline::simulate_all(&mut store, plan, &sessions, &policy, |_, _| {})?;
    let wall_s = t0.elapsed().as_secs_f64();
    // A simulation has nothing to conceal: the analysis names the arms.
    let arms = store.unblind(&study, "ar3n_gym.cohort", ar3n_rt::unix_ms())?;
    let study = admin::find_study(&store, Some(STUDY))?;
    let hash = ar3n_analysis::db_hash(&store)?;
    let (analysis, _) = ar3n_analysis::analyze(&store, &study, &created.protocol.name, hash, opt)?;
    let arms: serde_json::Map<String, serde_json::Value> = arms
        .into_iter()
        .map(|(l, a)| (l, a.label().into()))
        .collect();
    let given: Vec<String> = given.iter().map(|a| a.label()).collect();
    Ok(serde_json::to_string(&serde_json::json!({
        "arms": arms,
        "given_arms": given,
        "analysis": analysis,
        "sessions": sessions.len(),
        "wall_s": wall_s,
    }))?)
}
