//! Lucas–Kanade solvers for one point at one pyramid level (the paper's Eq. 8–13).
//!
//! A point's reference window `T` (from frame 0) is matched to the current frame `I` under a
//! translation `d`: minimise `Σ [T(x) - N(I(x + d))]²` over the window, where `N` is a
//! photometric normalisation that maps the warped window onto the template's mean and
//! contrast (zero-mean normalised SSD). That removes any gain and offset change of the
//! brightness (clouds, sun, auto-exposure) from the problem instead of breaking it, at the cost
//! of nothing: the normal matrix is unchanged.
//!
//! Two solvers share this module:
//! - [`solve_once`], the traditional LK step (Eq. 11): one linearisation, one solve. The
//!   Jacobian is the mean of the template's and the warped window's gradients (Malis' efficient
//!   second-order minimisation), which cancels the second-order Taylor term; a plain one-sided
//!   gradient leaves a bias of order `d²` that the paper's `0.51 px` for `0.5 px` shows.
//! - [`solve_iterative`], the warp LK of Section 2.6.3, in inverse-compositional form (Baker &
//!   Matthews): the Jacobian and normal matrix come from the template and are computed once per
//!   point; each iteration re-samples the current frame at the updated position and solves for
//!   the update, until it is below the tolerance.
//!
//! With several channels (the `sobel2` variant tracks the two Gaussian-derivative images) the
//! channels' normal equations are summed.

use super::filter::gradient_kernels;
use super::image::ImageF32;
use super::interp::{sample_window, sample_window_derivative};
use super::{Gradient, Interp};

/// The reference window of one point at one level, with everything the solvers precompute.
#[derive(Clone, Debug, Default)]
pub struct LevelTemplate {
    /// Window centre in the reference region's level coordinates (integer pixel).
    pub cx: usize,
    pub cy: usize,
    /// Half side: the window is `2 half + 1` pixels square.
    pub half: usize,
    /// Channels.
    pub nch: usize,
    /// Zero-mean template values per channel, `nch * side²`.
    pub t: Vec<f32>,
    /// Mean of each channel's raw template values.
    pub tmean: Vec<f32>,
    /// Euclidean norm of each channel's zero-mean template.
    pub tnorm: Vec<f32>,
    /// Template gradients, `nch * side²` each.
    pub gx: Vec<f32>,
    pub gy: Vec<f32>,
    /// Inverse normal matrix `[a b; b c]` of the inverse-compositional solve.
    pub hinv: [f64; 3],
    /// Smallest eigenvalue of the normal matrix divided by the pixel count (grey²/px²).
    pub min_eig: f32,
}

impl LevelTemplate {
    /// Side of the window, px.
    pub fn side(&self) -> usize {
        2 * self.half + 1
    }

    /// Builds the template at centre `(cx, cy)` from reference channel images and their
    /// gradients. Returns `None` when the window does not fit in the images or the normal
    /// matrix is singular.
    pub fn build(
        cx: usize,
        cy: usize,
        half: usize,
        channels: &[ImageF32],
        grad_x: &[ImageF32],
        grad_y: &[ImageF32],
    ) -> Option<Self> {
        let side = 2 * half + 1;
        let img0 = channels.first()?;
        if cx < half || cy < half || cx + half >= img0.width() || cy + half >= img0.height() {
            return None;
        }
        let nch = channels.len();
        let n = side * side;
        let mut t = Vec::with_capacity(nch * n);
        let mut gx = Vec::with_capacity(nch * n);
        let mut gy = Vec::with_capacity(nch * n);
        let mut tmean = Vec::with_capacity(nch);
        let mut tnorm = Vec::with_capacity(nch);
        let (mut a, mut b, mut c) = (0.0f64, 0.0f64, 0.0f64);
        for ch in 0..nch {
            let start = t.len();
            for r in 0..side {
                for q in 0..side {
                    let (x, y) = (cx + q - half, cy + r - half);
                    t.push(channels[ch].get(x, y));
                    let (u, v) = (grad_x[ch].get(x, y), grad_y[ch].get(x, y));
                    gx.push(u);
                    gy.push(v);
                    a += (u * u) as f64;
                    b += (u * v) as f64;
                    c += (v * v) as f64;
                }
            }
            let mean = t[start..].iter().map(|&v| v as f64).sum::<f64>() / n as f64;
            let mut ss = 0.0f64;
            for v in &mut t[start..] {
                *v -= mean as f32;
                ss += (*v as f64) * (*v as f64);
            }
            tmean.push(mean as f32);
            tnorm.push(ss.sqrt() as f32);
        }
        let det = a * c - b * b;
        let lmin = 0.5 * ((a + c) - ((a - c) * (a - c) + 4.0 * b * b).sqrt());
        if det <= 1e-12 * (a + c).powi(2).max(1e-30) || !det.is_finite() {
            return None;
        }
        Some(Self {
            cx,
            cy,
            half,
            nch,
            t,
            tmean,
            tnorm,
            gx,
            gy,
            hinv: [c / det, -b / det, a / det],
            min_eig: (lmin / (nch * n) as f64) as f32,
        })
    }
}

