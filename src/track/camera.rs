//! The camera's own motion per frame, estimated from the points of the reference region(s) as
//! a similarity (roll, zoom, shift) and removed at each target's own position.
//!
//! A roll of 0.15 degree about the frame centre moves a point 200 px from the reference region
//! by 0.5 px more than the reference: a translation alone cannot stand for the camera. The
//! similarity `x' = c + s R(theta) (x - c) + t` about the centroid `c` of the reference points
//! is linear in `a = s cos(theta) - 1`, `b = s sin(theta)`, `t`; about the centroid the normal
//! equations decouple, so the least-squares fit and its covariance are closed-form. The fit is
//! made robust by two rounds of rejecting points beyond three robust standard deviations of
//! the residual. Roll and zoom are kept only when they are significant (beyond three standard
//! errors) or the camera has been seen to roll or zoom lately (the tracker keeps a running
//! share of significant frames): otherwise their noise, multiplied by the distance to a
//! target, would be added to every sample of a camera that only shakes, and a camera that
//! does roll would lose its small rolls (a zoom of 0.03 % dropped is 0.06 px 200 px away).

mod dense;

pub use dense::{DenseCamera, DenseFit};

/// Residual scatter assumed at least, px: neighbouring windows share texture and noise, so
/// their errors are correlated and the fit's own scatter understates them. With 0.002 px a
/// pure shake showed spurious "significant" rolls (the `shake` sequence went from 0.0035 to
/// 0.010 px RMS); 0.01 px keeps it at 0.0027 px and still removes a 0.15-degree roll.
const MIN_SCATTER_PX: f64 = 0.01;
/// A roll or zoom is kept when it is this many standard errors from zero.
const SIGNIFICANT: f64 = 3.0;

/// A point's frame-0 position and its displacement in the current frame, px.
pub type PointPair = ((f64, f64), (f64, f64));

/// One frame's camera motion relative to frame 0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraMotion {
    /// Centre of the similarity: centroid of the reference points in frame 0, px.
    pub centre_px: (f64, f64),
    /// Translation at the centre, px (+x right, +y down).
    pub shift_px: (f64, f64),
    /// Roll, degrees (+ turns +x towards +y); 0 when not significant.
    pub roll_deg: f64,
    /// Scale factor (1 = none); 1 when not significant.
    pub zoom: f64,
    /// Robust RMS of the point residuals after the fit, px.
    pub residual_px: f64,
    /// Points the fit kept.
    pub points: u32,
    /// Points offered to the fit.
    pub offered: u32,
    /// Standard error of one point's displacement (per axis), px.
    pub point_sigma_px: f64,
    /// Sum of the squared distances of the kept points from the centre, px².
    pub spread_px2: f64,
    /// The roll or the zoom of this frame was beyond three standard errors.
    pub significant: bool,
    /// Roll fitted, degrees, whether significant or not.
    pub fitted_roll_deg: f64,
    /// Scale factor fitted, whether significant or not.
    pub fitted_zoom: f64,
    /// The fit was the dense alignment of the reference pixels (else the windows' grid).
    pub dense: bool,
    /// Share of the points (windows' fit) or pixels (dense fit) within the fit's robust
    /// bound.
    pub inlier_share: f64,
    // Similarity coefficients (see the module doc), zero when not significant.
    a: f64,
    b: f64,
    /// Covariance of (a, b, shift x, shift y).
    cov: [[f64; 4]; 4],
}

impl CameraMotion {
    /// No camera motion (what a tracker without a reference region assumes).
    pub fn identity() -> Self {
        CameraMotion {
            centre_px: (0.0, 0.0),
            shift_px: (0.0, 0.0),
            roll_deg: 0.0,
            zoom: 1.0,
            residual_px: 0.0,
            points: 0,
            offered: 0,
            point_sigma_px: 0.0,
            spread_px2: 0.0,
            significant: false,
            fitted_roll_deg: 0.0,
            fitted_zoom: 1.0,
            dense: false,
            inlier_share: 1.0,
            a: 0.0,
            b: 0.0,
            cov: [[0.0; 4]; 4],
        }
    }

