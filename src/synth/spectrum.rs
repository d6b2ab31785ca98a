//! Exact band-limited sub-pixel shifts with the Fourier shift theorem.
//!
//! A canvas is transformed once ([`Spectrum::new`]); every shifted copy is then one phase-ramp
//! multiply and one inverse FFT. The canvas is treated as one period of a periodic image, so
//! content leaving one side re-enters on the other: callers build canvases larger than the
//! frame and read only the part that never wraps (or use textures that are periodic on the
//! canvas, for which the wrap is exact).
//!
//! Shifting by `(dx, dy)` moves content towards `+x` / `+y`: the shifted image at `(x, y)` equals
//! the band-limited interpolation of the original at `(x - dx, y - dy)`.

use std::sync::Arc;

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use crate::track::ImageF32;

/// The 2-D spectrum of a real canvas, with the FFT plans needed to shift it.
#[derive(Clone)]
pub struct Spectrum {
    width: usize,
    height: usize,
    /// Row-major `[ky][kx]`, unnormalised forward DFT.
    data: Vec<Complex<f64>>,
    inv_row: Arc<dyn Fft<f64>>,
    inv_col: Arc<dyn Fft<f64>>,
    /// The canvas as represented by `data` (after band-limiting), cached for integer shifts.
    base: ImageF32,
}

impl std::fmt::Debug for Spectrum {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Spectrum")
            .field("width", &self.width)
            .field("height", &self.height)
            .finish_non_exhaustive()
    }
}

/// Signed frequency index of DFT bin `k` of an `n`-point transform, or `None` for the Nyquist
/// bin of an even `n` (its own negative-frequency partner).
fn signed_freq(k: usize, n: usize) -> Option<f64> {
    if 2 * k == n {
        None
    } else if 2 * k < n {
        Some(k as f64)
    } else {
        Some(k as f64 - n as f64)
    }
}

/// Phase factors `exp(-2πi s d / n)` for every bin of an `n`-point transform. The Nyquist bin
/// gets the real `cos(π d)`, the average of the `+n/2` and `-n/2` ramps, so a real image stays
/// real for any `d` (and integer `d` still gives the exact roll, `cos(π d) = (-1)^d`).
fn phase_ramp(n: usize, d: f64) -> Vec<Complex<f64>> {
    (0..n)
        .map(|k| match signed_freq(k, n) {
            Some(s) => Complex::from_polar(1.0, -std::f64::consts::TAU * s * d / n as f64),
            None => Complex::new((std::f64::consts::PI * d).cos(), 0.0),
        })
        .collect()
}

/// Copies column `x` of a row-major `w` x `h` buffer into `col`.
fn gather_column(src: &[Complex<f64>], w: usize, x: usize, col: &mut [Complex<f64>]) {
    for (y, c) in col.iter_mut().enumerate() {
        *c = src[y * w + x];
    }
}

impl Spectrum {
    /// Transforms `img`. With `band_limit_sigma_px = Some(s)` the spectrum is multiplied by a
    /// Gaussian low-pass of standard deviation `s` px (0 = none) and the Nyquist row and column
    /// are zeroed, so shifts are exactly invertible; the cached zero-shift image is then the
    /// band-limited canvas, not `img`. `None` keeps `img` exactly.
    ///
    /// # Panics
    /// When `img` is empty.
    pub fn new(img: &ImageF32, band_limit_sigma_px: Option<f64>) -> Self {
        let (w, h) = (img.width(), img.height());
        assert!(w > 0 && h > 0, "Spectrum::new on an empty image");
        let mut planner = FftPlanner::<f64>::new();
        let fwd_row = planner.plan_fft_forward(w);
        let fwd_col = planner.plan_fft_forward(h);
        let inv_row = planner.plan_fft_inverse(w);
        let inv_col = planner.plan_fft_inverse(h);

        let mut data: Vec<Complex<f64>> = img
            .data()
            .iter()
            .map(|&v| Complex::new(v as f64, 0.0))
            .collect();
        fwd_row.process(&mut data);
        let mut col = vec![Complex::new(0.0, 0.0); h];
        for x in 0..w {
            gather_column(&data, w, x, &mut col);
            fwd_col.process(&mut col);
            for (y, c) in col.iter().enumerate() {
                data[y * w + x] = *c;
            }
        }

        if let Some(sigma) = band_limit_sigma_px {
            let k = -2.0 * std::f64::consts::PI.powi(2) * sigma * sigma;
            let fx: Vec<Option<f64>> = (0..w)
                .map(|kx| signed_freq(kx, w).map(|s| s / w as f64))
                .collect();
            for ky in 0..h {
                let fy = signed_freq(ky, h).map(|s| s / h as f64);
                for (kx, fxv) in fx.iter().enumerate() {
                    let v = &mut data[ky * w + kx];
                    match (fxv, fy) {
                        (Some(a), Some(b)) => *v *= (k * (a * a + b * b)).exp(),
                        _ => *v = Complex::new(0.0, 0.0),
                    }
                }
            }
        }

        let mut spectrum = Self {
            width: w,
            height: h,
            data,
            inv_row,
            inv_col,
            base: ImageF32::new(w, h),
        };
        let mut base = ImageF32::new(w, h);
        spectrum.shifted_uncached(0.0, 0.0, &mut base);
        spectrum.base = base;
        spectrum
    }

