//! One attempt (every point solved by LK from one start) and the robust combination of its
//! points into one displacement.

use super::reference::TrackPoint;
use super::region::round_up;
use super::TargetTracker;
use crate::track::lk::{self, LevelOffset};
use crate::track::{Frame, Method, TargetModel};
/// One point's result in one attempt.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct PointResult {
    pub(super) dx: f64,
    pub(super) dy: f64,
    pub(super) zncc: f32,
    pub(super) rms: f32,
    /// Forward-backward error, px (NaN when the check is off).
    pub(super) fb: f32,
    pub(super) usable: bool,
    /// LK kept the point (correlation, forward-backward check, residual not outstanding),
    /// whether or not it agreed with the translation consensus.
    pub(super) lk_ok: bool,
    /// An inlier of the translation consensus (restored when the similarity is not kept).
    pub(super) cons_ok: bool,
    /// The single-step methods (`lk`, `pyramid`) only: the step one more linearisation at
    /// the result would take, px (level 0), what the result is still off by as far as the
    /// window can tell; NaN when that step failed, zero for the iterative methods.
    pub(super) next: (f64, f64),
}

/// The combined result of one attempt from one starting point.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Attempt {
    pub(super) dx: f64,
    pub(super) dy: f64,
    pub(super) inliers: u32,
    pub(super) zncc: f32,
    pub(super) rms: f32,
    pub(super) fb: f32,
    pub(super) spread: f32,
    pub(super) levels: u32,
    /// Rotation of the points about the region's centre, rad (0 with the translation model).
    pub(super) rot_rad: f64,
    /// The linear part `(a, b)` of the similarity last fitted to the points, whether kept or
    /// not (`None` with the translation model or too few points), and whether it was
    /// significant: what the next frame's warp is predicted from.
    pub(super) turn: Option<((f64, f64), bool)>,
    /// The linear part `(a, b)` of the field about which the translation consensus was taken
    /// (about the region's centre, [`TargetTracker::centre_px`]; `None`: about nothing, the
    /// plain consensus).
    pub(super) field: Option<(f64, f64)>,
}

impl Attempt {
    pub(super) fn share(&self, points: usize) -> f32 {
        self.inliers as f32 / points.max(1) as f32
    }
    /// The displacement found, px.
    pub(super) fn displacement(&self) -> (f64, f64) {
        (self.dx, self.dy)
    }

    /// Ranking of attempts: more agreeing points and better correlation win.
    pub(super) fn merit(&self, points: usize) -> f32 {
        self.share(points) * self.zncc.max(0.0)
    }
}

/// A fitted rotation or scale is kept only when it moves the points by this much at their RMS
/// distance from their centroid, px.
const MIN_ROTATION_EFFECT_PX: f64 = 0.15;

/// Extra reach of the current region beyond the windows, in level pixels.
const REACH_LEVEL_PX: i64 = 4;

/// A predicted turn is used to warp the windows only when it moves a level-0 window's corners
/// by at least this, px (below it the translation LK runs, unchanged).
const MIN_WARP_PX: f64 = 0.01;

/// The points are solved again with the similarity just fitted when it moves a window's
/// corners by at least this much more than the warp they were solved with, px: a window
/// matched under a turn that is off by `delta` is biased by a fraction of `delta` at its
/// corners (0.35 px at 2 degrees for a 21 px window gave errors of 0.02 to 0.04 px).
const REWARP_PX: f64 = 0.02;

/// A significant similarity counts towards the target's turning ([`lk::TurnMemory`]) only when
/// the robust spread of the points about it is within this, px: a rigid target that turns is
/// explained by it to a few thousandths of a pixel, while the similarities an exposure jump or
/// blur makes significant (clipping and smear bias the outer windows) leave tenths (0.55 px
/// on `exposure-steps`, which with a running share alone became "turning" and lost 0.05 px
/// RMS).
const TURN_FIT_SPREAD_PX: f64 = 0.05;

/// At most this many solves with a corrected warp per attempt.
const MAX_REWARPS: usize = 2;

/// Where the points' solves start, frame px.
#[derive(Clone, Copy, Debug)]
enum Starts {
    /// Every point from the same displacement.
    All((f64, f64)),
    /// Each point from a similarity's displacement at its frame-0 position.
    Model(Similarity),
}

