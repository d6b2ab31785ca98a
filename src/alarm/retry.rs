//! Retry delays of a delivery queue: capped exponential backoff (doubling from `initial_s`
//! to `max_s`) with "equal jitter": each delay is drawn uniformly from `[d/2, d]`, so many
//! units whose receiver comes back at the same moment do not retry in lockstep, and a delay
//! is never below half the nominal one.

use std::time::Duration;

use crate::capture::backoff::Backoff;

/// Backoff with jitter; one per sink queue.
#[derive(Clone, Debug)]
pub struct RetryDelay {
    backoff: Backoff,
    rng: u64,
}

impl RetryDelay {
    /// `seed` only varies the jitter (any value works; 0 is replaced).
    pub fn new(initial: Duration, max: Duration, seed: u64) -> Self {
        Self {
            backoff: Backoff::new(initial, max),
            rng: seed | 1,
        }
    }

    /// xorshift64*: plenty for jitter, no dependency.
    fn next_unit(&mut self) -> f64 {
        let mut x = self.rng;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.rng = x;
        (x.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A failed attempt: how long to wait before the next one.
    pub fn failure(&mut self) -> Duration {
        let d = self.backoff.failure();
        d.mul_f64(0.5 + 0.5 * self.next_unit())
    }

    /// A delivery went through: the next failure waits `initial` (jittered) again.
    pub fn success(&mut self) {
        self.backoff.success();
    }

    /// Failures since the last success.
    pub fn failures(&self) -> u32 {
        self.backoff.failures()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delays_double_within_jitter_and_cap() {
        let ms = Duration::from_millis;
        let mut r = RetryDelay::new(ms(100), ms(1000), 42);
        let nominal = [100u64, 200, 400, 800, 1000, 1000, 1000];
        let got: Vec<Duration> = nominal.iter().map(|_| r.failure()).collect();
        for (g, n) in got.iter().zip(nominal) {
            assert!(*g >= ms(n / 2) && *g <= ms(n), "{g:?} vs nominal {n} ms");
        }
        assert_ne!(got[4], got[5], "jittered");
        r.success();
        assert!(r.failure() <= ms(100));
    }
}
