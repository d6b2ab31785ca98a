//! Linear filters: separable Gaussian smoothing (the paper's Eq. 1) and the gradient operators.
//!
//! All filters replicate the edge pixel outside the image. Output buffers are caller-owned and
//! resized in place, so a per-frame loop allocates nothing once its buffers have grown.
//!
//! Gradient operators (all normalised so that a linear ramp of slope 1 gives gradient 1):
//! - `central`: `(f(x+1) - f(x-1)) / 2`.
//! - `sobel`: `[-1 0 1] / 2` along the axis times `[1 2 1] / 4` across it.
//! - `scharr`: `[-1 0 1] / 2` along, `[3 10 3] / 16` across (better rotational symmetry).
//! - `central5`: `(-f(x+2) + 8 f(x+1) - 8 f(x-1) + f(x-2)) / 12`, fourth order: its gain at
//!   angular frequency w is `(8 sin w - sin 2w) / 6w`, within 0.3 % of 1 up to w = 0.6 rad/px,
//!   where the 3-tap difference already loses 6 %. The single-solve `lk` method turns any gain
//!   error of the gradient straight into a scale error of the displacement, so this matters.
//! - `spline`: the exact derivative of the cubic B-spline interpolant, i.e. the central
//!   difference of the spline coefficients. Its gain is `3 sin w / (w (2 + cos w))`: 0.14 % low
//!   at 0.7 rad/px, five times better than `central5`.
//! - `sobel2`, the paper's "second-derivative Sobel" variant (Sections 2.4, 2.6 and 3.3). We
//!   read it as follows: the frame is first differentiated with a Gaussian of variance 0.5
//!   (sigma = 0.707 px), giving the images Gx and Gy; Lucas–Kanade is then run on those two
//!   derivative images instead of on the intensities (gradient constancy), and the spatial
//!   gradients the LK system needs are the Sobel derivatives of Gx and Gy, i.e. second
//!   derivatives of the image. The derivative images do not change when the brightness gets an
//!   offset, and their sharper structure is what the paper found to converge on large motion.
//!   [`crate::track::lk`] implements the two-channel system; this module supplies the filters.

use super::image::ImageF32;

/// A normalised 1-D Gaussian kernel of standard deviation `sigma_px`, radius `ceil(3 sigma)`.
/// `sigma_px <= 0` gives the identity kernel `[1]`.
pub fn gaussian_kernel(sigma_px: f32) -> Vec<f32> {
    if sigma_px <= 0.0 || !sigma_px.is_finite() {
        return vec![1.0];
    }
    let r = (3.0 * sigma_px).ceil() as i32;
    let mut k: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma_px * sigma_px)).exp())
        .collect();
    let s: f32 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= s);
    k
}

/// The derivative of a Gaussian of standard deviation `sigma_px`, normalised so that a ramp of
/// slope 1 gives 1 (`sum(-i * k[i]) = 1`).
pub fn gaussian_derivative_kernel(sigma_px: f32) -> Vec<f32> {
    let sigma = sigma_px.max(0.3);
    let r = (3.0 * sigma).ceil().max(1.0) as i32;
    let mut k: Vec<f32> = (-r..=r)
        .map(|i| {
            let x = i as f32;
            -x * (-(x * x) / (2.0 * sigma * sigma)).exp()
        })
        .collect();
    // Correlation convention: out(x) = sum_i k[i] f(x + i - r); a ramp f = x gives sum k[i] i.
    let gain: f32 = k
        .iter()
        .enumerate()
        .map(|(i, v)| v * (i as i32 - r) as f32)
        .sum();
    k.iter_mut().for_each(|v| *v /= gain);
    k
}

/// Horizontal correlation with a symmetric-or-not kernel centred on its middle tap.
pub fn correlate_rows(src: &ImageF32, kernel: &[f32], dst: &mut ImageF32) {
    let (w, h) = (src.width(), src.height());
    dst.resize(w, h);
    let r = kernel.len() / 2;
    if w == 0 || h == 0 {
        return;
    }
    for y in 0..h {
        let s = src.row(y);
        let d = dst.row_mut(y);
        // Interior: no clamping, blocks of outputs summed in registers (vectorised).
        if w > 2 * r {
            let n = w - 2 * r;
            correlate_inner(&s[..n + 2 * r], kernel, &mut d[r..r + n]);
        }
        let edge = |x: usize| {
            let mut acc = 0.0f32;
            for (i, kv) in kernel.iter().enumerate() {
                let sx = (x as isize + i as isize - r as isize).clamp(0, w as isize - 1) as usize;
                acc += kv * s[sx];
            }
            acc
        };
        for x in (0..r.min(w)).chain(w.saturating_sub(r).max(r.min(w))..w) {
            d[x] = edge(x);
        }
    }
}

