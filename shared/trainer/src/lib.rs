//! Soft Actor-Critic on the core environment, with candle on one CPU thread.
//!
//! The environment is `ar3n_core::Env`: the same 1 kHz physics, tracker and assistance
//! law the daemons run, κ held for one 20 ms decision. The actor is a tanh-squashed
//! Gaussian mapped to κ ∈ [0, 1]; its deterministic part is exported through
//! `ar3n_policy::writer`. Semantics follow Stable-Baselines3's SAC with a fixed
//! temperature (the paper's settings); log σ is bounded as in CleanRL.

pub mod buffer;
pub mod nets;

use ar3n_core::rng::derive_seed;
use ar3n_core::{AssistLaw, Config, Env, Shape};
use ar3n_policy::writer::Mlp;
use buffer::{Batch, ReplayBuffer};
use candle_core::{Device, Tensor};
use nets::{Actor, Adam, TwinCritic, matrix, scalar};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// SAC's settings. Defaults are the paper's (3 × 32, lr 1e-5, batch 128, γ = 0.5,
/// α = 0.5, 50K steps) and Stable-Baselines3's for what the paper does not give.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SacParams {
    /// Environment steps (50 Hz decisions). Paper: 50 000.
    pub steps: u64,
    /// Hidden layer widths of the actor and of each critic. Paper: [32, 32, 32].
    pub hidden: Vec<usize>,
    /// Adam learning rate for actor and critics. Paper: 1e-5.
    pub learning_rate: f64,
    /// Paper: 128.
    pub batch_size: usize,
    /// Discount. Paper: 0.5.
    pub gamma: f64,
    /// Entropy temperature α: fixed, or the starting value when `target_entropy` is set.
    /// Paper: 0.5, fixed.
    pub entropy_temperature: f64,
    /// Tune α toward this policy entropy (SAC v2; Stable-Baselines3's `ent_coef="auto"`
    /// uses −1 for one action). Unset: α stays fixed, as in the paper.
    pub target_entropy: Option<f64>,

    /// Target network averaging. SB3: 0.005.
    pub tau: f64,
    /// Replay capacity. SB3: 10⁶.
    pub buffer_size: usize,
    /// Uniformly random κ for this many steps before learning. SB3: 100.
    pub learning_starts: u64,
    /// Environment steps between updates. SB3: 1.
    pub train_freq: u64,
    /// Gradient steps per update. SB3: 1.
    pub gradient_steps: u32,
    /// Bounds of log σ of the pre-squash Gaussian (CleanRL's [−5, 2]).
    pub log_std_min: f32,
    pub log_std_max: f32,
    /// Episodes in the "recent mean reward" of the progress line and curve.
    pub reward_window: usize,
    /// Every this many steps the deterministic policy is scored on validation patients
    /// (seeds of their own, the training shapes in turn); 0: never.
    pub validate_every: u64,
    /// Episodes per validation.
    pub validation_episodes: usize,
    /// Export the best-validating policy instead of the last one (SB3's EvalCallback
    /// with `best_model_save_path`). Needs `validate_every` > 0.
    pub keep_best: bool,
}

