//! Image noise and the correlation of the point errors it causes.
//!
//! - [`noise_sigma`]: the standard deviation of the additive noise of an image, estimated
//!   robustly from the residual of a 3x3 Laplacian-difference operator that cancels any locally
//!   linear image (Immerkær 1996, "Fast noise variance estimation"), with the median absolute
//!   value instead of the mean so that edges and texture barely count.
//! - [`mean_correlation`]: the mean correlation between the errors of a target's windows, which
//!   overlap (21 px windows 8 px apart share most of their pixels, hence most of their noise).
//!   The mean of `n` such points is uncertain by `sigma_point * sqrt(rho)`, not
//!   `sigma_point / sqrt(n)`; their scatter around their mean shows only the part that is not
//!   shared, `sigma_point * sqrt(1 - rho)`.

use super::image::ImageF32;

/// Standard deviation of white noise in `img` (grey levels), from the pixels `step` apart in
/// both directions (1 = every pixel). The operator
/// `[1 -2 1; -2 4 -2; 1 -2 1]` is zero on any locally linear image and has gain 6 on white
/// noise; the median of its absolute response is 0.6745 of its standard deviation. Texture
/// and edges raise the estimate only where they are dense; 0 for an image smaller than 3x3.
pub fn noise_sigma(img: &ImageF32, step: usize, buf: &mut Vec<f32>) -> f64 {
    noise_sigma_in(img, (0, 0, img.width(), img.height()), step, buf)
}

/// [`noise_sigma`] over the pixels `x0..x1`, `y0..y1` of `img` (clipped to it): the part of a
/// region that lies inside the frame (the padding outside, repeated edge pixels, has no noise
/// and would pull the median down).
pub fn noise_sigma_in(
    img: &ImageF32,
    rect: (usize, usize, usize, usize),
    step: usize,
    buf: &mut Vec<f32>,
) -> f64 {
    let (x0, y0) = (rect.0, rect.1);
    let (w, h) = (rect.2.min(img.width()), rect.3.min(img.height()));
    buf.clear();
    if w < x0 + 3 || h < y0 + 3 {
        return 0.0;
    }
    let step = step.max(1);
    let mut y = y0 + 1;
    while y + 1 < h {
        let (r0, r1, r2) = (img.row(y - 1), img.row(y), img.row(y + 1));
        let mut x = x0 + 1;
        while x + 1 < w {
            let v = (r0[x - 1] + r0[x + 1] + r2[x - 1] + r2[x + 1])
                - 2.0 * (r0[x] + r2[x] + r1[x - 1] + r1[x + 1])
                + 4.0 * r1[x];
            buf.push(v.abs());
            x += step;
        }
        y += step;
    }
    if buf.is_empty() {
        return 0.0;
    }
    let mid = buf.len() / 2;
    let (_, m, _) = buf.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    *m as f64 / (0.6745 * 6.0)
}

/// A square window: centre (px) and half side (the window is `2 half + 1` px wide).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Window {
    pub x: f64,
    pub y: f64,
    pub half: f64,
}

/// Correlation of the errors of two windows under white noise: the share of their pixels
/// they have in common, each window's side grown by `grow` px (the reach of the noise's own
/// correlation, e.g. from smoothing).
fn window_correlation(a: &Window, b: &Window, grow: f64) -> f64 {
    let (sa, sb) = (2.0 * a.half + 1.0 + grow, 2.0 * b.half + 1.0 + grow);
    let ox = (0.5 * (sa + sb) - (a.x - b.x).abs()).clamp(0.0, sa.min(sb));
    let oy = (0.5 * (sa + sb) - (a.y - b.y).abs()).clamp(0.0, sa.min(sb));
    ox * oy / (sa * sb)
}

/// Mean correlation `rho = (1/n²) Σ_ij rho_ij` between the errors of the windows `wins`
/// (`rho_ii = 1`): the variance of their mean is `rho` times a single window's. `1/n` for
/// windows that share nothing, 1 for one window (or none).
pub fn mean_correlation(wins: impl Iterator<Item = Window> + Clone, grow: f64) -> f64 {
    let mut n = 0usize;
    let mut s = 0.0;
    for (i, a) in wins.clone().enumerate() {
        n += 1;
        s += 1.0;
        for b in wins.clone().skip(i + 1) {
            s += 2.0 * window_correlation(&a, &b, grow);
        }
    }
    if n == 0 {
        1.0
    } else {
        s / (n * n) as f64
    }
}