/// Vertical correlation, kernel centred on its middle tap.
pub fn correlate_cols(src: &ImageF32, kernel: &[f32], dst: &mut ImageF32) {
    let (w, h) = (src.width(), src.height());
    dst.resize(w, h);
    let r = kernel.len() / 2;
    if w == 0 || h == 0 {
        return;
    }
    let blocked = w - w % COL_LANES;
    let data = src.data();
    let mut rows = Vec::with_capacity(kernel.len());
    for y in 0..h {
        // The source row of each tap (clamped at the top and bottom edges).
        rows.clear();
        rows.extend((0..kernel.len()).map(|i| {
            let sy = (y as isize + i as isize - r as isize).clamp(0, h as isize - 1) as usize;
            &data[sy * w..(sy + 1) * w]
        }));
        let d = &mut dst.data_mut()[y * w..(y + 1) * w];
        // COL_LANES columns at a time, their sums kept in registers over all taps.
        for x0 in (0..blocked).step_by(COL_LANES) {
            let mut acc = [0.0f32; COL_LANES];
            for (kv, s) in kernel.iter().zip(&rows) {
                for (a, sv) in acc.iter_mut().zip(&s[x0..x0 + COL_LANES]) {
                    *a += kv * sv;
                }
            }
            d[x0..x0 + COL_LANES].copy_from_slice(&acc);
        }
        let d = &mut d[blocked..];
        d.fill(0.0);
        for (kv, s) in kernel.iter().zip(&rows) {
            for (dv, sv) in d.iter_mut().zip(&s[blocked..]) {
                *dv += kv * sv;
            }
        }
    }
}

/// Columns summed at once by [`correlate_cols`] (four SSE vectors).
const COL_LANES: usize = 16;

/// `out[x] = sum_i kernel[i] s[x + i]` (from 0, in tap order) for `x < out.len()`, with
/// `s.len() == out.len() + kernel.len() - 1`. The outputs are summed 32 at a time (then 8,
/// then one by one) in registers over all the taps: each is still `0 + k0 s0 + k1 s1 + ...`
/// in tap order, the same bits as a pass per tap over the whole row, without storing and
/// reloading the row at every tap.
fn correlate_inner(s: &[f32], kernel: &[f32], out: &mut [f32]) {
    let done = correlate_blocks::<32>(s, kernel, out, 0);
    let done = correlate_blocks::<8>(s, kernel, out, done);
    let out = &mut out[done..];
    out.fill(0.0);
    for (i, kv) in kernel.iter().enumerate() {
        for (o, sv) in out.iter_mut().zip(&s[done + i..]) {
            *o += kv * sv;
        }
    }
}

/// [`correlate_inner`] on whole blocks of `L` outputs from `from`; returns where they end.
fn correlate_blocks<const L: usize>(
    s: &[f32],
    kernel: &[f32],
    out: &mut [f32],
    from: usize,
) -> usize {
    let end = from + (out.len() - from) / L * L;
    for x0 in (from..end).step_by(L) {
        let mut acc = [0.0f32; L];
        for (i, kv) in kernel.iter().enumerate() {
            for (a, sv) in acc.iter_mut().zip(&s[x0 + i..x0 + i + L]) {
                *a += kv * sv;
            }
        }
        out[x0..x0 + L].copy_from_slice(&acc);
    }
    end
}

/// Separable filtering: rows with `kx`, then columns with `ky`. `tmp` is scratch.
pub fn separable(src: &ImageF32, kx: &[f32], ky: &[f32], tmp: &mut ImageF32, dst: &mut ImageF32) {
    correlate_rows(src, kx, tmp);
    correlate_cols(tmp, ky, dst);
}

/// Gaussian smoothing with `sigma_px` (0 copies).
pub fn gaussian_blur(src: &ImageF32, sigma_px: f32, tmp: &mut ImageF32, dst: &mut ImageF32) {
    let k = gaussian_kernel(sigma_px);
    separable(src, &k, &k, tmp, dst);
}