impl Default for SacParams {
    fn default() -> Self {
        SacParams {
            steps: 50_000,
            hidden: vec![32, 32, 32],
            learning_rate: 1e-5,
            batch_size: 128,
            gamma: 0.5,
            entropy_temperature: 0.5,
            target_entropy: None,
            tau: 0.005,
            buffer_size: 1_000_000,
            learning_starts: 100,
            train_freq: 1,
            gradient_steps: 1,
            log_std_min: -5.0,
            log_std_max: 2.0,
            reward_window: 10,
            validate_every: 0,
            validation_episodes: 8,
            keep_best: false,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("training setting `{key}`: {why}")]
    Param { key: &'static str, why: String },
    #[error("no training shapes")]
    NoShapes,
    #[error("tensor computation failed: {0}")]
    Candle(#[from] candle_core::Error),
    #[error(
        "training diverged at step {step}: the {what} became non-finite; lower `learning_rate` or check the reward settings"
    )]
    Diverged { step: u64, what: &'static str },
}

impl SacParams {
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |key, why: &str| {
            Err(TrainError::Param {
                key,
                why: why.to_owned(),
            })
        };
        if self.steps == 0 {
            return bad("steps", "must be at least 1");
        }
        if self.hidden.is_empty() || self.hidden.iter().any(|&h| h == 0 || h > 4096) {
            return bad("hidden", "needs one or more widths between 1 and 4096");
        }
        if !(self.learning_rate > 0.0 && self.learning_rate < 1.0) {
            return bad("learning_rate", "must be in (0, 1)");
        }
        if self.batch_size == 0 {
            return bad("batch_size", "must be at least 1");
        }
        if self.target_entropy.is_some_and(|t| !t.is_finite()) {
            return bad("target_entropy", "must be finite");
        }
        if self.target_entropy.is_some() && self.entropy_temperature <= 0.0 {
            return bad(
                "entropy_temperature",
                "must be > 0 when it is tuned (target_entropy)",
            );
        }
        if !(0.0..1.0).contains(&self.gamma) {
            return bad("gamma", "must be in [0, 1)");
        }
        if !(self.entropy_temperature >= 0.0 && self.entropy_temperature.is_finite()) {
            return bad("entropy_temperature", "must be finite and ≥ 0");
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad("tau", "must be in (0, 1]");
        }
        if self.buffer_size == 0 {
            return bad("buffer_size", "must be at least 1");
        }
        if self.train_freq == 0 || self.gradient_steps == 0 {
            return bad(
                "train_freq",
                "train_freq and gradient_steps must be at least 1",
            );
        }
        if !(self.log_std_min < self.log_std_max) {
            return bad("log_std_min", "must be below log_std_max");
        }
        if self.validate_every > 0 && self.validation_episodes == 0 {
            return bad("validation_episodes", "must be at least 1 when validating");
        }
        if self.keep_best && self.validate_every == 0 {
            return bad("keep_best", "needs validate_every > 0");
        }
        if self.reward_window == 0 {
            return bad("reward_window", "must be at least 1");
        }
        Ok(())
    }
}

/// One finished training episode: a row of the learning curve.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CurvePoint {
    /// Environment steps when the episode ended.
    pub step: u64,
    pub episode: u64,
    pub shape: String,
    /// Mean reward per decision of this episode.
    pub mean_reward: f64,
    /// Mean over the last `reward_window` episodes.
    pub recent_mean_reward: f64,
    pub total_reward: f64,
    pub mean_error_cm: f64,
    pub mean_force_n: f64,
    pub mean_kappa: f64,
    /// Mean losses over this episode's updates (NaN before learning starts).
    pub critic_loss: f64,
    pub actor_loss: f64,
    /// Mean of −log π of the actions taken (the entropy the temperature pays for).
    pub entropy: f64,
}

impl CurvePoint {
    pub const CSV_HEADER: &'static str = "step,episode,shape,mean_reward,recent_mean_reward,total_reward,mean_error_cm,mean_force_n,mean_kappa,critic_loss,actor_loss,entropy";

    pub fn csv_row(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            self.step,
            self.episode,
            self.shape,
            self.mean_reward,
            self.recent_mean_reward,
            self.total_reward,
            self.mean_error_cm,
            self.mean_force_n,
            self.mean_kappa,
            self.critic_loss,
            self.actor_loss,
            self.entropy
        )
    }
}

/// What the progress callback sees every `PROGRESS_EVERY` steps and at the end.
#[derive(Debug, Clone)]
pub struct Progress {
    pub step: u64,
    pub steps: u64,
    pub episodes: u64,
    pub steps_per_s: f64,
    pub recent_mean_reward: Option<f64>,
    pub critic_loss: Option<f64>,
}

pub const PROGRESS_EVERY: u64 = 250;

/// The outcome of a run.
pub struct Trained {
    /// The deterministic policy, ready for the ONNX writer.
    pub policy: Mlp,
    pub curve: Vec<CurvePoint>,
    /// Critic loss averaged over each block of `LOSS_BLOCK` updates.
    pub critic_loss_blocks: Vec<f64>,
    pub steps: u64,
    pub updates: u64,
    pub wall_s: f64,
    /// The actor itself (the exported one), to check the export against.
    pub actor: Actor,
    /// The deterministic policy's validation scores over training.
    pub validation: Vec<ValidationPoint>,
    /// The step whose policy was exported.
    pub exported_step: u64,
}

/// One validation of the deterministic policy.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ValidationPoint {
    pub step: u64,
    pub mean_reward: f64,
    pub mean_error_cm: f64,
    pub mean_force_n: f64,
    pub mean_kappa: f64,
}

/// The seed of the validation episode plan (`ar3n_sim::episode_plan`): neither training's
/// nor an evaluation's, and the same for every training seed, so runs of different seeds
/// are validated on the same patients.
pub const VALIDATION_SEED: u64 = 0x7661_6c69_6461_7465;