impl Starts {
    fn at(&self, p: &TrackPoint) -> (f64, f64) {
        match self {
            Starts::All(d) => *d,
            Starts::Model(m) => m.at((p.x, p.y)),
        }
    }
}

/// A similarity fitted to the points: `d(p) = t + [[a, -b], [b, a]] (p - c)`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Similarity {
    c: (f64, f64),
    t: (f64, f64),
    a: f64,
    b: f64,
}

impl Similarity {
    fn at(&self, p: (f64, f64)) -> (f64, f64) {
        let (u, v) = (p.0 - self.c.0, p.1 - self.c.1);
        (
            self.a * u - self.b * v + self.t.0,
            self.b * u + self.a * v + self.t.1,
        )
    }
}

impl TargetTracker {
    /// One attempt: every point solved from `start` (frame px) using levels `0..=top`.
    /// Per-point results land in `self.results`. With the similarity model, the windows are
    /// warped by the target's predicted turn ([`lk::TurnMemory`]) and, when the similarity
    /// fitted to the points turns them measurably more or less than that, solved again at
    /// full resolution warped by the fit, each from the fit's displacement at its position.
    pub(super) fn attempt(&mut self, frame: &Frame, start: (f64, f64), top: usize) -> Attempt {
        let p = &self.params;
        let top = match p.method {
            Method::Lk | Method::Warp => 0,
            _ => top.min(self.lmax),
        };
        let s = 1i64 << top;
        let max_half = self
            .points
            .iter()
            .flat_map(|pt| pt.levels.iter().take(top + 1).enumerate())
            .filter_map(|(l, t)| t.as_ref().map(|t| (t.half as i64) << l))
            .max()
            .unwrap_or(0);
        let margin = round_up(max_half + s * (3 + REACH_LEVEL_PX) + self.alias_reach, s);
        let shift_x = (start.0 / s as f64).round() as i64 * s;
        let shift_y = (start.1 / s as f64).round() as i64 * s;
        let cx = self.roi.x as i64 + shift_x - margin;
        let cy = self.roi.y as i64 + shift_y - margin;
        let w = round_up(self.roi.w as i64 + 2 * margin, s) as usize;
        let h = round_up(self.roi.h as i64 + 2 * margin, s) as usize;
        self.cur.prepare(frame, cx, cy, w, h, top, p, true);

        let similarity = p.target_model == TargetModel::Similarity;
        let half0 = self
            .points
            .iter()
            .filter_map(|pt| pt.levels.first()?.as_ref().map(|t| t.half))
            .max()
            .unwrap_or(0) as f64;
        let mut used = if similarity {
            self.scratch.turn.predicted()
        } else {
            None
        };
        let warp_of = |ab: Option<(f64, f64)>| {
            ab.map(|(a, b)| lk::WindowWarp::similarity(a, b))
                .filter(|w| w.corner_px(half0) >= MIN_WARP_PX)
        };
        let mut warp = warp_of(used);
        // A turning target's points start where its predicted turn puts them about the
        // centre (`start` is the centre's displacement: the similarity is kept).
        let starts = match used {
            Some((a, b)) => Starts::Model(Similarity {
                c: self.centre_px(),
                t: start,
                a,
                b,
            }),
            None => Starts::All(start),
        };
        let mut a = self.solve_points(starts, top, (cx, cy), warp.as_ref(), used);
        let mut fitted = None;
        // What the attempt had before a trial solve warped by a fit, for a target not yet seen
        // to turn: taken back unless the warped solve's similarity explains the points well.
        let mut trial: Option<(Attempt, Vec<PointResult>)> = None;
        for round in 0..=MAX_REWARPS {
            if !similarity || a.inliers < 4 {
                break;
            }
            let centre = self.centre_px();
            let p = &self.params;
            let turning = self.scratch.turn.turning();
            let Some(s) = refine_similarity(
                &mut self.results,
                &self.points,
                centre,
                p.inlier_px as f64,
                turning,
                used.unwrap_or((0.0, 0.0)),
                &mut self.sort_buf,
            ) else {
                break;
            };
            // A turn counts towards the target's turning only when the similarity explains
            // its points well.
            let clean = s.significant && (s.spread as f64) <= TURN_FIT_SPREAD_PX;
            fitted = Some(((s.model.a, s.model.b), clean));
            if s.kept {
                a = Attempt {
                    dx: s.dx,
                    dy: s.dy,
                    inliers: s.inliers,
                    spread: s.spread,
                    rot_rad: s.rot_rad,
                    ..a
                };
            }
            // Solve again when the windows were warped by a turn measurably different from
            // the one fitted (or not warped, and the fit is kept).
            let (ua, ub) = used.unwrap_or((0.0, 0.0));
            let off = lk::WindowWarp::similarity(s.model.a - ua, s.model.b - ub).corner_px(half0);
            if round == MAX_REWARPS || !s.kept || off < REWARP_PX {
                break;
            }
            if !turning && trial.is_none() {
                trial = Some((a, self.results.clone()));
            }
            used = Some((s.model.a, s.model.b));
            warp = warp_of(used);
            a = self.solve_points(Starts::Model(s.model), 0, (cx, cy), warp.as_ref(), used);
        }
        // (Taking every warped solve of a significant similarity made `exposure-steps` 0.157
        // px RMS from 0.110 and `blur-fast` 0.245 from 0.240: there clipping and smear bias
        // the outer windows, the similarity is spurious and leaves tenths of a pixel.)
        if let Some((a0, r0)) = trial {
            if !fitted.is_some_and(|f| f.1) {
                a = a0;
                self.results = r0;
                fitted = fitted.map(|f| (f.0, false));
            }
        }
        a.turn = fitted;
        a.levels = top as u32;
        a
    }