/// The along-axis derivative and across-axis smoothing kernels of a gradient operator.
/// `sobel2` returns Sobel's, since it is Sobel applied to derivative images.
pub fn gradient_kernels(op: super::Gradient) -> (&'static [f32], &'static [f32]) {
    use super::Gradient::*;
    const D3: [f32; 3] = [-0.5, 0.0, 0.5];
    const D5: [f32; 5] = [1.0 / 12.0, -8.0 / 12.0, 0.0, 8.0 / 12.0, -1.0 / 12.0];
    const ID: [f32; 1] = [1.0];
    const SOBEL: [f32; 3] = [0.25, 0.5, 0.25];
    const SCHARR: [f32; 3] = [3.0 / 16.0, 10.0 / 16.0, 3.0 / 16.0];
    match op {
        Central | Spline => (&D3, &ID),
        Central5 => (&D5, &ID),
        Sobel | SobelSecond => (&D3, &SOBEL),
        Scharr => (&D3, &SCHARR),
    }
}

/// Gradient images `gx`, `gy` of `src` with operator `op` (for `sobel2`, Sobel).
pub fn gradient(
    src: &ImageF32,
    op: super::Gradient,
    tmp: &mut ImageF32,
    gx: &mut ImageF32,
    gy: &mut ImageF32,
) {
    let (d, s) = gradient_kernels(op);
    if op == super::Gradient::Spline {
        // Central difference of the spline coefficients = the interpolant's exact derivative.
        let mut coeffs = src.clone();
        super::interp::bspline_prefilter(&mut coeffs, &mut Vec::new());
        separable(&coeffs, d, s, tmp, gx);
        separable(&coeffs, s, d, tmp, gy);
        return;
    }
    separable(src, d, s, tmp, gx);
    separable(src, s, d, tmp, gy);
}

