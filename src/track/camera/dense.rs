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
use crate::track::interp::bspline_prefilter;
use crate::track::{Frame, Roi};

/// Unknowns: a = s cos(theta) - 1, b = s sin(theta), tx, ty, gain - 1, offset.
const NP: usize = 6;
/// Gauss-Newton iterations at most.
const MAX_ITER: usize = 12;
/// Converged when no pixel of the regions moves by more than this between iterations, px.
const CONVERGED_PX: f64 = 1e-3;
/// Huber's constant, in robust standard deviations of the pixel residual.
const HUBER_K: f64 = 1.345;
/// The sandwich covariance, neighbour terms included, still claimed 1.3 to 1.6 times too
/// small a standard error on the unit test's noise: the variance is multiplied by 1.5
/// squared. (With the renderer's roll exact, the camera's error at the target on `roll-far`
/// is 0.86 of what this claims: docs/camera-motion.md.) The cause of the rest is not found.
const COV_INFLATION: f64 = 2.25;
/// Most template pixels: larger reference regions are sampled on a regular grid (every
/// `stride`-th pixel in x and y) so a wide region (the demo's 1120x120 strip: 134,400 pixels)
/// costs a bounded time per frame; the blocks of the covariance grow with the stride, so each
/// keeps as many samples. 16,384 is four 64x64 regions in full.
const MAX_PIXELS: f64 = 16_384.0;
/// A block of the regions is left out of a frame's fit when its RMS residual, once aligned, is
/// beyond this many times the lower quartile of the blocks', plus [`OUTSTANDING_GREY`]:
/// something in front of part of a reference region (a passer-by, a vehicle, a bird, a moving
/// shadow). Under noise alone the blocks' RMS residuals (16 to 64 pixels each) scatter by 10
/// to 20 %.
const OUTSTANDING_RATIO: f64 = 3.0;
/// A block beside one screened out goes too when its RMS residual is beyond this many times
/// the lower quartile's: the smoothing spreads what hides a block a few pixels into the next.
const EDGE_RATIO: f64 = 2.0;
/// Screenings at most per frame, each followed by the fit made again: the first one, pulled
/// by what hides the region, may leave part of it in.
const SCREENS: usize = 3;
/// Grey levels added to the screening's bound, so that the blocks of the sharpest edges on
/// a noise-free frame (residuals of a few tenths of a grey level) are never screened out.
const OUTSTANDING_GREY: f64 = 2.0;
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

impl DenseFit {
    /// How far the fitted roll or zoom is from zero, in its standard errors (the larger of
    /// `|a| / se(a)` and `|b| / se(b)`); infinite with a zero standard error.
    pub fn roll_zoom_z(&self) -> f64 {
        let z = |v: f64, var: f64| {
            if var > 0.0 {
                v.abs() / var.sqrt()
            } else if v == 0.0 {
                0.0
            } else {
                f64::INFINITY
            }
        };
        z(self.p[0], self.cov[0][0]).max(z(self.p[1], self.cov[1][1]))
    }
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
    /// `sum J0 J0^T` over every template pixel, `J0` the gain-free Jacobian
    /// ([`jacobian0`]): each iteration's normal matrix is this less the pixels out of view and
    /// the Huber-downweighted pixels' shortfall, scaled by the gain ([`with_gain`]), so a
    /// pixel within Huber's constant costs its gradient's six products only.
    h_all: [[f64; NP]; NP],
    cur: ImageF32,
    smooth: ImageF32,
    tmp: ImageF32,
    line: Vec<f32>,
    res: Vec<f32>,
    abs: Vec<f32>,
    score: Vec<[f64; NP]>,
    /// Per block: left out of this frame's fit for an outstanding residual
    /// ([`DenseCamera::screen_blocks`]).
    block_out: Vec<bool>,
    /// Per block: sum of squared residuals and the pixels summed, for the screening.
    block_sse: Vec<(f64, u32)>,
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
        let stride = ((area / MAX_PIXELS).sqrt().ceil() as i64).max(1);
        // Blocks a few smoothing lengths wide (in samples), and at least about 48 of them.
        let block =
            ((area / (48.0 * (stride * stride) as f64)).sqrt().floor() as i64).clamp(4, 8) * stride;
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
                    if (x - roi.x as i64) % stride != 0 || (y - roi.y as i64) % stride != 0 {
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
        let mut h_all = [[0.0f64; NP]; NP];
        for p in &mut pixels {
            p.u = (p.u as f64 - centre.0) as f32;
            p.v = (p.v as f64 - centre.1) as f32;
            add_outer(&mut h_all, &jacobian0(p), 1.0);
        }
        mirror(&mut h_all);
        Some(DenseCamera {
            pixels,
            centre,
            blocks: blocks as usize,
            grids,
            sigma_px,
            width: frame0.width(),
            height: frame0.height(),
            extent: (x0, y0, x1, y1),
            h_all,
            ..Default::default()
        })
    }