    /// Canvas width, px.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Canvas height, px.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The canvas shifted by `(dx_px, dy_px)` (any real values), written to `out` (resized to
    /// the canvas). A zero shift returns the cached canvas without any FFT.
    pub fn shifted(&self, dx_px: f64, dy_px: f64, out: &mut ImageF32) {
        if dx_px == 0.0 && dy_px == 0.0 {
            out.clone_from(&self.base);
        } else {
            self.shifted_uncached(dx_px, dy_px, out);
        }
    }

    fn shifted_uncached(&self, dx_px: f64, dy_px: f64, out: &mut ImageF32) {
        let (w, h) = (self.width, self.height);
        let rx = phase_ramp(w, dx_px);
        let ry = phase_ramp(h, dy_px);
        let mut buf = Vec::with_capacity(w * h);
        for (ky, fy) in ry.iter().enumerate() {
            let row = &self.data[ky * w..(ky + 1) * w];
            buf.extend(row.iter().zip(&rx).map(|(v, fx)| v * fx * fy));
        }
        self.inv_row.process(&mut buf);
        out.resize(w, h);
        let norm = 1.0 / (w * h) as f64;
        let mut col = vec![Complex::new(0.0, 0.0); h];
        let dst = out.data_mut();
        for x in 0..w {
            gather_column(&buf, w, x, &mut col);
            self.inv_col.process(&mut col);
            for (y, c) in col.iter().enumerate() {
                dst[y * w + x] = (c.re * norm) as f32;
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may panic on failure.
mod tests {
    use super::*;
    use crate::track::rng::SplitMix64;

    fn random_image(w: usize, h: usize, seed: u64) -> ImageF32 {
        let mut g = SplitMix64::new(seed);
        let data = (0..w * h).map(|_| g.uniform(0.0, 255.0) as f32).collect();
        ImageF32::from_vec(w, h, data).unwrap()
    }

    fn max_abs_diff(a: &ImageF32, b: &ImageF32) -> f32 {
        assert_eq!((a.width(), a.height()), (b.width(), b.height()));
        a.data()
            .iter()
            .zip(b.data())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn zero_shift_without_band_limit_is_the_image() {
        let img = random_image(24, 18, 1);
        let s = Spectrum::new(&img, None);
        let mut out = ImageF32::default();
        s.shifted(0.0, 0.0, &mut out);
        assert!(max_abs_diff(&img, &out) < 1e-3);
    }

    #[test]
    fn integer_shift_is_a_roll() {
        // Odd and even sizes, so both the Nyquist handling and its absence are exercised.
        for (w, h) in [(32, 20), (27, 15)] {
            let img = random_image(w, h, 2);
            let s = Spectrum::new(&img, None);
            let mut out = ImageF32::default();
            s.shifted(3.0, -2.0, &mut out);
            for y in 0..h {
                for x in 0..w {
                    let sx = (x + w - 3) % w;
                    let sy = (y + 2) % h;
                    let d = (out.get(x, y) - img.get(sx, sy)).abs();
                    assert!(d < 1e-3, "({x},{y}) differs by {d}");
                }
            }
        }
    }

    #[test]
    fn sub_pixel_shift_round_trips() {
        let img = random_image(48, 40, 3);
        let s = Spectrum::new(&img, Some(0.0));
        let mut base = ImageF32::default();
        s.shifted(0.0, 0.0, &mut base);
        let mut there = ImageF32::default();
        s.shifted(3.25, -1.5, &mut there);
        // A real shift changes the samples.
        assert!(max_abs_diff(&base, &there) > 1.0);
        let back_spec = Spectrum::new(&there, None);
        let mut back = ImageF32::default();
        back_spec.shifted(-3.25, 1.5, &mut back);
        let err = max_abs_diff(&base, &back);
        assert!(err < 1e-3, "round trip error {err}");
    }

    #[test]
    fn half_pixel_shift_of_a_cosine_is_exact() {
        // cos(2π f x) sampled, shifted by 0.5 px, must equal cos(2π f (x - 0.5)).
        let (w, h) = (64, 8);
        let f = 5.0 / w as f64;
        let data = (0..w * h)
            .map(|i| (100.0 + 50.0 * (std::f64::consts::TAU * f * (i % w) as f64).cos()) as f32)
            .collect();
        let img = ImageF32::from_vec(w, h, data).unwrap();
        let s = Spectrum::new(&img, None);
        let mut out = ImageF32::default();
        s.shifted(0.5, 0.0, &mut out);
        for x in 0..w {
            let want = 100.0 + 50.0 * (std::f64::consts::TAU * f * (x as f64 - 0.5)).cos();
            assert!((out.get(x, 3) as f64 - want).abs() < 1e-3);
        }
    }
}