    /// The camera motion of a dense fit; `window` is the windows' fit it started from (its
    /// point counts are kept). Roll and zoom are kept as in [`CameraMotion::fit`].
    pub fn from_dense(d: &DenseFit, window: Option<&CameraMotion>, always: bool) -> Self {
        let se_a = d.cov[0][0].max(0.0).sqrt();
        let se_b = d.cov[1][1].max(0.0).sqrt();
        let (fa, fb) = (d.p[0], d.p[1]);
        let significant = fa.abs() > SIGNIFICANT * se_a || fb.abs() > SIGNIFICANT * se_b;
        let a = if always || fa.abs() > SIGNIFICANT * se_a {
            fa
        } else {
            0.0
        };
        let b = if always || fb.abs() > SIGNIFICANT * se_b {
            fb
        } else {
            0.0
        };
        let base = window.copied().unwrap_or_else(Self::identity);
        let points = if window.is_some() { base.points } else { 1 };
        CameraMotion {
            centre_px: d.centre,
            shift_px: (d.p[2], d.p[3]),
            roll_deg: b.atan2(1.0 + a).to_degrees(),
            zoom: ((1.0 + a).powi(2) + b * b).sqrt(),
            residual_px: base.residual_px,
            points,
            offered: if window.is_some() { base.offered } else { 1 },
            point_sigma_px: base.point_sigma_px,
            spread_px2: base.spread_px2,
            significant,
            fitted_roll_deg: fb.atan2(1.0 + fa).to_degrees(),
            fitted_zoom: ((1.0 + fa).powi(2) + fb * fb).sqrt(),
            dense: true,
            inlier_share: d.inlier_share,
            a,
            b,
            cov: d.cov,
        }
    }

    /// This motion with its roll and zoom dropped (kept as fitted in `fitted_*`): when the
    /// windows' fit did not find them significant either. A dense fit's roll is 3 sigma off
    /// zero by chance in about 1 % of the frames of a camera that only shakes (on `shake`,
    /// 200 px away, that raised the largest error from 0.006 to 0.032 px); both fits are
    /// significant by chance together far more rarely.
    pub fn without_roll(mut self) -> Self {
        self.a = 0.0;
        self.b = 0.0;
        self.roll_deg = 0.0;
        self.zoom = 1.0;
        self.significant = false;
        self
    }

    /// The similarity's parameters `[a, b, shift x, shift y]` as kept (see the module doc).
    pub fn params(&self) -> [f64; 4] {
        [self.a, self.b, self.shift_px.0, self.shift_px.1]
    }

    /// Covariance of [`CameraMotion::params`] (of the fitted roll and zoom, also when they
    /// were not kept).
    pub fn covariance(&self) -> [[f64; 4]; 4] {
        self.cov
    }

    /// `[a, b, tx, ty]` of this motion expressed about the point `c` instead of its centre.
    pub fn params_about(&self, c: (f64, f64)) -> [f64; 4] {
        let t = self.displacement_at(c);
        [self.a, self.b, t.0, t.1]
    }

    /// Fits the camera motion to `pairs` of (frame-0 position, displacement), px. With
    /// `always`, the roll and zoom are kept whatever their significance (a camera known to
    /// roll); otherwise only when significant. `None` with fewer than three points left after
    /// rejection.
    pub fn fit(pairs: &[PointPair], buf: &mut Vec<f64>, always: bool) -> Option<Self> {
        let mut keep = vec![true; pairs.len()];
        let mut m = Self::fit_kept(pairs, &keep, true)?;
        for _ in 0..2 {
            buf.clear();
            buf.extend(
                pairs
                    .iter()
                    .zip(&keep)
                    .filter(|(_, k)| **k)
                    .map(|(p, _)| m.residual(p).hypot_tuple()),
            );
            buf.sort_by(f64::total_cmp);
            let med = buf.get(buf.len() / 2).copied().unwrap_or(0.0);
            // Median distance of a 2-D Gaussian residual is 1.18 sigma per axis.
            let thresh = (3.0 * med / 1.18).max(0.05);
            for (k, p) in keep.iter_mut().zip(pairs) {
                *k = m.residual(p).hypot_tuple() <= thresh;
            }
            m = Self::fit_kept(pairs, &keep, true)?;
        }
        let mut m = Self::fit_kept(pairs, &keep, always)?;
        m.offered = pairs.len() as u32;
        m.inlier_share = m.points as f64 / m.offered.max(1) as f64;
        Some(m)
    }

