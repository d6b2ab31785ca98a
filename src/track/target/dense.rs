//! Low light: a noise-limited target's displacement refined by a dense fit over its whole
//! region (docs/tracker.md, "Low light: the dense fit"). Inter-coded frames (H.264...) get
//! the same fit for every target: it averages the blocks' own errors (each block's rounded
//! motion vector, its quantised residual) over every pixel of the region once
//! (docs/tracker.md, "What the H.264 error is made of").
//!
//! The windows of a noise-limited region (61 px windows on a 64 to 100 px region) overlap so
//! much that their consensus uses the region's pixels very unevenly: the centre is in every
//! window, the edges in one. The dense fit uses every pixel once: the camera's dense aligner
//! ([`crate::track::camera::DenseCamera`]: inverse-compositional Gauss-Newton on the B-spline
//! interpolant of the smoothed frames, similarity plus gain and offset, Huber weights),
//! applied to the target's own region and warm-started from the windows' result. Its
//! covariance is the block sandwich `H^-1 M H^-1` from the residual of the frame, which holds
//! both frames' noise: frame 0's noise is in every residual as much as the current frame's,
//! so its share of the error (common to all samples of the target) is counted.

// Small matrices read best with indices.
#![allow(clippy::needless_range_loop)]

use crate::track::camera::{DenseCamera, DenseFit};
use crate::track::filter::gaussian_blur;
use crate::track::image::ImageF32;
use crate::track::interp::bspline_prefilter;
use crate::track::{Frame, Roi};

/// A dense fit may move the windows' result by at most this many of the windows' own
/// standard errors (and at least [`MIN_AGREE_PX`]): further means the fit fell into another
/// minimum (a periodic texture, an occluder), and the windows' result is kept.
const AGREE_SIGMAS: f64 = 4.0;
/// The smallest disagreement always accepted, px.
const MIN_AGREE_PX: f64 = 0.05;
/// Share of the region's pixels within Huber's constant below which the fit is not trusted
/// (a Gaussian residual has 82 % within 1.345 sigma).
const MIN_INLIER_SHARE: f64 = 0.6;

/// The frame-0 region of a noise-limited target, prepared for the dense fit.
#[derive(Clone, Debug)]
pub(super) struct DenseTarget {
    cam: DenseCamera,
    /// The region's centre, px (the point a target's displacement is of).
    region_centre: (f64, f64),
    /// `H_c^-1 H_n`: what the noise of frame 0 does to the fit's normal matrix (see
    /// [`Figures::correction`]).
    correction: [[f64; 2]; 2],
    /// Smoothing of the fit, px ([`SMOOTH_FACTORS`]; the aligner holds it, the tests read it).
    #[cfg(test)]
    smooth_px: f32,
}

/// The dense fit's displacement of a frame-0 point and its standard error.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct DenseSample {
    /// Displacement of the point, px.
    pub(super) d: (f64, f64),
    /// Radial 1-sigma standard error of `d`, px.
    pub(super) sigma_px: f64,
}

/// A dense fit whose roll or zoom is at least this many of its standard errors from zero
/// has found the target turning (or scaling) by itself: a noise-limited target has too few
/// windows (one or two 61 px windows) for their similarity to see it, and their mean is the
/// displacement of their centroid, off the centre by the turn (0.3-0.45 px at 2 degrees on a
/// photographic target in low light). The camera's dense fit takes 4.5 for the same test.
pub(super) const TURN_Z: f64 = 5.0;

/// What the dense fit says of a target it finds turning ([`TURN_Z`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct DenseTurn {
    /// The displacement of the region's centre with its standard error.
    pub(super) centre: DenseSample,
    /// The turn, radians (counter-clockwise in the image's x-right, y-down frame, as the
    /// windows' similarity reports it).
    pub(super) rot_rad: f64,
}

