//! The Rust work a sweep runs, for Python: training (`train`) and the paired evaluation
//! (`evaluate`). Each takes the CLI's parameter files, read by the CLI's parsers, with
//! overrides by key on top, and runs with the interpreter released. Nothing Rust-side crosses
//! to Python but bytes and JSON text, so a Ray worker builds everything inside itself.

use crate::{bad, merge};
use ar3n_core::Config;
use ar3n_sim::{SeedStream, ShapeSelection};
use ar3n_trainer::SacParams;
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::PyBytes;
use std::ops::ControlFlow;
use std::path::Path;

/// `base` with the JSON object `overrides` written over it, key by key (an unknown key is
/// refused by name), then read back as `T` (a value of the wrong type is refused by serde,
/// naming the key).
fn overridden<T: serde::Serialize + serde::de::DeserializeOwned>(
    base: &T,
    overrides: Option<&str>,
    (what, lists): (&str, &str),
) -> PyResult<T> {
    let Some(o) = overrides else {
        return serde_json::from_value(serde_json::to_value(base).map_err(bad)?).map_err(bad);
    };
    let mut v = serde_json::to_value(base).map_err(bad)?;
    let o: serde_json::Value = serde_json::from_str(o).map_err(bad)?;
    merge(&mut v, &o, "", (what, lists))?;
    serde_json::from_value(v).map_err(|e| bad(format!("{what}: {e}")))
}

/// The model configuration as `ar3n --config FILE` reads it, with `overrides` (JSON).
pub(crate) fn model(config_file: Option<&str>, overrides: Option<&str>) -> PyResult<Config> {
    let sys =
        ar3n_config::SystemConfig::load_or_default(config_file.map(Path::new)).map_err(bad)?;
    let cfg: Config = overridden(&sys.model(), overrides, crate::CONFIG_KEYS)?;
    cfg.validate("the Python configuration").map_err(bad)?;
    Ok(cfg)
}

/// SAC's parameters as `ar3n train --params FILE` reads them, with `overrides` (JSON).
fn sac(
    params_file: Option<&str>,
    overrides: Option<&str>,
    steps: Option<u64>,
) -> PyResult<SacParams> {
    let base: SacParams = match params_file {
        Some(f) => {
            let (text, origin) = ar3n_core::config::read_file(Path::new(f)).map_err(bad)?;
            ar3n_core::config::parse_toml(&text, &origin).map_err(bad)?
        }
        None => SacParams::default(),
    };
    let mut p: SacParams = overridden(&base, overrides, ("params", "ar3n train --print-params"))?;
    if let Some(s) = steps {
        p.steps = s;
    }
    p.validate().map_err(bad)?;
    Ok(p)
}

/// Trains a policy as `ar3n train` does (the same trainer, export check and final
/// evaluation); returns the ONNX file's bytes and its model card (JSON text, with every
/// validation point). `on_validation(point_json)` is called with the interpreter held after
/// each validation of the deterministic policy; it returns `False` to stop the run (the
/// call then raises `ar3n_gym.Stopped`), and an exception it raises ends the run with it.
#[pyfunction]
#[pyo3(signature = (*, params_file=None, params=None, config_file=None, config=None, steps=None,
                    seed=1, shapes="train", eval_episodes=20, file_name="policy.onnx",
                    on_validation=None))]