    fn fit_kept(pairs: &[PointPair], keep: &[bool], always: bool) -> Option<Self> {
        let kept = || pairs.iter().zip(keep).filter(|(_, k)| **k).map(|(p, _)| p);
        let n = kept().count();
        if n < 3 {
            return None;
        }
        let nf = n as f64;
        let (mut cx, mut cy, mut tx, mut ty) = (0.0, 0.0, 0.0, 0.0);
        for ((x, y), (dx, dy)) in kept() {
            cx += x;
            cy += y;
            tx += dx;
            ty += dy;
        }
        let (cx, cy, tx, ty) = (cx / nf, cy / nf, tx / nf, ty / nf);
        let (mut suu, mut sa, mut sb) = (0.0, 0.0, 0.0);
        for ((x, y), (dx, dy)) in kept() {
            let (u, v) = (x - cx, y - cy);
            suu += u * u + v * v;
            sa += u * dx + v * dy;
            sb += u * dy - v * dx;
        }
        let (a, b) = if suu > 0.0 {
            (sa / suu, sb / suu)
        } else {
            (0.0, 0.0)
        };
        let mut m = CameraMotion {
            centre_px: (cx, cy),
            shift_px: (tx, ty),
            roll_deg: 0.0,
            zoom: 1.0,
            residual_px: 0.0,
            points: n as u32,
            offered: n as u32,
            point_sigma_px: 0.0,
            spread_px2: suu,
            significant: false,
            fitted_roll_deg: b.atan2(1.0 + a).to_degrees(),
            fitted_zoom: ((1.0 + a).powi(2) + b * b).sqrt(),
            dense: false,
            inlier_share: 1.0,
            a,
            b,
            cov: [[0.0; 4]; 4],
        };
        let ss: f64 = kept()
            .map(|p| {
                let r = m.residual(p);
                r.0 * r.0 + r.1 * r.1
            })
            .sum();
        // Two equations a point, four unknowns.
        let dof = (2 * n).saturating_sub(4).max(1) as f64;
        let sigma = (ss / dof).sqrt().max(MIN_SCATTER_PX);
        m.point_sigma_px = sigma;
        m.residual_px = (ss / (2.0 * nf)).sqrt();
        let se_ab = if suu > 0.0 {
            sigma / suu.sqrt()
        } else {
            f64::INFINITY
        };
        m.significant = a.abs() > SIGNIFICANT * se_ab || b.abs() > SIGNIFICANT * se_ab;
        // About the centroid the four unknowns are uncorrelated.
        let var_ab = if suu > 0.0 {
            sigma * sigma / suu
        } else {
            f64::INFINITY
        };
        let var_t = sigma * sigma / nf;
        m.cov = [
            [var_ab, 0.0, 0.0, 0.0],
            [0.0, var_ab, 0.0, 0.0],
            [0.0, 0.0, var_t, 0.0],
            [0.0, 0.0, 0.0, var_t],
        ];
        if !always && a.abs() <= SIGNIFICANT * se_ab {
            m.a = 0.0;
        }
        if !always && b.abs() <= SIGNIFICANT * se_ab {
            m.b = 0.0;
        }
        let s = ((1.0 + m.a).powi(2) + m.b * m.b).sqrt();
        m.zoom = s;
        m.roll_deg = m.b.atan2(1.0 + m.a).to_degrees();
        Some(m)
    }

    /// Displacement the camera alone gives the frame-0 point `p`, px.
    pub fn displacement_at(&self, p: (f64, f64)) -> (f64, f64) {
        let (u, v) = (p.0 - self.centre_px.0, p.1 - self.centre_px.1);
        (
            self.a * u - self.b * v + self.shift_px.0,
            self.b * u + self.a * v + self.shift_px.1,
        )
    }

    fn residual(&self, (p, d): &PointPair) -> (f64, f64) {
        let c = self.displacement_at(*p);
        (d.0 - c.0, d.1 - c.1)
    }

    /// The displacement of a target in the scene, px: the frame-0 point `p0` is seen at
    /// `p0 + seen`; the camera's motion is undone there.
    pub fn remove(&self, p0: (f64, f64), seen: (f64, f64)) -> (f64, f64) {
        // x_k = c + S (x - c) + t  =>  x = c + S^-1 (x_k - c - t), S = [[1+a, -b], [b, 1+a]].
        let (c, t) = (self.centre_px, self.shift_px);
        let (qx, qy) = (p0.0 + seen.0 - c.0 - t.0, p0.1 + seen.1 - c.1 - t.1);
        let (sa, sb) = (1.0 + self.a, self.b);
        let det = sa * sa + sb * sb;
        let (ux, uy) = ((sa * qx + sb * qy) / det, (-sb * qx + sa * qy) / det);
        (c.0 + ux - p0.0, c.1 + uy - p0.1)
    }

    /// Standard error (radial: the RMS length of the error vector) of the camera's
    /// displacement at the frame-0 point `p`, px: the shift's share plus the roll and zoom's,
    /// which grows with the distance from the centre.
    #[allow(clippy::needless_range_loop)] // A quadratic form over a 4x4 matrix.
    pub fn sigma_at(&self, p: (f64, f64)) -> f64 {
        if self.points == 0 {
            return 0.0;
        }
        let (u, v) = (p.0 - self.centre_px.0, p.1 - self.centre_px.1);
        let c = &self.cov;
        let quad = |j: [f64; 4]| -> f64 {
            let mut s = 0.0;
            for a in 0..4 {
                for b in 0..4 {
                    s += j[a] * c[a][b] * j[b];
                }
            }
            s
        };
        let var = quad([u, -v, 1.0, 0.0]) + quad([v, u, 0.0, 1.0]);
        var.max(0.0).sqrt()
    }
}