/// Sum of `a[i] * b[i]` with eight independent accumulators, so it vectorises (a plain
/// sequential float sum cannot be reordered by the compiler).
#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// Sum of `a[i]`, vectorised like [`dot`].
#[inline]
fn sum(a: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let ca = a.chunks_exact(8);
    let ra = ca.remainder();
    for x in ca {
        for i in 0..8 {
            acc[i] += x[i];
        }
    }
    acc.iter().sum::<f32>() + ra.iter().sum::<f32>()
}

/// Scratch buffers reused across calls.
#[derive(Clone, Debug, Default)]
pub struct LkScratch {
    win: Vec<f32>,
    tmp: Vec<f32>,
    big: Vec<f32>,
    wgx: Vec<f32>,
    wgy: Vec<f32>,
    back: LevelTemplate,
}

/// Where the current level's images sit relative to the reference level's: a point at `p` in
/// reference level coordinates displaced by `d` is at `p + offset + d` in current coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LevelOffset {
    pub x: f64,
    pub y: f64,
}

/// Outcome of one solve at one level.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct LevelOutcome {
    /// Iterations run.
    pub iterations: u32,
    /// Last update was below the tolerance.
    pub converged: bool,
    /// The window stayed inside the current images and the numbers stayed finite.
    pub valid: bool,
}

/// Samples the window of `tmpl` displaced by `d` from every current channel into `s.win`
/// (`nch * side²`). `false` when it leaves the images.
fn sample(
    tmpl: &LevelTemplate,
    cur: &[ImageF32],
    interp: Interp,
    off: LevelOffset,
    d: (f64, f64),
    margin: usize,
    out: &mut Vec<f32>,
    tmp: &mut Vec<f32>,
) -> bool {
    let side = tmpl.side() + 2 * margin;
    let n = side * side;
    out.resize(tmpl.nch * n, 0.0);
    let x0 = tmpl.cx as f64 - (tmpl.half + margin) as f64 + off.x + d.0;
    let y0 = tmpl.cy as f64 - (tmpl.half + margin) as f64 + off.y + d.1;
    for ch in 0..tmpl.nch {
        let dst = &mut out[ch * n..(ch + 1) * n];
        if !sample_window(&cur[ch], interp, x0, y0, side, side, dst, tmp) {
            return false;
        }
    }
    true
}

/// Normalised residuals `e = N(w) - t` into `w` in place, channel by channel; returns the ZNCC
/// (mean over channels) of the window with the template.
fn normalise_residual(tmpl: &LevelTemplate, w: &mut [f32]) -> f32 {
    let n = tmpl.side() * tmpl.side();
    let mut zsum = 0.0f32;
    for ch in 0..tmpl.nch {
        let wv = &mut w[ch * n..(ch + 1) * n];
        let t = &tmpl.t[ch * n..(ch + 1) * n];
        let mean = sum(wv) / n as f32;
        wv.iter_mut().for_each(|v| *v -= mean);
        let ss = dot(wv, wv);
        // The template is zero-mean, so the cross term needs no mean correction.
        let cross = dot(wv, t);
        let wnorm = ss.sqrt();
        let tn = tmpl.tnorm[ch];
        let gain = if wnorm > 1e-9 { tn / wnorm } else { 0.0 };
        for (v, &tv) in wv.iter_mut().zip(t) {
            *v = *v * gain - tv;
        }
        zsum += if wnorm > 1e-9 && tn > 1e-9 {
            cross / (wnorm * tn)
        } else {
            0.0
        };
    }
    zsum / tmpl.nch as f32
}

