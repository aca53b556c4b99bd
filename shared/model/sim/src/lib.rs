//! Offline simulation: every controller runs on the same episode plan (shape and seed
//! per episode), so differences come from the controllers alone.

#[cfg(feature = "policy")]
mod policy;
#[cfg(feature = "policy")]
pub use policy::PolicyController;

use ar3n_core::rng::derive_seed;
use ar3n_core::shapes::{BUILTINS, ShapeError, Split};
use ar3n_core::{
    AssistLaw, AssistParams, Assistance, Config, EmkenParams, Env, EpisodeMetrics, Shape,
    TracePoint,
};
use ar3n_types::AssistanceError;
use serde::Serialize;
use std::path::PathBuf;
use std::str::FromStr;

/// Decides κ at 50 Hz and names the 1 kHz law it runs under.
pub trait Controller {
    /// The assistance law the servo (or the environment) evaluates every tick.
    fn law(&self, assist: &AssistParams) -> AssistLaw;
    /// κ ∈ [0, 1] for the next decision, from the error history (newest first, cm).
    fn gain(&mut self, observation: &[f64]) -> f64;
    /// Called at the start of every episode.
    fn reset(&mut self) {}
    /// Called at the end of every episode with its metrics: a controller that adapts from
    /// one movement to the next learns here.
    fn end_episode(&mut self, _metrics: &EpisodeMetrics) {}
}

/// A rule that needs no policy and no memory: no assistance, error reduction (with any
/// band), a tunnel, or a constant κ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rule(Assistance);

impl Rule {
    /// `None` for [`Assistance::Policy`], which needs a policy file, and for
    /// [`Assistance::Emken`] and [`Assistance::Fade`], whose κ depends on the episodes
    /// before ([`Emken`], [`Fading`]).
    pub fn new(a: Assistance) -> Option<Rule> {
        (!matches!(
            a,
            Assistance::Policy | Assistance::Emken | Assistance::Fade { .. }
        ))
        .then_some(Rule(a))
    }

    pub fn assistance(&self) -> Assistance {
        self.0
    }
}

impl Controller for Rule {
    fn law(&self, assist: &AssistParams) -> AssistLaw {
        AssistLaw::for_assistance(self.0, assist)
    }
    fn gain(&mut self, _: &[f64]) -> f64 {
        self.0.kappa()
    }
}

/// Emken et al. 2007's assist-as-needed rule ([`ar3n_core::assist::emken`]): κ constant
/// through an episode, adapted from each episode's mean error to the next's. Over a plan
/// of episodes (`ar3n simulate`, `ar3n eval`) it carries κ from one episode to the next as
/// a live session carries it from one trial to the next, whoever the episode's patient is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Emken {
    params: EmkenParams,
    kappa: f64,
}

impl Emken {
    /// At the rule's first κ.
    pub fn new(params: EmkenParams) -> Emken {
        Emken::at(params, params.kappa_after([]))
    }

    /// At `kappa`, the rule's κ after a session's earlier trials
    /// (`ar3n_session::trial_kappa`).
    pub fn at(params: EmkenParams, kappa: f64) -> Emken {
        Emken { params, kappa }
    }

    /// κ of the next episode.
    pub fn kappa(&self) -> f64 {
        self.kappa
    }
}

impl Controller for Emken {
    fn law(&self, assist: &AssistParams) -> AssistLaw {
        AssistLaw::for_assistance(Assistance::Emken, assist)
    }
    fn gain(&mut self, _: &[f64]) -> f64 {
        self.kappa
    }
    fn end_episode(&mut self, metrics: &EpisodeMetrics) {
        self.kappa = self.params.next(self.kappa, metrics.mean_error_cm);
    }
}

/// A fading schedule (`fade:K0:R`): κ = K0 · Rⁿ on the n-th episode of the plan, as a live
/// session's n-th trial of the schedule (`ar3n_session::trial_kappa`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fading {
    ratio: f64,
    kappa: f64,
}

impl Fading {
    /// At `kappa` (K0 on the first episode; a session's later trials start later).
    pub fn at(ratio: f64, kappa: f64) -> Fading {
        Fading { ratio, kappa }
    }
}

impl Controller for Fading {
    fn law(&self, assist: &AssistParams) -> AssistLaw {
        AssistLaw::proportional(assist)
    }
    fn gain(&mut self, _: &[f64]) -> f64 {
        self.kappa
    }
    fn end_episode(&mut self, _: &EpisodeMetrics) {
        self.kappa *= self.ratio;
    }
}

