//! Dense alignment of the reference region(s): the camera's similarity (roll, zoom, shift)
//! and a brightness gain and offset fitted to every pixel of every reference region at once,
//! by inverse-compositional Gauss-Newton (Baker and Matthews 2004) on the cubic B-spline
//! interpolant of the smoothed frames, with Huber weights against outlying pixels.
//!
//! The grid of window translations the fit starts from measures the roll only through the
//! differences of a few dozen overlapping windows; here every pixel's gradient constrains
//! the rotation by its lever arm, so the roll and zoom come out several times more precise
//! from the same region, and several regions are fitted jointly about their common centre.
//!
//! The covariance is the sandwich estimate `H^-1 M H^-1`, where `M` sums the outer products
//! of the scores of blocks of pixels and, with Bartlett weights (1/2 beside, 1/4 diagonal),
//! of neighbouring blocks (a spatial HAC estimate): neighbouring pixels share the smoothing,
//! the spline prefilter and the interpolation, so their residuals are correlated and
//! `sigma^2 H^-1` would claim far too little. Blocks alone (no neighbour terms) still
//! claimed 1.3 to 1.6 times too little on the unit test's noise.

// The 6x6 normal equations read best with indices.
#![allow(clippy::needless_range_loop)]

use crate::track::filter::gaussian_blur;
use crate::track::image::ImageF32;
use crate::track::interp::{bspline_prefilter, weights};
use crate::track::{Frame, Interp, Roi};

/// Unknowns: a = s cos(theta) - 1, b = s sin(theta), tx, ty, gain - 1, offset.
const NP: usize = 6;
/// Gauss-Newton iterations at most.
const MAX_ITER: usize = 12;
/// Converged when no pixel of the regions moves by more than this between iterations, px.
const CONVERGED_PX: f64 = 2e-4;
/// Huber's constant, in robust standard deviations of the pixel residual.
const HUBER_K: f64 = 1.345;
/// The sandwich covariance, neighbour terms included, still claimed 1.3 to 1.6 times too
/// small a standard error on the unit test's noise (and 2 times on `roll-zoom`, where a gain
/// error of the sequence's renderer adds to it; see docs/camera-motion.md): the variance is
/// multiplied by 1.5 squared. The cause of the rest is not found.
const COV_INFLATION: f64 = 2.25;
/// Spare pixels read around the warped regions for the iterations to move in, px.
const SLACK_PX: i64 = 3;

/// One template pixel: its offset from the centre, its smoothed grey value, its gradient and
/// the block it belongs to.
#[derive(Clone, Copy, Debug)]
struct Pixel {
    u: f32,
    v: f32,
    t: f32,
    gx: f32,
    gy: f32,
    block: u32,
}

/// The camera's similarity from a dense fit, about `centre`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DenseFit {
    /// Centre of the similarity (gradient-weighted centroid of the reference pixels), px.
    pub centre: (f64, f64),
    /// `[a, b, tx, ty]`: the frame-0 point `c + (u, v)` is seen at
    /// `c + ((1 + a) u - b v + tx, b u + (1 + a) v + ty)`.
    pub p: [f64; 4],
    /// Covariance of `p`.
    pub cov: [[f64; 4]; 4],
    /// Robust standard deviation of the pixel residuals, grey levels.
    pub residual_grey: f64,
    /// Share of the pixels whose residual was within Huber's constant.
    pub inlier_share: f64,
    /// Pixels used.
    pub pixels: usize,
    /// Gauss-Newton iterations made.
    pub iterations: usize,
}

/// The frame-0 reference regions, prepared for dense alignment, and reusable buffers.
#[derive(Clone, Debug, Default)]
pub struct DenseCamera {
    pixels: Vec<Pixel>,
    centre: (f64, f64),
    blocks: usize,
    /// Per region: first block index, blocks across, blocks down.
    grids: Vec<(usize, usize, usize)>,
    sigma_px: f32,
    width: usize,
    height: usize,
    /// Frame-coordinate extent of the template pixels (x0, y0, x1, y1).
    extent: (f64, f64, f64, f64),
    cur: ImageF32,
    smooth: ImageF32,
    tmp: ImageF32,
    line: Vec<f32>,
    res: Vec<f32>,
    abs: Vec<f32>,
    score: Vec<[f64; NP]>,
}

/// Pixels a blur of `sigma_px` reaches, plus one (at least the spline's taps).
fn reach(sigma_px: f32) -> i64 {
    if sigma_px > 0.0 {
        ((3.0 * sigma_px).ceil() as i64 + 1).max(3)
    } else {
        3
    }
}

