//! The replay buffer: flat f32 rows in a ring, sampled uniformly with replacement.

use rand::Rng;

pub struct ReplayBuffer {
    obs_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    done: Vec<f32>,
}

/// One sampled batch, row-major, ready for `Tensor::from_slice`.
#[derive(Default)]
pub struct Batch {
    pub obs: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub done: Vec<f32>,
}

impl ReplayBuffer {
    /// Rows grow on demand up to `capacity`, so the paper's 10⁶ costs nothing for short runs.
    pub fn new(obs_dim: usize, capacity: usize) -> ReplayBuffer {
        assert!(capacity > 0 && obs_dim > 0);
        ReplayBuffer {
            obs_dim,
            capacity,
            len: 0,
            next: 0,
            obs: Vec::new(),
            next_obs: Vec::new(),
            action: Vec::new(),
            reward: Vec::new(),
            done: Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// `done` is 1 only for a true end of the task (the shape completed); a time limit
    /// bootstraps like any other step.
    pub fn push(&mut self, obs: &[f64], action: f64, reward: f64, next_obs: &[f64], done: bool) {
        debug_assert_eq!(obs.len(), self.obs_dim);
        debug_assert_eq!(next_obs.len(), self.obs_dim);
        let d = self.obs_dim;
        if self.len < self.capacity && self.next == self.len {
            self.obs.extend(obs.iter().map(|&v| v as f32));
            self.next_obs.extend(next_obs.iter().map(|&v| v as f32));
            self.action.push(action as f32);
            self.reward.push(reward as f32);
            self.done.push(if done { 1.0 } else { 0.0 });
            self.len += 1;
        } else {
            let i = self.next;
            for (dst, &src) in self.obs[i * d..(i + 1) * d].iter_mut().zip(obs) {
                *dst = src as f32;
            }
            for (dst, &src) in self.next_obs[i * d..(i + 1) * d].iter_mut().zip(next_obs) {
                *dst = src as f32;
            }
            self.action[i] = action as f32;
            self.reward[i] = reward as f32;
            self.done[i] = if done { 1.0 } else { 0.0 };
        }
        self.next = (self.next + 1) % self.capacity;
    }

    /// Fills `out` with `n` rows drawn uniformly with replacement.
    pub fn sample(&self, rng: &mut impl Rng, n: usize, out: &mut Batch) {
        assert!(!self.is_empty(), "sampling an empty replay buffer");
        let d = self.obs_dim;
        out.obs.clear();
        out.next_obs.clear();
        out.action.clear();
        out.reward.clear();
        out.done.clear();
        for _ in 0..n {
            let i = rng.random_range(0..self.len);
            out.obs.extend_from_slice(&self.obs[i * d..(i + 1) * d]);
            out.next_obs
                .extend_from_slice(&self.next_obs[i * d..(i + 1) * d]);
            out.action.push(self.action[i]);
            out.reward.push(self.reward[i]);
            out.done.push(self.done[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn ring_overwrites_oldest_and_samples_only_stored_rows() {
        let mut b = ReplayBuffer::new(2, 3);
        for i in 0..5 {
            let v = i as f64;
            b.push(&[v, v], v, -v, &[v + 1.0, v + 1.0], i == 4);
        }
        assert_eq!(b.len(), 3);
        // Rows 0 and 1 were overwritten by 3 and 4.
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
        let mut batch = Batch::default();
        b.sample(&mut rng, 200, &mut batch);
        let mut seen = std::collections::BTreeSet::new();
        for k in 0..200 {
            let a = batch.action[k];
            assert_eq!(batch.obs[2 * k], a);
            assert_eq!(batch.next_obs[2 * k], a + 1.0);
            assert_eq!(batch.reward[k], -a);
            assert_eq!(batch.done[k], if a == 4.0 { 1.0 } else { 0.0 });
            seen.insert(a as i32);
        }
        assert_eq!(seen.into_iter().collect::<Vec<_>>(), vec![2, 3, 4]);
    }
}