    /// Every point solved by LK using levels `0..=top` of the current region (prepared at
    /// `origin`, frame px) from `starts`, its windows warped by `warp`; the forward-backward
    /// check on the questionable ones; their translation consensus ([`combine`]), taken
    /// about the linear field `[[a, -b], [b, a]] (p - centre)` of `field` when given (a
    /// turning target: at 3 degrees the points of a 70 px region differ by 1.8 px, beyond the
    /// consensus' `inlier_px`, so it kept too few of them for the similarity). Per-point
    /// results land in `self.results`.
    fn solve_points(
        &mut self,
        starts: Starts,
        top: usize,
        (cx, cy): (i64, i64),
        warp: Option<&lk::WindowWarp>,
        field: Option<(f64, f64)>,
    ) -> Attempt {
        let p = &self.params;
        self.results.clear();
        let (ref_ox, ref_oy) = (self.reference.ox, self.reference.oy);
        for pt in &self.points {
            let start = starts.at(pt);
            let mut d = start;
            let mut ok = true;
            for l in (0..=top).rev() {
                let Some(tm) = pt.levels[l].as_ref() else {
                    continue;
                };
                let sc = (1i64 << l) as f64;
                let off = LevelOffset {
                    x: ((ref_ox - cx) >> l) as f64,
                    y: ((ref_oy - cy) >> l) as f64,
                };
                let mut dl = (d.0 / sc, d.1 / sc);
                let cur = &self.cur.coeffs[l];
                let out = match p.method {
                    Method::Lk | Method::Pyramid => lk::solve_once(
                        tm,
                        cur,
                        p.interp,
                        p.gradient,
                        off,
                        &mut dl,
                        warp,
                        &mut self.scratch,
                    ),
                    _ => {
                        let tol = if l == 0 {
                            p.tolerance_px as f64
                        } else {
                            0.02f64.max(p.tolerance_px as f64)
                        };
                        lk::solve_iterative(
                            tm,
                            cur,
                            p.interp,
                            off,
                            &mut dl,
                            p.max_iterations,
                            tol,
                            warp,
                            &mut self.scratch,
                        )
                    }
                };
                if !out.valid {
                    if l == 0 {
                        ok = false;
                        break;
                    }
                    // A coarse level that ran off keeps the estimate it started from.
                    continue;
                }
                let moved = ((dl.0 - d.0 / sc).powi(2) + (dl.1 - d.1 / sc).powi(2)).sqrt();
                if l > 0 && moved > tm.half as f64 {
                    // Further than its own window: the coarse level locked onto something
                    // else (background, another period); trust the finer levels instead.
                    continue;
                }
                d = (dl.0 * sc, dl.1 * sc);
            }
            let mut r = PointResult {
                dx: d.0,
                dy: d.1,
                ..Default::default()
            };
            if ok && matches!(p.method, Method::Lk | Method::Pyramid) {
                // One linearisation is not converged where the start was far (fast motion,
                // a poor prediction): the next step, not taken, says by how much.
                if let Some(tm) = pt.levels[0].as_ref() {
                    let off = LevelOffset {
                        x: (ref_ox - cx) as f64,
                        y: (ref_oy - cy) as f64,
                    };
                    let mut d2 = d;
                    let out = lk::solve_once(
                        tm,
                        &self.cur.coeffs[0],
                        p.interp,
                        p.gradient,
                        off,
                        &mut d2,
                        warp,
                        &mut self.scratch,
                    );
                    r.next = if out.valid {
                        (d2.0 - d.0, d2.1 - d.1)
                    } else {
                        (f64::NAN, f64::NAN)
                    };
                }
            }
            if ok {
                if let Some(tm) = pt.levels[0].as_ref() {
                    let off = LevelOffset {
                        x: (ref_ox - cx) as f64,
                        y: (ref_oy - cy) as f64,
                    };
                    if let Some((z, rms)) = lk::zncc_at_warped(
                        tm,
                        &self.cur.coeffs[0],
                        p.interp,
                        off,
                        d,
                        warp,
                        &mut self.scratch,
                    ) {
                        r.zncc = z;
                        r.rms = rms;
                        r.usable = z >= p.min_zncc;
                    }
                    r.fb = f32::NAN;
                }
            }
            self.results.push(r);
        }
        if p.fb_max_px > 0.0 {
            // The forward-backward check runs on the windows that look questionable: a
            // residual above the crowd's or a correlation below `ok_zncc` (occluder edges,
            // reflections, a wrong lock). Clean windows pass it anyway, so skipping them
            // keeps the check nearly free on ordinary frames.
            self.sort_buf.clear();
            self.sort_buf.extend(
                self.results
                    .iter()
                    .filter(|r| r.usable)
                    .map(|r| r.rms as f64),
            );
            let rms_med = median(&mut self.sort_buf);
            let off = LevelOffset {
                x: (ref_ox - cx) as f64,
                y: (ref_oy - cy) as f64,
            };
            for (pt, r) in self.points.iter().zip(self.results.iter_mut()) {
                let questionable = (r.rms as f64) > 1.25 * rms_med + 0.2 || r.zncc < p.ok_zncc;
                if !r.usable || !questionable {
                    continue;
                }
                let Some(tm) = pt.levels[0].as_ref() else {
                    continue;
                };
                let fb = lk::forward_backward(
                    tm,
                    &self.cur.coeffs[0],
                    &self.reference.coeffs[0],
                    p.interp,
                    off,
                    (r.dx, r.dy),
                    starts.at(pt),
                    // A check against a 0.3 px limit needs no finer answer.
                    p.max_iterations.min(10),
                    0.01,
                    warp,
                    &mut self.scratch,
                );
                r.fb = fb.map_or(f32::INFINITY, |v| v as f32);
                r.usable = r.fb <= p.fb_max_px;
            }
        }
        let Some((a, b)) = field else {
            return combine(&mut self.results, p.inlier_px as f64, &mut self.sort_buf);
        };
        let (x0, y0) = self.centre_px();
        let lin = |pt: &TrackPoint| {
            let (u, v) = (pt.x - x0, pt.y - y0);
            (a * u - b * v, b * u + a * v)
        };
        for (pt, r) in self.points.iter().zip(self.results.iter_mut()) {
            let (fx, fy) = lin(pt);
            r.dx -= fx;
            r.dy -= fy;
        }
        let att = combine(&mut self.results, p.inlier_px as f64, &mut self.sort_buf);
        for (pt, r) in self.points.iter().zip(self.results.iter_mut()) {
            let (fx, fy) = lin(pt);
            r.dx += fx;
            r.dy += fy;
        }
        Attempt {
            field: Some((a, b)),
            ..att
        }
    }
}