/// One window for [`NoiseModel::new`]: its centre (integer px of a common image), half side,
/// gradients (row-major, `(2 half + 1)²` each) and inverse normal matrix `[a b; b c]`.
pub struct WindowGradients<'a> {
    pub cx: i64,
    pub cy: i64,
    pub half: usize,
    pub gx: &'a [f32],
    pub gy: &'a [f32],
    pub hinv: [f64; 3],
}

/// A window's `K * g`: origin (x, y), side, and the x and y gradient fields, row-major.
type Field = (i64, i64, usize, Vec<f64>, Vec<f64>);

/// What white noise in the two frames does to the mean displacement of a target's windows,
/// exactly under the linearised LK model.
///
/// A window's LK update is `H⁻¹ Σ_p g_p e_p`, with `g` its gradients, `H = Σ g gᵀ` and `e` the
/// residual noise. The tracker smooths both frames with a Gaussian `K` before LK, so
/// `e = K * n` with `n` white of variance `σ0² + σk²` (frame 0's noise, which every later frame
/// shares, plus the current frame's), and `Σ_p g_p e_p = Σ_q n_q (K * g)_q`. Hence the
/// covariance of windows `i` and `j` is `(σ0² + σk²) Q_ij` with
/// `Q_ij = H_i⁻¹ [Σ_q (K g_i)_q (K g_j)_qᵀ] H_j⁻¹`: the smoothing's correlation of the noise
/// and the overlap of the windows are both in it, nothing is fitted. The mean of the inliers
/// has covariance `(σ0² + σk²) / n² Σ_ij Q_ij`.
#[derive(Clone, Debug, Default)]
pub struct NoiseModel {
    n: usize,
    /// `Q_ij` row-major over the windows, each `[xx, xy, yx, yy]`.
    q: Vec<[f64; 4]>,
    /// The target's recent displacements, for the error inter-coded frames add
    /// ([`CodedMotion`]; kept here, beside the noise, as the other error the windows share).
    pub coded: CodedMotion,
}

/// How many frames back (and, with B-frames, ahead) an inter-coded frame's prediction is
/// assumed to reach: libx264's defaults (3 B-frames, 3 reference pictures) reach 4 frames
/// either way; twice that covers a longer reference list. Without picture types from the
/// decoder, the largest motion over this reach stands for the motion since the picture the
/// frame was predicted from.
pub const CODED_REACH_FRAMES: usize = 8;

/// How long the term of a frame is held, frames: a picture copied while the target holds
/// still (skipped blocks) carries the error of the last moving frame's vectors on until the
/// next key frame or until the coded residual has refined it. On `h264-ip` (steps, then 0.8 s
/// holds) an ok sample 0.103 px off came more than 12 frames into a hold; holding 30 frames
/// (one second at 30 fps, a usual IP-camera key-frame interval) leaves none.
pub const CODED_HOLD_FRAMES: usize = 30;

/// What an inter-frame codec adds to a target's error: a P or B frame is a reference picture
/// moved by motion vectors of quarter-pel precision (H.264, HEVC; VP9 and AV1 go to 1/8 but
/// may code 1/4), so the whole target can be off by the vector's rounding, up to 1/8 px per
/// axis, however well its windows agree. A copy of a picture the target has not moved in is
/// exact; a target moving by `Δ` (per axis) since the reference picture is off by up to
/// `min(|Δ|, 1/8)`, uniformly at worst: a standard error of `min(|Δ|, 1/8) / sqrt(3)` per
/// axis (the coded residual corrects part of it, more at low CRF: the safe side).
#[derive(Clone, Debug, Default)]
pub struct CodedMotion {
    /// The last [`CODED_REACH_FRAMES`] displacements (image motion, camera included), oldest
    /// first, starting with frame 0's zero; empty until the first sample.
    recent: std::collections::VecDeque<(f64, f64)>,
    /// The last [`CODED_HOLD_FRAMES`] frames' terms, of which the largest is claimed.
    held: std::collections::VecDeque<f64>,
}