impl DenseCamera {
    /// Prepares the regions `rois` of `frame0`, smoothed with `sigma_px` as the tracker
    /// smooths. Pixels whose smoothing would reach past the frame's edge are left out. `None`
    /// when no pixel has any gradient.
    pub fn new(frame0: &Frame, rois: &[Roi], sigma_px: f32) -> Option<Self> {
        let (fw, fh) = (frame0.width() as i64, frame0.height() as i64);
        let r = reach(sigma_px);
        let area: f64 = rois.iter().map(|q| q.w as f64 * q.h as f64).sum();
        // Blocks a few smoothing lengths wide, and at least about 48 of them.
        let block = ((area / 48.0).sqrt().floor() as i64).clamp(4, 8);
        let mut pixels = Vec::new();
        let mut blocks = 0u32;
        let mut grids = Vec::new();
        let (mut src, mut smooth, mut tmp, mut line) = (
            ImageF32::default(),
            ImageF32::default(),
            ImageF32::default(),
            Vec::new(),
        );
        for roi in rois {
            let m = r + 2;
            let (ox, oy) = (roi.x as i64 - m, roi.y as i64 - m);
            let (w, h) = (
                roi.w as usize + 2 * m as usize,
                roi.h as usize + 2 * m as usize,
            );
            frame0.read_region(ox, oy, w, h, &mut src);
            gaussian_blur(&src, sigma_px, &mut tmp, &mut smooth);
            let value = smooth.clone();
            bspline_prefilter(&mut smooth, &mut line);
            let bw = (roi.w as i64 + block - 1) / block;
            let bh = (roi.h as i64 + block - 1) / block;
            for y in roi.y as i64..(roi.y + roi.h) as i64 {
                for x in roi.x as i64..(roi.x + roi.w) as i64 {
                    if x < r || y < r || x >= fw - r || y >= fh - r {
                        continue;
                    }
                    let (lx, ly) = ((x - ox) as usize, (y - oy) as usize);
                    let c = |dx: i64, dy: i64| {
                        smooth.get((lx as i64 + dx) as usize, (ly as i64 + dy) as usize)
                    };
                    // Derivative of the spline interpolant at a knot: central difference
                    // along the axis, [1, 4, 1] / 6 across it.
                    let d = |ax: bool| {
                        let mut s = 0.0;
                        for (k, wk) in [(-1i64, 1.0f32 / 6.0), (0, 4.0 / 6.0), (1, 1.0 / 6.0)] {
                            s += wk
                                * if ax {
                                    0.5 * (c(1, k) - c(-1, k))
                                } else {
                                    0.5 * (c(k, 1) - c(k, -1))
                                };
                        }
                        s
                    };
                    let bx = (x - roi.x as i64) / block;
                    let by = (y - roi.y as i64) / block;
                    pixels.push(Pixel {
                        u: x as f32,
                        v: y as f32,
                        t: value.get(lx, ly),
                        gx: d(true),
                        gy: d(false),
                        block: blocks + (by * bw + bx) as u32,
                    });
                }
            }
            grids.push((blocks as usize, bw as usize, bh as usize));
            blocks += (bw * bh) as u32;
        }
        // The centre: the gradient-energy-weighted centroid, where the shift and the roll
        // are least correlated.
        let (mut sw, mut sx, mut sy) = (0.0f64, 0.0f64, 0.0f64);
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in &pixels {
            let g = (p.gx * p.gx + p.gy * p.gy) as f64;
            sw += g;
            sx += g * p.u as f64;
            sy += g * p.v as f64;
            x0 = x0.min(p.u as f64);
            y0 = y0.min(p.v as f64);
            x1 = x1.max(p.u as f64);
            y1 = y1.max(p.v as f64);
        }
        if sw.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return None;
        }
        let centre = (sx / sw, sy / sw);
        for p in &mut pixels {
            p.u = (p.u as f64 - centre.0) as f32;
            p.v = (p.v as f64 - centre.1) as f32;
        }
        Some(DenseCamera {
            pixels,
            centre,
            blocks: blocks as usize,
            grids,
            sigma_px,
            width: frame0.width(),
            height: frame0.height(),
            extent: (x0, y0, x1, y1),
            ..Default::default()
        })
    }

    /// Centre of the similarity the fit reports, px.
    pub fn centre(&self) -> (f64, f64) {
        self.centre
    }

    /// The corners of the box around the reference pixels, frame-0 px.
    pub fn corners(&self) -> [(f64, f64); 4] {
        let (x0, y0, x1, y1) = self.extent;
        [(x0, y0), (x1, y0), (x0, y1), (x1, y1)]
    }

    /// Aligns `frame` to frame 0 starting from `init` (`[a, b, tx, ty]` about
    /// [`DenseCamera::centre`]). `None` when too few pixels stay in view, the normal
    /// equations are singular or the iteration does not converge.
    pub fn fit(&mut self, frame: &Frame, init: [f64; 4]) -> Option<DenseFit> {
        if frame.width() != self.width || frame.height() != self.height || self.pixels.len() < 16 {
            return None;
        }
        let r = reach(self.sigma_px);
        // Read the part of the frame the warped regions cover, with room to move.
        let (ex0, ey0, ex1, ey1) = self.extent;
        let (c0, c1) = self.centre;
        let warp = |p: &[f64; 4], x: f64, y: f64| {
            let (u, v) = (x - c0, y - c1);
            (
                c0 + (1.0 + p[0]) * u - p[1] * v + p[2],
                c1 + p[1] * u + (1.0 + p[0]) * v + p[3],
            )
        };
        let mut p = init;
        if p.iter().any(|v| !v.is_finite()) || p[0].abs() > 0.2 || p[1].abs() > 0.2 {
            return None;
        }
        let (mut bx0, mut by0, mut bx1, mut by1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for (x, y) in [(ex0, ey0), (ex1, ey0), (ex0, ey1), (ex1, ey1)] {
            let (wx, wy) = warp(&p, x, y);
            bx0 = bx0.min(wx);
            by0 = by0.min(wy);
            bx1 = bx1.max(wx);
            by1 = by1.max(wy);
        }
        let m = SLACK_PX + r + 2;
        let fw = self.width as i64;
        let fh = self.height as i64;
        let ox = (bx0.floor() as i64 - m).clamp(-m, fw);
        let oy = (by0.floor() as i64 - m).clamp(-m, fh);
        let w = ((bx1.ceil() as i64 + m).clamp(0, fw + m) - ox).max(1) as usize;
        let h = ((by1.ceil() as i64 + m).clamp(0, fh + m) - oy).max(1) as usize;
        frame.read_region(ox, oy, w, h, &mut self.tmp);
        let mut tmp2 = std::mem::take(&mut self.smooth);
        gaussian_blur(&self.tmp, self.sigma_px, &mut tmp2, &mut self.cur);
        self.smooth = tmp2;
        bspline_prefilter(&mut self.cur, &mut self.line);
        // Where a sample's smoothing is true: inside the frame and the read box by the reach.
        let lo_x = (ox + r).max(r) as f64;
        let lo_y = (oy + r).max(r) as f64;
        let hi_x = ((ox + w as i64 - r).min(fw - r) - 1) as f64;
        let hi_y = ((oy + h as i64 - r).min(fh - r) - 1) as f64;

        let n = self.pixels.len();
        self.res.resize(n, 0.0);
        let (mut gain, mut offset) = (1.0f64, 0.0f64);
        let mut iterations = 0;
        let mut scale;
        loop {
            // Residuals at the current warp (NaN: out of view).
            let (sa, sb) = (1.0 + p[0], p[1]);
            let mut valid = 0usize;
            for (px, e) in self.pixels.iter().zip(self.res.iter_mut()) {
                let (u, v) = (px.u as f64, px.v as f64);
                let x = c0 + sa * u - sb * v + p[2];
                let y = c1 + sb * u + sa * v + p[3];
                *e = if (lo_x..=hi_x).contains(&x) && (lo_y..=hi_y).contains(&y) {
                    valid += 1;
                    (sample(&self.cur, x - ox as f64, y - oy as f64) as f64
                        - gain * px.t as f64
                        - offset) as f32
                } else {
                    f32::NAN
                };
            }
            if 2 * valid < n || valid < 16 {
                return None;
            }
            // Robust scale: 1.4826 MAD (the residuals' median is near zero once aligned).
            self.abs.clear();
            self.abs
                .extend(self.res.iter().filter(|e| e.is_finite()).map(|e| e.abs()));
            let mid = self.abs.len() / 2;
            let (_, med, _) = self.abs.select_nth_unstable_by(mid, f32::total_cmp);
            scale = (1.4826 * *med as f64).max(1e-3);
            let k = HUBER_K * scale;
            let mut hm = [[0.0f64; NP]; NP];
            let mut g = [0.0f64; NP];
            for (px, &e) in self.pixels.iter().zip(&self.res) {
                if !e.is_finite() {
                    continue;
                }
                let e = e as f64;
                let wgt = if e.abs() <= k { 1.0 } else { k / e.abs() };
                let j = jacobian(px, gain);
                for a in 0..NP {
                    let wa = wgt * j[a];
                    g[a] += wa * e;
                    for b in a..NP {
                        hm[a][b] += wa * j[b];
                    }
                }
            }
            for a in 0..NP {
                for b in 0..a {
                    hm[a][b] = hm[b][a];
                }
            }
            let d = solve(hm, g)?;
            // Compose with the inverse of the increment: x -> c + S (S_d^-1 (x - c - t_d)) + t.
            let (da, db) = (1.0 + d[0], d[1]);
            let det = da * da + db * db;
            if det <= 0.0 || !det.is_finite() {
                return None;
            }
            // S / S_d as complex numbers.
            let (na, nb) = ((sa * da + sb * db) / det, (sb * da - sa * db) / det);
            // t' = t - S S_d^-1 t_d.
            let (tx, ty) = (
                p[2] - (na * d[2] - nb * d[3]),
                p[3] - (nb * d[2] + na * d[3]),
            );
            let old = p;
            p = [na - 1.0, nb, tx, ty];
            gain += d[4];
            offset += d[5];
            iterations += 1;
            // Largest movement of a corner of the regions.
            let moved = [(ex0, ey0), (ex1, ey0), (ex0, ey1), (ex1, ey1)]
                .into_iter()
                .map(|(x, y)| {
                    let (a, b) = (warp(&old, x, y), warp(&p, x, y));
                    (a.0 - b.0).hypot(a.1 - b.1)
                })
                .fold(0.0, f64::max);
            if !moved.is_finite() || !gain.is_finite() || gain <= 0.0 {
                return None;
            }
            if moved < CONVERGED_PX {
                break;
            }
            if iterations >= MAX_ITER {
                // Not settled: the frame does not match the regions well enough.
                if moved > 0.01 {
                    return None;
                }
                break;
            }
        }
        // Covariance at the solution: sandwich over blocks.
        let (sa, sb) = (1.0 + p[0], p[1]);
        self.score.clear();
        self.score.resize(self.blocks, [0.0; NP]);
        let mut hm = [[0.0f64; NP]; NP];
        let k = HUBER_K * scale;
        let (mut used, mut inl) = (0usize, 0usize);
        for px in &self.pixels {
            let (u, v) = (px.u as f64, px.v as f64);
            let x = c0 + sa * u - sb * v + p[2];
            let y = c1 + sb * u + sa * v + p[3];
            if !((lo_x..=hi_x).contains(&x) && (lo_y..=hi_y).contains(&y)) {
                continue;
            }
            let e = sample(&self.cur, x - ox as f64, y - oy as f64) as f64
                - gain * px.t as f64
                - offset;
            used += 1;
            let wgt = if e.abs() <= k {
                inl += 1;
                1.0
            } else {
                k / e.abs()
            };
            let j = jacobian(px, gain);
            let sc = &mut self.score[px.block as usize];
            for a in 0..NP {
                let wa = wgt * j[a];
                sc[a] += wa * e;
                for b in a..NP {
                    hm[a][b] += wa * j[b];
                }
            }
        }
        for a in 0..NP {
            for b in 0..a {
                hm[a][b] = hm[b][a];
            }
        }
        let hinv = invert(hm)?;
        let mut meat = [[0.0f64; NP]; NP];
        let mut nb_used = 0usize;
        let mut add = |s: &[f64; NP], q: &[f64; NP], w: f64| {
            for a in 0..NP {
                for b in 0..NP {
                    meat[a][b] += w * (s[a] * q[b] + q[a] * s[b]);
                }
            }
        };
        for &(base, bw, bh) in &self.grids {
            for by in 0..bh {
                for bx in 0..bw {
                    let s = &self.score[base + by * bw + bx];
                    if s.iter().all(|v| *v == 0.0) {
                        continue;
                    }
                    nb_used += 1;
                    add(s, s, 0.5);
                    // Each neighbouring pair once: right, below, and the two diagonals below.
                    for (dx, dy, w) in [(1i64, 0i64, 0.5), (0, 1, 0.5), (1, 1, 0.25), (-1, 1, 0.25)]
                    {
                        let (nx, ny) = (bx as i64 + dx, by as i64 + dy);
                        if nx < 0 || nx >= bw as i64 || ny >= bh as i64 {
                            continue;
                        }
                        add(s, &self.score[base + ny as usize * bw + nx as usize], w);
                    }
                }
            }
        }
        if nb_used <= NP {
            return None;
        }
        let small = COV_INFLATION * nb_used as f64 / (nb_used - NP) as f64;
        let full = sandwich(&hinv, &meat);
        // The increment's covariance is that of the parameters to first order (the inverse
        // composition turns it by S, a rotation by well under a degree and a scale near 1:
        // the tx, ty block is turned by the roll, which is kept).
        let mut cov = [[0.0f64; 4]; 4];
        for a in 0..4 {
            for b in 0..4 {
                cov[a][b] = small * full[a][b];
            }
        }
        // The shift's covariance is turned by S (t' = t - S t_d).
        let rot = [[sa, -sb], [sb, sa]];
        let mut tt = [[0.0; 2]; 2];
        for a in 0..2 {
            for b in 0..2 {
                let mut s = 0.0;
                for i in 0..2 {
                    for j in 0..2 {
                        s += rot[a][i] * cov[2 + i][2 + j] * rot[b][j];
                    }
                }
                tt[a][b] = s;
            }
        }
        for a in 0..2 {
            for b in 0..2 {
                cov[2 + a][2 + b] = tt[a][b];
            }
        }
        Some(DenseFit {
            centre: self.centre,
            p,
            cov,
            residual_grey: scale,
            inlier_share: inl as f64 / used.max(1) as f64,
            pixels: used,
            iterations,
        })
    }
}