/// Iterative (inverse-compositional) LK at one level: refines `d` (level px) until the update
/// is below `tol` or `max_iter` iterations have run.
#[allow(clippy::too_many_arguments)]
pub fn solve_iterative(
    tmpl: &LevelTemplate,
    cur: &[ImageF32],
    interp: Interp,
    off: LevelOffset,
    d: &mut (f64, f64),
    max_iter: u32,
    tol: f64,
    s: &mut LkScratch,
) -> LevelOutcome {
    let mut out = LevelOutcome::default();
    let [ha, hb, hc] = tmpl.hinv;
    for _ in 0..max_iter {
        out.iterations += 1;
        if !sample(tmpl, cur, interp, off, *d, 0, &mut s.win, &mut s.tmp) {
            return out;
        }
        normalise_residual(tmpl, &mut s.win);
        let bx = dot(&s.win, &tmpl.gx) as f64;
        let by = dot(&s.win, &tmpl.gy) as f64;
        let ux = ha * bx + hb * by;
        let uy = hb * bx + hc * by;
        if !ux.is_finite() || !uy.is_finite() {
            return out;
        }
        // Inverse composition for a translation: the template's update is undone on d.
        d.0 -= ux;
        d.1 -= uy;
        if ux * ux + uy * uy < tol * tol {
            out.converged = true;
            break;
        }
    }
    out.valid = true;
    out
}

