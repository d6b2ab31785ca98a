//! Low light: a noise-limited target's displacement refined by a dense fit over its whole
//! region (docs/tracker.md, "Low light: the dense fit").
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

use crate::track::camera::{DenseCamera, DenseFit};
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
}

/// The dense fit's displacement of a frame-0 point and its standard error.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct DenseSample {
    /// Displacement of the point, px.
    pub(super) d: (f64, f64),
    /// Radial 1-sigma standard error of `d`, px.
    pub(super) sigma_px: f64,
}

impl DenseTarget {
    /// Prepares `roi` of `frame0`, smoothed with `sigma_px` as the windows are; `None` when
    /// the region has no gradient.
    pub(super) fn new(frame0: &Frame, roi: Roi, sigma_px: f32) -> Option<Self> {
        DenseCamera::new(frame0, &[roi], sigma_px).map(|cam| DenseTarget { cam })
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
    ) -> Option<DenseSample> {
        let c = self.cam.centre();
        let (u, v) = (at.0 - c.0, at.1 - c.1);
        // The windows' similarity about `at`, moved to the centre.
        let (a, b) = ab;
        let init = [a, b, d.0 - (a * u - b * v), d.1 - (b * u + a * v)];
        let fit = self.cam.fit(frame, init)?;
        if fit.inlier_share < MIN_INLIER_SHARE {
            return None;
        }
        let s = at_point(&fit, u, v);
        let moved = (s.d.0 - d.0).hypot(s.d.1 - d.1);
        let allowed = (AGREE_SIGMAS * window_sigma_px).max(MIN_AGREE_PX);
        if !(moved <= allowed) || !s.sigma_px.is_finite() {
            return None;
        }
        Some(s)
    }
}

/// The displacement and its radial standard error at the offset `(u, v)` from the fit's
/// centre: `J p` with `J = [[u, -v, 1, 0], [v, u, 0, 1]]`, covariance `J C Jᵀ`.
fn at_point(fit: &DenseFit, u: f64, v: f64) -> DenseSample {
    let p = fit.p;
    let j = [[u, -v, 1.0, 0.0], [v, u, 0.0, 1.0]];
    let mut d = [0.0; 2];
    let mut var = 0.0;
    for (r, jr) in j.iter().enumerate() {
        d[r] = (0..4).map(|k| jr[k] * p[k]).sum();
        for a in 0..4 {
            for b in 0..4 {
                var += jr[a] * fit.cov[a][b] * jr[b];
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