impl DenseTarget {
    /// Prepares `roi` of `frame0` for the windows' smoothing `sigma_px`; `noise0_px` is frame
    /// 0's white noise there (grey). `None` when the region has no gradient.
    pub(super) fn new(frame0: &Frame, roi: Roi, sigma_px: f32, noise0_px: f64) -> Option<Self> {
        let (smooth_px, fig) = SMOOTH_FACTORS
            .iter()
            .filter_map(|f| {
                let s = f * sigma_px;
                let fig = figures(frame0, roi, s, noise0_px)?;
                Some((s, fig, fig.predicted_var()?))
            })
            .min_by(|a, b| a.2.total_cmp(&b.2))
            .map(|(s, fig, _)| (s, fig))?;
        let cam = DenseCamera::new(frame0, &[roi], smooth_px)?;
        let correction = fig.correction()?;
        Some(DenseTarget {
            cam,
            region_centre: (
                roi.x as f64 + (roi.w as f64 - 1.0) / 2.0,
                roi.y as f64 + (roi.h as f64 - 1.0) / 2.0,
            ),
            correction,
            #[cfg(test)]
            smooth_px,
        })
    }

    /// Fits `frame` from the windows' result: the displacement `d` of the frame-0 point `at`
    /// and the linear part `(a, b)` of their similarity (zero for a translation). Returns the
    /// fitted displacement of `at` with its standard error, or `None` when the fit fails or
    /// disagrees with the windows by more than their standard error `window_sigma_px` allows.
    pub(super) fn refine(
        &mut self,
        frame: &Frame,
        at: (f64, f64),
        d: (f64, f64),
        ab: (f64, f64),
        window_sigma_px: f64,
        lever_reach_px: f64,
    ) -> Option<(DenseSample, Option<DenseTurn>)> {
        let c = self.cam.centre();
        let (u, v) = (at.0 - c.0, at.1 - c.1);
        // The windows' similarity about `at`, moved to the centre.
        let (a, b) = ab;
        let init = [a, b, d.0 - (a * u - b * v), d.1 - (b * u + a * v)];
        let fit = self.cam.fit(frame, init)?;
        if fit.inlier_share < MIN_INLIER_SHARE {
            return None;
        }
        let s = at_point(&fit, u, v, &self.correction);
        let moved = (s.d.0 - d.0).hypot(s.d.1 - d.1);
        let mut allowed = (AGREE_SIGMAS * window_sigma_px).max(MIN_AGREE_PX);
        // A turn the windows were not solved with (beyond `ab`) moves each window's result by
        // that turn times its lever (the offset of its gradients' weight from its centre,
        // within its half-diagonal `lever_reach_px`): their mean may be that far from the
        // fit's.
        let turning = fit.roll_zoom_z() >= TURN_Z;
        if turning {
            allowed += (fit.p[0] - a).hypot(fit.p[1] - b) * lever_reach_px;
        }
        if moved.is_nan() || moved > allowed || !s.sigma_px.is_finite() {
            return None;
        }
        let turn = turning.then(|| {
            let centre = self.region_centre;
            DenseTurn {
                centre: at_point(&fit, centre.0 - c.0, centre.1 - c.1, &self.correction),
                rot_rad: fit.p[1].atan2(1.0 + fit.p[0]),
            }
        });
        Some((s, turn.filter(|t| t.centre.sigma_px.is_finite())))
    }
}

/// Smoothing of the dense fit, relative to the windows': the candidate whose white-noise
/// error, predicted from frame 0 ([`Figures::predicted_var`]), is least. Fine textures lose
/// more to smoothing than coarse ones (docs/tracker.md, "Low light: the dense fit").
const SMOOTH_FACTORS: [f32; 3] = [0.7, 1.0, 1.4];

/// What frame 0's region says about the dense fit at one smoothing: the template's normal
/// matrix (noise included), the noise's share of it, and the normal matrix of the smoothed
/// gradients the residual's white noise passes through.
#[derive(Clone, Copy, Debug)]
struct Figures {
    /// `sum g g^T` over the region's pixels: `[xx, xy, yy]`.
    hn: [f64; 3],
    /// The noise's share of `hn`'s diagonal, `n sigma0^2 G`, held to two thirds of `hn`'s
    /// smaller eigenvalue.
    q: f64,
    /// `sum (K g)(K g)^T` (`K` the smoothing): `[xx, xy, yy]`.
    m: [f64; 3],
}

impl Figures {
    /// `H_c = H_n - q I`, the texture's own normal matrix; `None` when not positive.
    fn hc(&self) -> Option<[f64; 3]> {
        let c = [self.hn[0] - self.q, self.hn[1], self.hn[2] - self.q];
        (c[0] > 0.0 && c[0] * c[2] - c[1] * c[1] > 0.0).then_some(c)
    }