    /// Marks the blocks whose RMS residual (of the last residuals, `res`) is outstanding
    /// against the lower quartile of the blocks' ([`OUTSTANDING_RATIO`], [`OUTSTANDING_GREY`]),
    /// and their neighbours beyond [`EDGE_RATIO`] of it; the number newly marked. Blocks with
    /// fewer than 8 pixels in view are not judged.
    fn screen_blocks(&mut self) -> usize {
        self.block_sse.clear();
        self.block_sse.resize(self.blocks, (0.0, 0));
        for (px, &e) in self.pixels.iter().zip(&self.res) {
            if e.is_finite() {
                let b = &mut self.block_sse[px.block as usize];
                b.0 += (e as f64) * (e as f64);
                b.1 += 1;
            }
        }
        self.abs.clear();
        self.abs.extend(
            self.block_sse
                .iter()
                .filter(|b| b.1 >= 8)
                .map(|b| (b.0 / b.1 as f64).sqrt() as f32),
        );
        if self.abs.len() < 4 {
            return 0;
        }
        // The lower quartile: up to three quarters of the blocks may be hidden or, before the
        // first screening, misaligned by the pull of the hidden ones.
        let q = self.abs.len() / 4;
        let (_, low, _) = self.abs.select_nth_unstable_by(q, f32::total_cmp);
        let bound = OUTSTANDING_RATIO * *low as f64 + OUTSTANDING_GREY;
        let rms = |b: &(f64, u32)| (b.0 / b.1.max(1) as f64).sqrt();
        let mut newly = 0;
        for (b, out) in self.block_sse.iter().zip(self.block_out.iter_mut()) {
            if b.1 >= 8 && !*out && rms(b) > bound {
                *out = true;
                newly += 1;
            }
        }
        if !self.block_out.iter().any(|o| *o) {
            return 0;
        }
        // The smoothing carries what hides a block into its neighbours' pixels: a block beside
        // one left out that matches worse than most ([`EDGE_RATIO`]) goes too.
        let edge = EDGE_RATIO * *low as f64;
        let mut rim = Vec::new();
        for &(base, bw, bh) in &self.grids {
            for by in 0..bh {
                for bx in 0..bw {
                    let i = base + by * bw + bx;
                    if self.block_out[i] || rms(&self.block_sse[i]) <= edge {
                        continue;
                    }
                    let beside =
                        [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)]
                            .iter()
                            .any(|&(dx, dy)| {
                                let (nx, ny) = (bx as i64 + dx, by as i64 + dy);
                                (0..bw as i64).contains(&nx)
                                    && (0..bh as i64).contains(&ny)
                                    && self.block_out[base + ny as usize * bw + nx as usize]
                            });
                    if beside {
                        rim.push(i);
                    }
                }
            }
        }
        for i in rim {
            self.block_out[i] = true;
            newly += 1;
        }
        newly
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
        self.block_out.clear();
        self.block_out.resize(self.blocks, false);
        let mut screens = 0;
        loop {
            // Residuals at the current warp (NaN: out of view).
            let (sa, sb) = (1.0 + p[0], p[1]);
            let (mut valid, mut hidden) = (0usize, 0usize);
            for (px, e) in self.pixels.iter().zip(self.res.iter_mut()) {
                let (u, v) = (px.u as f64, px.v as f64);
                let x = c0 + sa * u - sb * v + p[2];
                let y = c1 + sb * u + sa * v + p[3];
                *e = if !((lo_x..=hi_x).contains(&x) && (lo_y..=hi_y).contains(&y)) {
                    f32::NAN
                } else if self.block_out[px.block as usize] {
                    hidden += 1;
                    f32::NAN
                } else {
                    valid += 1;
                    (sample(&self.cur, x - ox as f64, y - oy as f64) as f64
                        - gain * px.t as f64
                        - offset) as f32
                };
            }
            // Half the regions in view, and a quarter matching (the rest screened out).
            if 2 * (valid + hidden) < n || 4 * valid < n || valid < 16 {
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
            // The normal matrix of every pixel at full weight, less what the pixels out of
            // view and the downweighted ones do not contribute (upper triangle).
            let mut hm = self.h_all;
            let mut g = [0.0f64; NP];
            for (px, &e) in self.pixels.iter().zip(&self.res) {
                let j = jacobian0(px);
                if !e.is_finite() {
                    add_outer(&mut hm, &j, -1.0);
                    continue;
                }
                let e = e as f64;
                let wgt = if e.abs() <= k {
                    1.0
                } else {
                    let w = k / e.abs();
                    add_outer(&mut hm, &j, w - 1.0);
                    w
                };
                let we = wgt * e;
                for a in 0..NP {
                    g[a] += j[a] * we;
                }
            }
            mirror(&mut hm);
            let (hm, g) = with_gain(hm, g, gain);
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
            let settled = moved < CONVERGED_PX || (iterations >= MAX_ITER && moved <= 0.01);
            if (settled || iterations >= MAX_ITER) && screens < SCREENS {
                // Once aligned (or not settling), blocks that match far worse than the others
                // are something in front of the region: the fit is made again without them.
                screens += 1;
                if self.screen_blocks() > 0 {
                    iterations = 0;
                    continue;
                }
            }
            if settled {
                break;
            }
            if iterations >= MAX_ITER {
                // Not settled: the frame does not match the regions well enough.
                return None;
            }
        }
        // Covariance at the solution: sandwich over blocks.
        let (sa, sb) = (1.0 + p[0], p[1]);
        self.score.clear();
        self.score.resize(self.blocks, [0.0; NP]);
        let mut hm = self.h_all;
        let k = HUBER_K * scale;
        let (mut used, mut inl, mut out) = (0usize, 0usize, 0usize);
        for px in &self.pixels {
            let (u, v) = (px.u as f64, px.v as f64);
            let x = c0 + sa * u - sb * v + p[2];
            let y = c1 + sb * u + sa * v + p[3];
            let j = jacobian0(px);
            if !((lo_x..=hi_x).contains(&x) && (lo_y..=hi_y).contains(&y)) {
                add_outer(&mut hm, &j, -1.0);
                continue;
            }
            if self.block_out[px.block as usize] {
                add_outer(&mut hm, &j, -1.0);
                out += 1;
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
                let w = k / e.abs();
                add_outer(&mut hm, &j, w - 1.0);
                w
            };
            // The block's score in the gain-free Jacobian; scaled by the gain below.
            let we = wgt * e;
            let sc = &mut self.score[px.block as usize];
            for a in 0..NP {
                sc[a] += j[a] * we;
            }
        }
        mirror(&mut hm);
        let (hm, _) = with_gain(hm, [0.0; NP], gain);
        for sc in &mut self.score {
            for v in &mut sc[..4] {
                *v *= gain;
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
            // The screened-out pixels count as outliers: a region half hidden is doubted.
            inlier_share: inl as f64 / (used + out).max(1) as f64,
            pixels: used,
            iterations,
        })
    }
}