/// Traditional LK at one level (Eq. 11): one linearisation around `d`, one 2x2 solve, with the
/// symmetric (template + current) gradient.
pub fn solve_once(
    tmpl: &LevelTemplate,
    cur: &[ImageF32],
    interp: Interp,
    op: Gradient,
    off: LevelOffset,
    d: &mut (f64, f64),
    s: &mut LkScratch,
) -> LevelOutcome {
    let mut out = LevelOutcome {
        iterations: 1,
        ..Default::default()
    };
    let (kd, ks) = gradient_kernels(op);
    let m = kd.len().max(ks.len()) / 2;
    if !sample(tmpl, cur, interp, off, *d, m, &mut s.big, &mut s.tmp) {
        return out;
    }
    let side = tmpl.side();
    let n = side * side;
    let bs = side + 2 * m;
    // Gradients of the warped window (interior of the sampled patch) and the window itself.
    s.win.resize(tmpl.nch * n, 0.0);
    s.wgx.resize(tmpl.nch * n, 0.0);
    s.wgy.resize(tmpl.nch * n, 0.0);
    let (rd, rs) = (kd.len() / 2, ks.len() / 2);
    for ch in 0..tmpl.nch {
        let big = &s.big[ch * bs * bs..(ch + 1) * bs * bs];
        for r in 0..side {
            for q in 0..side {
                let (y, x) = (r + m, q + m);
                let mut gx = 0.0f32;
                let mut gy = 0.0f32;
                for (i, kdv) in kd.iter().enumerate() {
                    for (j, ksv) in ks.iter().enumerate() {
                        let yy = y + j - rs;
                        let xx = x + i - rd;
                        gx += kdv * ksv * big[yy * bs + xx];
                        let yy = y + i - rd;
                        let xx = x + j - rs;
                        gy += kdv * ksv * big[yy * bs + xx];
                    }
                }
                let k = ch * n + r * side + q;
                s.wgx[k] = gx;
                s.wgy[k] = gy;
                s.win[k] = big[y * bs + x];
            }
        }
    }
    if op == Gradient::Spline && interp == Interp::BSpline {
        // The warped window's gradient straight from the spline, consistent with the
        // template's (the same interpolant's derivative at integer positions).
        let x0 = tmpl.cx as f64 - tmpl.half as f64 + off.x + d.0;
        let y0 = tmpl.cy as f64 - tmpl.half as f64 + off.y + d.1;
        for (ch, coeffs) in cur.iter().enumerate().take(tmpl.nch) {
            let gx = &mut s.wgx[ch * n..(ch + 1) * n];
            if !sample_window_derivative(coeffs, true, x0, y0, side, side, gx, &mut s.tmp) {
                return out;
            }
            let gy = &mut s.wgy[ch * n..(ch + 1) * n];
            if !sample_window_derivative(coeffs, false, x0, y0, side, side, gy, &mut s.tmp) {
                return out;
            }
        }
    }
    // One linear least-squares solve for the motion and a gain and offset per channel:
    // W - T ≈ -J·u + a (T - mean T) + b, with J the mean of the template's gradient (scaled by
    // the current contrast ratio) and the warped window's gradient. Estimating the photometric
    // terms jointly with the motion, instead of normalising first, keeps them from leaking into
    // the displacement (the window's statistics change with the motion itself).
    let mut ata = nalgebra::SMatrix::<f64, 6, 6>::zeros();
    let mut atr = nalgebra::SVector::<f64, 6>::zeros();
    for ch in 0..tmpl.nch {
        let wv = &s.win[ch * n..(ch + 1) * n];
        let t = &tmpl.t[ch * n..(ch + 1) * n];
        let wmean = sum(wv) / n as f32;
        let wss: f32 = wv.iter().map(|&v| (v - wmean) * (v - wmean)).sum();
        let tn = tmpl.tnorm[ch];
        let g = if tn > 1e-9 {
            (wss.sqrt() / tn) as f64
        } else {
            1.0
        };
        let tmean = tmpl.tmean[ch] as f64;
        let (ia, ib) = (2 + 2 * ch, 3 + 2 * ch);
        for k in 0..n {
            let kk = ch * n + k;
            let jx = 0.5 * (g * tmpl.gx[kk] as f64 + s.wgx[kk] as f64);
            let jy = 0.5 * (g * tmpl.gy[kk] as f64 + s.wgy[kk] as f64);
            let tz = t[k] as f64;
            let r = wv[k] as f64 - (tz + tmean);
            let row = [-jx, -jy, tz, 1.0];
            let idx = [0, 1, ia, ib];
            for (i, &ri) in row.iter().enumerate() {
                atr[idx[i]] += ri * r;
                for (j, &rj) in row.iter().enumerate() {
                    ata[(idx[i], idx[j])] += ri * rj;
                }
            }
        }
    }
    // Unused channel slots become independent unit unknowns.
    for ch in tmpl.nch..2 {
        ata[(2 + 2 * ch, 2 + 2 * ch)] = 1.0;
        ata[(3 + 2 * ch, 3 + 2 * ch)] = 1.0;
    }
    let Some(theta) = ata.lu().solve(&atr) else {
        return out;
    };
    let (ux, uy) = (theta[0], theta[1]);
    if !ux.is_finite() || !uy.is_finite() {
        return out;
    }
    // u is the motion left after d: the content sits at d + u.
    d.0 += ux;
    d.1 += uy;
    out.valid = true;
    out.converged = true;
    out
}

/// Forward-backward check (Kalal et al.): the current frame's window at `d` becomes a
/// template and is tracked back into the reference coefficients `reference` (same level,
/// same coordinates as the template's source), starting from `-start`. Returns the distance
/// between where it lands and where the point started, px, or `None` when the window left
/// either image. A point that locked onto the wrong place forward rarely comes back.
#[allow(clippy::too_many_arguments)]
pub fn forward_backward(
    tmpl: &LevelTemplate,
    cur: &[ImageF32],
    reference: &[ImageF32],
    interp: Interp,
    off: LevelOffset,
    d: (f64, f64),
    start: (f64, f64),
    max_iter: u32,
    tol: f64,
    s: &mut LkScratch,
) -> Option<f64> {
    let n = tmpl.side() * tmpl.side();
    let nch = tmpl.nch;
    // The backward template lives in the scratch so the check allocates nothing per frame.
    let mut back = std::mem::take(&mut s.back);
    back.cx = tmpl.half;
    back.cy = tmpl.half;
    back.half = tmpl.half;
    back.nch = nch;
    back.t.resize(nch * n, 0.0);
    back.gx.resize(nch * n, 0.0);
    back.gy.resize(nch * n, 0.0);
    back.tmean.resize(nch, 0.0);
    back.tnorm.resize(nch, 0.0);
    // Where the forward result put the window, in current coordinates.
    let x0 = tmpl.cx as f64 - tmpl.half as f64 + off.x + d.0;
    let y0 = tmpl.cy as f64 - tmpl.half as f64 + off.y + d.1;
    let result = backward_solve(
        &mut back,
        cur,
        reference,
        interp,
        (x0 - off.x, y0 - off.y),
        (x0, y0),
        d,
        start,
        max_iter,
        tol,
        s,
    );
    s.back = back;
    result
}

