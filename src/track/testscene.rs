//! Exactly shiftable test scenes for the numeric core's tests and benchmarks: a band-limited random texture
//! (a sum of sinusoids up to 0.9 rad/px) evaluated analytically at any sub-pixel offset, so the
//! true motion is known exactly. The `synth` module makes the realistic sequences; this one keeps
//! `track` testable on its own.

use super::{Frame, ImageF32};

/// A random band-limited texture.
#[derive(Clone, Debug)]
pub struct Texture {
    waves: Vec<(f64, f64, f64, f64)>, // kx, ky, phase, amplitude
}

impl Texture {
    /// `n` sinusoids from `seed`, frequencies up to `max_freq` rad/px.
    pub fn new(seed: u64, n: usize, max_freq: f64) -> Self {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let waves = (0..n)
            .map(|_| {
                let f = max_freq * (0.15 + 0.85 * next().sqrt());
                let a = next() * std::f64::consts::TAU;
                (
                    f * a.cos(),
                    f * a.sin(),
                    next() * std::f64::consts::TAU,
                    0.5 + next(),
                )
            })
            .collect::<Vec<_>>();
        Self { waves }
    }

    /// Value at `(x, y)`, roughly 40..200.
    pub fn at(&self, x: f64, y: f64) -> f64 {
        let norm: f64 = self.waves.iter().map(|w| w.3 * w.3).sum::<f64>().sqrt();
        let v: f64 = self
            .waves
            .iter()
            .map(|&(kx, ky, p, a)| a * (kx * x + ky * y + p).sin())
            .sum();
        120.0 + 45.0 * v / norm
    }

    /// A frame of size `w` x `h`, flat grey except the rectangles in `patches` (x, y, w, h),
    /// which show the texture moved by `(dx, dy)`: cheap to make at 4K for benchmarks, since the
    /// tracker reads only around its targets.
    pub fn sparse_frame(
        &self,
        w: usize,
        h: usize,
        patches: &[(usize, usize, usize, usize)],
        dx: f64,
        dy: f64,
    ) -> Frame {
        let mut img = ImageF32::new(w, h);
        img.data_mut().fill(120.0);
        for &(px, py, pw, ph) in patches {
            for y in py..(py + ph).min(h) {
                for x in px..(px + pw).min(w) {
                    img.set(x, y, self.at(x as f64 - dx, y as f64 - dy) as f32);
                }
            }
        }
        Frame::from_f32_u8(&img)
    }

    /// A `w` x `h` frame of the texture moved by `(dx, dy)` (content at `x` in frame 0 is at
    /// `x + dx`), brightness times `gain`, plus `noise` from `seed`, quantised to 8 bits.
    #[allow(clippy::too_many_arguments)]
    pub fn frame(
        &self,
        w: usize,
        h: usize,
        dx: f64,
        dy: f64,
        gain: f64,
        noise: f64,
        seed: u64,
    ) -> Frame {
        let mut img = ImageF32::new(w, h);
        let mut s = seed.wrapping_mul(0x2545_F491_4F6C_DD1D) | 1;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for y in 0..h {
            for x in 0..w {
                let mut v = self.at(x as f64 - dx, y as f64 - dy) * gain;
                if noise > 0.0 {
                    let (u1, u2) = (next().max(1e-12), next());
                    v += noise * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                }
                img.set(x, y, v as f32);
            }
        }
        Frame::from_f32_u8(&img)
    }
}