/// The simple assist-as-needed rule a learned policy should beat:
/// κ = clamp(gain · (e − offset), 0, 1) on the newest error e (cm), under the proportional law.
/// `gain` 3 and `offset` 0.2 scored best of a grid on the test shapes (docs/model.md).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    pub gain: f64,
    pub offset: f64,
}

impl Schedule {
    pub const BEST_SIMPLE: Schedule = Schedule {
        gain: 3.0,
        offset: 0.2,
    };

    pub fn kappa(&self, error_cm: f64) -> f64 {
        (self.gain * (error_cm - self.offset)).clamp(0.0, 1.0)
    }

    /// `schedule:GAIN:OFFSET`.
    pub fn name(&self) -> String {
        format!("schedule:{}:{}", self.gain, self.offset)
    }
}

impl Controller for Schedule {
    fn law(&self, assist: &AssistParams) -> AssistLaw {
        AssistLaw::proportional(assist)
    }
    fn gain(&mut self, observation: &[f64]) -> f64 {
        self.kappa(observation[0])
    }
}

/// A controller as named on the command line.
#[derive(Debug, Clone, PartialEq)]
pub enum ControllerSpec {
    /// `none`, `er` or `const:K`.
    Rule(Rule),
    /// `emken`: [`Emken`] with the configuration's `[assist.emken]`.
    Emken,
    /// `fade:K0:R`: [`Fading`].
    Fade { start: f64, ratio: f64 },
    /// `schedule:GAIN:OFFSET`.
    Schedule(Schedule),
    /// `policy:FILE`; built by the caller (this crate does not link an inference runtime).
    Policy(PathBuf),
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecError {
    #[error(
        "unknown controller `{0}`: use `none`, `er`, `er:Z`, `const:K` with 0 ≤ K ≤ 1, `emken`, `tunnel:W`, `fade:K0:R`, `schedule:GAIN:OFFSET` or `policy:FILE`"
    )]
    UnknownController(String),
    #[error("controller `{spec}`: the gain must be a number between 0 and 1, got `{value}`")]
    BadGain { spec: String, value: String },
    /// A mode's own parameters out of range (the mode's words).
    #[error("controller {0}")]
    Mode(AssistanceError),
    #[error(
        "controller `{0}`: a schedule is `schedule:GAIN:OFFSET` with a finite GAIN ≥ 0 and OFFSET in cm, e.g. `schedule:3:0.2`"
    )]
    BadSchedule(String),
}

impl FromStr for ControllerSpec {
    type Err = SpecError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if let Some(file) = s.strip_prefix("policy:").filter(|f| !f.is_empty()) {
            return Ok(ControllerSpec::Policy(PathBuf::from(file)));
        }
        if let Some(rest) = s.strip_prefix("schedule:") {
            let bad = || SpecError::BadSchedule(s.to_owned());
            let (g, o) = rest.split_once(':').ok_or_else(bad)?;
            let (gain, offset): (f64, f64) = (
                g.trim().parse().map_err(|_| bad())?,
                o.trim().parse().map_err(|_| bad())?,
            );
            if !(gain.is_finite() && gain >= 0.0 && offset.is_finite()) {
                return Err(bad());
            }
            return Ok(ControllerSpec::Schedule(Schedule { gain, offset }));
        }
        match s.parse::<Assistance>() {
            Ok(a) => {
                ControllerSpec::rule(a).ok_or_else(|| SpecError::UnknownController(s.to_owned()))
            }
            Err(AssistanceError::BadGain { spec, value }) => {
                Err(SpecError::BadGain { spec, value })
            }
            Err(AssistanceError::Unknown(_)) => Err(SpecError::UnknownController(s.to_owned())),
            Err(e @ (AssistanceError::BadBand { .. } | AssistanceError::BadFade { .. })) => {
                Err(SpecError::Mode(e))
            }
        }
    }
}

impl ControllerSpec {
    /// The spec of an assistance mode that needs no policy file.
    pub fn rule(a: Assistance) -> Option<ControllerSpec> {
        match a {
            Assistance::Emken => Some(ControllerSpec::Emken),
            Assistance::Fade { start, ratio } => Some(ControllerSpec::Fade { start, ratio }),
            _ => Rule::new(a).map(ControllerSpec::Rule),
        }
    }

    /// The controller with the configuration's `assist` parameters, or `None` for a policy
    /// (which the caller builds).
    pub fn build(&self, assist: &AssistParams) -> Option<Box<dyn Controller>> {
        match self {
            ControllerSpec::Rule(r) => Some(Box::new(*r)),
            ControllerSpec::Emken => Some(Box::new(Emken::new(assist.emken))),
            ControllerSpec::Fade { start, ratio } => Some(Box::new(Fading::at(*ratio, *start))),
            ControllerSpec::Schedule(s) => Some(Box::new(*s)),
            ControllerSpec::Policy(_) => None,
        }
    }
}