/// The Jacobian of a pixel's residual with respect to the increment (inverse compositional:
/// the template's gradient, so it only changes with the gain).
#[inline]
fn jacobian(px: &Pixel, gain: f64) -> [f64; NP] {
    let (u, v, gx, gy) = (px.u as f64, px.v as f64, px.gx as f64, px.gy as f64);
    [
        gain * (gx * u + gy * v),
        gain * (gy * u - gx * v),
        gain * gx,
        gain * gy,
        px.t as f64,
        1.0,
    ]
}

/// The B-spline interpolant of the coefficients `c` at `(x, y)` (the caller keeps the taps
/// inside).
#[inline]
fn sample(c: &ImageF32, x: f64, y: f64) -> f32 {
    let (fx, fy) = (x.floor(), y.floor());
    let wx = weights(Interp::BSpline, (x - fx) as f32);
    let wy = weights(Interp::BSpline, (y - fy) as f32);
    let (bx, by) = (fx as usize - 1, fy as usize - 1);
    let mut s = 0.0f32;
    for (r, wr) in wy.iter().enumerate() {
        let row = &c.row(by + r)[bx..bx + 4];
        s += wr * (wx[0] * row[0] + wx[1] * row[1] + wx[2] * row[2] + wx[3] * row[3]);
    }
    s
}