impl CodedMotion {
    /// The radial standard error (px) the codec adds to the displacement `d` (image motion
    /// since frame 0) whose own standard error is `own` (radial, px), and remembers `d`: the
    /// largest of this frame's and the last [`CODED_HOLD_FRAMES`] frames' terms.
    /// The recent motion `Δ` per axis is the largest difference to the last
    /// [`CODED_REACH_FRAMES`] displacements (frame 0 at first), less what the measurement's
    /// own errors make of a static target (the largest of 8 differences of errors of radial
    /// standard error `own` stays within `2.7 own` per axis in 95 % of frames).
    pub fn sigma(&mut self, d: (f64, f64), own: f64) -> f64 {
        let own = if own.is_finite() { own.max(0.0) } else { 0.0 };
        let mut delta = (0.0f64, 0.0f64);
        if self.recent.is_empty() {
            // Frame 0: the reference, displacement zero by definition.
            self.recent.push_back((0.0, 0.0));
        }
        for p in &self.recent {
            delta.0 = delta.0.max((d.0 - p.0).abs());
            delta.1 = delta.1.max((d.1 - p.1).abs());
        }
        if d.0.is_finite() && d.1.is_finite() {
            if self.recent.len() == CODED_REACH_FRAMES {
                self.recent.pop_front();
            }
            self.recent.push_back(d);
        }
        let slack = 2.7 * own;
        let t = quarter_pel_sigma(((delta.0 - slack).max(0.0), (delta.1 - slack).max(0.0)));
        if self.held.len() == CODED_HOLD_FRAMES {
            self.held.pop_front();
        }
        self.held.push_back(t);
        self.held.iter().copied().fold(0.0, f64::max)
    }
}

/// Radial standard error (px) of a displacement through quarter-pel motion vectors when the
/// target moved by `delta` (per axis, px) since the reference picture: `min(|Δ|, 1/8) /
/// sqrt(3)` per axis (see [`CodedMotion`]); 1/8 px per axis for a motion that is not finite.
pub fn quarter_pel_sigma(delta: (f64, f64)) -> f64 {
    let axis = |v: f64| {
        let v = if v.is_nan() { f64::INFINITY } else { v.abs() };
        v.min(0.125) / 3f64.sqrt()
    };
    axis(delta.0).hypot(axis(delta.1))
}

