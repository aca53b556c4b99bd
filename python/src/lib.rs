//! `ar3n_gym._ar3n`: the core environment (`ar3n_core::Env`, the one the trainer, the offline
//! simulator and — through the same physics — the daemons run) for Python. The Gymnasium
//! classes are in `ar3n_gym/` (Python); this module holds the state and steps it.
//!
//! One environment (`Core`) steps one decision per call; `VecCore` steps N in one call with
//! the interpreter released, resetting each one that ends (SB3's convention) and keeping its
//! final observation and metrics. Observations cross as little-endian f32 bytes (the
//! Python side wraps them in numpy without a copy per element).

use ar3n_core::{AssistLaw, Config, Env, EpisodeMetrics, Shape};
use ar3n_sim::ShapeSelection;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyBytes;

mod cohort;
mod work;

pyo3::create_exception!(
    _ar3n,
    Stopped,
    pyo3::exceptions::PyException,
    "A training run stopped by its on_validation callback (early stopping)."
);

/// What the model configuration's keys are called, and the command that lists them.
const CONFIG_KEYS: (&str, &str) = ("config", "ar3n config");

fn bad(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Writes `over` into `base`, key by key; a key `base` does not have is an error that names
/// it (`what` and the command that lists the keys: `config`, `ar3n config`).
fn merge(
    base: &mut serde_json::Value,
    over: &serde_json::Value,
    at: &str,
    (what, lists): (&str, &str),
) -> PyResult<()> {
    use serde_json::Value;
    match (base, over) {
        (Value::Object(b), Value::Object(o)) => {
            for (k, v) in o {
                let key = if at.is_empty() {
                    k.clone()
                } else {
                    format!("{at}.{k}")
                };
                match b.get_mut(k) {
                    Some(slot) => merge(slot, v, &key, (what, lists))?,
                    None => {
                        return Err(bad(format!(
                            "{what}: no key `{key}` (`{lists}` prints every key with its default)"
                        )));
                    }
                }
            }
            Ok(())
        }
        (b, o) => {
            *b = o.clone();
            Ok(())
        }
    }
}

/// The model configuration: the defaults with `overrides` (a JSON object, nested by
/// section), validated as `ar3n` validates a file.
fn config(overrides: Option<&str>) -> PyResult<Config> {
    let mut v = serde_json::to_value(Config::default()).map_err(bad)?;
    if let Some(o) = overrides {
        let o: serde_json::Value = serde_json::from_str(o).map_err(bad)?;
        merge(&mut v, &o, "", CONFIG_KEYS)?;
    }
    let cfg: Config = serde_json::from_value(v).map_err(|e| bad(format!("config: {e}")))?;
    cfg.validate("the Python configuration").map_err(bad)?;
    Ok(cfg)
}

fn metrics_json(m: &EpisodeMetrics) -> String {
    serde_json::to_string(m).expect("metrics serialise")
}

/// One environment with its configuration and its shapes.
struct One {
    cfg: Config,
    shapes: Vec<Shape>,
    env: Env,
}

impl One {
    fn new(cfg: Config, shapes: &str) -> PyResult<One> {
        let sel: ShapeSelection = shapes.parse().map_err(bad)?;
        let shapes = sel.resolve(&cfg).map_err(bad)?;
        let env = Env::new(&cfg, AssistLaw::proportional(&cfg.assist), &shapes[0], 0);
        Ok(One { cfg, shapes, env })
    }

    fn reset(&mut self, shape: usize, seed: u64) -> PyResult<()> {
        let s = self.shapes.get(shape).ok_or_else(|| {
            bad(format!(
                "shape index {shape}: this environment has {} shapes",
                self.shapes.len()
            ))
        })?;
        self.env.reset(s, seed);
        Ok(())
    }
}

fn obs_bytes<'py>(py: Python<'py>, obs: &[f64]) -> Bound<'py, PyBytes> {
    let mut b = Vec::with_capacity(obs.len() * 4);
    for x in obs {
        b.extend_from_slice(&(*x as f32).to_le_bytes());
    }
    PyBytes::new(py, &b)
}