/// The actor's deterministic gain as an `ar3n_sim` controller.
struct Deterministic<'a> {
    actor: &'a Actor,
    scratch: (Vec<f64>, Vec<f64>),
}

impl ar3n_sim::Controller for Deterministic<'_> {
    fn law(&self, assist: &ar3n_core::AssistParams) -> AssistLaw {
        AssistLaw::proportional(assist)
    }
    fn gain(&mut self, observation: &[f64]) -> f64 {
        self.actor.act(observation, 0.0, &mut self.scratch).0
    }
}

/// Runs the actor's deterministic gain on `episodes` episodes, the shapes in turn.
fn validate(
    cfg: &Config,
    actor: &Actor,
    shapes: &[Shape],
    episodes: usize,
    step: u64,
) -> ValidationPoint {
    let plan = ar3n_sim::episode_plan(shapes.len(), episodes, VALIDATION_SEED);
    let mut c = Deterministic {
        actor,
        scratch: Default::default(),
    };
    let run = ar3n_sim::run_controller(cfg, "validation", &mut c, shapes, &plan);
    let mean = |f: fn(&ar3n_core::EpisodeMetrics) -> f64| {
        run.episodes.iter().map(f).sum::<f64>() / run.episodes.len() as f64
    };
    ValidationPoint {
        step,
        mean_reward: mean(|m| m.mean_reward),
        mean_error_cm: mean(|m| m.mean_error_cm),
        mean_force_n: mean(|m| m.mean_force_n),
        mean_kappa: mean(|m| m.mean_kappa),
    }
}

pub const LOSS_BLOCK: u64 = 500;

/// Seeds of the training episodes: a stream of its own, so training never sees the
/// episodes an evaluation with the same seed number runs.
pub fn training_episode_seed(seed: u64, episode: u64) -> u64 {
    derive_seed(derive_seed(seed, 0x7472_6169_6e69_6e67), episode)
}

struct Updater {
    actor: Actor,
    critic: TwinCritic,
    target: TwinCritic,
    actor_opt: Adam,
    critic_opt: Adam,
    batch: Batch,
    eps: Vec<f32>,
    dev: Device,
    /// log α and its Adam moments (used when α is tuned).
    log_alpha: f64,
    alpha_m: f64,
    alpha_v: f64,
    alpha_t: i32,
}

/// Standard normal draws (Box–Muller) from the trainer's generator.
fn normals(rng: &mut impl Rng, out: &mut Vec<f32>, n: usize) {
    out.clear();
    while out.len() < n {
        let u1: f64 = 1.0 - rng.random::<f64>();
        let u2: f64 = rng.random::<f64>();
        let r = (-2.0 * u1.ln()).sqrt();
        let t = std::f64::consts::TAU * u2;
        out.push((r * t.cos()) as f32);
        if out.len() < n {
            out.push((r * t.sin()) as f32);
        }
    }
}

impl Updater {
    /// One SAC gradient step (critics, then actor on the updated critics, then targets),
    /// as Stable-Baselines3 orders it. Returns (critic loss, actor loss).
    fn update(
        &mut self,
        p: &SacParams,
        buf: &ReplayBuffer,
        rng: &mut impl Rng,
    ) -> candle_core::Result<(f32, f32)> {
        let b = p.batch_size;
        let dim = OBS_DIM;
        buf.sample(rng, b, &mut self.batch);
        let dev = &self.dev;
        let obs = matrix(&self.batch.obs, b, dim, dev)?;
        let next_obs = matrix(&self.batch.next_obs, b, dim, dev)?;
        let action = matrix(&self.batch.action, b, 1, dev)?;
        let reward = matrix(&self.batch.reward, b, 1, dev)?;
        let not_done = matrix(&self.batch.done, b, 1, dev)?.affine(-1.0, 1.0)?;
        let alpha = self.log_alpha.exp();

        normals(rng, &mut self.eps, b);
        let eps_next = matrix(&self.eps, b, 1, dev)?;
        let next = self.actor.sample(&next_obs, &eps_next)?;
        let q_next = self
            .target
            .q(&next_obs, &next.kappa, true)?
            .min_keepdim(0)?
            .squeeze(0)?;
        let soft = (q_next - (next.log_prob * alpha)?)?;
        let y = (reward + ((soft * not_done)? * p.gamma)?)?.detach();

        let q = self.critic.q(&obs, &action, false)?;
        let critic_loss = q.broadcast_sub(&y)?.sqr()?.mean_all()?;
        self.critic_opt
            .backward_step(self.critic.params_mut(), &critic_loss)?;

        normals(rng, &mut self.eps, b);
        let eps_pi = matrix(&self.eps, b, 1, dev)?;
        let pi = self.actor.sample(&obs, &eps_pi)?;
        let q_pi = self
            .critic
            .q(&obs, &pi.kappa, true)?
            .min_keepdim(0)?
            .squeeze(0)?;
        let actor_loss = ((&pi.log_prob * alpha)? - q_pi)?.mean_all()?;
        if let Some(target) = p.target_entropy {
            // SB3: loss = −log α · mean(log π + target); one Adam step on log α.
            let mean_logp = scalar(&pi.log_prob.mean_all()?)? as f64;
            let g = -(mean_logp + target);
            self.alpha_t += 1;
            self.alpha_m = 0.9 * self.alpha_m + 0.1 * g;
            self.alpha_v = 0.999 * self.alpha_v + 0.001 * g * g;
            let m = self.alpha_m / (1.0 - 0.9f64.powi(self.alpha_t));
            let v = self.alpha_v / (1.0 - 0.999f64.powi(self.alpha_t));
            self.log_alpha -= p.learning_rate * m / (v.sqrt() + 1e-8);
        }
        self.actor_opt
            .backward_step(self.actor.params_mut(), &actor_loss)?;

        self.target.track(&self.critic, p.tau)?;
        Ok((scalar(&critic_loss)?, scalar(&actor_loss)?))
    }
}