    /// `A = H_c^-1 H_n = I + q H_c^-1`. The noise of frame 0 is in the template's gradients
    /// too: their normal matrix `H_n` holds, besides the texture's `H_c`, the noise's own
    /// `sigma0^2 G` per pixel (`G` the gain of smoothing, spline prefilter and derivative on
    /// white noise). The fit's error is `(sum (g + dn0) g_true^T)^-1 sum (g + dn0) e`, whose
    /// normal matrix is the texture's alone (the noise's gradients are uncorrelated with the
    /// texture's), while the sandwich covariance is built with `H_n`: the error's
    /// covariance is `A C A^T`. (`dark-10`: `H_n` is about 1.3 times `H_c`.)
    fn correction(&self) -> Option<[[f64; 2]; 2]> {
        let c = self.hc()?;
        let det = c[0] * c[2] - c[1] * c[1];
        let q = self.q;
        Some([
            [1.0 + q * c[2] / det, -q * c[1] / det],
            [-q * c[1] / det, 1.0 + q * c[0] / det],
        ])
    }

    /// The white noise's variance of the fitted shift per unit noise variance in each frame
    /// (radial): `2 tr(H_c^-1 M H_c^-1)`.
    fn predicted_var(&self) -> Option<f64> {
        let c = self.hc()?;
        let det = c[0] * c[2] - c[1] * c[1];
        let inv = [[c[2] / det, -c[1] / det], [-c[1] / det, c[0] / det]];
        let m = [[self.m[0], self.m[1]], [self.m[1], self.m[2]]];
        let mut tr = 0.0;
        for i in 0..2 {
            for j in 0..2 {
                for k in 0..2 {
                    tr += inv[i][j] * m[j][k] * inv[k][i];
                }
            }
        }
        Some(2.0 * tr)
    }
}

/// [`Figures`] of `roi` of `frame0` smoothed with `sigma_px`, frame 0's noise `noise0_px`;
/// `None` when the region has no gradient. The pixels are those the dense aligner uses
/// (its smoothing inside the frame), the gradient its (the spline's derivative).
fn figures(frame0: &Frame, roi: Roi, sigma_px: f32, noise0_px: f64) -> Option<Figures> {
    let r = reach(sigma_px);
    let m = 2 * r + 2;
    let (ox, oy) = (roi.x as i64 - m, roi.y as i64 - m);
    let (w, h) = (
        roi.w as usize + 2 * m as usize,
        roi.h as usize + 2 * m as usize,
    );
    let mut src = ImageF32::default();
    frame0.read_region(ox, oy, w, h, &mut src);
    let coeffs = smoothed_coefficients(&src, sigma_px);
    let (fw, fh) = (frame0.width() as i64, frame0.height() as i64);
    let (mut gxi, mut gyi) = (ImageF32::new(w, h), ImageF32::new(w, h));
    let mut hn = [0.0f64; 3];
    let mut n = 0.0f64;
    for y in roi.y as i64..(roi.y + roi.h) as i64 {
        for x in roi.x as i64..(roi.x + roi.w) as i64 {
            if x < r || y < r || x >= fw - r || y >= fh - r {
                continue;
            }
            let (lx, ly) = ((x - ox) as usize, (y - oy) as usize);
            let (gx, gy) = spline_gradient(&coeffs, lx, ly);
            hn[0] += gx * gx;
            hn[1] += gx * gy;
            hn[2] += gy * gy;
            n += 1.0;
            gxi.set(lx, ly, gx as f32);
            gyi.set(lx, ly, gy as f32);
        }
    }
    if n < 16.0 {
        return None;
    }
    let tr = hn[0] + hn[2];
    let det = hn[0] * hn[2] - hn[1] * hn[1];
    let lmin = 0.5 * tr - (0.25 * tr * tr - det).max(0.0).sqrt();
    if lmin.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return None;
    }
    let q = (n * noise0_px.max(0.0).powi(2) * noise_gain(sigma_px)).min(2.0 / 3.0 * lmin);
    // The residual's noise is `K n`: its score `sum_p g_p (K n)_p = sum_q n_q (K g)_q`.
    let mut tmp = ImageF32::default();
    let (mut kx, mut ky) = (ImageF32::default(), ImageF32::default());
    gaussian_blur(&gxi, sigma_px, &mut tmp, &mut kx);
    gaussian_blur(&gyi, sigma_px, &mut tmp, &mut ky);
    let mut mm = [0.0f64; 3];
    for (a, b) in kx.data().iter().zip(ky.data()) {
        let (a, b) = (*a as f64, *b as f64);
        mm[0] += a * a;
        mm[1] += a * b;
        mm[2] += b * b;
    }
    Some(Figures { hn, q, m: mm })
}

