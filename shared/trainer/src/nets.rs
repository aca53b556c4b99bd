//! The actor and the twin critics as candle variables.
//!
//! Weights are initialised from the trainer's seeded generator (torch's default
//! U(−1/√in, 1/√in)), never from candle's, so a seed fixes the whole run.

use ar3n_policy::writer::{Dense, Head, Mlp};
use candle_core::{D, DType, Device, Result, Tensor, Var};
use rand::Rng;

/// A network's weights: one candle variable per tensor for the graph, and a host copy
/// that the optimiser and the target update work on directly. At these sizes a tensor
/// operation costs more in dispatch and allocation than in arithmetic, so Adam and
/// Polyak averaging as plain loops over the host copy take a fraction of the time of
/// candle's per-tensor optimiser (measured: see docs/training.md).
pub struct Params {
    vars: Vec<Var>,
    host: Vec<Vec<f32>>,
    shapes: Vec<Vec<usize>>,
}

impl Params {
    /// One tensor per `(shape, bound)`, drawn from U(−bound, bound) in order.
    fn uniform(rng: &mut impl Rng, tensors: &[(Vec<usize>, f32)], dev: &Device) -> Result<Self> {
        let mut p = Params {
            vars: Vec::new(),
            host: Vec::new(),
            shapes: Vec::new(),
        };
        for (shape, bound) in tensors {
            let n: usize = shape.iter().product();
            let data: Vec<f32> = (0..n).map(|_| rng.random_range(-*bound..=*bound)).collect();
            p.vars.push(Var::from_slice(&data, shape.as_slice(), dev)?);
            p.host.push(data);
            p.shapes.push(shape.clone());
        }
        Ok(p)
    }

    fn duplicate(&self) -> Result<Self> {
        Ok(Params {
            vars: self
                .vars
                .iter()
                .map(|v| Var::from_tensor(&v.as_tensor().copy()?))
                .collect::<Result<_>>()?,
            host: self.host.clone(),
            shapes: self.shapes.clone(),
        })
    }

    /// The tensors; `frozen` detaches them from the graph.
    fn views(&self, frozen: bool) -> Vec<Tensor> {
        self.vars
            .iter()
            .map(|v| {
                if frozen {
                    v.as_tensor().detach()
                } else {
                    v.as_tensor().clone()
                }
            })
            .collect()
    }

    /// Copies the host values into the variables.
    fn upload(&self) -> Result<()> {
        for ((v, h), s) in self.vars.iter().zip(&self.host).zip(&self.shapes) {
            v.set(&Tensor::from_slice(h, s.as_slice(), v.device())?)?;
        }
        Ok(())
    }

    /// Polyak averaging toward `online`: θ ← τ θ_online + (1 − τ) θ.
    fn track(&mut self, online: &Params, tau: f32) -> Result<()> {
        for (t, o) in self.host.iter_mut().zip(&online.host) {
            for (t, o) in t.iter_mut().zip(o) {
                *t = tau * o + (1.0 - tau) * *t;
            }
        }
        self.upload()
    }
}

/// Adam (Kingma & Ba, as torch.optim.Adam without weight decay) over a [`Params`]' host copy.
pub struct Adam {
    lr: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    t: i32,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
}

impl Adam {
    pub fn new(p: &Params, lr: f64) -> Adam {
        let zeros = || p.host.iter().map(|h| vec![0.0; h.len()]).collect();
        Adam {
            lr: lr as f32,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            t: 0,
            m: zeros(),
            v: zeros(),
        }
    }

    /// Backpropagates `loss` and steps every tensor of `p` that has a gradient.
    pub fn backward_step(&mut self, p: &mut Params, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.t += 1;
        let c1 = 1.0 - self.beta1.powi(self.t);
        let c2 = 1.0 - self.beta2.powi(self.t);
        for i in 0..p.vars.len() {
            let Some(g) = grads.get(&p.vars[i]) else {
                continue;
            };
            let g = g.flatten_all()?.to_vec1::<f32>()?;
            let (m, v, th) = (&mut self.m[i], &mut self.v[i], &mut p.host[i]);
            for k in 0..g.len() {
                m[k] = self.beta1 * m[k] + (1.0 - self.beta1) * g[k];
                v[k] = self.beta2 * v[k] + (1.0 - self.beta2) * g[k] * g[k];
                th[k] -= self.lr * (m[k] / c1) / ((v[k] / c2).sqrt() + self.eps);
            }
        }
        p.upload()
    }
}

// Biases enter as an outer product with a column of ones rather than a broadcast add:
// the gradient is then a matrix product, where candle's broadcast reduction over the
// batch was the slowest step of the update.