/// One environment.
#[pyclass(module = "ar3n_gym._ar3n")]
struct Core {
    one: One,
}

#[pymethods]
impl Core {
    /// `config`: JSON overrides of the model configuration; `shapes`: as `ar3n simulate
    /// --shapes` takes them (`train`, `test`, names, CSV files, comma-separated).
    #[new]
    #[pyo3(signature = (config=None, shapes="train"))]
    fn new(config: Option<&str>, shapes: &str) -> PyResult<Core> {
        Ok(Core {
            one: One::new(self::config(config)?, shapes)?,
        })
    }

    fn shape_names(&self) -> Vec<String> {
        self.one.shapes.iter().map(|s| s.name.clone()).collect()
    }

    fn history_len(&self) -> usize {
        self.one.cfg.env.history_len
    }

    /// The configuration in force, as TOML (`ar3n` reads it back with `--config`).
    fn config_toml(&self) -> String {
        self.one.cfg.to_toml()
    }

    /// Starts an episode on shape `shape` (an index into `shape_names`) with patient `seed`
    /// (the episode seed `ar3n simulate` reports); records the 50 Hz trace for `render`.
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        shape: usize,
        seed: u64,
    ) -> PyResult<Bound<'py, PyBytes>> {
        self.one.reset(shape, seed)?;
        self.one.env.set_recording(true);
        Ok(obs_bytes(py, self.one.env.observation()))
    }

    /// One decision holding `kappa` (clamped to [0, 1]): (observation, reward, completed,
    /// truncated).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        kappa: f64,
    ) -> PyResult<(Bound<'py, PyBytes>, f64, bool, bool)> {
        if !kappa.is_finite() {
            return Err(bad(format!("the gain must be finite, got {kappa}")));
        }
        if self.one.env.done() {
            return Err(PyRuntimeError::new_err(
                "step after the episode ended: call reset",
            ));
        }
        let o = self.one.env.step(kappa);
        Ok((
            obs_bytes(py, self.one.env.observation()),
            o.reward,
            o.completed,
            o.truncated,
        ))
    }

    /// The episode's metrics so far, as `ar3n simulate --json` writes them.
    fn metrics(&self) -> String {
        metrics_json(&self.one.env.metrics())
    }

    /// The episode's 50 Hz trace so far, as `ar3n simulate --trace` writes it (JSON).
    fn trace(&self) -> String {
        serde_json::to_string(self.one.env.trace().unwrap_or(&[])).expect("traces serialise")
    }

    /// The trajectory so far as `ar3n simulate --plot` draws it: RGB bytes, height × width × 3.
    fn render<'py>(
        &self,
        py: Python<'py>,
        width: u32,
        height: u32,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let trace = self.one.env.trace().unwrap_or(&[]);
        let runs = [ar3n_plot::Run {
            name: "episode",
            trace,
        }];
        let rgb = ar3n_plot::trajectories_rgb(
            self.one.env.shape(),
            &runs,
            self.one.cfg.assist.force_limit_n,
            (width, height),
        )
        .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(PyBytes::new(py, &rgb))
    }
}

/// N environments stepped together.
#[pyclass(module = "ar3n_gym._ar3n")]
struct VecCore {
    envs: Vec<One>,
    /// Each environment's next (shape, seed), drawn by the Python side at reset.
    next: Vec<(usize, u64)>,
}

#[pymethods]
impl VecCore {
    #[new]
    #[pyo3(signature = (n, config=None, shapes="train"))]
    fn new(n: usize, config: Option<&str>, shapes: &str) -> PyResult<VecCore> {
        if n == 0 {
            return Err(bad("a vector of environments needs at least one"));
        }
        let cfg = self::config(config)?;
        let envs = (0..n)
            .map(|_| One::new(cfg.clone(), shapes))
            .collect::<PyResult<Vec<_>>>()?;
        Ok(VecCore {
            envs,
            next: vec![(0, 0); n],
        })
    }

    fn num_shapes(&self) -> usize {
        self.envs[0].shapes.len()
    }