trait Hypot {
    fn hypot_tuple(self) -> f64;
}

impl Hypot for (f64, f64) {
    fn hypot_tuple(self) -> f64 {
        self.0.hypot(self.1)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may panic on failure.
mod tests {
    use super::*;

    /// Points on a grid moved by a known similarity about (100, 50), with a little noise.
    fn moved(roll_deg: f64, zoom: f64, t: (f64, f64), noise: f64) -> Vec<PointPair> {
        let mut g = crate::track::rng::SplitMix64::new(5);
        let (c, s) = (
            zoom * roll_deg.to_radians().cos(),
            zoom * roll_deg.to_radians().sin(),
        );
        let mut out = Vec::new();
        for j in 0..6 {
            for i in 0..6 {
                let (x, y) = (80.0 + 8.0 * i as f64, 30.0 + 8.0 * j as f64);
                let (u, v) = (x - 100.0, y - 50.0);
                let (xk, yk) = (100.0 + c * u - s * v + t.0, 50.0 + s * u + c * v + t.1);
                let (n1, n2) = g.normal_pair();
                out.push(((x, y), (xk - x + noise * n1, yk - y + noise * n2)));
            }
        }
        out
    }

    #[test]
    fn a_similarity_comes_back_and_is_removed_far_away() {
        let pairs = moved(0.3, 1.002, (1.5, -0.7), 0.0);
        let m = CameraMotion::fit(&pairs, &mut Vec::new(), false).unwrap();
        assert!((m.roll_deg - 0.3).abs() < 1e-6, "{}", m.roll_deg);
        assert!((m.zoom - 1.002).abs() < 1e-9, "{}", m.zoom);
        // A still point 200 px away: the camera's displacement there is what is seen, and
        // removing it leaves zero.
        let p = (-100.0, 60.0);
        let seen = m.displacement_at(p);
        assert!(seen.0.abs() > 0.5, "{seen:?}");
        let d = m.remove(p, seen);
        assert!(d.0.abs() < 1e-9 && d.1.abs() < 1e-9, "{d:?}");
        // A target that moved by (2, 3) in the scene is seen rolled and zoomed with it.
        let (c, s) = (
            1.002 * 0.3f64.to_radians().cos(),
            1.002 * 0.3f64.to_radians().sin(),
        );
        let q = (p.0 + 2.0 - 100.0, p.1 + 3.0 - 50.0);
        let xk = (
            100.0 + c * q.0 - s * q.1 + 1.5,
            50.0 + s * q.0 + c * q.1 - 0.7,
        );
        let d = m.remove(p, (xk.0 - p.0, xk.1 - p.1));
        assert!(
            (d.0 - 2.0).abs() < 1e-9 && (d.1 - 3.0).abs() < 1e-9,
            "{d:?}"
        );
    }

    #[test]
    fn noise_alone_keeps_a_translation_and_the_sigma_grows_with_distance() {
        let pairs = moved(0.0, 1.0, (0.4, 0.2), 0.01);
        let m = CameraMotion::fit(&pairs, &mut Vec::new(), false).unwrap();
        // 36 points, 0.01 px noise: the roll's standard error is far below 3 sigma of any
        // real roll, and a zero roll is not kept.
        assert_eq!(m.roll_deg, 0.0);
        assert_eq!(m.zoom, 1.0);
        assert!((m.shift_px.0 - 0.4).abs() < 0.01 && (m.shift_px.1 - 0.2).abs() < 0.01);
        let near = m.sigma_at(m.centre_px);
        let far = m.sigma_at((m.centre_px.0 + 200.0, m.centre_px.1));
        assert!(near > 0.0 && far > 5.0 * near, "{near} {far}");
        // Near the centre: the standard error of a mean of 36 points of 0.01 px per axis.
        assert!(
            (near - 0.01 * (2.0f64 / 36.0).sqrt()).abs() < 0.004,
            "{near}"
        );
    }

    #[test]
    fn an_outlier_is_rejected_and_too_few_points_give_none() {
        let mut pairs = moved(0.2, 1.0, (0.0, 0.0), 0.001);
        pairs[3].1 .0 += 3.0;
        let m = CameraMotion::fit(&pairs, &mut Vec::new(), false).unwrap();
        assert_eq!(m.points as usize, pairs.len() - 1);
        assert!((m.roll_deg - 0.2).abs() < 0.01, "{}", m.roll_deg);
        assert!(CameraMotion::fit(&pairs[..2], &mut Vec::new(), false).is_none());
    }
}