impl NoiseModel {
    /// Builds `Q` for `wins` under smoothing with the Gaussian taps `kernel` (odd length).
    pub fn new(wins: &[WindowGradients<'_>], kernel: &[f32]) -> Self {
        let r = kernel.len() / 2;
        // Each window's K * g on its window grown by the kernel's reach.
        let fields: Vec<Field> = wins
            .iter()
            .map(|w| {
                let side = 2 * w.half + 1;
                let s = side + 2 * r;
                let blur = |g: &[f32]| -> Vec<f64> {
                    let mut a = vec![0.0f64; s * s];
                    for y in 0..side {
                        for x in 0..side {
                            a[(y + r) * s + x + r] =
                                g.get(y * side + x).copied().unwrap_or(0.0) as f64;
                        }
                    }
                    let mut b = vec![0.0f64; s * s];
                    for y in 0..s {
                        for x in 0..s {
                            let mut acc = 0.0;
                            for (k, &kv) in kernel.iter().enumerate() {
                                let xx = x as i64 + k as i64 - r as i64;
                                if (0..s as i64).contains(&xx) {
                                    acc += kv as f64 * a[y * s + xx as usize];
                                }
                            }
                            b[y * s + x] = acc;
                        }
                    }
                    for y in 0..s {
                        for x in 0..s {
                            let mut acc = 0.0;
                            for (k, &kv) in kernel.iter().enumerate() {
                                let yy = y as i64 + k as i64 - r as i64;
                                if (0..s as i64).contains(&yy) {
                                    acc += kv as f64 * b[yy as usize * s + x];
                                }
                            }
                            a[y * s + x] = acc;
                        }
                    }
                    a
                };
                let x0 = w.cx - (w.half + r) as i64;
                let y0 = w.cy - (w.half + r) as i64;
                (x0, y0, s, blur(w.gx), blur(w.gy))
            })
            .collect();
        Self::from_fields(wins, &fields)
    }

    /// `Q` from every window's field (`K * g`, or the channels' sum of them).
    fn from_fields(wins: &[WindowGradients<'_>], fields: &[Field]) -> Self {
        let n = wins.len();
        let mut q = vec![[0.0; 4]; n * n];
        for i in 0..n {
            for j in i..n {
                let (xi, yi, si, ref gxi, ref gyi) = fields[i];
                let (xj, yj, sj, ref gxj, ref gyj) = fields[j];
                let (lx, hx) = (xi.max(xj), (xi + si as i64).min(xj + sj as i64));
                let (ly, hy) = (yi.max(yj), (yi + si as i64).min(yj + sj as i64));
                let mut b = [0.0f64; 4];
                for y in ly..hy {
                    for x in lx..hx {
                        let pi = ((y - yi) as usize) * si + (x - xi) as usize;
                        let pj = ((y - yj) as usize) * sj + (x - xj) as usize;
                        b[0] += gxi[pi] * gxj[pj];
                        b[1] += gxi[pi] * gyj[pj];
                        b[2] += gyi[pi] * gxj[pj];
                        b[3] += gyi[pi] * gyj[pj];
                    }
                }
                let hi = wins[i].hinv;
                let hj = wins[j].hinv;
                let m = |h: [f64; 3]| [h[0], h[1], h[1], h[2]];
                let m = mul(mul(m(hi), b), m(hj));
                q[i * n + j] = m;
                // Q_ji = Q_ijᵀ.
                q[j * n + i] = [m[0], m[2], m[1], m[3]];
            }
        }
        Self {
            n,
            q,
            coded: CodedMotion::default(),
        }
    }

    /// [`NoiseModel::new`] for windows of several channels, each a correlation of the one
    /// smoothed image: `kernels[c]` are the (x, y) taps (odd lengths) that make channel `c`
    /// from the raw frame, smoothing included, and each window's `gx`, `gy` hold its
    /// channels' gradients one after the other (`kernels.len() * (2 half + 1)²` each). A
    /// channel's error is `K_c * n` of the same white noise `n`, so the windows' update
    /// `H⁻¹ Σ_c Σ_p g_cp e_cp` is `H⁻¹ Σ_q n_q Σ_c (K_c ⋆ g_c)_q` (the adjoint of a
    /// correlation, the kernel flipped: a derivative's sign matters across channels).
    pub fn new_channels(wins: &[WindowGradients<'_>], kernels: &[(Vec<f32>, Vec<f32>)]) -> Self {
        let r = kernels
            .iter()
            .map(|(kx, ky)| (kx.len().max(ky.len())) / 2)
            .max()
            .unwrap_or(0);
        let fields: Vec<Field> = wins
            .iter()
            .map(|w| {
                let side = 2 * w.half + 1;
                let s = side + 2 * r;
                let field = |g: &[f32]| -> Vec<f64> {
                    let mut out = vec![0.0f64; s * s];
                    for (c, (kx, ky)) in kernels.iter().enumerate() {
                        let mut a = vec![0.0f64; s * s];
                        for y in 0..side {
                            for x in 0..side {
                                a[(y + r) * s + x + r] =
                                    g.get(c * side * side + y * side + x)
                                        .copied()
                                        .unwrap_or(0.0) as f64;
                            }
                        }
                        // F(q) = Σ_k K[k] g(q - (k - r)): the flipped kernel, along x then y.
                        let pass = |src: &[f64], k: &[f32], along_x: bool| -> Vec<f64> {
                            let rk = (k.len() / 2) as i64;
                            let mut dst = vec![0.0f64; s * s];
                            for y in 0..s {
                                for x in 0..s {
                                    let mut acc = 0.0;
                                    for (i, &kv) in k.iter().enumerate() {
                                        let o = rk - i as i64;
                                        let (xx, yy) = if along_x {
                                            (x as i64 + o, y as i64)
                                        } else {
                                            (x as i64, y as i64 + o)
                                        };
                                        if (0..s as i64).contains(&xx)
                                            && (0..s as i64).contains(&yy)
                                        {
                                            acc += kv as f64 * src[yy as usize * s + xx as usize];
                                        }
                                    }
                                    dst[y * s + x] = acc;
                                }
                            }
                            dst
                        };
                        let b = pass(&a, kx, true);
                        let b = pass(&b, ky, false);
                        for (o, v) in out.iter_mut().zip(b) {
                            *o += v;
                        }
                    }
                    out
                };
                let x0 = w.cx - (w.half + r) as i64;
                let y0 = w.cy - (w.half + r) as i64;
                (x0, y0, s, field(w.gx), field(w.gy))
            })
            .collect();
        Self::from_fields(wins, &fields)
    }

    /// Radial standard error (px) of the mean of the windows marked in `inlier` under white
    /// noise of total variance `var` (grey², both frames); NaN when none is marked or the
    /// mask does not match.
    pub fn sigma_of_mean(&self, inlier: impl Iterator<Item = bool> + Clone, var: f64) -> f64 {
        let idx = || {
            inlier
                .clone()
                .enumerate()
                .filter(|(_, u)| *u)
                .map(|(i, _)| i)
        };
        let k = idx().count();
        if k == 0 || inlier.clone().count() != self.n {
            return f64::NAN;
        }
        let mut tr = 0.0;
        for i in idx() {
            for j in idx() {
                let m = self.q[i * self.n + j];
                tr += m[0] + m[3];
            }
        }
        (var * tr.max(0.0)).sqrt() / k as f64
    }
}

/// Product of two 2x2 matrices, row-major.
fn mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] + a[1] * b[2],
        a[0] * b[1] + a[1] * b[3],
        a[2] * b[0] + a[3] * b[2],
        a[2] * b[1] + a[3] * b[3],
    ]
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may panic on failure.
mod tests {
    use super::*;
    use crate::track::rng::SplitMix64;