/// Pixels a blur of `sigma_px` reaches, plus one (at least the spline's taps), as the dense
/// aligner reads them.
fn reach(sigma_px: f32) -> i64 {
    if sigma_px > 0.0 {
        ((3.0 * sigma_px).ceil() as i64 + 1).max(3)
    } else {
        3
    }
}

/// `src` smoothed by the Gaussian of `sigma_px` and turned into cubic B-spline coefficients.
fn smoothed_coefficients(src: &ImageF32, sigma_px: f32) -> ImageF32 {
    let (mut tmp, mut out, mut line) = (ImageF32::default(), ImageF32::default(), Vec::new());
    gaussian_blur(src, sigma_px, &mut tmp, &mut out);
    bspline_prefilter(&mut out, &mut line);
    out
}

/// The derivative of the spline interpolant at the knot `(x, y)` of the coefficients `c`
/// (central difference along the axis, `[1, 4, 1] / 6` across it), as the dense aligner
/// takes the template's gradient.
fn spline_gradient(c: &ImageF32, x: usize, y: usize) -> (f64, f64) {
    let at = |dx: i64, dy: i64| c.get((x as i64 + dx) as usize, (y as i64 + dy) as usize) as f64;
    let (mut gx, mut gy) = (0.0, 0.0);
    for (k, wk) in [(-1i64, 1.0 / 6.0), (0, 4.0 / 6.0), (1, 1.0 / 6.0)] {
        gx += wk * 0.5 * (at(1, k) - at(-1, k));
        gy += wk * 0.5 * (at(k, 1) - at(k, -1));
    }
    (gx, gy)
}

/// What unit white noise puts into one axis of the template's gradient, per pixel (grey²/px²
/// per grey²): the sum of the squared taps of smoothing, prefilter and spline derivative,
/// from their response to an impulse.
fn noise_gain(sigma_px: f32) -> f64 {
    let n = 2 * (reach(sigma_px) as usize + 12) + 1;
    let mut img = ImageF32::new(n, n);
    img.data_mut()[(n / 2) * n + n / 2] = 1.0;
    let c = smoothed_coefficients(&img, sigma_px);
    let mut s = 0.0;
    for y in 1..n - 1 {
        for x in 1..n - 1 {
            s += spline_gradient(&c, x, y).0.powi(2);
        }
    }
    s
}

/// The displacement and its radial standard error at the offset `(u, v)` from the fit's
/// centre: `J p` with `J = [[u, -v, 1, 0], [v, u, 0, 1]]`, covariance `A J C Jᵀ Aᵀ` with
/// the noise correction `A` ([`Figures::correction`]).
fn at_point(fit: &DenseFit, u: f64, v: f64, a: &[[f64; 2]; 2]) -> DenseSample {
    let p = fit.p;
    let j = [[u, -v, 1.0, 0.0], [v, u, 0.0, 1.0]];
    let mut d = [0.0; 2];
    let mut c = [[0.0; 2]; 2];
    for r in 0..2 {
        d[r] = (0..4).map(|k| j[r][k] * p[k]).sum();
        for s in 0..2 {
            for x in 0..4 {
                for y in 0..4 {
                    c[r][s] += j[r][x] * fit.cov[x][y] * j[s][y];
                }
            }
        }
    }
    // A C Aᵀ: only its trace is needed.
    let mut var = 0.0;
    for r in 0..2 {
        for x in 0..2 {
            for y in 0..2 {
                var += a[r][x] * c[x][y] * a[r][y];
            }
        }
    }
    DenseSample {
        d: (d[0], d[1]),
        sigma_px: var.max(0.0).sqrt(),
    }
}

#[cfg(test)]
#[path = "dense_tests.rs"]
mod tests;