/// Robust combination of point results: windows with an outstanding residual are dropped, then
/// median consensus, inliers within three robust standard deviations (at least 0.05 px, at most
/// `inlier_px`), mean of the inliers. Marks non-inliers unusable.
pub(super) fn combine(results: &mut [PointResult], inlier_px: f64, buf: &mut Vec<f64>) -> Attempt {
    let usable = results.iter().filter(|r| r.usable).count();
    if usable == 0 {
        return Attempt::default();
    }
    // A window whose photometric residual stands out (an occluder's edge, a reflection) is
    // biased even when it still correlates: drop it before the consensus.
    buf.clear();
    buf.extend(results.iter().filter(|r| r.usable).map(|r| r.rms as f64));
    let rms_med = median(buf);
    if usable >= 3 {
        for r in results.iter_mut() {
            if r.usable && r.rms as f64 > 3.0 * rms_med + 0.5 {
                r.usable = false;
            }
        }
    }
    for r in results.iter_mut() {
        r.lk_ok = r.usable;
    }
    buf.clear();
    buf.extend(results.iter().filter(|r| r.usable).map(|r| r.dx));
    let mx = median(buf);
    buf.clear();
    buf.extend(results.iter().filter(|r| r.usable).map(|r| r.dy));
    let my = median(buf);
    buf.clear();
    buf.extend(
        results
            .iter()
            .filter(|r| r.usable)
            .map(|r| ((r.dx - mx).powi(2) + (r.dy - my).powi(2)).sqrt()),
    );
    // For a 2-D Gaussian spread the median distance is 1.18 sigma: 2.5 times it is 3 sigma.
    let med_dist = median(buf);
    let thresh = (2.5 * med_dist).clamp(0.05, inlier_px);
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0u32);
    for r in results.iter_mut() {
        if r.usable && ((r.dx - mx).powi(2) + (r.dy - my).powi(2)).sqrt() <= thresh {
            sx += r.dx;
            sy += r.dy;
            n += 1;
        } else {
            r.usable = false;
        }
    }
    if n == 0 {
        return Attempt::default();
    }
    let (dx, dy) = (sx / n as f64, sy / n as f64);
    buf.clear();
    buf.extend(results.iter().filter(|r| r.usable).map(|r| r.zncc as f64));
    let zncc = median(buf) as f32;
    buf.clear();
    buf.extend(results.iter().filter(|r| r.usable).map(|r| r.rms as f64));
    let rms = median(buf) as f32;
    buf.clear();
    buf.extend(
        results
            .iter()
            .filter(|r| r.usable)
            .map(|r| ((r.dx - dx).powi(2) + (r.dy - dy).powi(2)).sqrt()),
    );
    let spread = (1.4826 * median(buf)) as f32;
    buf.clear();
    // Over the windows that were checked (only questionable ones are); 0 when none needed it.
    buf.extend(
        results
            .iter()
            .filter(|r| r.usable && r.fb.is_finite())
            .map(|r| r.fb as f64),
    );
    let fb = median(buf) as f32;
    Attempt {
        dx,
        dy,
        inliers: n,
        zncc,
        rms,
        fb,
        spread,
        levels: 0,
        rot_rad: 0.0,
        turn: None,
        field: None,
    }
}