    /// One channel through the same symmetric kernel along both axes is the one-image model,
    /// and a channel that is the image's negative (the kernel's sign flipped on one axis)
    /// cancels its twin's error in the channels' sum.
    #[test]
    fn the_channels_model_is_the_one_image_model_for_one_channel() {
        let mut rng = SplitMix64::new(9);
        let side = 7usize;
        let grads = |rng: &mut SplitMix64| -> Vec<f32> {
            (0..side * side)
                .map(|_| rng.uniform(-3.0, 3.0) as f32)
                .collect()
        };
        let (gx1, gy1, gx2, gy2) = (
            grads(&mut rng),
            grads(&mut rng),
            grads(&mut rng),
            grads(&mut rng),
        );
        let wins = [
            WindowGradients {
                cx: 10,
                cy: 10,
                half: 3,
                gx: &gx1,
                gy: &gy1,
                hinv: [0.02, 0.003, 0.03],
            },
            WindowGradients {
                cx: 13,
                cy: 11,
                half: 3,
                gx: &gx2,
                gy: &gy2,
                hinv: [0.025, -0.002, 0.02],
            },
        ];
        let k = crate::track::filter::gaussian_kernel(1.0);
        let one = NoiseModel::new(&wins, &k);
        let chans = NoiseModel::new_channels(&wins, &[(k.clone(), k.clone())]);
        let all = [true, true];
        let (a, b) = (
            one.sigma_of_mean(all.iter().copied(), 2.0),
            chans.sigma_of_mean(all.iter().copied(), 2.0),
        );
        assert!(a > 0.0 && (a - b).abs() < 1e-9 * a, "{a} vs {b}");
        // Two channels with the same gradients, one made with the kernel negated: their
        // errors cancel in the update, so nothing is left.
        let neg: Vec<f32> = k.iter().map(|v| -v).collect();
        let both = |g: &[f32]| [g, g].concat();
        let (bx1, by1, bx2, by2) = (both(&gx1), both(&gy1), both(&gx2), both(&gy2));
        let twins = [
            WindowGradients {
                gx: &bx1,
                gy: &by1,
                ..wins[0]
            },
            WindowGradients {
                gx: &bx2,
                gy: &by2,
                ..wins[1]
            },
        ];
        let cancel = NoiseModel::new_channels(&twins, &[(k.clone(), k.clone()), (neg, k.clone())]);
        let c = cancel.sigma_of_mean(all.iter().copied(), 2.0);
        assert!(c < 1e-9, "{c}");
    }