/// Layer sizes `[in, hidden…, out]` as (weight, bias) shapes with torch's bound 1/√in.
fn layer_tensors(
    sizes: &[usize],
    weight: impl Fn(usize, usize) -> Vec<usize>,
    bias: impl Fn(usize) -> Vec<usize>,
) -> Vec<(Vec<usize>, f32)> {
    sizes
        .windows(2)
        .flat_map(|w| {
            let bound = 1.0 / (w[0] as f32).sqrt();
            [(weight(w[0], w[1]), bound), (bias(w[1]), bound)]
        })
        .collect()
}

/// A squashed Gaussian actor: ReLU trunk, one head producing mean and raw log σ.
/// κ = (tanh z + 1) / 2 with z ~ N(mean, σ²).
pub struct Actor {
    /// Weight `[out, in]` (torch layout) and bias `[out]` per layer; the head has out = 2.
    params: Params,
    log_std_min: f32,
    log_std_max: f32,
}

/// A batch of sampled actions.
pub struct ActorSample {
    /// κ ∈ [0, 1], `[B, 1]`.
    pub kappa: Tensor,
    /// log π(κ | s) including the tanh and affine corrections, `[B, 1]`.
    pub log_prob: Tensor,
}

impl Actor {
    pub fn new(
        rng: &mut impl Rng,
        obs_dim: usize,
        hidden: &[usize],
        log_std: (f32, f32),
        dev: &Device,
    ) -> Result<Actor> {
        let mut sizes = vec![obs_dim];
        sizes.extend_from_slice(hidden);
        sizes.push(2);
        let tensors = layer_tensors(&sizes, |i, o| vec![o, i], |o| vec![o]);
        Ok(Actor {
            params: Params::uniform(rng, &tensors, dev)?,
            log_std_min: log_std.0,
            log_std_max: log_std.1,
        })
    }

    pub fn params(&self) -> &Params {
        &self.params
    }

    pub fn params_mut(&mut self) -> &mut Params {
        &mut self.params
    }

    /// A copy of the weights, for [`Actor::restore`].
    pub fn snapshot(&self) -> Vec<Vec<f32>> {
        self.params.host.clone()
    }

    pub fn restore(&mut self, weights: Vec<Vec<f32>>) -> Result<()> {
        assert_eq!(
            weights.len(),
            self.params.host.len(),
            "a snapshot of this actor"
        );
        self.params.host = weights;
        self.params.upload()
    }

    /// Mean and log σ, each `[B, 1]`.
    fn heads(&self, obs: &Tensor) -> Result<(Tensor, Tensor)> {
        let v = self.params.views(false);
        let layers = v.len() / 2;
        let ones = Tensor::ones((obs.dim(0)?, 1), DType::F32, obs.device())?;
        let mut h = obs.clone();
        for i in 0..layers {
            let bias = ones.matmul(&v[2 * i + 1].unsqueeze(0)?)?;
            h = (h.matmul(&v[2 * i].t()?)? + bias)?;
            if i + 1 < layers {
                h = h.relu()?;
            }
        }
        let mean = h.narrow(1, 0, 1)?;
        // CleanRL's bounded log σ: tanh into [min, max].
        let half_span = 0.5 * (self.log_std_max - self.log_std_min) as f64;
        let log_std = ((h.narrow(1, 1, 1)?.tanh()? + 1.0)? * half_span)? + self.log_std_min as f64;
        Ok((mean, log_std?))
    }

    /// Reparameterised samples with the standard normal noise `eps` (`[B, 1]`).
    pub fn sample(&self, obs: &Tensor, eps: &Tensor) -> Result<ActorSample> {
        let (mean, log_std) = self.heads(obs)?;
        let z = (mean + (log_std.exp()? * eps)?)?;
        let y = z.tanh()?;
        let kappa = ((&y * 0.5)? + 0.5)?;
        const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;
        let gauss = ((eps.sqr()? * -0.5)? - &log_std)? - HALF_LN_2PI;
        // dκ/dz = 0.5 (1 − y²); the 1e-6 keeps the log finite at saturation.
        let jac = (((y.sqr()? * -0.5)? + 0.5)? + 1e-6)?.log()?;
        let log_prob = (gauss? - jac)?;
        Ok(ActorSample { kappa, log_prob })
    }