/// Median of `v` (reordered); 0 for an empty slice.
pub(super) fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// What [`refine_similarity`] found.
struct SimilarityFit {
    dx: f64,
    dy: f64,
    inliers: u32,
    spread: f32,
    rot_rad: f64,
    /// The fit itself.
    model: Similarity,

    /// The rotation or scale is significant in this frame.
    significant: bool,
    /// The attempt takes it: significant, or the target turns (otherwise the translation
    /// consensus stands and the points' inlier marks are those of the consensus again).
    kept: bool,
}

/// A similarity (rotation, scale, translation) fitted to the points of an attempt that
/// [`combine`] has judged: the translation consensus keeps the points near the centre of a
/// rotating target; the similarity fitted to them explains the outer points, which are then
/// taken back by their residual from the fit (three robust standard deviations, at least
/// 0.05 px, at most `inlier_px`), and the fit repeated on all inliers. Reports the
/// displacement of `centre` (frame-0 px), the robust spread of the residuals and the rotation.
/// About the inliers' centroid the fit's translation is exactly their mean displacement, so on
/// a target that only translates the result differs from [`combine`]'s by the fitted rotation
/// times the distance from the centroid to the centre (a few px): noise of 1e-4 px.
/// `None` when fewer than four points remain; `kept` false (and the consensus' inliers
/// restored) when the rotation and scale are not significant and the target has not been
/// seen `turning` ([`lk::TurnMemory::turning`]).
fn refine_similarity(
    results: &mut [PointResult],
    points: &[TrackPoint],
    centre: (f64, f64),
    inlier_px: f64,
    turning: bool,
    used: (f64, f64),
    buf: &mut Vec<f64>,
) -> Option<SimilarityFit> {
    // Candidates: every point LK kept before the consensus (those not dropped for their
    // residual or their forward-backward error); `usable` marks the current inliers.
    let fit = |results: &[PointResult]| -> Option<(f64, f64, f64, f64, f64, f64, u32)> {
        let (mut cx, mut cy, mut tx, mut ty, mut n) = (0.0, 0.0, 0.0, 0.0, 0u32);
        for (r, p) in results.iter().zip(points) {
            if r.usable {
                cx += p.x;
                cy += p.y;
                tx += r.dx;
                ty += r.dy;
                n += 1;
            }
        }
        if n < 4 {
            return None;
        }
        let nf = n as f64;
        let (cx, cy, tx, ty) = (cx / nf, cy / nf, tx / nf, ty / nf);
        let (mut suu, mut sa, mut sb) = (0.0, 0.0, 0.0);
        for (r, p) in results.iter().zip(points) {
            if r.usable {
                let (u, v) = (p.x - cx, p.y - cy);
                suu += u * u + v * v;
                sa += u * r.dx + v * r.dy;
                sb += u * r.dy - v * r.dx;
            }
        }
        if suu <= 0.0 {
            return None;
        }
        Some((cx, cy, tx, ty, sa / suu, sb / suu, n))
    };
    let residual = |m: &(f64, f64, f64, f64, f64, f64, u32), r: &PointResult, p: &TrackPoint| {
        let (cx, cy, tx, ty, a, b, _) = *m;
        let (u, v) = (p.x - cx, p.y - cy);
        let (ex, ey) = (r.dx - (a * u - b * v + tx), r.dy - (b * u + a * v + ty));
        ex.hypot(ey)
    };
    for r in results.iter_mut() {
        r.cons_ok = r.usable;
    }
    let mut m = fit(results)?;
    // Median residual of the usable points under the model `m` (`buf` is scratch).
    let median_residual =
        |m: &(f64, f64, f64, f64, f64, f64, u32), results: &[PointResult], buf: &mut Vec<f64>| {
            buf.clear();
            buf.extend(
                results
                    .iter()
                    .zip(points)
                    .filter(|(r, _)| r.usable)
                    .map(|(r, p)| residual(m, r, p)),
            );
            median(buf)
        };
    for _ in 0..2 {
        let med = median_residual(&m, results, buf);
        let thresh = (2.5 * med).clamp(0.05, inlier_px);
        // Points the consensus dropped but LK kept (the rotating target's outer points)
        // come back when the fit explains them.
        let kept = results
            .iter()
            .zip(points)
            .filter(|(r, p)| r.lk_ok && residual(&m, r, p) <= thresh)
            .count();
        if kept < 4 {
            break;
        }
        for (r, p) in results.iter_mut().zip(points) {
            r.usable = r.lk_ok && residual(&m, r, p) <= thresh;
        }
        match fit(results) {
            Some(f) => m = f,
            None => break,
        }
    }
    let (cx, cy, tx, ty, a, b, n) = m;
    let spread = (1.4826 * median_residual(&m, results, buf)) as f32;
    // Kept only when the rotation or scale is significant (three standard errors) and moves
    // the points by a measurable amount (`MIN_ROTATION_EFFECT_PX` at their RMS radius): a
    // target that only
    // translates keeps the translation consensus exactly.
    // (0.01 and 0.05 px kept spurious similarities under exposure jumps and blur, where
    // clipping and smear bias the outer windows: `exposure-steps` went from 0.082 to 0.110
    // px RMS.)
    let (mut ss, mut suu) = (0.0, 0.0);
    for (r, p) in results.iter().zip(points) {
        if r.usable {
            let e = residual(&m, r, p);
            ss += e * e;
            suu += (p.x - cx).powi(2) + (p.y - cy).powi(2);
        }
    }
    let sigma = (ss / (2.0 * n as f64 - 4.0).max(1.0)).sqrt();
    let se = sigma / suu.max(1e-12).sqrt();
    let size = a.abs().max(b.abs());
    let effect_px = size * (suu / n as f64).sqrt();
    // A target seen to turn keeps its similarity in every frame.
    let significant = size > 3.0 * se && effect_px >= MIN_ROTATION_EFFECT_PX;
    let kept = turning || significant;
    if !kept {
        for r in results.iter_mut() {
            r.usable = r.cons_ok;
        }
    }
    // A turn is fitted again with each window's own view of the turn beyond the one its window
    // was read with ([`lever_fit`]): the plain fit reads only part of that turn (an edge does
    // not see the turn along it), so a turn first caught by unturned windows was taken 20 %
    // short (`rotate-photo`: 0.79 degree for 0.96) and the centre, placed by it, was up to
    // 0.12 px off with a spread of 0.005. Only for a turning target or a significant turn that
    // explains the points well: on a spurious one (clipping or smear biasing the outer
    // windows) the levers only add noise (`exposure-steps` 0.110 -> 0.114 px, `dusk` 0.046 ->
    // 0.048 when every kept fit took them).
    let clean = significant && spread as f64 <= TURN_FIT_SPREAD_PX;
    let mut spread = spread;
    let (cx, cy, tx, ty, a, b) = if turning || clean {
        lever_fit(results, points, (cx, cy), used).unwrap_or((cx, cy, tx, ty, a, b))
    } else if significant {
        // A significant turn the plain fit explains poorly: its inliers were chosen by that
        // fit. Taken again by their residuals from the lever fit, the points may be explained
        // well after all (a real turn read by photographic windows); then that fit stands
        // and counts as clean, so the target is seen to turn and its windows are turned with
        // it. Otherwise the plain fit and its inliers stand. (`rotate-photo` with `warp`: the
        // turn was kept from frame 25 on 6 of 12 windows at 0.64 degree for 1.73, never clean,
        // and the centre stayed 0.4-0.5 px off with a sigma of 0.025, ok: 23.8 % of ok
        // samples off. Now none, RMS 0.241 -> 0.050 px; `lk` 0.350 -> 0.051.)
        let marks: Vec<bool> = results.iter().map(|r| r.usable).collect();
        match lever_fit(results, points, (cx, cy), used)
            .and_then(|f| readmit_by_levers(results, points, f, used, inlier_px, buf))
        {
            Some((f, s)) if s <= TURN_FIT_SPREAD_PX => {
                spread = s as f32;
                f
            }
            _ => {
                for (r, m) in results.iter_mut().zip(marks) {
                    r.usable = m;
                }
                (cx, cy, tx, ty, a, b)
            }
        }
    } else {
        (cx, cy, tx, ty, a, b)
    };
    let (u, v) = (centre.0 - cx, centre.1 - cy);
    Some(SimilarityFit {
        dx: a * u - b * v + tx,
        dy: b * u + a * v + ty,
        inliers: n,
        spread,
        rot_rad: b.atan2(1.0 + a),
        model: Similarity {
            c: (cx, cy),
            t: (tx, ty),
            a,
            b,
        },
        significant,
        kept,
    })
}