#[allow(clippy::too_many_arguments)]
pub fn train<'py>(
    py: Python<'py>,
    params_file: Option<&str>,
    params: Option<&str>,
    config_file: Option<&str>,
    config: Option<&str>,
    steps: Option<u64>,
    seed: u64,
    shapes: &str,
    eval_episodes: usize,
    file_name: &str,
    on_validation: Option<Py<PyAny>>,
) -> PyResult<(Bound<'py, PyBytes>, String)> {
    let cfg = model(config_file, config)?;
    let p = sac(params_file, params, steps)?;
    let sel: ShapeSelection = shapes.parse().map_err(bad)?;
    let shape_list = sel.resolve(&cfg).map_err(bad)?;
    let mut raised: Option<PyErr> = None;
    let mut seen = None;
    let shipped = py.detach(|| {
        let trained = ar3n_trainer::train_until(&cfg, &p, &shape_list, seed, |progress| {
            let (Some(f), Some(v)) = (&on_validation, &progress.latest_validation) else {
                return ControlFlow::Continue(());
            };
            if seen == Some(v.step) {
                return ControlFlow::Continue(());
            }
            seen = Some(v.step);
            let text = serde_json::to_string(v).expect("a validation point serialises");
            Python::attach(|py| match f.call1(py, (text,)) {
                Ok(r) if r.bind(py).is(pyo3::types::PyBool::new(py, false)) => {
                    ControlFlow::Break(())
                }
                Ok(_) => ControlFlow::Continue(()),
                Err(e) => {
                    raised = Some(e);
                    ControlFlow::Break(())
                }
            })
        });
        // Stopped by the callback: told apart by its variant, not its words.
        let trained = trained.map_err(|e| {
            (
                matches!(e, ar3n_trainer::TrainError::Stopped { .. }),
                e.to_string(),
            )
        })?;
        let input = ar3n_trainer::ship::ShipInput {
            cfg: &cfg,
            params: &p,
            shapes: &shape_list,
            seed,
            file_name,
            eval_episodes,
        };
        ar3n_trainer::ship::ship(&input, trained).map_err(|e| (false, e.to_string()))
    });
    if let Some(e) = raised {
        return Err(e);
    }
    let shipped = match shipped {
        Ok(s) => s,
        Err((true, e)) => return Err(crate::Stopped::new_err(e)),
        Err((false, e)) => return Err(PyRuntimeError::new_err(e)),
    };
    let card = serde_json::to_string(&shipped.card).map_err(bad)?;
    Ok((PyBytes::new(py, &shipped.bytes), card))
}

/// The paired evaluation of `ar3n eval`: the policy (ONNX bytes) against no assistance, ER,
/// the constant gains and the best simple schedule on `episodes` patients of `stream`, on one
/// shape set; the report as JSON text (the `sets[i]` of `ar3n eval --json`, without the
/// episodes).
#[pyfunction]
#[pyo3(signature = (policy, *, config_file=None, config=None, shapes="test", stream="report",
                    seed=1, episodes=200, resamples=10000))]
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    py: Python<'_>,
    policy: Vec<u8>,
    config_file: Option<&str>,
    config: Option<&str>,
    shapes: &str,
    stream: &str,
    seed: u64,
    episodes: usize,
    resamples: usize,
) -> PyResult<String> {
    let cfg = model(config_file, config)?;
    let sel: ShapeSelection = shapes.parse().map_err(bad)?;
    let shape_list = sel.resolve(&cfg).map_err(bad)?;
    let stream: SeedStream = stream.parse().map_err(bad)?;
    let mut plan = ar3n_eval::Plan::standard(stream, seed, episodes);
    plan.resamples = resamples;
    let file = ar3n_eval::PolicyFile {
        name: "the policy given".into(),
        bytes: policy,
    };
    let report = py
        .detach(|| ar3n_eval::compare(&cfg, &file, &shape_list, &plan))
        .map_err(bad)?
        .0;
    serde_json::to_string(&report).map_err(bad)
}

/// Checks what [`train`] would be given (the files read, the overrides applied, the shapes
/// resolved) without training; returns the SAC parameters in effect (JSON text).
#[pyfunction]
#[pyo3(signature = (*, params_file=None, params=None, config_file=None, config=None, steps=None,
                    shapes="train"))]
pub fn check(
    params_file: Option<&str>,
    params: Option<&str>,
    config_file: Option<&str>,
    config: Option<&str>,
    steps: Option<u64>,
    shapes: &str,
) -> PyResult<String> {
    let cfg = model(config_file, config)?;
    let p = sac(params_file, params, steps)?;
    let sel: ShapeSelection = shapes.parse().map_err(bad)?;
    sel.resolve(&cfg).map_err(bad)?;
    serde_json::to_string(&p).map_err(bad)
}