    /// A smooth textured image (sums of sines) plus white Gaussian noise of `sigma`.
    fn textured(w: usize, h: usize, sigma: f64, seed: u64) -> ImageF32 {
        let mut rng = SplitMix64::new(seed);
        let mut img = ImageF32::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (xf, yf) = (x as f64, y as f64);
                let v = 128.0
                    + 40.0 * (0.11 * xf + 0.3).sin() * (0.07 * yf).cos()
                    + 25.0 * (0.05 * xf - 0.09 * yf).sin()
                    + sigma * rng.normal_pair().0;
                img.set(x, y, v as f32);
            }
        }
        img
    }

    #[test]
    fn noise_estimate_finds_the_added_noise() {
        let mut buf = Vec::new();
        for (sigma, seed) in [(0.5, 1), (1.5, 2), (3.0, 3), (8.0, 4)] {
            let img = textured(160, 120, sigma, seed);
            let est = noise_sigma(&img, 1, &mut buf);
            assert!(
                (est / sigma - 1.0).abs() < 0.12,
                "added {sigma}, estimated {est}"
            );
            // Every second pixel: the same within sampling error.
            let est2 = noise_sigma(&img, 2, &mut buf);
            assert!((est2 / sigma - 1.0).abs() < 0.15, "{sigma} {est2}");
        }
        let noisy = textured(160, 120, 3.0, 3);
        let img_at = |i: &ImageF32, x: usize, y: usize| i.get(x, y);
        // A noise-free smooth image: next to nothing.
        let clean = textured(160, 120, 0.0, 5);
        assert!(noise_sigma(&clean, 1, &mut buf) < 0.1);
        // Too small: no estimate, no panic.
        assert_eq!(noise_sigma(&ImageF32::new(2, 9), 1, &mut buf), 0.0);
        // Only the given part counts: a flat border (padding) does not dilute the estimate.
        let mut padded = ImageF32::new(260, 120);
        for y in 0..120 {
            for x in 0..260 {
                padded.set(x, y, if x < 160 { img_at(&noisy, x, y) } else { 128.0 });
            }
        }
        let inside = noise_sigma_in(&padded, (0, 0, 160, 120), 1, &mut buf);
        assert!((inside / 3.0 - 1.0).abs() < 0.12, "{inside}");
        assert!(noise_sigma(&padded, 1, &mut buf) < 0.5 * inside);
        assert_eq!(
            noise_sigma_in(&padded, (100, 0, 101, 120), 1, &mut buf),
            0.0
        );
    }

    #[test]
    fn overlapping_windows_do_not_average_their_noise() {
        let w = |x: f64, y: f64| Window { x, y, half: 10.0 };
        // Far apart: independent, the mean of n has 1/n of the variance.
        let far: Vec<Window> = (0..4).map(|i| w(100.0 * i as f64, 0.0)).collect();
        assert!((mean_correlation(far.iter().copied(), 0.0) - 0.25).abs() < 1e-12);
        // The same window four times: no averaging at all.
        let same = [w(5.0, 5.0); 4];
        assert!((mean_correlation(same.iter().copied(), 0.0) - 1.0).abs() < 1e-12);
        // Two 21 px windows 7 px apart share two thirds of their pixels.
        let pair = [w(0.0, 0.0), w(7.0, 0.0)];
        let rho = mean_correlation(pair.iter().copied(), 0.0);
        assert!((rho - 0.5 * (1.0 + 14.0 / 21.0)).abs() < 1e-12, "{rho}");
        assert_eq!(mean_correlation(std::iter::empty(), 0.0), 1.0);
    }

    #[test]
    fn a_static_target_gets_no_codec_term_and_a_moving_one_the_quarter_pel_bound() {
        // Static, with measurement noise of 0.01 px radial: within the slack, nothing added.
        let mut m = CodedMotion::default();
        let own = 0.01;
        for k in 0..50 {
            let j = (k as f64 * 0.7).sin() * 0.007;
            assert_eq!(m.sigma((j, -j), own), 0.0, "frame {k}");
        }
        // Moving 0.3 px a frame: the full bound, 1/8 px per axis over sqrt(3).
        let full = (0.125f64 / 3f64.sqrt()) * 2f64.sqrt();
        let mut m = CodedMotion::default();
        for k in 1..30 {
            let d = (0.3 * k as f64, 0.2 * k as f64);
            let s = m.sigma(d, own);
            assert!((s - full).abs() < 1e-12, "frame {k}: {s}");
        }
        // One axis at 0.05 px a frame, the other still: Δ over the reach is at least that.
        let mut m = CodedMotion::default();
        let mut s = 0.0;
        for k in 1..30 {
            s = m.sigma((0.05 * k as f64, 0.0), 0.0);
        }
        assert!((s - 0.125 / 3f64.sqrt()).abs() < 1e-12, "{s}");
        // A move that stops: the term is held, then is gone.
        let mut m = CodedMotion::default();
        let first = m.sigma((0.5, 0.0), 0.0);
        for k in 0..CODED_HOLD_FRAMES - 1 {
            assert_eq!(m.sigma((0.5, 0.0), 0.0), first, "frame {k}");
        }
        for k in CODED_HOLD_FRAMES..CODED_REACH_FRAMES + CODED_HOLD_FRAMES - 1 {
            assert!(m.sigma((0.5, 0.0), 0.0) > 0.0, "frame {k}");
        }
        assert_eq!(m.sigma((0.5, 0.0), 0.0), 0.0);
        // Not finite: the bound, never NaN from the motion.
        assert!((quarter_pel_sigma((f64::NAN, 0.0)) - 0.125 / 3f64.sqrt()).abs() < 1e-12);
        assert_eq!(quarter_pel_sigma((0.0, 0.0)), 0.0);
        let mut m = CodedMotion::default();
        assert!(m.sigma((f64::NAN, 0.0), f64::NAN).is_finite());
    }
}
