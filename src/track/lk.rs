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
//!
//! Both solvers also take an optional [`WindowWarp`], the linear part of the window's motion
//! (a target that turns or changes scale): the current frame is then read on the window's
//! grid turned and scaled about its centre, so the window is matched to the template as it
//! now looks, and only its translation is solved for (the warp enters through the sampling
//! coordinates and the update, the template's gradients and normal matrix stay frame 0's).
//! `None` is the translation LK, computed exactly as without the option.

use super::filter::gradient_kernels;
use super::image::ImageF32;
use super::interp::{bspline_derivative_weights, sample_window, sample_window_derivative, weights};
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

/// The linear part of a window's warp: the template's sample at offset `x` from the window's
/// centre is read from the current frame at `centre + off + d + M x`. The identity would be
/// the translation LK, which the solvers run instead when they are given no warp.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WindowWarp {
    /// Row-major `[m00, m01, m10, m11]`.
    pub m: [f64; 4],
}

impl WindowWarp {
    /// The similarity `I + [[a, -b], [b, a]]` (`a = s cos(theta) - 1`, `b = s sin(theta)`):
    /// a turn by `theta` and a scale `s` about the window's centre.
    pub fn similarity(a: f64, b: f64) -> Self {
        Self {
            m: [1.0 + a, -b, b, 1.0 + a],
        }
    }

    /// How far the warp moves the corners of a window of half side `half` from where a
    /// translation puts them, px (the largest of the four).
    pub fn corner_px(&self, half: f64) -> f64 {
        let [m00, m01, m10, m11] = self.m;
        [(half, half), (half, -half)]
            .into_iter()
            .map(|(x, y)| ((m00 - 1.0) * x + m01 * y).hypot(m10 * x + (m11 - 1.0) * y))
            .fold(0.0, f64::max)
    }

    /// `M u`.
    pub fn apply(&self, u: (f64, f64)) -> (f64, f64) {
        let [m00, m01, m10, m11] = self.m;
        (m00 * u.0 + m01 * u.1, m10 * u.0 + m11 * u.1)
    }
}

/// Samples the `side` x `side` window centred on `(xc, yc)` of `src` on the grid turned and
/// scaled by `warp` (sample `(q, r)` at `(xc, yc) + M (q - h, r - h)`, `h = (side - 1) / 2`),
/// into `out`; with `grad` (cubic B-spline coefficients only) also the gradient of the
/// sampled window with respect to the window's own coordinates, `Mᵀ ∇I`. `false`, leaving the
/// outputs unspecified, when any tap would fall outside `src` or a coordinate is not finite.
#[allow(clippy::too_many_arguments)]
pub fn sample_warped(
    src: &ImageF32,
    kind: Interp,
    xc: f64,
    yc: f64,
    warp: &WindowWarp,
    side: usize,
    out: &mut [f32],
    mut grad: Option<(&mut [f32], &mut [f32])>,
) -> bool {
    let [m00, m01, m10, m11] = warp.m;
    let h = side.saturating_sub(1) as f64 / 2.0;
    // The grid is a parallelogram: its extent is reached at the corners.
    let ex = (m00.abs() + m01.abs()) * h + 1e-9;
    let ey = (m10.abs() + m11.abs()) * h + 1e-9;
    if !(xc.is_finite() && yc.is_finite() && ex.is_finite() && ey.is_finite()) {
        return false;
    }
    let (w, ht) = (src.width() as f64, src.height() as f64);
    if (xc - ex).floor() < 1.0
        || (yc - ey).floor() < 1.0
        || (xc + ex).floor() + 2.0 > w - 1.0
        || (yc + ey).floor() + 2.0 > ht - 1.0
    {
        return false;
    }
    for r in 0..side {
        let y = r as f64 - h;
        let (rx, ry) = (xc + m01 * y, yc + m11 * y);
        for q in 0..side {
            let x = q as f64 - h;
            let (px, py) = (rx + m00 * x, ry + m10 * x);
            let (fx0, fy0) = (px.floor(), py.floor());
            let (bx, by) = (fx0 as usize - 1, fy0 as usize - 1);
            let (fx, fy) = ((px - fx0) as f32, (py - fy0) as f32);
            let (wx, wy) = (weights(kind, fx), weights(kind, fy));
            let k = r * side + q;
            match grad.as_mut() {
                None => {
                    let mut v = 0.0f32;
                    for (j, wyj) in wy.iter().enumerate() {
                        let s = &src.row(by + j)[bx..bx + 4];
                        v += wyj * (wx[0] * s[0] + wx[1] * s[1] + wx[2] * s[2] + wx[3] * s[3]);
                    }
                    out[k] = v;
                }
                Some((gx, gy)) => {
                    let (dx, dy) = (
                        bspline_derivative_weights(fx),
                        bspline_derivative_weights(fy),
                    );
                    let (mut v, mut ix, mut iy) = (0.0f32, 0.0f32, 0.0f32);
                    for j in 0..4 {
                        let s = &src.row(by + j)[bx..bx + 4];
                        let along = wx[0] * s[0] + wx[1] * s[1] + wx[2] * s[2] + wx[3] * s[3];
                        let slope = dx[0] * s[0] + dx[1] * s[1] + dx[2] * s[2] + dx[3] * s[3];
                        v += wy[j] * along;
                        ix += wy[j] * slope;
                        iy += dy[j] * along;
                    }
                    out[k] = v;
                    gx[k] = (m00 as f32) * ix + (m10 as f32) * iy;
                    gy[k] = (m01 as f32) * ix + (m11 as f32) * iy;
                }
            }
        }
    }
    true
}

