//! The one PRNG of the crate (SplitMix64), so every generated image (the synthetic sequences,
//! the test scenes, the demo source, rendered checkerboards) is reproducible bit for bit on
//! every platform, without the `rand` crate. Pure: the state is the caller's.

/// SplitMix64 (Steele, Lea, Flood 2014): 64-bit state, passes BigCrush, trivially seedable.
#[derive(Clone, Debug)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator whose stream is fully determined by `seed`.
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// A generator for item `index` of stream `seed` (e.g. the noise of frame `k`): streams of
    /// neighbouring indices are decorrelated by the output mix.
    pub fn for_item(seed: u64, index: u64) -> Self {
        let mut g = Self::new(seed ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03));
        // Burn one output so that seed 0 / index 0 does not start from a zero state.
        g.next_u64();
        g
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)` with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// A pair of independent standard normal deviates (Box–Muller).
    pub fn normal_pair(&mut self) -> (f64, f64) {
        // 1 - u is in (0, 1], so the logarithm is finite.
        let u1 = 1.0 - self.next_f64();
        let u2 = self.next_f64();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        (r * c, r * s)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may panic on failure.
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_items_differ() {
        let mut g1 = SplitMix64::new(7);
        let mut g2 = SplitMix64::new(7);
        let a: Vec<u64> = (0..4).map(|_| g1.next_u64()).collect();
        let b: Vec<u64> = (0..4).map(|_| g2.next_u64()).collect();
        assert_eq!(a, b);
        assert_ne!(
            SplitMix64::for_item(7, 0).next_u64(),
            SplitMix64::for_item(7, 1).next_u64()
        );
    }

    #[test]
    fn uniform_and_normal_moments() {
        let mut g = SplitMix64::new(42);
        let n = 20_000;
        let mut sum_u = 0.0;
        let mut sum_z = 0.0;
        let mut sum_z2 = 0.0;
        for _ in 0..n {
            let u = g.next_f64();
            assert!((0.0..1.0).contains(&u));
            sum_u += u;
            let (z1, z2) = g.normal_pair();
            sum_z += z1 + z2;
            sum_z2 += z1 * z1 + z2 * z2;
        }
        let mean_u = sum_u / n as f64;
        let mean_z = sum_z / (2 * n) as f64;
        let var_z = sum_z2 / (2 * n) as f64 - mean_z * mean_z;
        assert!((mean_u - 0.5).abs() < 0.01, "mean_u = {mean_u}");
        assert!(mean_z.abs() < 0.02, "mean_z = {mean_z}");
        assert!((var_z - 1.0).abs() < 0.03, "var_z = {var_z}");
    }
}