    /// One action for acting in the environment, computed on the host copy of the
    /// weights (a single row through candle costs tens of tensor operations).
    /// Returns (κ, log π(κ)) for the standard normal draw `eps`.
    pub fn act(&self, obs: &[f64], eps: f64, scratch: &mut (Vec<f64>, Vec<f64>)) -> (f64, f64) {
        let (h, next) = scratch;
        h.clear();
        h.extend_from_slice(obs);
        let layers = self.params.host.len() / 2;
        for i in 0..layers {
            let (w, b) = (&self.params.host[2 * i], &self.params.host[2 * i + 1]);
            let inputs = h.len();
            next.clear();
            next.extend(b.iter().enumerate().map(|(o, &bo)| {
                let row = &w[o * inputs..(o + 1) * inputs];
                let y = bo as f64
                    + row
                        .iter()
                        .zip(h.iter())
                        .map(|(&w, &x)| w as f64 * x)
                        .sum::<f64>();
                if i + 1 < layers { y.max(0.0) } else { y }
            }));
            std::mem::swap(h, next);
        }
        let (mean, raw) = (h[0], h[1]);
        let (lo, hi) = (self.log_std_min as f64, self.log_std_max as f64);
        let log_std = lo + 0.5 * (hi - lo) * (raw.tanh() + 1.0);
        let y = (mean + log_std.exp() * eps).tanh();
        let log_prob = -0.5 * eps * eps
            - log_std
            - 0.918_938_533_204_672_8
            - (0.5 * (1.0 - y * y) + 1e-6).ln();
        (0.5 * y + 0.5, log_prob)
    }

    /// The deterministic gain, (tanh(mean) + 1) / 2: what the exported policy computes.
    pub fn kappa(&self, obs: &Tensor) -> Result<Tensor> {
        let (mean, _) = self.heads(obs)?;
        (mean.tanh()? * 0.5)? + 0.5
    }

    /// The deterministic part as an MLP for the ONNX writer (the log σ row is dropped).
    pub fn export(&self) -> Result<Mlp> {
        let host = &self.params.host;
        let layers = host.len() / 2;
        let out = (0..layers)
            .map(|i| {
                let shape = &self.params.shapes[2 * i];
                let (outputs, inputs) = (shape[0], shape[1]);
                let mut weight = host[2 * i].clone();
                let mut bias = host[2 * i + 1].clone();
                let outputs = if i + 1 == layers {
                    weight.truncate(inputs);
                    bias.truncate(1);
                    1
                } else {
                    outputs
                };
                Dense {
                    inputs,
                    outputs,
                    weight,
                    bias,
                }
            })
            .collect();
        Ok(Mlp {
            layers: out,
            head: Head::Kappa,
            metadata: Vec::new(),
        })
    }
}

/// Two Q networks evaluated as one batched network: every weight has a leading
/// dimension of 2, so a forward pass, a backward pass and an optimiser step cost the
/// same number of tensor operations as one critic.
pub struct TwinCritic {
    /// Weight `[2, in, out]` and bias `[2, 1, out]` per layer.
    params: Params,
}

impl TwinCritic {
    pub fn new(rng: &mut impl Rng, in_dim: usize, hidden: &[usize], dev: &Device) -> Result<Self> {
        let mut sizes = vec![in_dim];
        sizes.extend_from_slice(hidden);
        sizes.push(1);
        let tensors = layer_tensors(&sizes, |i, o| vec![2, i, o], |o| vec![2, 1, o]);
        Ok(TwinCritic {
            params: Params::uniform(rng, &tensors, dev)?,
        })
    }

    /// A copy with its own variable (the target networks).
    pub fn duplicate(&self) -> Result<TwinCritic> {
        Ok(TwinCritic {
            params: self.params.duplicate()?,
        })
    }

    pub fn params(&self) -> &Params {
        &self.params
    }

    pub fn params_mut(&mut self) -> &mut Params {
        &mut self.params
    }

    /// Q₁ and Q₂ of (obs, κ), `[2, B, 1]`. With `frozen` the weights are detached, so
    /// gradients flow to the inputs only (the actor's update).
    pub fn q(&self, obs: &Tensor, kappa: &Tensor, frozen: bool) -> Result<Tensor> {
        let v = self.params.views(frozen);
        let layers = v.len() / 2;
        let x = Tensor::cat(&[obs, kappa], D::Minus1)?;
        let mut h = Tensor::stack(&[&x, &x], 0)?;
        let ones = Tensor::ones((2, x.dim(0)?, 1), DType::F32, x.device())?;
        for i in 0..layers {
            let bias = ones.matmul(&v[2 * i + 1])?;
            h = (h.matmul(&v[2 * i])? + bias)?;
            if i + 1 < layers {
                h = h.relu()?;
            }
        }
        Ok(h)
    }

    /// Polyak averaging toward `online`.
    pub fn track(&mut self, online: &TwinCritic, tau: f64) -> Result<()> {
        self.params.track(&online.params, tau as f32)
    }
}

/// A `[rows, cols]` f32 tensor.
pub fn matrix(data: &[f32], rows: usize, cols: usize, dev: &Device) -> Result<Tensor> {
    Tensor::from_slice(data, (rows, cols), dev)
}

pub fn scalar(t: &Tensor) -> Result<f32> {
    t.to_dtype(DType::F32)?.to_scalar::<f32>()
}