/// What a target's windows were turned and scaled by lately, for the next frame's warp: the
/// linear part `(a, b)` of its similarity (`I + [[a, -b], [b, a]]`, in the image: the camera's
/// roll is in it) as fitted frame by frame. It predicts nothing for a target that only
/// translates (its solves stay the translation LK exactly), nor for one whose similarity was
/// significant in a frame now and then (an exposure jump, blur: spurious turns), only for a
/// target seen to turn ([`TurnMemory::turning`]); it forgets [`TURN_MEMORY_FRAMES`] frames
/// after the last significant similarity.
#[derive(Clone, Debug, Default)]
pub struct TurnMemory {
    /// The last two fits recorded, with their frame numbers.
    last: Option<(u64, (f64, f64))>,
    prev: Option<(u64, (f64, f64))>,
    /// Frame of the last significant similarity.
    significant_at: Option<u64>,
    /// Running share of the frames whose similarity was significant (time constant
    /// [`TURN_SHARE_FRAMES`]).
    share: f64,
    /// The prediction for the frame being tracked ([`TurnMemory::begin`]).
    predicted: Option<(f64, f64)>,
}

/// Frames a [`TurnMemory`] keeps its fits after the last significant similarity.
pub const TURN_MEMORY_FRAMES: u64 = 60;

/// Time constant of the running share of significant similarities, frames.
pub const TURN_SHARE_FRAMES: f64 = 30.0;

/// A target whose similarity has been significant in at least this running share of frames
/// turns: its similarity is then kept in every frame, significant or not (as the camera's roll
/// is once the camera has been seen to roll), so that its centre and angle are measured by the
/// model also while it turns through its rest angle.
pub const TURNING_SHARE: f64 = 0.2;

impl TurnMemory {
    /// Predicts the linear part for frame `frame`: constant rate from the last two fits when
    /// they are the two frames before, else the last fit; `None` unless the target turns.
    pub fn begin(&mut self, frame: u64) {
        self.predicted = None;
        let Some(at) = self.significant_at else {
            return;
        };
        if frame.saturating_sub(at) > TURN_MEMORY_FRAMES {
            *self = Self::default();
            return;
        }
        if !self.turning() {
            return;
        }
        self.predicted = match (self.last, self.prev) {
            (Some((f1, l)), Some((f0, p))) if f1 + 1 == frame && f0 + 1 == f1 => {
                Some((2.0 * l.0 - p.0, 2.0 * l.1 - p.1))
            }
            (Some((_, l)), _) => Some(l),
            _ => None,
        };
    }

