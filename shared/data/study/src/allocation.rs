//! Randomised allocation in balanced blocks, seeded: every block of `block_size` subjects
//! holds each arm equally often, in an order drawn from the study's seed, so the arms stay
//! balanced however many subjects are enrolled and the next arm cannot be told from the
//! previous ones within a block. The labels themselves are assigned to the assistances by
//! the same seed, so "A" does not always mean the first arm given.

use ar3n_core::rng::derive_seed;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_pcg::Pcg64Mcg;

/// The labels of `n` arms: A, B, C, …
pub fn arm_labels(n: usize) -> Vec<String> {
    (0..n)
        .map(|i| char::from(b'A' + (i % 26) as u8).to_string())
        .collect()
}

#[derive(Debug, Clone, PartialEq)]
pub struct Allocation {
    pub seed: u64,
    pub arms: usize,
    pub block_size: u32,
}

/// An allocation that cannot be made.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AllocationError {
    #[error("a study has 1 to 26 arms, got {0}")]
    Arms(usize),
    #[error("the block size must be a positive multiple of the {arms} arms, got {block_size}")]
    BlockSize { arms: usize, block_size: u32 },
}

impl Allocation {
    /// The block size a study gets when none is given: the smallest multiple of the arms
    /// that is at least 4 (4 for one, two or four arms, 6 for three, 5 for five): small blocks
    /// keep the arms balanced at any time, and a block of at least 4 keeps the next
    /// allocation hard to guess.
    pub fn default_block_size(arms: usize) -> u32 {
        let arms = arms.max(1) as u32;
        4u32.div_ceil(arms) * arms
    }

    /// `block_size` must be a positive multiple of `arms`.
    pub fn new(seed: u64, arms: usize, block_size: u32) -> Result<Allocation, AllocationError> {
        if !(1..=26).contains(&arms) {
            return Err(AllocationError::Arms(arms));
        }
        if block_size == 0 || !(block_size as usize).is_multiple_of(arms) {
            return Err(AllocationError::BlockSize { arms, block_size });
        }
        Ok(Allocation {
            seed,
            arms,
            block_size,
        })
    }

    /// Label → assistance: the assistances given, in an order drawn from the seed.
    pub fn label_arms<A: Clone>(&self, assistances: &[A]) -> Vec<(String, A)> {
        let mut order: Vec<usize> = (0..assistances.len()).collect();
        order.shuffle(&mut Pcg64Mcg::seed_from_u64(derive_seed(
            self.seed,
            u64::MAX,
        )));
        arm_labels(assistances.len())
            .into_iter()
            .zip(order.into_iter().map(|i| assistances[i].clone()))
            .collect()
    }

    /// The arm label of the `index`-th subject enrolled.
    pub fn arm(&self, index: u32) -> String {
        let b = self.block_size;
        let block = index / b;
        let mut slots: Vec<usize> = (0..b as usize).map(|i| i % self.arms).collect();
        slots.shuffle(&mut Pcg64Mcg::seed_from_u64(derive_seed(
            self.seed,
            block as u64,
        )));
        arm_labels(self.arms)[slots[(index % b) as usize]].clone()
    }

    /// The seed of virtual subject `i` of a cohort, the same in every arm (so that each
    /// arm faces the same patients).
    pub fn cohort_seed(&self, i: u32) -> u64 {
        derive_seed(derive_seed(self.seed, 1 << 41), i as u64)
    }

    /// The seed of the `index`-th subject's virtual patient (a live subject ignores it).
    pub fn patient_seed(&self, index: u32) -> u64 {
        derive_seed(derive_seed(self.seed, 1 << 40), index as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_block_fits_the_arms() {
        let got: Vec<u32> = (1..=7).map(Allocation::default_block_size).collect();
        assert_eq!(got, [4, 4, 6, 4, 5, 6, 7]);
        for arms in 1..=26 {
            let b = Allocation::default_block_size(arms);
            assert!(
                Allocation::new(1, arms, b).is_ok(),
                "{arms} arms, block {b}"
            );
        }
    }

    #[test]
    fn every_block_is_balanced_and_the_sequence_depends_on_the_seed() {
        let a = Allocation::new(7, 2, 4).unwrap();
        let seq: Vec<String> = (0..40).map(|i| a.arm(i)).collect();
        for block in seq.chunks(4) {
            assert_eq!(block.iter().filter(|l| *l == "A").count(), 2, "{block:?}");
        }
        // Not one fixed pattern: the blocks differ.
        assert!(seq.chunks(4).any(|b| b != &seq[..4]), "{seq:?}");
        let other: Vec<String> = (0..40)
            .map(|i| Allocation::new(8, 2, 4).unwrap().arm(i))
            .collect();
        assert_ne!(seq, other);
        // Reproducible from the seed alone.
        assert_eq!(seq, (0..40).map(|i| a.arm(i)).collect::<Vec<_>>());
        assert_ne!(a.patient_seed(0), a.patient_seed(1));
    }

    #[test]
    fn labels_hide_the_order_the_arms_were_given_in() {
        let arms = ["er".to_string(), "policy".to_string()];
        let mut first_is_er = 0;
        for seed in 0..200 {
            let l = Allocation::new(seed, 2, 4).unwrap().label_arms(&arms);
            assert_eq!(
                l.iter().map(|(l, _)| l.as_str()).collect::<Vec<_>>(),
                ["A", "B"]
            );
            first_is_er += (l[0].1 == "er") as u32;
        }
        assert!((60..140).contains(&first_is_er), "{first_is_er}");
        assert!(Allocation::new(1, 2, 3).is_err());
        assert!(Allocation::new(1, 0, 4).is_err());
    }
}