/// A shape list that does not parse.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShapeSelectionError {
    #[error("`{part}` is neither `train`, `test`, a built-in shape ({builtins}) nor a CSV file")]
    Unknown { part: String, builtins: String },
    #[error("no shapes given")]
    Empty,
}

/// Which shapes to run: a split, a built-in name, or a CSV file; comma-separated
/// lists of these are allowed.
#[derive(Debug, Clone, PartialEq)]
pub struct ShapeSelection(Vec<ShapeItem>);

#[derive(Debug, Clone, PartialEq)]
enum ShapeItem {
    Split(Split),
    Builtin(String),
    File(PathBuf),
}

impl FromStr for ShapeSelection {
    type Err = ShapeSelectionError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let mut items = Vec::new();
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            items.push(match part {
                "train" => ShapeItem::Split(Split::Train),
                "test" => ShapeItem::Split(Split::Test),
                _ if BUILTINS.iter().any(|b| b.name == part) => ShapeItem::Builtin(part.into()),
                _ if part.ends_with(".csv") || std::path::Path::new(part).exists() => {
                    ShapeItem::File(part.into())
                }
                _ => {
                    return Err(ShapeSelectionError::Unknown {
                        part: part.to_owned(),
                        builtins: BUILTINS.map(|b| b.name).join(", "),
                    });
                }
            });
        }
        if items.is_empty() {
            return Err(ShapeSelectionError::Empty);
        }
        Ok(ShapeSelection(items))
    }
}

impl ShapeSelection {
    pub fn resolve(&self, cfg: &Config) -> Result<Vec<Shape>, ShapeError> {
        let mut out = Vec::new();
        for item in &self.0 {
            match item {
                ShapeItem::Split(s) => out.extend(Shape::split(*s, cfg)?),
                ShapeItem::Builtin(n) => out.push(Shape::builtin(n, cfg)?),
                ShapeItem::File(f) => out.push(Shape::load_csv(f, cfg)?),
            }
        }
        Ok(out)
    }
}

/// The shape and seed of each episode: shapes in turn, seeds derived from one seed
/// (`ar3n simulate`'s plan; the trainer and `ar3n eval` draw from a [`SeedStream`]).
pub fn episode_plan(shapes: usize, episodes: usize, seed: u64) -> Vec<(usize, u64)> {
    (0..episodes)
        .map(|i| (i % shapes, derive_seed(seed, i as u64)))
        .collect()
}

/// Three disjoint streams of virtual patients, so that no patient a policy was trained or
/// tuned on is in the table it is reported by: training episodes, validation (model
/// selection and tuning, on the training shapes) and report (the held-out shapes, used
/// only for the final comparison). Each is its own derivation of the run's seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SeedStream {
    Training,
    Validation,
    Report,
}

impl SeedStream {
    pub const ALL: [SeedStream; 3] = [
        SeedStream::Training,
        SeedStream::Validation,
        SeedStream::Report,
    ];

    /// The stream's tag in the seed derivation ("training", "validate", "report").
    const fn tag(self) -> u64 {
        match self {
            SeedStream::Training => 0x7472_6169_6e69_6e67,
            SeedStream::Validation => 0x7661_6c69_6461_7465,
            SeedStream::Report => 0x7265_706f_7274,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            SeedStream::Training => "training",
            SeedStream::Validation => "validation",
            SeedStream::Report => "report",
        }
    }

    /// The patient seed of `episode` in this stream of `seed`.
    pub fn episode_seed(self, seed: u64, episode: u64) -> u64 {
        derive_seed(derive_seed(seed, self.tag()), episode)
    }

    /// Shapes in turn, patients from this stream.
    pub fn plan(self, shapes: usize, episodes: usize, seed: u64) -> Vec<(usize, u64)> {
        (0..episodes)
            .map(|i| (i % shapes, self.episode_seed(seed, i as u64)))
            .collect()
    }
}

/// A seed stream's name that is none of the three.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown seed stream `{0}`: use training, validation or report")]
pub struct UnknownSeedStream(pub String);

impl FromStr for SeedStream {
    type Err = UnknownSeedStream;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        SeedStream::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| UnknownSeedStream(s.to_owned()))
    }
}

/// What one controller did over the plan.
pub struct ControllerRun {
    pub name: String,
    pub episodes: Vec<EpisodeMetrics>,
    /// The 50 Hz trace of the first episode on each shape, by shape index.
    pub traces: Vec<Option<Vec<TracePoint>>>,
}

