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

    /// The texture turned by `theta` (radians, counter-clockwise in image coordinates: x right,
    /// y down) about `centre`: the content at `x` is at `centre + R (x - centre)`, exactly
    /// (each wave's vector is turned and its phase kept at `centre`), so a turning target's
    /// truth is known at any angle.
    pub fn turned(&self, theta: f64, centre: (f64, f64)) -> Self {
        let (s, c) = theta.sin_cos();
        let waves = self
            .waves
            .iter()
            .map(|&(kx, ky, p, a)| {
                // sin(k . R^-1 (x - centre) + k . centre + p) = sin(R k . x + p'), R k the
                // wave vector turned with the content.
                let (rx, ry) = (c * kx - s * ky, s * kx + c * ky);
                let phase = p + kx * centre.0 + ky * centre.1 - rx * centre.0 - ry * centre.1;
                (rx, ry, phase, a)
            })
            .collect();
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

    /// Renders the texture moved by `(dx, dy)` over the rectangle `(x0, y0, w, h)` into `img`
    /// (frame coordinates), times `gain`. Uses sin(a + b) = sin a cos b + cos a sin b so that
    /// each pixel costs two multiplications per wave instead of a sine.
    #[allow(clippy::too_many_arguments)]
    fn render(
        &self,
        img: &mut ImageF32,
        x0: usize,
        y0: usize,
        w: usize,
        h: usize,
        dx: f64,
        dy: f64,
        gain: f64,
    ) {
        let norm: f64 = self.waves.iter().map(|w| w.3 * w.3).sum::<f64>().sqrt();
        let nw = self.waves.len();
        // Per wave: sin and cos of the x part (with phase) and of the y part.
        let mut sx = vec![0.0f64; nw * w];
        let mut cx = vec![0.0f64; nw * w];
        let mut sy = vec![0.0f64; nw * h];
        let mut cy = vec![0.0f64; nw * h];
        for (i, &(kx, ky, p, a)) in self.waves.iter().enumerate() {
            for c in 0..w {
                let u = kx * ((x0 + c) as f64 - dx) + p;
                sx[i * w + c] = a * u.sin();
                cx[i * w + c] = a * u.cos();
            }
            for r in 0..h {
                let v = ky * ((y0 + r) as f64 - dy);
                sy[i * h + r] = v.sin();
                cy[i * h + r] = v.cos();
            }
        }
        let mut row = vec![0.0f64; w];
        for r in 0..h {
            row.fill(0.0);
            for i in 0..nw {
                let (s_y, c_y) = (sy[i * h + r], cy[i * h + r]);
                let (sxr, cxr) = (&sx[i * w..(i + 1) * w], &cx[i * w..(i + 1) * w]);
                for ((o, a), b) in row.iter_mut().zip(sxr).zip(cxr) {
                    *o += a * c_y + b * s_y;
                }
            }
            for (c, v) in row.iter().enumerate() {
                img.set(x0 + c, y0 + r, ((120.0 + 45.0 * v / norm) * gain) as f32);
            }
        }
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
            let (pw, ph) = (pw.min(w.saturating_sub(px)), ph.min(h.saturating_sub(py)));
            self.render(&mut img, px, py, pw, ph, dx, dy, 1.0);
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
        self.render(&mut img, 0, 0, w, h, dx, dy, gain);
        if noise > 0.0 {
            for v in img.data_mut() {
                let (u1, u2) = (next().max(1e-12), next());
                *v += (noise * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32;
            }
        }
        Frame::from_f32_u8(&img)
    }
}

#[cfg(test)]
mod tests {
    use super::Texture;

    #[test]
    fn a_turned_texture_carries_its_content_to_the_turned_place() {
        let tex = Texture::new(5, 24, 0.8);
        let centre = (40.0, 25.0);
        for theta in [0.0f64, 0.03, -0.2, 1.0] {
            let turned = tex.turned(theta, centre);
            let (s, c) = theta.sin_cos();
            for (x, y) in [(0.0, 0.0), (40.0, 25.0), (57.5, 11.25), (-3.0, 80.0)] {
                let (u, v) = (x - centre.0, y - centre.1);
                let (tx, ty) = (centre.0 + c * u - s * v, centre.1 + s * u + c * v);
                let (a, b) = (tex.at(x, y), turned.at(tx, ty));
                assert!(
                    (a - b).abs() < 1e-9,
                    "theta {theta}, ({x}, {y}): {a} vs {b}"
                );
            }
        }
        // A turn moves content that is not at the centre.
        let turned = tex.turned(0.2, centre);
        assert!((turned.at(0.0, 0.0) - tex.at(0.0, 0.0)).abs() > 1e-3);
    }
}