/// Variance of the x gradient (`op` after Gaussian smoothing with `sigma_px`) per unit variance
/// of white noise in the image: the sum of the squared taps of the combined kernel, from its
/// response to a unit impulse (so every operator, the spline's prefilter included, is exact).
/// The y gradient's is the same by symmetry.
pub fn gradient_noise_gain(sigma_px: f32, op: super::Gradient) -> f64 {
    let op = if op == super::Gradient::SobelSecond {
        super::Gradient::Sobel
    } else {
        op
    };
    // Far enough from the border for the widest kernel (sigma 10: 31 taps each side) and the
    // spline prefilter's decay (0.268^k).
    let r = (3.0 * sigma_px).ceil() as usize + 24;
    let n = 2 * r + 1;
    let mut img = ImageF32::new(n, n);
    img.set(r, r, 1.0);
    let (mut tmp, mut sm) = (ImageF32::default(), ImageF32::default());
    gaussian_blur(&img, sigma_px, &mut tmp, &mut sm);
    let (mut gx, mut gy) = (ImageF32::default(), ImageF32::default());
    gradient(&sm, op, &mut tmp, &mut gx, &mut gy);
    gx.data().iter().map(|&v| (v as f64) * (v as f64)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::Gradient;

    fn ramp(w: usize, h: usize, a: f32, b: f32) -> ImageF32 {
        let mut im = ImageF32::new(w, h);
        for y in 0..h {
            for x in 0..w {
                im.set(x, y, a * x as f32 + b * y as f32);
            }
        }
        im
    }

    #[test]
    fn gaussian_kernel_is_normalised_and_symmetric() {
        for s in [0.5, 1.0, 2.5] {
            let k = gaussian_kernel(s);
            assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-6);
            for i in 0..k.len() / 2 {
                assert!((k[i] - k[k.len() - 1 - i]).abs() < 1e-7);
            }
        }
        assert_eq!(gaussian_kernel(0.0), vec![1.0]);
    }

    #[test]
    fn every_gradient_operator_has_unit_gain_on_a_ramp() {
        // Wide enough that the spline prefilter's mirror boundary has died out inside.
        let im = ramp(64, 64, 2.0, -3.0);
        let (mut t, mut gx, mut gy) = Default::default();
        for &op in Gradient::ALL {
            gradient(&im, op, &mut t, &mut gx, &mut gy);
            // Away from the replicated border.
            for y in 16..48 {
                for x in 16..48 {
                    assert!(
                        (gx.get(x, y) - 2.0).abs() < 1e-3,
                        "{op} gx {}",
                        gx.get(x, y)
                    );
                    assert!(
                        (gy.get(x, y) + 3.0).abs() < 1e-3,
                        "{op} gy {}",
                        gy.get(x, y)
                    );
                }
            }
        }
        let k = gaussian_derivative_kernel(0.707);
        let mut out = ImageF32::default();
        correlate_rows(&im, &k, &mut out);
        assert!((out.get(8, 5) - 2.0).abs() < 1e-4);
    }

    #[test]
    fn blur_keeps_a_constant_image_and_mean() {
        let mut im = ImageF32::new(9, 7);
        im.data_mut().iter_mut().for_each(|v| *v = 42.0);
        let (mut t, mut o) = Default::default();
        gaussian_blur(&im, 1.5, &mut t, &mut o);
        assert!(o.data().iter().all(|v| (v - 42.0).abs() < 1e-4));
        // A narrow image (narrower than the kernel) still works.
        let im = ramp(3, 2, 1.0, 0.0);
        gaussian_blur(&im, 2.0, &mut t, &mut o);
        assert_eq!(o.width(), 3);
    }

    #[test]
    fn central5_is_more_accurate_than_central_on_a_sine() {
        let w = 64;
        let omega = 0.6f32;
        let mut im = ImageF32::new(w, 1);
        for x in 0..w {
            im.set(x, 0, (omega * x as f32).sin());
        }
        let err = |op| {
            let (mut t, mut gx, mut gy) = Default::default();
            gradient(&im, op, &mut t, &mut gx, &mut gy);
            (10..50)
                .map(|x| (gx.get(x, 0) - omega * (omega * x as f32).cos()).abs())
                .fold(0.0f32, f32::max)
        };
        assert!(err(Gradient::Central5) < 0.2 * err(Gradient::Central));
    }

    #[test]
    fn gradient_noise_gain_matches_the_kernel_taps() {
        // No smoothing, central difference: taps -1/2, 0, 1/2 -> 0.5.
        assert!((gradient_noise_gain(0.0, Gradient::Central) - 0.5).abs() < 1e-6);
        // Scharr: 0.5 x (9 + 100 + 9) / 256.
        let want = 0.5 * 118.0 / 256.0;
        assert!((gradient_noise_gain(0.0, Gradient::Scharr) - want).abs() < 1e-6);
        // Smoothing lowers it (sigma 1: about a tenth of the unsmoothed Scharr's).
        let g1 = gradient_noise_gain(1.0, Gradient::Scharr);
        assert!(g1 < 0.15 * want && g1 > 0.05 * want, "{g1}");
        // The spline's prefilter amplifies the noise.
        assert!(
            gradient_noise_gain(1.0, Gradient::Spline)
                > gradient_noise_gain(1.0, Gradient::Central)
        );
    }

    /// The correlations as they were (one pass per tap over the whole row): the register-
    /// blocked ones must give the same bits.
    fn reference_rows(src: &ImageF32, kernel: &[f32], dst: &mut ImageF32) {
        let (w, h) = (src.width(), src.height());
        dst.resize(w, h);
        let r = kernel.len() / 2;
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0f32;
                for (i, kv) in kernel.iter().enumerate() {
                    let sx = (x as isize + i as isize - r as isize).clamp(0, w as isize - 1);
                    acc += kv * src.get(sx as usize, y);
                }
                dst.set(x, y, acc);
            }
        }
    }

    fn reference_cols(src: &ImageF32, kernel: &[f32], dst: &mut ImageF32) {
        let (w, h) = (src.width(), src.height());
        dst.resize(w, h);
        let r = kernel.len() / 2;
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0f32;
                for (i, kv) in kernel.iter().enumerate() {
                    let sy = (y as isize + i as isize - r as isize).clamp(0, h as isize - 1);
                    acc += kv * src.get(x, sy as usize);
                }
                dst.set(x, y, acc);
            }
        }
    }

    #[test]
    fn blocked_correlations_equal_the_tap_by_tap_sums_bit_for_bit() {
        let mut rng = crate::track::rng::SplitMix64::new(3);
        let kernels = [
            gaussian_kernel(1.0),
            gaussian_kernel(2.5),
            gaussian_derivative_kernel(0.707),
            vec![1.0],
            vec![0.25, 0.5, 0.25],
        ];
        for (w, h) in [
            (1, 1),
            (2, 5),
            (5, 2),
            (7, 9),
            (8, 8),
            (17, 3),
            (23, 40),
            (290, 31),
        ] {
            let mut src = ImageF32::new(w, h);
            for v in src.data_mut() {
                *v = (255.0 * rng.next_f64()) as f32;
            }
            let bits = |i: &ImageF32| i.data().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            for k in &kernels {
                let (mut want, mut got) = (ImageF32::default(), ImageF32::new(2, 2));
                reference_rows(&src, k, &mut want);
                correlate_rows(&src, k, &mut got);
                assert_eq!(bits(&got), bits(&want), "rows {w}x{h}, {} taps", k.len());
                reference_cols(&src, k, &mut want);
                correlate_cols(&src, k, &mut got);
                assert_eq!(bits(&got), bits(&want), "cols {w}x{h}, {} taps", k.len());
            }
        }
    }
}