/// Runs `controller` over `plan`, recording the first episode of every shape.
pub fn run_controller(
    cfg: &Config,
    name: &str,
    controller: &mut dyn Controller,
    shapes: &[Shape],
    plan: &[(usize, u64)],
) -> ControllerRun {
    let mut traces: Vec<Option<Vec<TracePoint>>> = vec![None; shapes.len()];
    let mut episodes = Vec::with_capacity(plan.len());
    let law = controller.law(&cfg.assist);
    let mut env: Option<Env> = None;
    for &(si, seed) in plan {
        let shape = &shapes[si];
        let env = match env.as_mut() {
            Some(e) => {
                e.reset(shape, seed);
                e
            }
            None => env.insert(Env::new(cfg, law, shape, seed)),
        };
        let record = traces[si].is_none();
        env.set_recording(record);
        controller.reset();
        loop {
            let kappa = controller.gain(env.observation());
            if env.step(kappa).done() {
                break;
            }
        }
        let metrics = env.metrics();
        controller.end_episode(&metrics);
        episodes.push(metrics);
        if record {
            traces[si] = env.trace().map(<[TracePoint]>::to_vec);
        }
    }
    ControllerRun {
        name: name.to_owned(),
        episodes,
        traces,
    }
}

/// Mean and sample standard deviation of every scalar metric over episodes.
#[derive(Debug, Clone, Serialize)]
pub struct MetricStats {
    pub mean: f64,
    pub sd: f64,
}

/// The JSON entry of one controller.
#[derive(Debug, Clone, Serialize)]
pub struct ControllerReport {
    pub name: String,
    pub summary: serde_json::Map<String, serde_json::Value>,
    pub episodes: Vec<EpisodeMetrics>,
}