    /// The prediction for the frame being tracked.
    pub fn predicted(&self) -> Option<(f64, f64)> {
        self.predicted
    }

    /// The target has been seen to turn ([`TURNING_SHARE`]).
    pub fn turning(&self) -> bool {
        self.share >= TURNING_SHARE
    }

    /// Records the similarity fitted in frame `frame` and whether it was `significant`, or
    /// that none could be fitted (`None`).
    pub fn record(&mut self, frame: u64, fit: Option<(f64, f64)>, significant: bool) {
        if significant {
            self.significant_at = Some(frame);
        }
        if self.significant_at.is_none() {
            return;
        }
        let k = if significant { 1.0 } else { 0.0 };
        self.share += (k - self.share) / TURN_SHARE_FRAMES;
        if let Some(f) = fit.filter(|f| f.0.is_finite() && f.1.is_finite()) {
            self.prev = self.last;
            self.last = Some((frame, f));
        }
    }
}

/// Scratch buffers reused across calls.
#[derive(Clone, Debug, Default)]
pub struct LkScratch {
    win: Vec<f32>,
    tmp: Vec<f32>,
    big: Vec<f32>,
    wgx: Vec<f32>,
    wgy: Vec<f32>,
    /// Values a warped gradient read also returns, discarded (`solve_once`).
    tmp2: Vec<f32>,
    back: LevelTemplate,
    /// The target's recent turn (kept here, with the buffers its solves reuse, so that the
    /// tracker that owns the scratch carries it from frame to frame).
    pub turn: TurnMemory,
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

/// Samples the window of `tmpl` displaced by `d` (and warped by `warp`, about its centre)
/// from every current channel into `s.win` (`nch * side²`). `false` when it leaves the images.
#[allow(clippy::too_many_arguments)]
fn sample(
    tmpl: &LevelTemplate,
    cur: &[ImageF32],
    interp: Interp,
    off: LevelOffset,
    d: (f64, f64),
    margin: usize,
    warp: Option<&WindowWarp>,
    out: &mut Vec<f32>,
    tmp: &mut Vec<f32>,
) -> bool {
    let side = tmpl.side() + 2 * margin;
    let n = side * side;
    out.resize(tmpl.nch * n, 0.0);
    if let Some(w) = warp {
        let xc = tmpl.cx as f64 + off.x + d.0;
        let yc = tmpl.cy as f64 + off.y + d.1;
        return (0..tmpl.nch).all(|ch| {
            let dst = &mut out[ch * n..(ch + 1) * n];
            sample_warped(&cur[ch], interp, xc, yc, w, side, dst, None)
        });
    }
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
/// is below `tol` or `max_iter` iterations have run. With `warp` the current frame is read
/// on the window's grid warped about its centre; the template's update `u` (in the window's
/// coordinates) is then undone on `d` as `M u` (the warp `x -> M x + d` composed with the
/// inverse of the template's translation `x -> x + u` is `x -> M x + d - M u`).
#[allow(clippy::too_many_arguments)]
pub fn solve_iterative(
    tmpl: &LevelTemplate,
    cur: &[ImageF32],
    interp: Interp,
    off: LevelOffset,
    d: &mut (f64, f64),
    max_iter: u32,
    tol: f64,
    warp: Option<&WindowWarp>,
    s: &mut LkScratch,
) -> LevelOutcome {
    let mut out = LevelOutcome::default();
    let [ha, hb, hc] = tmpl.hinv;
    for _ in 0..max_iter {
        out.iterations += 1;
        if !sample(tmpl, cur, interp, off, *d, 0, warp, &mut s.win, &mut s.tmp) {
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
        match warp {
            None => {
                d.0 -= ux;
                d.1 -= uy;
            }
            Some(w) => {
                let (vx, vy) = w.apply((ux, uy));
                d.0 -= vx;
                d.1 -= vy;
            }
        }
        if ux * ux + uy * uy < tol * tol {
            out.converged = true;
            break;
        }
    }
    out.valid = true;
    out
}

/// Traditional LK at one level (Eq. 11): one linearisation around `d`, one 2x2 solve, with the
/// symmetric (template + current) gradient. With `warp` the window is read on its warped grid
/// (so its gradients are in the window's own coordinates, like the template's) and the
/// solved motion `u` moves `d` by `M u`.
#[allow(clippy::too_many_arguments)]
pub fn solve_once(
    tmpl: &LevelTemplate,
    cur: &[ImageF32],
    interp: Interp,
    op: Gradient,
    off: LevelOffset,
    d: &mut (f64, f64),
    warp: Option<&WindowWarp>,
    s: &mut LkScratch,
) -> LevelOutcome {
    let mut out = LevelOutcome {
        iterations: 1,
        ..Default::default()
    };
    let (kd, ks) = gradient_kernels(op);
    let m = kd.len().max(ks.len()) / 2;
    if !sample(tmpl, cur, interp, off, *d, m, warp, &mut s.big, &mut s.tmp) {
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
            if let Some(w) = warp {
                s.tmp2.resize(n, 0.0);
                let r = ch * n..(ch + 1) * n;
                let grad = Some((&mut s.wgx[r.clone()], &mut s.wgy[r.clone()]));
                let (xc, yc) = (x0 + tmpl.half as f64, y0 + tmpl.half as f64);
                if !sample_warped(coeffs, interp, xc, yc, w, side, &mut s.tmp2[..], grad) {
                    return out;
                }
                continue;
            }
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
    // u is the motion left after d: the content sits at d + u (d + M u when warped: u is in
    // the window's coordinates).
    let (ux, uy) = warp.map_or((ux, uy), |w| w.apply((ux, uy)));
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
/// either image. A point that locked onto the wrong place forward rarely comes back. With
/// `warp` the current window is read on its warped grid (as the forward solve read it), so it
/// is tracked back by translation alone.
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
    warp: Option<&WindowWarp>,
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
        warp,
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
    warp: Option<&WindowWarp>,
    s: &mut LkScratch,
) -> Option<f64> {
    let side = back.side();
    let n = side * side;
    let nch = back.nch;
    for (ch, cur_ch) in cur.iter().enumerate().take(nch) {
        let r = ch * n..(ch + 1) * n;
        if let Some(w) = warp {
            let (xc, yc) = (x0 + back.half as f64, y0 + back.half as f64);
            let bspline = interp == Interp::BSpline;
            let grad = bspline.then(|| (&mut back.gx[r.clone()], &mut back.gy[r.clone()]));
            let t = &mut back.t[r.clone()];
            if !sample_warped(cur_ch, interp, xc, yc, w, side, t, grad) {
                return None;
            }
            if !bspline {
                central_differences(back, ch, side);
            }
        } else {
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
                central_differences(back, ch, side);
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
    let out = solve_iterative(
        back, reference, interp, off_b, &mut bd, max_iter, tol, None, s,
    );
    if !out.valid {
        return None;
    }
    Some(((d.0 + bd.0).powi(2) + (d.1 + bd.1).powi(2)).sqrt())
}

/// Central differences of channel `ch` of `back.t` inside the window into `back.gx`,
/// `back.gy`, one-sided at its edge.
fn central_differences(back: &mut LevelTemplate, ch: usize, side: usize) {
    let n = side * side;
    let t = &back.t[ch * n..(ch + 1) * n];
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
    zncc_at_warped(tmpl, cur, interp, off, d, None, s)
}

/// [`zncc_at`] with the window read on its grid warped by `warp` (`None`: as `zncc_at`).
pub fn zncc_at_warped(
    tmpl: &LevelTemplate,
    cur: &[ImageF32],
    interp: Interp,
    off: LevelOffset,
    d: (f64, f64),
    warp: Option<&WindowWarp>,
    s: &mut LkScratch,
) -> Option<(f32, f32)> {
    if !sample(tmpl, cur, interp, off, d, 0, warp, &mut s.win, &mut s.tmp) {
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