/// A similarity about a centroid: `(cx, cy, tx, ty, a, b)`, the translation `t` at `c`.
type Centred = (f64, f64, f64, f64, f64, f64);

/// The similarity `(cx, cy, tx, ty, a, b)` of the usable points about their centroid `c`,
/// fitted with each window's own view of the turn beyond `used` (the turn its window was read
/// with): a window matched with a turn short of the patch's by `(a - ua, b - ub)` reads the
/// field at its centre plus `(a - ua) P + (b - ub) Q` ([`super::ladder::window_lever`], from its
/// frame-0 gradients). `None` when fewer than four points have a template or the fit is
/// degenerate.
fn lever_fit(
    results: &[PointResult],
    points: &[TrackPoint],
    c: (f64, f64),
    used: (f64, f64),
) -> Option<Centred> {
    let (ua, ub) = used;
    // Per point: X, Y (the regressors of a and b) and D (the reading with the used turn's
    // lever put back), about the centroid.
    let (mut n, mut m) = (0usize, [0.0f64; 6]);
    let mut rows: Vec<[f64; 6]> = Vec::with_capacity(points.len());
    for (r, p) in results.iter().zip(points) {
        if !r.usable {
            continue;
        }
        let ((px, py), (qx, qy)) = p.lever?;
        let (u, v) = (p.x - c.0, p.y - c.1);
        let row = [
            u + px,
            v + py,
            -v + qx,
            u + qy,
            r.dx + ua * px + ub * qx,
            r.dy + ua * py + ub * qy,
        ];
        for (mk, rk) in m.iter_mut().zip(&row) {
            *mk += rk;
        }
        rows.push(row);
        n += 1;
    }
    if n < 4 {
        return None;
    }
    for mk in &mut m {
        *mk /= n as f64;
    }
    let (mut nxx, mut nxy, mut nyy, mut rx, mut ry) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for r in &rows {
        let x = (r[0] - m[0], r[1] - m[1]);
        let y = (r[2] - m[2], r[3] - m[3]);
        let d = (r[4] - m[4], r[5] - m[5]);
        nxx += x.0 * x.0 + x.1 * x.1;
        nxy += x.0 * y.0 + x.1 * y.1;
        nyy += y.0 * y.0 + y.1 * y.1;
        rx += x.0 * d.0 + x.1 * d.1;
        ry += y.0 * d.0 + y.1 * d.1;
    }
    let det = nxx * nyy - nxy * nxy;
    if det <= 0.0 || !det.is_finite() {
        return None;
    }
    let a = (nyy * rx - nxy * ry) / det;
    let b = (nxx * ry - nxy * rx) / det;
    // The translation at the centroid: the mean reading less the levers' mean (the field
    // itself is zero there on average).
    let tx = m[4] - a * m[0] - b * m[2];
    let ty = m[5] - a * m[1] - b * m[3];
    Some((c.0, c.1, tx, ty, a, b))
}