    /// Resets environment `i` on (shape, seed); its observation.
    fn reset_one<'py>(
        &mut self,
        py: Python<'py>,
        i: usize,
        shape: usize,
        seed: u64,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let e = self
            .envs
            .get_mut(i)
            .ok_or_else(|| bad(format!("no environment {i}")))?;
        e.reset(shape, seed)?;
        Ok(obs_bytes(py, e.env.observation()))
    }

    /// Where environment `i` goes when its episode ends.
    fn set_next(&mut self, i: usize, shape: usize, seed: u64) -> PyResult<()> {
        if shape >= self.num_shapes() || i >= self.envs.len() {
            return Err(bad(format!("environment {i}, shape {shape}: out of range")));
        }
        self.next[i] = (shape, seed);
        Ok(())
    }

    /// One decision in every environment, with the interpreter released: observations
    /// (f32 bytes, N × history), rewards, completed, truncated, and for each environment that
    /// ended its final observation and metrics JSON (it was reset on its `set_next`).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        kappas: Vec<f64>,
    ) -> PyResult<(
        Bound<'py, PyBytes>,
        Vec<f64>,
        Vec<bool>,
        Vec<bool>,
        Vec<Option<(Vec<f64>, String)>>,
    )> {
        if kappas.len() != self.envs.len() {
            return Err(bad(format!(
                "{} gains for {} environments",
                kappas.len(),
                self.envs.len()
            )));
        }
        if let Some(k) = kappas.iter().find(|k| !k.is_finite()) {
            return Err(bad(format!("the gains must be finite, got {k}")));
        }
        let (envs, next) = (&mut self.envs, &self.next);
        let (obs, rewards, completed, truncated, finals) = py.detach(|| {
            let n = envs.len();
            let h = envs[0].cfg.env.history_len;
            let mut obs = Vec::with_capacity(n * h * 4);
            let (mut r, mut c, mut t, mut f) = (
                Vec::with_capacity(n),
                Vec::with_capacity(n),
                Vec::with_capacity(n),
                Vec::with_capacity(n),
            );
            for ((e, k), &(shape, seed)) in envs.iter_mut().zip(&kappas).zip(next) {
                let o = e.env.step(*k);
                r.push(o.reward);
                c.push(o.completed);
                t.push(o.truncated);
                if o.done() {
                    f.push(Some((
                        e.env.observation().to_vec(),
                        metrics_json(&e.env.metrics()),
                    )));
                    let s = &e.shapes[shape];
                    e.env.reset(s, seed);
                } else {
                    f.push(None);
                }
                for x in e.env.observation() {
                    obs.extend_from_slice(&(*x as f32).to_le_bytes());
                }
            }
            (obs, r, c, t, f)
        });
        Ok((
            PyBytes::new(py, &obs),
            rewards,
            completed,
            truncated,
            finals,
        ))
    }
}

/// The names of the built-in shapes of each split.
#[pyfunction]
fn shape_sets() -> PyResult<Vec<(String, Vec<String>)>> {
    let cfg = Config::default();
    ["train", "test"]
        .iter()
        .map(|s| {
            let sel: ShapeSelection = s.parse().map_err(bad)?;
            let names = sel
                .resolve(&cfg)
                .map_err(bad)?
                .into_iter()
                .map(|x| x.name)
                .collect();
            Ok((s.to_string(), names))
        })
        .collect()
}

/// The default configuration, as TOML.
#[pyfunction]
fn default_config_toml() -> String {
    Config::default().to_toml()
}

#[pymodule]
fn _ar3n(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Core>()?;
    m.add_class::<VecCore>()?;
    m.add_function(wrap_pyfunction!(shape_sets, m)?)?;
    m.add_function(wrap_pyfunction!(default_config_toml, m)?)?;
    m.add_function(wrap_pyfunction!(work::train, m)?)?;
    m.add_function(wrap_pyfunction!(work::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(work::check, m)?)?;
    m.add_function(wrap_pyfunction!(cohort::cohort, m)?)?;
    m.add_function(wrap_pyfunction!(cohort::check_cohort, m)?)?;
    m.add("Stopped", m.py().get_type::<Stopped>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
