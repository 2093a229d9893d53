//! The simulation's portable random number generator.
//!
//! ChaCha8 gives the same stream on every platform; the conversions to floating point are
//! written here (not taken from a distribution crate) so that they can never change under us.

use rand_chacha::rand_core::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Seeded, portable, checkpointable random number generator.
#[derive(Debug, Clone)]
pub struct SimRng {
    inner: ChaCha8Rng,
}

/// Everything needed to restore a [`SimRng`] exactly: seed, stream and word position.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    pub seed: [u8; 32],
    pub stream: u64,
    pub word_pos: u128,
}

impl SimRng {
    /// A generator seeded from a 64-bit seed.
    pub fn from_seed_u64(seed: u64) -> Self {
        Self { inner: ChaCha8Rng::seed_from_u64(seed) }
    }

    /// A uniform number in [0, 1) with 53 random bits.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.inner.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A uniform number in [lo, hi).
    #[inline]
    pub fn uniform_in(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// A uniform integer in [lo, hi] (inclusive), by rejection so that it is unbiased.
    pub fn integer_in(&mut self, lo: u32, hi: u32) -> u32 {
        assert!(lo <= hi, "empty integer range {lo}..={hi}");
        let span = (hi - lo) as u64 + 1;
        let zone = u64::MAX - (u64::MAX % span);
        loop {
            let v = self.inner.next_u64();
            if v < zone {
                return lo + (v % span) as u32;
            }
        }
    }

    /// The generator's complete state, for checkpoints.
    pub fn state(&self) -> RngState {
        RngState {
            seed: self.inner.get_seed(),
            stream: self.inner.get_stream(),
            word_pos: self.inner.get_word_pos(),
        }
    }

    /// Restores a generator from [`SimRng::state`].
    pub fn from_state(state: &RngState) -> Self {
        let mut inner = ChaCha8Rng::from_seed(state.seed);
        inner.set_stream(state.stream);
        inner.set_word_pos(state.word_pos);
        Self { inner }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_round_trip_continues_the_same_stream() {
        let mut a = SimRng::from_seed_u64(42);
        for _ in 0..17 {
            a.uniform();
        }
        let mut b = SimRng::from_state(&a.state());
        for _ in 0..100 {
            assert_eq!(a.uniform().to_bits(), b.uniform().to_bits());
        }
    }

    #[test]
    fn uniform_stays_in_range_and_integers_cover_range() {
        let mut r = SimRng::from_seed_u64(1);
        let mut seen = [false; 3];
        for _ in 0..1000 {
            let u = r.uniform();
            assert!((0.0..1.0).contains(&u));
            seen[(r.integer_in(6, 8) - 6) as usize] = true;
        }
        assert!(seen.iter().all(|&s| s));
    }
}