/// The points LK kept taken back, or dropped, by their residual from the lever fit `f`
/// ([`lever_fit`]; three robust standard deviations, at least 0.05 px, at most `inlier_px`),
/// and the lever fit repeated on them; `None` when fewer than four remain (the marks are then
/// left as they were).
fn readmit_by_levers(
    results: &mut [PointResult],
    points: &[TrackPoint],
    f: Centred,
    used: (f64, f64),
    inlier_px: f64,
    buf: &mut Vec<f64>,
) -> Option<(Centred, f64)> {
    // The usable points' residuals from `f` into `buf`; `None` when one has no template.
    let usable_residuals = |results: &[PointResult], f: Centred, buf: &mut Vec<f64>| {
        buf.clear();
        for (r, p) in results.iter().zip(points) {
            if r.usable {
                buf.push(lever_residual(f, used, r, p)?);
            }
        }
        Some(())
    };
    usable_residuals(results, f, buf)?;
    let thresh = (2.5 * median(buf)).clamp(0.05, inlier_px);
    let keep: Vec<bool> = results
        .iter()
        .zip(points)
        .map(|(r, p)| r.lk_ok && lever_residual(f, used, r, p).is_some_and(|e| e <= thresh))
        .collect();
    if keep.iter().filter(|&&k| k).count() < 4 {
        return None;
    }
    for (r, k) in results.iter_mut().zip(&keep) {
        r.usable = *k;
    }
    let (c0, c1) = (f.0, f.1);
    let f = lever_fit(results, points, (c0, c1), used)?;
    // The robust spread of the kept points' residuals from the new fit.
    usable_residuals(results, f, buf)?;
    Some((f, 1.4826 * median(buf)))
}

/// How far the point's reading is from what the lever fit `f` says a window read with the
/// turn `used` reads there, px; `None` without a template.
fn lever_residual(f: Centred, used: (f64, f64), r: &PointResult, p: &TrackPoint) -> Option<f64> {
    let (cx, cy, tx, ty, a, b) = f;
    let (ua, ub) = used;
    let ((px, py), (qx, qy)) = p.lever?;
    let (u, v) = (p.x - cx, p.y - cy);
    let ex = r.dx - (tx + a * u - b * v + (a - ua) * px + (b - ub) * qx);
    let ey = r.dy - (ty + b * u + a * v + (a - ua) * py + (b - ub) * qy);
    Some(ex.hypot(ey))
}