/// Solves `h x = g` by Gaussian elimination with partial pivoting; `None` when singular.
fn solve(mut h: [[f64; NP]; NP], mut g: [f64; NP]) -> Option<[f64; NP]> {
    let scale = (0..NP).map(|i| h[i][i].abs()).fold(0.0, f64::max);
    for col in 0..NP {
        let piv = (col..NP).max_by(|&a, &b| h[a][col].abs().total_cmp(&h[b][col].abs()))?;
        if h[piv][col].abs() <= 1e-12 * scale.max(1e-300) {
            return None;
        }
        h.swap(col, piv);
        g.swap(col, piv);
        for r in col + 1..NP {
            let f = h[r][col] / h[col][col];
            for c in col..NP {
                h[r][c] -= f * h[col][c];
            }
            g[r] -= f * g[col];
        }
    }
    let mut x = [0.0; NP];
    for r in (0..NP).rev() {
        let mut s = g[r];
        for c in r + 1..NP {
            s -= h[r][c] * x[c];
        }
        x[r] = s / h[r][r];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// The inverse of `h`, column by column.
fn invert(h: [[f64; NP]; NP]) -> Option<[[f64; NP]; NP]> {
    let mut inv = [[0.0; NP]; NP];
    for c in 0..NP {
        let mut e = [0.0; NP];
        e[c] = 1.0;
        let x = solve(h, e)?;
        for r in 0..NP {
            inv[r][c] = x[r];
        }
    }
    Some(inv)
}

/// `a m a` for symmetric `a`.
fn sandwich(a: &[[f64; NP]; NP], m: &[[f64; NP]; NP]) -> [[f64; NP]; NP] {
    let mut am = [[0.0; NP]; NP];
    for i in 0..NP {
        for j in 0..NP {
            am[i][j] = (0..NP).map(|k| a[i][k] * m[k][j]).sum();
        }
    }
    let mut out = [[0.0; NP]; NP];
    for i in 0..NP {
        for j in 0..NP {
            out[i][j] = (0..NP).map(|k| am[i][k] * a[k][j]).sum();
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may panic on failure.
mod tests {
    use super::*;
    use crate::track::rng::SplitMix64;

    /// A band-limited texture: 24 plane waves of 0.15 to 0.9 rad/px.
    struct Texture(Vec<(f64, f64, f64, f64)>);

    impl Texture {
        fn new(seed: u64) -> Self {
            let mut g = SplitMix64::new(seed);
            Texture(
                (0..24)
                    .map(|_| {
                        let (w, th) = (g.uniform(0.15, 0.9), g.uniform(0.0, std::f64::consts::TAU));
                        (
                            w * th.cos(),
                            w * th.sin(),
                            g.uniform(0.0, 6.3),
                            g.uniform(4.0, 12.0),
                        )
                    })
                    .collect(),
            )
        }
        fn at(&self, x: f64, y: f64) -> f64 {
            110.0
                + self
                    .0
                    .iter()
                    .map(|&(a, b, p, amp)| amp * (a * x + b * y + p).sin())
                    .sum::<f64>()
        }
    }

    /// A 160x120 frame of the scene seen through the similarity `(roll, zoom, shift)` about
    /// `c`: the scene point `q` is seen at `c + zoom R(roll) (q - c) + shift`; gain, offset and
    /// Gaussian noise of `noise` grey levels; an optional bright square (an intruder).
    #[allow(clippy::too_many_arguments)]
    fn frame(
        tex: &Texture,
        c: (f64, f64),
        roll_deg: f64,
        zoom: f64,
        shift: (f64, f64),
        gain: f64,
        noise: f64,
        seed: u64,
        intruder: Option<(usize, usize)>,
    ) -> Frame {
        let (w, h) = (160usize, 120usize);
        let (cs, sn) = (
            roll_deg.to_radians().cos() / zoom,
            roll_deg.to_radians().sin() / zoom,
        );
        let mut g = SplitMix64::new(seed);
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (x as f64 - c.0 - shift.0, y as f64 - c.1 - shift.1);
                let (qx, qy) = (c.0 + cs * u + sn * v, c.1 - sn * u + cs * v);
                let mut val =
                    gain * tex.at(qx, qy) + 5.0 * (gain - 1.0) + noise * g.normal_pair().0;
                if let Some((ix, iy)) = intruder {
                    if (ix..ix + 12).contains(&x) && (iy..iy + 12).contains(&y) {
                        val = 250.0;
                    }
                }
                data.push(val.round().clamp(0.0, 255.0) as u8);
            }
        }
        Frame::from_u8(w, h, data).unwrap()
    }

    const ROI: Roi = Roi {
        x: 56,
        y: 36,
        w: 48,
        h: 48,
    };

    /// Truth `[a, b, tx, ty]` about the fit's centre for a similarity about `c`.
    fn truth_about(
        centre: (f64, f64),
        c: (f64, f64),
        roll_deg: f64,
        zoom: f64,
        shift: (f64, f64),
    ) -> [f64; 4] {
        let (a, b) = (
            zoom * roll_deg.to_radians().cos() - 1.0,
            zoom * roll_deg.to_radians().sin(),
        );
        let (u, v) = (centre.0 - c.0, centre.1 - c.1);
        [a, b, a * u - b * v + shift.0, b * u + a * v + shift.1]
    }

    #[test]
    fn a_similarity_is_recovered_from_the_pixels() {
        let tex = Texture::new(1);
        let c = (80.0, 60.0);
        let f0 = frame(&tex, c, 0.0, 1.0, (0.0, 0.0), 1.0, 0.0, 1, None);
        let mut d = DenseCamera::new(&f0, &[ROI], 1.0).unwrap();
        for (roll, zoom, shift, gain) in [
            (0.3, 1.002, (1.3, -0.6), 1.0),
            (-0.5, 0.997, (-2.2, 0.8), 1.25),
            (0.0, 1.0, (0.4, 0.3), 0.8),
        ] {
            let fk = frame(&tex, c, roll, zoom, shift, gain, 0.0, 2, None);
            // Started half a pixel off and without roll or zoom.
            let t = truth_about(d.centre(), c, roll, zoom, shift);
            let f = d.fit(&fk, [0.0, 0.0, t[2] + 0.5, t[3] - 0.4]).unwrap();
            let droll = (f.p[1] - t[1]).abs().to_degrees();
            let dzoom = (f.p[0] - t[0]).abs();
            let dt = (f.p[2] - t[2]).hypot(f.p[3] - t[3]);
            eprintln!("roll {roll} zoom {zoom}: err roll {droll:.2e} deg zoom {dzoom:.2e} shift {dt:.2e} px, {} it", f.iterations);
            assert!(droll < 0.01, "roll off by {droll} deg");
            assert!(dzoom < 1e-4, "zoom off by {dzoom}");
            assert!(dt < 0.005, "shift off by {dt} px");
        }
    }

    #[test]
    fn the_covariance_matches_the_scatter_under_noise() {
        let tex = Texture::new(3);
        let c = (80.0, 60.0);
        // The reference frame without noise: its noise would be one fixed bias for all trials.
        let f0 = frame(&tex, c, 0.0, 1.0, (0.0, 0.0), 1.0, 0.0, 100, None);
        let mut d = DenseCamera::new(&f0, &[ROI], 1.0).unwrap();
        let (roll, zoom, shift) = (0.2, 1.001, (0.7, -1.1));
        let t = truth_about(d.centre(), c, roll, zoom, shift);
        let trials = 40;
        let (mut se, mut claim) = ([0.0f64; 4], [0.0f64; 4]);
        for k in 0..trials {
            let fk = frame(&tex, c, roll, zoom, shift, 1.0, 2.0, 200 + k, None);
            let f = d.fit(&fk, [0.0, 0.0, t[2], t[3]]).unwrap();
            for i in 0..4 {
                se[i] += (f.p[i] - t[i]).powi(2);
                claim[i] += f.cov[i][i];
            }
        }
        for i in 0..4 {
            let ratio = (se[i] / claim[i]).sqrt();
            eprintln!(
                "param {i}: measured {:.2e} claimed {:.2e} ratio {ratio:.2}",
                (se[i] / trials as f64).sqrt(),
                (claim[i] / trials as f64).sqrt()
            );
            assert!(
                (0.6..1.6).contains(&ratio),
                "param {i}: measured / claimed {ratio}"
            );
        }
    }

    #[test]
    fn an_intruder_in_the_region_is_outweighed() {
        let tex = Texture::new(5);
        let c = (80.0, 60.0);
        let f0 = frame(&tex, c, 0.0, 1.0, (0.0, 0.0), 1.0, 0.0, 1, None);
        let mut d = DenseCamera::new(&f0, &[ROI], 1.0).unwrap();
        let (roll, zoom, shift) = (0.25, 1.0015, (0.9, 0.2));
        let fk = frame(&tex, c, roll, zoom, shift, 1.0, 0.0, 2, Some((60, 40)));
        let t = truth_about(d.centre(), c, roll, zoom, shift);
        let f = d.fit(&fk, [0.0, 0.0, t[2], t[3]]).unwrap();
        let droll = (f.p[1] - t[1]).abs().to_degrees();
        let dt = (f.p[2] - t[2]).hypot(f.p[3] - t[3]);
        eprintln!(
            "intruder: roll err {droll:.2e} deg, shift err {dt:.2e}, inliers {:.2}",
            f.inlier_share
        );
        assert!(droll < 0.01 && dt < 0.01, "{droll} deg, {dt} px");
        assert!(f.inlier_share < 0.98);
    }

    #[test]
    fn two_regions_apart_pin_the_roll_better_than_one() {
        let tex = Texture::new(7);
        let c = (80.0, 60.0);
        let f0 = frame(&tex, c, 0.0, 1.0, (0.0, 0.0), 1.0, 2.0, 300, None);
        let a = Roi {
            x: 8,
            y: 40,
            w: 32,
            h: 32,
        };
        let b = Roi {
            x: 120,
            y: 40,
            w: 32,
            h: 32,
        };
        let mut one = DenseCamera::new(&f0, &[a], 1.0).unwrap();
        let mut two = DenseCamera::new(&f0, &[a, b], 1.0).unwrap();
        let fk = frame(&tex, c, 0.3, 1.001, (0.5, 0.5), 1.0, 2.0, 301, None);
        let t1 = truth_about(one.centre(), c, 0.3, 1.001, (0.5, 0.5));
        let t2 = truth_about(two.centre(), c, 0.3, 1.001, (0.5, 0.5));
        let f1 = one.fit(&fk, [0.0, 0.0, t1[2], t1[3]]).unwrap();
        let f2 = two.fit(&fk, [0.0, 0.0, t2[2], t2[3]]).unwrap();
        assert!(
            f2.cov[1][1] < 0.25 * f1.cov[1][1],
            "{:?} {:?}",
            f2.cov[1][1],
            f1.cov[1][1]
        );
        let droll = (f2.p[1] - t2[1]).abs();
        assert!(droll < 4.0 * f2.cov[1][1].sqrt(), "{droll}");
        // Nothing left in view: no fit.
        assert!(two.fit(&fk, [0.0, 0.0, 500.0, 0.0]).is_none());
    }

    /// Where the error of the default tracker on `roll-zoom` comes from (run by hand:
    /// `cargo test --release --lib dense::tests::roll_zoom_budget -- --ignored --nocapture`).
    #[test]
    #[ignore]
    fn roll_zoom_budget() {
        use crate::synth::{build, Scale};
        use crate::track::{Status, TrackParams, Tracker};
        let seq = build("roll-zoom", Scale::Full).unwrap();
        let p = TrackParams::default();
        let frames: Vec<_> = seq.frames().collect();
        let mut tr = Tracker::new(&frames[0], seq.rois(), seq.reference_roi(), &p).unwrap();
        let (cx, cy) = (
            (seq.width() as f64 - 1.0) / 2.0,
            (seq.height() as f64 - 1.0) / 2.0,
        );
        let (mut e_cam, mut s_cam, mut e_own, mut s_own, mut e_tot, mut n) =
            (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let (mut e_roll, mut e_zoom, mut dense, mut ok) = (0.0, 0.0, 0usize, 0usize);
        // Regressions of the roll and zoom errors on the true roll and zoom (a gain error?),
        // and the claimed standard errors of a and b.
        let (mut rr, mut re, mut zz, mut ze, mut s_ab) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (k, f) in frames.iter().enumerate().skip(1) {
            let s = tr.track(f).unwrap().remove(0);
            let (rot, zoom) = seq.roll_zoom(k);
            let cam = seq.camera_px(k);
            let (cs, sn) = (zoom * rot.cos(), zoom * rot.sin());
            let seen = |q: (f64, f64)| {
                let (u, v) = (q.0 + cam.0 - cx, q.1 + cam.1 - cy);
                (cx + cs * u - sn * v - q.0, cy + sn * u + cs * v - q.1)
            };
            let p0 = tr.targets()[0].measured_point(&s.raw);
            let tr_k = seq.truth(k, 0);
            let c = s.camera.unwrap();
            let cam_true = seen(p0);
            let cam_est = c.displacement_at(p0);
            e_cam += (cam_true.0 - cam_est.0).powi(2) + (cam_true.1 - cam_est.1).powi(2);
            s_cam += c.sigma_at(p0).powi(2);
            // What the target's own windows should have seen: its frame-0 point moved.
            let q = (p0.0 + tr_k.0, p0.1 + tr_k.1);
            let sq = seen(q);
            let own_true = (q.0 + sq.0 - p0.0, q.1 + sq.1 - p0.1);
            e_own += (s.raw.dx_px - own_true.0).powi(2) + (s.raw.dy_px - own_true.1).powi(2);
            s_own += (s.raw.quality.sigma_px as f64).powi(2);
            e_tot += (s.dx_px - tr_k.0).powi(2) + (s.dy_px - tr_k.1).powi(2);
            e_roll += (c.fitted_roll_deg - rot.to_degrees()).powi(2);
            rr += rot.to_degrees().powi(2);
            re += rot.to_degrees() * (c.fitted_roll_deg - rot.to_degrees());
            zz += (zoom - 1.0).powi(2);
            ze += (zoom - 1.0) * (c.fitted_zoom - zoom);
            s_ab += c.covariance()[1][1];
            e_zoom += (c.fitted_zoom - zoom).powi(2);
            dense += c.dense as usize;
            ok += (s.status == Status::Ok) as usize;
            n += 1.0;
        }
        let r = |v: f64| (v / n).sqrt();
        eprintln!(
            "camera at target: error {:.4} claimed {:.4}; own: error {:.4} claimed {:.4}; total {:.4}; roll err {:.5} deg, zoom err {:.2e}; dense {dense}, ok {ok} of {n}",
            r(e_cam), r(s_cam), r(e_own), r(s_own), r(e_tot), r(e_roll), r(e_zoom)
        );
        eprintln!(
            "roll error / roll slope {:.4}, zoom error / zoom slope {:.4}, claimed roll se {:.5} deg",
            re / rr,
            ze / zz,
            r(s_ab).to_degrees()
        );
    }
}