/// The Jacobian of a pixel's residual with respect to the increment at unit gain (inverse
/// compositional: the template's gradient, so it never changes); at gain `g` its first four
/// entries are `g` times these ([`with_gain`]).
#[inline]
fn jacobian0(px: &Pixel) -> [f64; NP] {
    let (u, v, gx, gy) = (px.u as f64, px.v as f64, px.gx as f64, px.gy as f64);
    [gx * u + gy * v, gy * u - gx * v, gx, gy, px.t as f64, 1.0]
}

/// Adds `w j j^T` to the upper triangle of `h`.
#[inline]
fn add_outer(h: &mut [[f64; NP]; NP], j: &[f64; NP], w: f64) {
    for a in 0..NP {
        let wa = w * j[a];
        for b in a..NP {
            h[a][b] += wa * j[b];
        }
    }
}

/// Copies the upper triangle of `h` into the lower.
fn mirror(h: &mut [[f64; NP]; NP]) {
    for a in 0..NP {
        for b in 0..a {
            h[a][b] = h[b][a];
        }
    }
}

/// The normal equations `(h, g)` of the gain-free Jacobian ([`jacobian0`]) for the Jacobian
/// at `gain`: `D h D` and `D g`, `D = diag(gain, gain, gain, gain, 1, 1)`.
fn with_gain(mut h: [[f64; NP]; NP], mut g: [f64; NP], gain: f64) -> ([[f64; NP]; NP], [f64; NP]) {
    let d = |a: usize| if a < 4 { gain } else { 1.0 };
    for a in 0..NP {
        g[a] *= d(a);
        for b in 0..NP {
            h[a][b] *= d(a) * d(b);
        }
    }
    (h, g)
}

/// The B-spline interpolant of the coefficients `c` at `(x, y)` (the caller keeps the taps
/// inside, so `1 <= x, y` and well below `i32::MAX`: truncation is the floor, with no call
/// into libm's `floor`, which the x86-64 baseline has no instruction for, and a conversion to
/// `i32` is a few instructions where one to `usize` is some thirty).
#[inline(always)]
fn sample(c: &ImageF32, x: f64, y: f64) -> f32 {
    let (ix, iy) = (x as i32, y as i32);
    let wx = bspline_weights((x - ix as f64) as f32);
    let wy = bspline_weights((y - iy as f64) as f32);
    let w = c.width();
    let data = c.data();
    let base = (iy as usize - 1) * w + ix as usize - 1;
    let mut s = 0.0f32;
    for (r, wr) in wy.iter().enumerate() {
        let o = base + r * w;
        let row = &data[o..o + 4];
        s += wr * (wx[0] * row[0] + wx[1] * row[1] + wx[2] * row[2] + wx[3] * row[3]);
    }
    s
}

/// The cubic B-spline's four tap weights at fraction `f` (the same as
/// `weights(Interp::BSpline, f)`, with the divisions by 6 made multiplications).
#[inline(always)]
fn bspline_weights(f: f32) -> [f32; 4] {
    const SIXTH: f32 = 1.0 / 6.0;
    let (f2, g) = (f * f, 1.0 - f);
    let f3 = f2 * f;
    [
        g * g * g * SIXTH,
        (3.0 * f3 - 6.0 * f2 + 4.0) * SIXTH,
        (-3.0 * f3 + 3.0 * f2 + 3.0 * f + 1.0) * SIXTH,
        f3 * SIXTH,
    ]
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
#[path = "dense_tests.rs"]
mod tests;