#[allow(clippy::too_many_arguments)]
fn backward_solve(
    back: &mut LevelTemplate,
    cur: &[ImageF32],
    reference: &[ImageF32],
    interp: Interp,
    in_reference: (f64, f64),
    (x0, y0): (f64, f64),
    d: (f64, f64),
    start: (f64, f64),
    max_iter: u32,
    tol: f64,
    s: &mut LkScratch,
) -> Option<f64> {
    let side = back.side();
    let n = side * side;
    let nch = back.nch;
    for (ch, cur_ch) in cur.iter().enumerate().take(nch) {
        let r = ch * n..(ch + 1) * n;
        if !sample_window(
            cur_ch,
            interp,
            x0,
            y0,
            side,
            side,
            &mut back.t[r.clone()],
            &mut s.tmp,
        ) {
            return None;
        }
        if interp == Interp::BSpline {
            let ok_x = sample_window_derivative(
                cur_ch,
                true,
                x0,
                y0,
                side,
                side,
                &mut back.gx[r.clone()],
                &mut s.tmp,
            );
            let ok_y = sample_window_derivative(
                cur_ch,
                false,
                x0,
                y0,
                side,
                side,
                &mut back.gy[r.clone()],
                &mut s.tmp,
            );
            if !ok_x || !ok_y {
                return None;
            }
        } else {
            // Central differences inside the window, one-sided at its edge.
            let t = &back.t[r.clone()];
            for y in 0..side {
                for x in 0..side {
                    let (xa, xb) = (x.saturating_sub(1), (x + 1).min(side - 1));
                    let (ya, yb) = (y.saturating_sub(1), (y + 1).min(side - 1));
                    let k = ch * n + y * side + x;
                    back.gx[k] = (t[y * side + xb] - t[y * side + xa]) / (xb - xa) as f32;
                    back.gy[k] = (t[yb * side + x] - t[ya * side + x]) / (yb - ya) as f32;
                }
            }
        }
        let t = &mut back.t[r.clone()];
        let mean = sum(t) / n as f32;
        t.iter_mut().for_each(|v| *v -= mean);
        back.tmean[ch] = mean;
        back.tnorm[ch] = dot(t, t).sqrt();
    }
    let (a, b, c) = (
        dot(&back.gx, &back.gx) as f64,
        dot(&back.gx, &back.gy) as f64,
        dot(&back.gy, &back.gy) as f64,
    );
    let det = a * c - b * b;
    if det.is_nan() || det <= 1e-12 {
        return None;
    }
    back.hinv = [c / det, -b / det, a / det];
    // The window's top-left in reference coordinates is `in_reference` + b; with cx = half
    // the solver samples at off_b + b.
    let off_b = LevelOffset {
        x: in_reference.0,
        y: in_reference.1,
    };
    let mut bd = (-start.0, -start.1);
    let out = solve_iterative(back, reference, interp, off_b, &mut bd, max_iter, tol, s);
    if !out.valid {
        return None;
    }
    Some(((d.0 + bd.0).powi(2) + (d.1 + bd.1).powi(2)).sqrt())
}

/// ZNCC (mean over channels) of the template with the current window at `d`, or `None` when
/// the window leaves the images. Also returns the RMS of the normalised residual.
pub fn zncc_at(
    tmpl: &LevelTemplate,
    cur: &[ImageF32],
    interp: Interp,
    off: LevelOffset,
    d: (f64, f64),
    s: &mut LkScratch,
) -> Option<(f32, f32)> {
    if !sample(tmpl, cur, interp, off, d, 0, &mut s.win, &mut s.tmp) {
        return None;
    }
    let z = normalise_residual(tmpl, &mut s.win);
    let rms = (s.win.iter().map(|&e| (e as f64) * (e as f64)).sum::<f64>()
        / s.win.len().max(1) as f64)
        .sqrt() as f32;
    Some((z, rms))
}

#[cfg(test)]
mod tests;