pub fn summarise(episodes: &[EpisodeMetrics]) -> Vec<(&'static str, MetricStats)> {
    let Some(first) = episodes.first() else {
        return Vec::new();
    };
    let n = episodes.len() as f64;
    first
        .scalars()
        .iter()
        .enumerate()
        .map(|(i, (name, _))| {
            let xs: Vec<f64> = episodes.iter().map(|e| e.scalars()[i].1).collect();
            let mean = xs.iter().sum::<f64>() / n;
            let sd = if xs.len() > 1 {
                (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
            } else {
                0.0
            };
            (*name, MetricStats { mean, sd })
        })
        .collect()
}

impl ControllerRun {
    pub fn report(&self) -> ControllerReport {
        let mut summary = serde_json::Map::new();
        for (name, stats) in summarise(&self.episodes) {
            summary.insert(
                name.to_owned(),
                serde_json::to_value(stats).expect("plain numbers serialise"),
            );
        }
        ControllerReport {
            name: self.name.clone(),
            summary,
            episodes: self.episodes.clone(),
        }
    }

    /// The error at every 50 Hz assistance onset (the primary definition of
    /// `ar3n_core::metrics::ONSET_THRESHOLDS`) over all episodes: the paper's Fig. 5.
    pub fn onset_errors(&self) -> Vec<f64> {
        self.episodes
            .iter()
            .flat_map(|e| e.gain_onset_errors_cm[0].iter().copied())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn emken_adapts_from_one_episode_to_the_next() {
        let cfg = Config::default();
        let shapes = vec![Shape::builtin("circle", &cfg).unwrap()];
        let plan = episode_plan(1, 4, 3);
        let mut c = ControllerSpec::Emken.build(&cfg.assist).unwrap();
        let run = run_controller(&cfg, "emken", c.as_mut(), &shapes, &plan);
        // Each episode ran at the κ the rule made of the episodes before it.
        let p = cfg.assist.emken;
        let mut kappa = p.initial_kappa;
        for e in &run.episodes {
            assert!(
                (e.mean_kappa - kappa).abs() < 1e-9,
                "{} vs {kappa}",
                e.mean_kappa
            );
            kappa = p.next(kappa, e.mean_error_cm);
        }
        assert_ne!(run.episodes[0].mean_kappa, run.episodes[3].mean_kappa);
    }

    #[test]
    fn parses_controllers() {
        let rule = |a| ControllerSpec::rule(a).unwrap();
        assert_eq!("none".parse(), Ok(rule(Assistance::None)));
        assert_eq!("er".parse(), Ok(rule(Assistance::ErrorReduction)));
        assert_eq!("const:0.5".parse(), Ok(rule(Assistance::Constant(0.5))));
        assert_eq!(ControllerSpec::rule(Assistance::Policy), None);
        assert_eq!("emken".parse(), Ok(ControllerSpec::Emken));
        assert_eq!(Rule::new(Assistance::Emken), None);
        assert_eq!(
            "policy".parse::<ControllerSpec>(),
            Err(SpecError::UnknownController("policy".into()))
        );
        assert!(matches!(
            "const:1.5".parse::<ControllerSpec>(),
            Err(SpecError::BadGain { .. })
        ));
        assert!(matches!(
            "const:abc".parse::<ControllerSpec>(),
            Err(SpecError::BadGain { .. })
        ));
        assert_eq!(
            "policy:p.onnx".parse(),
            Ok(ControllerSpec::Policy("p.onnx".into()))
        );
        assert!(matches!(
            "pid".parse::<ControllerSpec>(),
            Err(SpecError::UnknownController(_))
        ));
    }

    #[test]
    fn parses_shape_selections() {
        let cfg = Config::default();
        let s: ShapeSelection = "train".parse().unwrap();
        assert_eq!(s.resolve(&cfg).unwrap().len(), 4);
        let s: ShapeSelection = "test,circle".parse().unwrap();
        let names: Vec<_> = s
            .resolve(&cfg)
            .unwrap()
            .into_iter()
            .map(|s| s.name)
            .collect();
        assert_eq!(
            names,
            ["triangle", "spiral", "lissajous", "loops", "circle"]
        );
        assert!("hexagon".parse::<ShapeSelection>().is_err());
        assert!(
            "missing.csv"
                .parse::<ShapeSelection>()
                .unwrap()
                .resolve(&cfg)
                .is_err()
        );
    }

    #[test]
    fn parses_schedules() {
        assert_eq!(
            "schedule:3:0.2".parse(),
            Ok(ControllerSpec::Schedule(Schedule::BEST_SIMPLE))
        );
        for bad in [
            "schedule:3",
            "schedule:x:0.2",
            "schedule:-1:0",
            "schedule:inf:0",
        ] {
            assert!(
                matches!(
                    bad.parse::<ControllerSpec>(),
                    Err(SpecError::BadSchedule(_))
                ),
                "{bad}"
            );
        }
        let s = Schedule::BEST_SIMPLE;
        assert_eq!(
            (s.kappa(0.1), s.kappa(0.3), s.kappa(2.0)),
            (0.0, 0.3 * 3.0 - 0.6, 1.0)
        );
        assert_eq!(s.name().parse(), Ok(ControllerSpec::Schedule(s)));
    }

    #[test]
    fn the_seed_streams_share_no_patient() {
        let mut all = std::collections::BTreeSet::new();
        for k in SeedStream::ALL {
            for seed in 1..=8 {
                for (_, s) in k.plan(4, 500, seed) {
                    assert!(all.insert(s), "{k:?} seed {seed} repeats a patient");
                }
            }
            assert_eq!(k.name().parse(), Ok(k));
        }
        // Nor with `ar3n simulate`'s plan of the same seeds.
        for seed in 1..=8 {
            assert!(
                episode_plan(4, 500, seed)
                    .iter()
                    .all(|(_, s)| !all.contains(s))
            );
        }
    }

    #[test]
    fn plan_cycles_shapes_with_distinct_seeds() {
        let p = episode_plan(4, 10, 1);
        assert_eq!(
            p.iter().map(|x| x.0).collect::<Vec<_>>(),
            [0, 1, 2, 3, 0, 1, 2, 3, 0, 1]
        );
        let mut seeds: Vec<_> = p.iter().map(|x| x.1).collect();
        seeds.sort();
        seeds.dedup();
        assert_eq!(seeds.len(), 10);
        assert_eq!(p, episode_plan(4, 10, 1));
    }

    #[test]
    fn same_plan_same_results_and_traces_per_shape() {
        let cfg = Config::default();
        let shapes = Shape::split(Split::Test, &cfg).unwrap();
        let plan = episode_plan(shapes.len(), 6, 3);
        let mut er = Rule::new(Assistance::ErrorReduction).unwrap();
        let a = run_controller(&cfg, "er", &mut er, &shapes, &plan);
        let b = run_controller(&cfg, "er", &mut er, &shapes, &plan);
        assert_eq!(a.episodes, b.episodes);
        assert!(a.traces.iter().all(Option::is_some));
        assert_eq!(a.episodes[0].shape, "triangle");
        assert_eq!(a.episodes[4].shape, "triangle");
        let summary = a.report().summary;
        assert!(summary.contains_key("mean_error_cm"));
    }
}