/// The observation: the 25-sample error history.
pub const OBS_DIM: usize = 25;

/// Trains a policy with `params` on `shapes` (in turn, one patient seed per episode).
///
/// `progress` is called every [`PROGRESS_EVERY`] steps and once at the end.
pub fn train(
    cfg: &Config,
    params: &SacParams,
    shapes: &[Shape],
    seed: u64,
    mut progress: impl FnMut(&Progress),
) -> Result<Trained, TrainError> {
    params.validate()?;
    if shapes.is_empty() {
        return Err(TrainError::NoShapes);
    }
    if cfg.env.history_len != OBS_DIM {
        return Err(TrainError::Param {
            key: "env.history_len",
            why: format!(
                "the policy format takes {OBS_DIM} samples, the configuration has {}",
                cfg.env.history_len
            ),
        });
    }
    let started = Instant::now();
    let dev = Device::Cpu;
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(derive_seed(seed, 0x5ac));
    let actor = Actor::new(
        &mut rng,
        OBS_DIM,
        &params.hidden,
        (params.log_std_min, params.log_std_max),
        &dev,
    )?;
    let critic = TwinCritic::new(&mut rng, OBS_DIM + 1, &params.hidden, &dev)?;
    let target = critic.duplicate()?;
    let mut up = Updater {
        actor_opt: Adam::new(actor.params(), params.learning_rate),
        critic_opt: Adam::new(critic.params(), params.learning_rate),
        actor,
        critic,
        target,
        batch: Batch::default(),
        eps: Vec::with_capacity(params.batch_size),
        dev: dev.clone(),
        log_alpha: params.entropy_temperature.ln(),
        alpha_m: 0.0,
        alpha_v: 0.0,
        alpha_t: 0,
    };
    let mut buf = ReplayBuffer::new(OBS_DIM, params.buffer_size.min(params.steps as usize));

    let law = AssistLaw::proportional(&cfg.assist);
    let mut episode = 0u64;
    let mut env = Env::new(cfg, law, &shapes[0], training_episode_seed(seed, 0));
    let mut obs: Vec<f64> = env.observation().to_vec();
    let mut scratch = (Vec::new(), Vec::new());
    let mut eps1 = Vec::with_capacity(1);

    let mut curve: Vec<CurvePoint> = Vec::new();
    let mut recent: std::collections::VecDeque<f64> = Default::default();
    let mut ep = EpisodeLosses::default();
    let mut blocks = Vec::new();
    let mut block = (0.0f64, 0u64);
    let mut updates = 0u64;
    let mut last_report = (Instant::now(), 0u64);
    let mut rate = 0.0;
    let mut validation = Vec::new();
    let mut best: Option<(f64, u64, Vec<Vec<f32>>)> = None;

    for step in 0..params.steps {
        let kappa = if step < params.learning_starts {
            rng.random::<f64>()
        } else {
            normals(&mut rng, &mut eps1, 1);
            let (kappa, log_prob) = up.actor.act(&obs, eps1[0] as f64, &mut scratch);
            ep.entropy -= log_prob;
            ep.entropy_n += 1;
            kappa
        };
        let out = env.step(kappa);
        let next = env.observation();
        buf.push(&obs, kappa, out.reward, next, out.completed);
        if out.done() {
            let m = env.metrics();
            recent.push_back(m.mean_reward);
            if recent.len() > params.reward_window {
                recent.pop_front();
            }
            curve.push(CurvePoint {
                step: step + 1,
                episode,
                shape: m.shape.clone(),
                mean_reward: m.mean_reward,
                recent_mean_reward: recent.iter().sum::<f64>() / recent.len() as f64,
                total_reward: m.total_reward,
                mean_error_cm: m.mean_error_cm,
                mean_force_n: m.mean_force_n,
                mean_kappa: m.mean_kappa,
                critic_loss: ep.critic / ep.n as f64,
                actor_loss: ep.actor / ep.n as f64,
                entropy: ep.entropy / ep.entropy_n as f64,
            });
            ep = EpisodeLosses::default();
            episode += 1;
            let shape = &shapes[(episode % shapes.len() as u64) as usize];
            obs.clear();
            obs.extend_from_slice(env.reset(shape, training_episode_seed(seed, episode)));
        } else {
            obs.clear();
            obs.extend_from_slice(next);
        }

        if step >= params.learning_starts && (step + 1) % params.train_freq == 0 {
            for _ in 0..params.gradient_steps {
                let (cl, al) = up.update(params, &buf, &mut rng)?;
                if !cl.is_finite() {
                    return Err(TrainError::Diverged {
                        step,
                        what: "critic loss",
                    });
                }
                if !al.is_finite() {
                    return Err(TrainError::Diverged {
                        step,
                        what: "actor loss",
                    });
                }
                ep.critic += cl as f64;
                ep.actor += al as f64;
                ep.n += 1;
                updates += 1;
                block.0 += cl as f64;
                block.1 += 1;
                if block.1 == LOSS_BLOCK {
                    blocks.push(block.0 / block.1 as f64);
                    block = (0.0, 0);
                }
            }
        }

        let done_steps = step + 1;
        if params.validate_every > 0
            && done_steps > params.learning_starts
            && (done_steps % params.validate_every == 0 || done_steps == params.steps)
        {
            let v = validate(
                cfg,
                &up.actor,
                shapes,
                params.validation_episodes,
                done_steps,
            );
            if best.as_ref().is_none_or(|(r, _, _)| v.mean_reward > *r) {
                best = Some((v.mean_reward, done_steps, up.actor.snapshot()));
            }
            validation.push(v);
        }
        if done_steps % PROGRESS_EVERY == 0 || done_steps == params.steps {
            let dt = last_report.0.elapsed().as_secs_f64();
            if dt > 0.0 {
                rate = (done_steps - last_report.1) as f64 / dt;
            }
            last_report = (Instant::now(), done_steps);
            progress(&Progress {
                step: done_steps,
                steps: params.steps,
                episodes: episode,
                steps_per_s: rate,
                recent_mean_reward: curve.last().map(|c| c.recent_mean_reward),
                critic_loss: (ep.n > 0).then(|| ep.critic / ep.n as f64),
            });
        }
    }
    let mut exported_step = params.steps;
    if params.keep_best {
        if let Some((_, step, weights)) = best {
            up.actor.restore(weights)?;
            exported_step = step;
        }
    }
    let mut policy = up.actor.export()?;
    policy.metadata = vec![
        ("ar3n.trainer".into(), "ar3n-trainer SAC".into()),
        ("ar3n.seed".into(), seed.to_string()),
        ("ar3n.steps".into(), exported_step.to_string()),
    ];
    Ok(Trained {
        policy,
        curve,
        critic_loss_blocks: blocks,
        steps: params.steps,
        updates,
        wall_s: started.elapsed().as_secs_f64(),
        actor: up.actor,
        validation,
        exported_step,
    })
}

#[derive(Default)]
struct EpisodeLosses {
    critic: f64,
    actor: f64,
    n: u64,
    entropy: f64,
    entropy_n: u64,
}

/// The actor's deterministic κ for each row of `inputs` (`[N × 25]`), computed by candle:
/// the reference an exported file must match.
pub fn actor_kappa(actor: &Actor, inputs: &[f32]) -> Result<Vec<f32>, TrainError> {
    let n = inputs.len() / OBS_DIM;
    let x = Tensor::from_slice(inputs, (n, OBS_DIM), &Device::Cpu)?;
    Ok(actor.kappa(&x)?.flatten_all()?.to_vec1::<f32>()?)
}
