//! One region of interest -> one displacement per frame.
//!
//! A target keeps the windows of its feature points from the reference frame (frame 0) at every
//! pyramid level, and tracks each new frame against them, so errors never accumulate (no drift).
//!
//! Per frame:
//! 1. Predict the displacement from the motion so far ([`super::motion`]: hold, constant
//!    velocity or constant acceleration, whichever has predicted best lately), so that large
//!    steps per frame (a free fall past 100 px/frame) start within reach of the solver.
//! 2. Choose how many pyramid levels are needed from how wrong recent predictions were: with
//!    smooth motion the solver works at full resolution only, where a periodic texture (bricks,
//!    a grid) cannot alias; coarse levels are used only when the motion is erratic or the
//!    full-resolution attempt fails.
//! 3. Read only the region around the predicted position from the frame, smooth it, build its
//!    pyramid and spline coefficients (buffers reused: the cost does not grow with the frame),
//!    and run the chosen LK solver for every point from the prediction.
//! 4. Combine the points robustly: median consensus, inliers within `inlier_px` (or 3 robust
//!    standard deviations), then the mean of the inliers.
//! 5. Judge the result (inlier share, ZNCC of the windows). If it is poor, escalate: all pyramid
//!    levels, then the prediction without velocity, then a template search (ZNCC) in a wide
//!    radius, each candidate refined by LK; keep the best.
//! 6. Report ok / suspect / lost with quality figures; a lost target reports the prediction and
//!    is searched for again in the next frame.

use super::centroid;
use super::corners::{self, CornerParams};
use super::filter::{
    correlate_cols, correlate_rows, gaussian_blur, gaussian_derivative_kernel, gaussian_kernel,
    gradient,
};
use super::image::ImageF32;
use super::interp::bspline_prefilter;
use super::lk::{self, LevelOffset, LevelTemplate, LkScratch};
use super::motion::{MotionModel, Prediction};
use super::pyramid::Pyramid;
use super::template::{score_map, Score, ScoreMap};
use super::{FeatureKind, Frame, Gradient, Interp, Method, Roi, TrackError, TrackParams};

/// How far a sample can be trusted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Status {
    /// Consistent, well-conditioned, confirmed.
    Ok,
    /// A value is given but something disagrees (few inliers, low correlation, cross-check).
    Suspect,
    /// No trustworthy value: the target is occluded, out of view or not found. The displacement
    /// fields then hold the prediction, and the target is searched for in the next frame.
    Lost,
}

impl Status {
    /// The less trustworthy of two statuses.
    pub fn worst(self, other: Status) -> Status {
        self.max(other)
    }
    /// `ok`, `suspect` or `lost`.
    pub fn name(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Suspect => "suspect",
            Status::Lost => "lost",
        }
    }
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Status {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ok" => Ok(Status::Ok),
            "suspect" => Ok(Status::Suspect),
            "lost" => Ok(Status::Lost),
            _ => Err(format!("'{s}' is not a status (ok, suspect, lost)")),
        }
    }
}

/// Quality figures of one sample.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Quality {
    /// Points kept as inliers.
    pub inliers: u32,
    /// Points the target has.
    pub points: u32,
    /// Median ZNCC between the inliers' reference windows and their windows in this frame.
    pub zncc: f32,
    /// Median RMS residual after photometric normalisation, grey levels.
    pub residual: f32,
    /// Smallest eigenvalue of the LK normal matrix per pixel, median over points (grey²/px²).
    pub min_eig: f32,
    /// Median forward-backward error of the windows that were checked, px: only questionable
    /// windows are (residual above the others', correlation below `ok_zncc`), so 0 means none
    /// needed it. NaN when the check is off.
    pub fb_error_px: f32,
    /// Distance between the LK result and the ZNCC template cross-check, px (NaN when off).
    pub crosscheck_px: f32,
    /// Robust spread of the inliers around the consensus, px.
    pub spread_px: f32,
    /// Pyramid levels used above full resolution.
    pub levels: u32,
    /// True when this frame needed a template search to find the target.
    pub reacquired: bool,
}

/// One frame's measurement of one target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measurement {
    /// Displacement from frame 0, px (+x right).
    pub dx_px: f64,
    /// Displacement from frame 0, px (+y down).
    pub dy_px: f64,
    pub status: Status,
    pub quality: Quality,
}

/// A feature point: its position in frame 0 and its reference windows per level.
#[derive(Clone, Debug)]
struct TrackPoint {
    x: f64,
    y: f64,
    levels: Vec<Option<LevelTemplate>>,
}

/// A region of a frame prepared for tracking: smoothed pyramid, channels, coefficients.
#[derive(Clone, Debug, Default)]
struct Region {
    /// Frame coordinates of level-0 pixel (0, 0).
    ox: i64,
    oy: i64,
    raw: ImageF32,
    pyr: Pyramid,
    /// `[level][channel]` channel images (intensity, or the two derivative images).
    channels: Vec<Vec<ImageF32>>,
    /// `[level][channel]` interpolation sources (spline coefficients for the B-spline).
    coeffs: Vec<Vec<ImageF32>>,
    tmp: ImageF32,
    line: Vec<f32>,
}

impl Region {
    /// Reads and prepares the region with origin `(ox, oy)`, size `w` x `h`, levels `0..=top`.
    #[allow(clippy::too_many_arguments)]
    fn prepare(
        &mut self,
        frame: &Frame,
        ox: i64,
        oy: i64,
        w: usize,
        h: usize,
        top: usize,
        p: &TrackParams,
        with_coeffs: bool,
    ) {
        self.ox = ox;
        self.oy = oy;
        frame.read_region(ox, oy, w, h, &mut self.raw);
        gaussian_blur(
            &self.raw,
            p.smooth_sigma_px,
            &mut self.tmp,
            self.pyr.base_mut(),
        );
        self.pyr.build_from_base(top);
        let nch = channel_count(p);
        self.channels.resize_with(top + 1, Vec::new);
        self.coeffs.resize_with(top + 1, Vec::new);
        for l in 0..=top {
            let chans = &mut self.channels[l];
            chans.resize_with(nch, ImageF32::default);
            let level = self.pyr.level(l);
            if p.gradient == Gradient::SobelSecond {
                let d = gaussian_derivative_kernel(SOBEL2_SIGMA);
                let g = gaussian_kernel(SOBEL2_SIGMA);
                correlate_rows(level, &d, &mut self.tmp);
                correlate_cols(&self.tmp, &g, &mut chans[0]);
                correlate_rows(level, &g, &mut self.tmp);
                correlate_cols(&self.tmp, &d, &mut chans[1]);
            } else {
                chans[0].clone_from(level);
            }
            if with_coeffs {
                let co = &mut self.coeffs[l];
                co.resize_with(nch, ImageF32::default);
                for (c, src) in co.iter_mut().zip(chans.iter()) {
                    c.clone_from(src);
                    if p.interp == Interp::BSpline {
                        bspline_prefilter(c, &mut self.line);
                    }
                }
            }
        }
    }
}

/// Sigma of the Gaussian derivative that makes the `sobel2` channels: variance 0.5, as the
/// paper states.
const SOBEL2_SIGMA: f32 = std::f32::consts::FRAC_1_SQRT_2;
/// Extra reach of the current region beyond the windows, in level pixels.
const REACH_LEVEL_PX: i64 = 4;
/// Basin of attraction assumed per level, level px: how far off a start may be at a level.
const BASIN_LEVEL_PX: f64 = 2.5;
/// A target's windows must have at least this mean smallest eigenvalue (grey²/px²) to count as
/// textured; below it, noise dominates the gradients.
const MIN_TEXTURE: f32 = 0.5;

fn channel_count(p: &TrackParams) -> usize {
    if p.gradient == Gradient::SobelSecond {
        2
    } else {
        1
    }
}

/// One point's result in one attempt.
#[derive(Clone, Copy, Debug, Default)]
struct PointResult {
    dx: f64,
    dy: f64,
    zncc: f32,
    rms: f32,
    /// Forward-backward error, px (NaN when the check is off).
    fb: f32,
    usable: bool,
}

/// The combined result of one attempt from one starting point.
#[derive(Clone, Copy, Debug, Default)]
struct Attempt {
    dx: f64,
    dy: f64,
    inliers: u32,
    zncc: f32,
    rms: f32,
    fb: f32,
    spread: f32,
    levels: u32,
}

impl Attempt {
    fn share(&self, points: usize) -> f32 {
        self.inliers as f32 / points.max(1) as f32
    }
    /// Ranking of attempts: more agreeing points and better correlation win.
    fn merit(&self, points: usize) -> f32 {
        self.share(points) * self.zncc.max(0.0)
    }
}

/// Tracks one region of interest against the reference frame.
pub struct TargetTracker {
    roi: Roi,
    params: TrackParams,
    lmax: usize,
    points: Vec<TrackPoint>,
    reference: Region,
    ref_w: usize,
    ref_h: usize,
    /// ROI of frame 0 at the search level, and that level.
    search_tmpl: ImageF32,
    search_level: usize,
    /// ROI of frame 0, smoothed, for the cross-check.
    xcheck_tmpl: ImageF32,
    min_eig: f32,
    /// Displacements at which the region looks like itself in frame 0 (a periodic texture:
    /// bars, bricks, a grid), with the mean loss of window correlation there (`1 - ZNCC`),
    /// which is what tells the true position from its alias.
    aliases: Vec<Alias>,
    /// Extra reach of the current region so that every alias can be compared, px.
    alias_reach: i64,
    /// Pixels in a typical (median) full-resolution window.
    win_px: f64,
    // Motion state.
    frame_no: u64,
    motion: MotionModel,
    // Reused buffers.
    cur: Region,
    search: Region,
    map: ScoreMap,
    scratch: LkScratch,
    results: Vec<PointResult>,
    best_results: Vec<PointResult>,
    sort_buf: Vec<f64>,
    current_xy: Vec<(f64, f64, bool)>,
}

impl TargetTracker {
    /// Chooses the feature points of `roi` in `frame0` and stores their reference windows.
    /// Errors when the region does not fit, is too small, or has no usable texture.
    pub fn new(frame0: &Frame, roi: Roi, params: &TrackParams) -> Result<Self, TrackError> {
        params.validate()?;
        if !roi.fits(frame0.width(), frame0.height()) {
            return Err(TrackError::RoiOutside {
                roi,
                width: frame0.width(),
                height: frame0.height(),
            });
        }
        if roi.w < 7 || roi.h < 7 {
            return Err(TrackError::RoiTooSmall { roi, min_px: 7 });
        }
        let lmax = match params.method {
            Method::Lk | Method::Warp => 0,
            _ => params.max_levels as usize,
        };
        let scale = 1i64 << lmax;
        // The window shrinks to fit a small region.
        let half = params
            .half_window()
            .min((roi.w.min(roi.h) as usize - 1) / 2)
            .max(3);
        // Windows keep clear of the region's edge by the smoothing kernel's reach when there is
        // room, so that the background around a target does not bleed into them.
        let edge = (3.0 * params.smooth_sigma_px).ceil() as usize + 1;
        // (Only where room for about three windows across remains.)
        let edge = if (roi.w.min(roi.h) as usize) > 2 * (half + edge) + 2 * half {
            edge
        } else {
            0
        };
        let inset = half + edge;

        // Point selection runs on the smoothed region itself.
        let mut sel = Region::default();
        let (sx0, sy0) = (roi.x as i64, roi.y as i64);
        sel.prepare(
            frame0,
            sx0,
            sy0,
            roi.w as usize,
            roi.h as usize,
            0,
            params,
            false,
        );
        let roi_img = sel.pyr.level(0).clone();
        let mut cands: Vec<(f64, f64, f32, usize)> = Vec::new(); // x, y (frame), score, half
        match params.features {
            FeatureKind::Centroid => {
                if let Some(b) = centroid::segment(&roi_img) {
                    let (x0, y0, x1, y1) = b.bbox;
                    let obj_half = ((x1 - x0).max(y1 - y0) / 2 + 2).max(half);
                    let obj_half = obj_half.min((roi.w.min(roi.h) as usize - 1) / 2).max(3);
                    cands.push((b.x + sx0 as f64, b.y + sy0 as f64, 1.0, obj_half));
                }
            }
            FeatureKind::Grid => {
                let step = params.min_distance_px.max(4.0) as usize;
                push_grid(&mut cands, roi, inset, step, half);
            }
            kind => {
                let area = roi.w as f32 * roi.h as f32;
                // Spread the points over the region: no closer than an even share of its area.
                let spread = (area / params.max_points as f32).sqrt() * 0.6;
                let cp = CornerParams {
                    harris_k: params.harris_k,
                    min_distance_px: params.min_distance_px.max(spread),
                    max_corners: (params.max_points as usize * 4).max(16),
                    border_px: inset,
                    ..CornerParams::default()
                };
                for c in corners::detect(&roi_img, kind, &cp) {
                    cands.push((c.x + sx0 as f64, c.y + sy0 as f64, c.score, half));
                }
                if cands.len() < params.max_points as usize {
                    // Few corners (a smooth or periodic region): fill with grid windows, which
                    // are kept only if textured enough below.
                    let step = (2 * half + 1).max(params.min_distance_px as usize);
                    push_grid(&mut cands, roi, inset, step, half);
                }
            }
        }

        // Reference region: the ROI with room for the largest window at the top level.
        let max_half = cands.iter().map(|c| c.3).max().unwrap_or(half) as i64;
        let margin = scale * (max_half + 3);
        let (ox, oy) = (roi.x as i64 - margin, roi.y as i64 - margin);
        let ref_w = round_up(roi.w as i64 + 2 * margin, scale) as usize;
        let ref_h = round_up(roi.h as i64 + 2 * margin, scale) as usize;
        let mut reference = Region::default();
        // Coefficients kept for the forward-backward check, which tracks back into frame 0.
        reference.prepare(frame0, ox, oy, ref_w, ref_h, lmax, params, true);
        let nch = channel_count(params);
        let (mut grads_x, mut grads_y) = (Vec::new(), Vec::new());
        for l in 0..=lmax {
            let (mut gx, mut gy) = (Vec::new(), Vec::new());
            for ch in 0..nch {
                let (mut a, mut b) = (ImageF32::default(), ImageF32::default());
                let op = if params.gradient == Gradient::SobelSecond {
                    Gradient::Sobel
                } else {
                    params.gradient
                };
                gradient(
                    &reference.channels[l][ch],
                    op,
                    &mut reference.tmp,
                    &mut a,
                    &mut b,
                );
                gx.push(a);
                gy.push(b);
            }
            grads_x.push(gx);
            grads_y.push(gy);
        }

        // Snap each candidate to the level grid, build its windows, score its texture.
        let mut scored: Vec<(f32, TrackPoint)> = Vec::new();
        for (x, y, score, chalf) in cands {
            let (rx, ry) = (x - ox as f64, y - oy as f64);
            let snap = |v: f64, lo: f64, hi: f64| {
                let s = scale as f64;
                let mut q = (v / s).round() * s;
                if q < lo {
                    q += s;
                }
                if q > hi {
                    q -= s;
                }
                q
            };
            let keep = if params.features == FeatureKind::Centroid {
                chalf
            } else {
                chalf + edge
            } as f64;
            let lo_x = (roi.x as i64 - ox) as f64 + keep;
            let hi_x = (roi.x as i64 + roi.w as i64 - 1 - ox) as f64 - keep;
            let lo_y = (roi.y as i64 - oy) as f64 + keep;
            let hi_y = (roi.y as i64 + roi.h as i64 - 1 - oy) as f64 - keep;
            let (qx, qy) = (snap(rx, lo_x, hi_x), snap(ry, lo_y, hi_y));
            if qx < 0.0 || qy < 0.0 {
                continue;
            }
            let (qx, qy) = (qx as usize, qy as usize);
            // Windows at coarse levels shrink so that they stay on the target: a level-3
            // window of 21 px would cover 168 px of the frame, mostly background.
            let dist0 = [
                qx as f64 - (roi.x as i64 - ox) as f64,
                (roi.x as i64 + roi.w as i64 - 1 - ox) as f64 - qx as f64,
                qy as f64 - (roi.y as i64 - oy) as f64,
                (roi.y as i64 + roi.h as i64 - 1 - oy) as f64 - qy as f64,
            ]
            .into_iter()
            .fold(f64::MAX, f64::min)
            .max(0.0) as usize;
            let mut levels = Vec::with_capacity(lmax + 1);
            for l in 0..=lmax {
                let lh = (dist0 >> l).clamp(3, chalf.max(3));
                let t = LevelTemplate::build(
                    qx >> l,
                    qy >> l,
                    lh,
                    &reference.channels[l],
                    &grads_x[l],
                    &grads_y[l],
                );
                // A coarse level whose window has no texture left would only mislead.
                let floor = if nch > 1 {
                    MIN_TEXTURE * 0.05
                } else {
                    MIN_TEXTURE
                } * 0.25;
                levels.push(t.filter(|t| l == 0 || t.min_eig / nch as f32 >= floor));
            }
            let Some(t0) = levels[0].as_ref() else {
                continue;
            };
            let texture = t0.min_eig / nch as f32;
            // The derivative channels of `sobel2` have second-derivative gradients, an order
            // of magnitude weaker than intensity gradients.
            let floor = if nch > 1 {
                MIN_TEXTURE * 0.05
            } else {
                MIN_TEXTURE
            };
            if texture < floor {
                continue;
            }
            let rank = if score > 0.0 { score } else { texture };
            scored.push((
                rank,
                TrackPoint {
                    x: qx as f64 + ox as f64,
                    y: qy as f64 + oy as f64,
                    levels,
                },
            ));
        }
        scored.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut points: Vec<TrackPoint> = Vec::new();
        let md = (params.min_distance_px as f64).min(2.0 * half as f64);
        for (_, p) in scored {
            if points.len() >= params.max_points as usize {
                break;
            }
            if points
                .iter()
                .all(|q| (q.x - p.x).abs().max((q.y - p.y).abs()) >= md.max(scale as f64 * 0.5))
            {
                points.push(p);
            }
        }
        if points.is_empty() {
            return Err(TrackError::NoTexture { roi });
        }
        let mut eigs: Vec<f64> = points
            .iter()
            .filter_map(|p| p.levels[0].as_ref().map(|t| t.min_eig as f64))
            .collect();
        let min_eig = median(&mut eigs) as f32;

        // Templates for the search (coarse) and the cross-check (full resolution).
        let mut search_level = 0usize;
        while search_level < lmax.max(2) && (roi.w.min(roi.h) as usize >> (search_level + 1)) >= 12
        {
            search_level += 1;
        }
        let search_level = search_level.min(lmax.max(2));
        let mut sref = Region::default();
        let ss = 1i64 << search_level;
        let sm = ss * 2;
        sref.prepare(
            frame0,
            roi.x as i64 - sm,
            roi.y as i64 - sm,
            round_up(roi.w as i64 + 2 * sm, ss) as usize,
            round_up(roi.h as i64 + 2 * sm, ss) as usize,
            search_level,
            params,
            false,
        );
        let search_tmpl = crop(
            sref.pyr.level(search_level),
            2,
            2,
            (roi.w as usize >> search_level).max(1),
            (roi.h as usize >> search_level).max(1),
        );
        let xcheck_tmpl = crop(
            reference.pyr.level(0),
            (roi.x as i64 - ox) as usize,
            (roi.y as i64 - oy) as usize,
            roi.w as usize,
            roi.h as usize,
        );
        let (aliases, alias_reach) =
            find_aliases(frame0, roi, &points, &reference, &xcheck_tmpl, params);
        let mut sizes: Vec<f64> = points
            .iter()
            .filter_map(|p| {
                p.levels[0]
                    .as_ref()
                    .map(|t| ((2 * t.half + 1) as f64).powi(2))
            })
            .collect();
        let win_px = median(&mut sizes).max(1.0);
        let n = points.len();
        Ok(Self {
            roi,
            params: params.clone(),
            lmax,
            points,
            reference,
            ref_w,
            ref_h,
            search_tmpl,
            search_level,
            xcheck_tmpl,
            min_eig,
            aliases,
            alias_reach,
            win_px,
            frame_no: 0,
            motion: MotionModel::default(),
            cur: Region::default(),
            search: Region::default(),
            map: ScoreMap::default(),
            scratch: LkScratch::default(),
            results: Vec::with_capacity(n),
            best_results: Vec::with_capacity(n),
            sort_buf: Vec::with_capacity(n),
            current_xy: Vec::with_capacity(n),
        })
    }

    /// The region in frame 0.
    pub fn roi(&self) -> Roi {
        self.roi
    }

    /// The parameters this target was built with.
    pub fn params(&self) -> &TrackParams {
        &self.params
    }

    /// Feature points (window centres) in frame 0 coordinates.
    pub fn points(&self) -> Vec<(f64, f64)> {
        self.points.iter().map(|p| (p.x, p.y)).collect()
    }

    /// Where each point was found in the last frame (frame coordinates) and whether it was an
    /// inlier; for drawing overlays.
    pub fn current_points(&self) -> &[(f64, f64, bool)] {
        &self.current_xy
    }

    /// Size of the reference region kept per level-0 pixel count (for memory accounting).
    pub fn reference_size(&self) -> (usize, usize) {
        (self.ref_w, self.ref_h)
    }

    /// Tracks one frame (same size as frame 0; [`super::Tracker`] checks that).
    pub fn track(&mut self, frame: &Frame) -> Result<Measurement, TrackError> {
        self.frame_no += 1;
        let pr = self.motion.predict(self.frame_no);
        let pred = pr.d;
        let hold = pr.hold;

        if matches!(self.params.method, Method::Template | Method::TemplateSsd) {
            return Ok(self.track_template(frame, &pr));
        }

        // Start with the fewest pyramid levels the recent motion calls for (after a loss,
        // none: most structures are where they were), and escalate only if that fails, so a
        // periodic texture is not exposed to coarse levels where it aliases.
        let l_use = if pr.gap == 1 {
            let mut l = 0usize;
            while l < self.lmax && BASIN_LEVEL_PX * (1u64 << l) as f64 <= pr.uncertainty_px {
                l += 1;
            }
            l
        } else {
            0
        };

        let npts = self.points.len();
        let good = |a: &Attempt, p: &TrackParams| {
            a.share(npts) >= p.min_inlier_share && a.zncc >= p.ok_zncc
        };
        let mut best = self.attempt(frame, pred, l_use);
        std::mem::swap(&mut self.best_results, &mut self.results);
        let mut reacquired = false;
        let consider = |this: &mut Self, a: Attempt, best: &mut Attempt| {
            if a.merit(npts) > best.merit(npts) + 1e-6 {
                *best = a;
                std::mem::swap(&mut this.best_results, &mut this.results);
                true
            } else {
                false
            }
        };
        if !good(&best, &self.params) && l_use < self.lmax {
            let a = self.attempt(frame, pred, self.lmax);
            consider(self, a, &mut best);
        }
        let differs = (hold.0 - pred.0).abs() + (hold.1 - pred.1).abs() > 0.5;
        if !good(&best, &self.params) && differs {
            let a = self.attempt(frame, hold, self.lmax);
            consider(self, a, &mut best);
        }
        if !good(&best, &self.params) && self.params.reacquire && self.params.search_radius_px > 0 {
            // The longer a target has been lost, the further it may have gone.
            let grow = pr.gap.clamp(1, 4) as u32;
            let cands = self.search_candidates(frame, pred, self.params.search_radius_px * grow);
            for c in cands {
                let a = self.attempt(frame, c, self.lmax);
                if consider(self, a, &mut best) {
                    reacquired = true;
                }
                if good(&best, &self.params) {
                    break;
                }
            }
        }

        // Status.
        let share = best.share(npts);
        // Fewer than a quarter of the points agreeing is no measurement at all.
        // A region that would lie mostly outside the frame was not seen: whatever matched
        // there is the frame's padding.
        let inside = {
            let (fw, fh) = (frame.width() as f64, frame.height() as f64);
            let x0 = self.roi.x as f64 + best.dx;
            let y0 = self.roi.y as f64 + best.dy;
            let ix = (x0 + self.roi.w as f64).min(fw) - x0.max(0.0);
            let iy = (y0 + self.roi.h as f64).min(fh) - y0.max(0.0);
            ix.max(0.0) * iy.max(0.0) / (self.roi.w as f64 * self.roi.h as f64)
        };
        let lost = best.inliers == 0
            || share < 0.25
            || best.zncc < self.params.min_zncc
            || inside.is_nan()
            || inside < 0.5;
        let mut quality = Quality {
            inliers: best.inliers,
            points: npts as u32,
            zncc: best.zncc,
            residual: best.rms,
            min_eig: self.min_eig,
            fb_error_px: if best.inliers == 0 || self.params.fb_max_px <= 0.0 {
                f32::NAN
            } else {
                best.fb
            },
            crosscheck_px: f32::NAN,
            spread_px: best.spread,
            levels: best.levels,
            reacquired,
        };
        self.current_xy.clear();
        for (p, r) in self.points.iter().zip(&self.best_results) {
            self.current_xy.push((p.x + r.dx, p.y + r.dy, r.usable));
        }
        if lost {
            return Ok(Measurement {
                dx_px: pred.0,
                dy_px: pred.1,
                status: Status::Lost,
                quality,
            });
        }
        // A periodic texture: make sure no other period matches better, and that this one
        // is clearly told from the others.
        let mut ambiguous = false;
        if !self.aliases.is_empty() {
            for _ in 0..2 {
                match self.alias_verdict(frame, &best) {
                    AliasVerdict::Clear => break,
                    AliasVerdict::Ambiguous => {
                        ambiguous = true;
                        break;
                    }
                    AliasVerdict::Better(lag) => {
                        let a = self.attempt(frame, (best.dx + lag.0, best.dy + lag.1), 0);
                        if a.inliers == 0 || a.zncc < self.params.min_zncc {
                            ambiguous = true;
                            break;
                        }
                        best = a;
                        std::mem::swap(&mut self.best_results, &mut self.results);
                        quality.inliers = best.inliers;
                        quality.zncc = best.zncc;
                        quality.residual = best.rms;
                        quality.spread_px = best.spread;
                        ambiguous = true;
                    }
                }
            }
            if ambiguous {
                // One more look after a correction: clear now means the correction held.
                ambiguous = !matches!(self.alias_verdict(frame, &best), AliasVerdict::Clear);
            }
        }
        // The points scatter around their mean by `spread`; the mean of `n` of them is then
        // uncertain by about `spread / sqrt(n)`. Three of those beyond `OK_ERROR_PX` is no
        // longer a value to trust without a second look (noise at dusk, a shadow's edge or
        // motion blur inside some windows).
        // The scatter says little with few points, so the model's own figure counts too: a
        // window of `m` pixels with residual `r` and smallest gradient eigenvalue `l` per pixel
        // is uncertain by `r / sqrt(m l)` along its weakest direction (the LK covariance).
        // Model errors (clipping, blur, compression) raise the residual, and with it this.
        let n_in = best.inliers.max(1) as f64;
        let model_se = best.rms as f64 / (self.win_px * self.min_eig.max(1e-6) as f64).sqrt();
        let std_error = (best.spread as f64).max(model_se) / n_in.sqrt();
        let precise = 3.0 * std_error <= OK_ERROR_PX;
        let mut status = if good(&best, &self.params) && !ambiguous && precise {
            Status::Ok
        } else {
            Status::Suspect
        };
        if self.params.crosscheck_px > 0.0 {
            // `None` (the region of the last attempt does not cover the result) is no verdict.
            if let Some(dist) = self.crosscheck(best.dx, best.dy) {
                quality.crosscheck_px = dist as f32;
                if dist > self.params.crosscheck_px as f64 {
                    status = status.worst(Status::Suspect);
                }
            }
        }
        self.motion.accept(self.frame_no, (best.dx, best.dy));
        Ok(Measurement {
            dx_px: best.dx,
            dy_px: best.dy,
            status,
            quality,
        })
    }

    /// One attempt: every point solved from `start` (frame px) using levels `0..=top`.
    /// Per-point results land in `self.results`.
    fn attempt(&mut self, frame: &Frame, start: (f64, f64), top: usize) -> Attempt {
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

        self.results.clear();
        let (ref_ox, ref_oy) = (self.reference.ox, self.reference.oy);
        for pt in &self.points {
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
            if ok {
                if let Some(tm) = pt.levels[0].as_ref() {
                    let off = LevelOffset {
                        x: (ref_ox - cx) as f64,
                        y: (ref_oy - cy) as f64,
                    };
                    if let Some((z, rms)) =
                        lk::zncc_at(tm, &self.cur.coeffs[0], p.interp, off, d, &mut self.scratch)
                    {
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
                    start,
                    // A check against a 0.3 px limit needs no finer answer.
                    p.max_iterations.min(10),
                    0.01,
                    &mut self.scratch,
                );
                r.fb = fb.map_or(f32::INFINITY, |v| v as f32);
                r.usable = r.fb <= p.fb_max_px;
            }
        }
        let mut a = combine(&mut self.results, p.inlier_px as f64, &mut self.sort_buf);
        a.levels = top as u32;
        a
    }

    /// Compares the windows at `best` with the same windows one alias lag away. The region
    /// is prepared afresh around `best` (one LK pass, which starts at the answer).
    fn alias_verdict(&mut self, frame: &Frame, best: &Attempt) -> AliasVerdict {
        let d = (best.dx, best.dy);
        let _ = self.attempt(frame, d, 0);
        let p = &self.params;
        let off = LevelOffset {
            x: (self.reference.ox - self.cur.ox) as f64,
            y: (self.reference.oy - self.cur.oy) as f64,
        };
        let mut verdict = AliasVerdict::Clear;
        let mut worst = f64::MAX;
        for &(lag, gap0) in &self.aliases {
            let (mut sum_here, mut sum_there, mut n) = (0.0f64, 0.0f64, 0usize);
            for (pt, r) in self.points.iter().zip(&self.best_results) {
                if !r.usable {
                    continue;
                }
                let Some(tm) = pt.levels[0].as_ref() else {
                    continue;
                };
                let cur = &self.cur.coeffs[0];
                let here = lk::zncc_at(tm, cur, p.interp, off, (r.dx, r.dy), &mut self.scratch);
                let there = lk::zncc_at(
                    tm,
                    cur,
                    p.interp,
                    off,
                    (r.dx + lag.0, r.dy + lag.1),
                    &mut self.scratch,
                );
                if let (Some(h), Some(t)) = (here, there) {
                    sum_here += h.0 as f64;
                    sum_there += t.0 as f64;
                    n += 1;
                }
            }
            if n == 0 {
                // Cannot compare: no verdict against this alias.
                continue;
            }
            let (zh, zt) = (sum_here / n as f64, sum_there / n as f64);
            // In frame 0 the alias scored `1 - gap0`; noise and blur scale both scores by
            // about the same factor, so the separation expected now is `gap0 * zh`. Less
            // than half of it cannot be told from noise.
            let margin = 0.5 * gap0 * zh.max(0.0);
            let sep = zh - zt;
            if sep < -margin {
                if sep < worst {
                    worst = sep;
                    verdict = AliasVerdict::Better(lag);
                }
            } else if sep < margin && !matches!(verdict, AliasVerdict::Better(_)) {
                verdict = AliasVerdict::Ambiguous;
            }
        }
        verdict
    }

    /// Candidate displacements from a ZNCC template search around `centre` (frame px), best
    /// first.
    fn search_candidates(
        &mut self,
        frame: &Frame,
        centre: (f64, f64),
        radius_px: u32,
    ) -> Vec<(f64, f64)> {
        let ls = self.search_level;
        let s = 1i64 << ls;
        // Never wider than the frame itself.
        let r = (radius_px as i64).min(frame.width().max(frame.height()) as i64);
        let (cx, cy) = (centre.0.round() as i64, centre.1.round() as i64);
        let ox = self.roi.x as i64 + cx - r;
        let oy = self.roi.y as i64 + cy - r;
        let w = round_up(self.roi.w as i64 + 2 * r, s) as usize;
        let h = round_up(self.roi.h as i64 + 2 * r, s) as usize;
        self.search
            .prepare(frame, ox, oy, w, h, ls, &self.params, false);
        let img = self.search.pyr.level(ls);
        let stride = if self.search_tmpl.width() * self.search_tmpl.height() > 2500 {
            2
        } else {
            1
        };
        score_map(
            img,
            &self.search_tmpl,
            Score::Zncc,
            0,
            0,
            img.width() as i64,
            img.height() as i64,
            stride,
            &mut self.map,
        );
        let sep = (self.search_tmpl.width().min(self.search_tmpl.height()) / 3).max(2);
        self.map
            .peaks(3, sep)
            .into_iter()
            .filter(|m| m.score > 0.3)
            .map(|m| {
                (
                    (ox as f64 + m.x * s as f64) - self.roi.x as f64,
                    (oy as f64 + m.y * s as f64) - self.roi.y as f64,
                )
            })
            .collect()
    }

    /// ZNCC template match of the whole region around the LK result; returns the distance
    /// between the two, px, or `None` when the region left the prepared area.
    fn crosscheck(&mut self, dx: f64, dy: f64) -> Option<f64> {
        let img = self.cur.pyr.level(0);
        let px = (self.roi.x as f64 + dx - self.cur.ox as f64).round() as i64;
        let py = (self.roi.y as f64 + dy - self.cur.oy as f64).round() as i64;
        // About a thousand template samples: plenty to check a result to a fraction of a px.
        let area = self.xcheck_tmpl.width() * self.xcheck_tmpl.height();
        let stride = ((area as f64 / 1000.0).sqrt().floor() as usize).max(1);
        score_map(
            img,
            &self.xcheck_tmpl,
            Score::Zncc,
            px - 2,
            py - 2,
            px + 2,
            py + 2,
            stride,
            &mut self.map,
        );
        let m = self.map.best()?;
        let tx = m.x + self.cur.ox as f64 - self.roi.x as f64;
        let ty = m.y + self.cur.oy as f64 - self.roi.y as f64;
        Some(((tx - dx).powi(2) + (ty - dy).powi(2)).sqrt())
    }

    /// The `template` method: ZNCC matching of the whole region, no LK.
    fn track_template(&mut self, frame: &Frame, pr: &Prediction) -> Measurement {
        let pred = pr.d;
        let full = self.params.search_radius_px.max(4) as f64;
        let r = if pr.gap == 1 {
            (pr.uncertainty_px * 2.0 + 4.0).min(full) as i64
        } else {
            full.min(16.0) as i64
        };
        let mut found = self.template_match(frame, pred, r);
        let mut reacquired = false;
        if found.is_none_or(|m| m.2 < self.params.ok_zncc) && self.params.reacquire {
            let grow = pr.gap.clamp(1, 4) as u32;
            let radius = self.params.search_radius_px * grow;
            for c in self.search_candidates(frame, pred, radius) {
                let m = self.template_match(frame, c, 4);
                if let Some(m) = m {
                    if found.is_none_or(|f| m.2 > f.2) {
                        found = Some(m);
                        reacquired = true;
                    }
                }
            }
        }
        let quality = Quality {
            points: 1,
            fb_error_px: f32::NAN,
            crosscheck_px: f32::NAN,
            min_eig: self.min_eig,
            ..Default::default()
        };
        match found {
            Some((dx, dy, score)) if score >= self.params.min_zncc => {
                self.motion.accept(self.frame_no, (dx, dy));
                Measurement {
                    dx_px: dx,
                    dy_px: dy,
                    status: if score >= self.params.ok_zncc {
                        Status::Ok
                    } else {
                        Status::Suspect
                    },
                    quality: Quality {
                        inliers: 1,
                        zncc: score,
                        reacquired,
                        ..quality
                    },
                }
            }
            other => Measurement {
                dx_px: pred.0,
                dy_px: pred.1,
                status: Status::Lost,
                quality: Quality {
                    zncc: other.map(|m| m.2).unwrap_or(f32::NAN),
                    ..quality
                },
            },
        }
    }
    /// Sub-pixel template match (ZNCC, or SSD for `template-ssd`) of the whole region within
    /// `r` px of `centre`: (dx, dy, ZNCC at the match).
    fn template_match(
        &mut self,
        frame: &Frame,
        centre: (f64, f64),
        r: i64,
    ) -> Option<(f64, f64, f32)> {
        let (sx, sy) = (centre.0.round() as i64, centre.1.round() as i64);
        let ox = self.roi.x as i64 + sx - r - 2;
        let oy = self.roi.y as i64 + sy - r - 2;
        let w = (self.roi.w as i64 + 2 * r + 4) as usize;
        let h = (self.roi.h as i64 + 2 * r + 4) as usize;
        self.cur
            .prepare(frame, ox, oy, w, h, 0, &self.params, false);
        let score = if self.params.method == Method::TemplateSsd {
            Score::Ssd
        } else {
            Score::Zncc
        };
        let img = self.cur.pyr.level(0);
        score_map(
            img,
            &self.xcheck_tmpl,
            score,
            0,
            0,
            w as i64,
            h as i64,
            1,
            &mut self.map,
        );
        let m = self.map.best()?;
        let mut z = m.score;
        if score == Score::Ssd {
            // Judge an SSD match by its correlation, which is comparable across scenes.
            let (ix, iy) = (m.x.round() as i64, m.y.round() as i64);
            let mut one = ScoreMap::default();
            score_map(
                img,
                &self.xcheck_tmpl,
                Score::Zncc,
                ix,
                iy,
                ix,
                iy,
                1,
                &mut one,
            );
            z = one.scores.first().copied().unwrap_or(-1.0);
        }
        Some((
            ox as f64 + m.x - self.roi.x as f64,
            oy as f64 + m.y - self.roi.y as f64,
            z,
        ))
    }
}

/// An alias lag (px) and the mean loss of window correlation there in frame 0.
type Alias = ((f64, f64), f64);

/// What the alias check says about a result on a periodic texture.
#[derive(Clone, Copy, Debug, PartialEq)]
enum AliasVerdict {
    /// No alias comes close.
    Clear,
    /// An alias matches about as well: the period cannot be told.
    Ambiguous,
    /// The result is one period off: this lag matches clearly better.
    Better((f64, f64)),
}

/// An ok sample's error should stay below this, px: a sample whose points disagree so much
/// that three standard errors of their mean exceed it is suspect.
const OK_ERROR_PX: f64 = 0.1;

/// Largest alias lag looked for, px: beyond it, the motion between frames that would be
/// needed to slip by one period is caught by the prediction and the search anyway.
const ALIAS_RADIUS_PX: i64 = 48;

/// The lags (px) at which the region matches frame 0 itself with a ZNCC of at least
/// `min_zncc` (a periodic texture), each with the mean loss of window correlation there in
/// frame 0, and the reach the current region needs to compare them.
fn find_aliases(
    frame0: &Frame,
    roi: Roi,
    points: &[TrackPoint],
    reference: &Region,
    tmpl: &ImageF32,
    p: &TrackParams,
) -> (Vec<Alias>, i64) {
    let r = (roi.w.min(roi.h) as i64).min(ALIAS_RADIUS_PX);
    let mut reg = Region::default();
    let (ox, oy) = (roi.x as i64 - r, roi.y as i64 - r);
    let (w, h) = (
        roi.w as usize + 2 * r as usize,
        roi.h as usize + 2 * r as usize,
    );
    reg.prepare(frame0, ox, oy, w, h, 0, p, false);
    let mut map = ScoreMap::default();
    let stride = if tmpl.width() * tmpl.height() > 2500 {
        2
    } else {
        1
    };
    score_map(
        reg.pyr.level(0),
        tmpl,
        Score::Zncc,
        0,
        0,
        2 * r,
        2 * r,
        stride,
        &mut map,
    );
    let mut scratch = LkScratch::default();
    let off = LevelOffset { x: 0.0, y: 0.0 };
    let mut out: Vec<Alias> = Vec::new();
    for m in map.peaks(9, 3) {
        let lag = (m.x - r as f64, m.y - r as f64);
        if lag.0.hypot(lag.1) < 3.0 || m.score < p.min_zncc {
            continue;
        }
        let (mut loss, mut n) = (0.0f64, 0usize);
        for pt in points {
            let Some(tm) = pt.levels[0].as_ref() else {
                continue;
            };
            let d = (lag.0, lag.1);
            if let Some((z, _)) =
                lk::zncc_at(tm, &reference.coeffs[0], p.interp, off, d, &mut scratch)
            {
                loss += 1.0 - z as f64;
                n += 1;
            }
        }
        if 2 * n >= points.len() && n > 0 {
            out.push((lag, (loss / n as f64).max(0.0)));
        }
    }
    let reach = out
        .iter()
        .map(|(l, _)| l.0.abs().max(l.1.abs()).ceil() as i64 + 2)
        .max()
        .unwrap_or(0);
    (out, reach)
}

/// Robust combination of point results: windows with an outstanding residual are dropped, then
/// median consensus, inliers within three robust standard deviations (at least 0.05 px, at most
/// `inlier_px`), mean of the inliers. Marks non-inliers unusable.
fn combine(results: &mut [PointResult], inlier_px: f64, buf: &mut Vec<f64>) -> Attempt {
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
    }
}

/// Median of `v` (reordered); 0 for an empty slice.
fn median(v: &mut [f64]) -> f64 {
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

/// Candidate window centres (frame px, score 0) on a grid of `step` px, `inset` px inside `roi`.
fn push_grid(
    cands: &mut Vec<(f64, f64, f32, usize)>,
    roi: Roi,
    inset: usize,
    step: usize,
    half: usize,
) {
    let mut y = inset;
    while y + inset < roi.h as usize {
        let mut x = inset;
        while x + inset < roi.w as usize {
            cands.push((
                (roi.x as usize + x) as f64,
                (roi.y as usize + y) as f64,
                0.0,
                half,
            ));
            x += step;
        }
        y += step;
    }
}

fn round_up(v: i64, m: i64) -> i64 {
    (v + m - 1).div_euclid(m) * m
}

fn crop(src: &ImageF32, x: usize, y: usize, w: usize, h: usize) -> ImageF32 {
    let mut out = ImageF32::new(w, h);
    for r in 0..h {
        for c in 0..w {
            let sx = (x + c).min(src.width() - 1);
            let sy = (y + r).min(src.height() - 1);
            out.set(c, r, src.get(sx, sy));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::testscene::Texture;
    use crate::track::Tracker;

    /// Tracks `frames` (with the truth per frame) and returns (rms, max error, ok share).
    pub(crate) fn run(
        frames: &[(Frame, (f64, f64))],
        roi: Roi,
        p: &TrackParams,
    ) -> (f64, f64, f64, Vec<Measurement>) {
        let mut t = TargetTracker::new(&frames[0].0, roi, p).unwrap();
        let (mut se, mut mx, mut ok) = (0.0, 0.0f64, 0usize);
        let mut ms = Vec::new();
        for (f, (tx, ty)) in &frames[1..] {
            let m = t.track(f).unwrap();
            let e = ((m.dx_px - tx).powi(2) + (m.dy_px - ty).powi(2)).sqrt();
            se += e * e;
            mx = mx.max(e);
            ok += (m.status == Status::Ok) as usize;
            ms.push(m);
        }
        let n = (frames.len() - 1) as f64;
        ((se / n).sqrt(), mx, ok as f64 / n, ms)
    }

    fn sine_frames(n: usize, amp: f64, noise: f64, gain_ramp: f64) -> Vec<(Frame, (f64, f64))> {
        let tex = Texture::new(7, 60, 0.9);
        (0..n)
            .map(|k| {
                let t = k as f64 / 60.0;
                let d = (
                    0.3 * amp * (std::f64::consts::TAU * 0.5 * t).sin(),
                    amp * (std::f64::consts::TAU * 0.5 * t).sin(),
                );
                let g = 1.0 + gain_ramp * (k as f64 / n as f64);
                (tex.frame(160, 160, d.0, d.1, g, noise, k as u64), d)
            })
            .collect()
    }

    fn two(d: (f64, f64), gain: f64) -> Vec<(Frame, (f64, f64))> {
        let tex = Texture::new(3, 60, 0.9);
        vec![
            (tex.frame(160, 160, 0.0, 0.0, 1.0, 0.0, 0), (0.0, 0.0)),
            (tex.frame(160, 160, d.0, d.1, gain, 0.0, 1), d),
        ]
    }

    const ROI: Roi = Roi {
        x: 48,
        y: 48,
        w: 64,
        h: 64,
    };

    #[test]
    fn zero_motion_gives_zero() {
        let tex = Texture::new(5, 60, 0.9);
        let f = tex.frame(160, 160, 0.0, 0.0, 1.0, 0.0, 0);
        let frames: Vec<_> = (0..4).map(|_| (f.clone(), (0.0, 0.0))).collect();
        for m in [
            Method::Lk,
            Method::Pyramid,
            Method::Warp,
            Method::PyramidWarp,
        ] {
            let p = TrackParams {
                method: m,
                ..Default::default()
            };
            let (rms, _, ok, _) = run(&frames, ROI, &p);
            assert!(rms < 1e-4, "{m}: {rms}");
            assert_eq!(ok, 1.0, "{m}");
        }
    }

    #[test]
    fn half_pixel_shift_comes_back() {
        let frames = two((0.5, 0.5), 1.0);
        let p = TrackParams::default();
        let (rms, _, ok, _) = run(&frames, ROI, &p);
        assert!(rms < 0.003 && ok == 1.0, "pyramid-warp {rms}");
        let lk = TrackParams::for_method(Method::Lk);
        let (rms, _, _, _) = run(&frames, ROI, &lk);
        assert!(rms < 0.003, "lk {rms}");
    }

    #[test]
    fn twenty_pixels_needs_the_pyramid_and_one_level_lk_says_so() {
        let frames = two((20.0, 20.0), 1.0);
        let (rms, _, ok, _) = run(&frames, ROI, &TrackParams::default());
        assert!(rms < 0.01 && ok == 1.0, "{rms}");
        let lk = TrackParams {
            method: Method::Lk,
            reacquire: false,
            ..Default::default()
        };
        let (rms, _, ok, ms) = run(&frames, ROI, &lk);
        // Traditional LK cannot reach 20 px; it must not claim it did.
        assert!(rms > 1.0, "{rms}");
        assert!(ok == 0.0, "{:?}", ms[0]);
        // With re-acquisition, even the one-level solver gets there.
        let lk = TrackParams {
            method: Method::Lk,
            ..Default::default()
        };
        let (rms, _, _, _) = run(&frames, ROI, &lk);
        assert!(rms < 0.05, "{rms}");
    }

    #[test]
    fn a_sine_through_a_brightness_ramp_stays_accurate() {
        let frames = sine_frames(60, 12.0, 0.0, 0.3);
        let roi = Roi {
            x: 40,
            y: 40,
            w: 80,
            h: 80,
        };
        let (rms, max, ok, _) = run(&frames, roi, &TrackParams::default());
        assert!(
            rms < 0.005 && max < 0.01 && ok == 1.0,
            "rms {rms} max {max} ok {ok}"
        );
    }

    #[test]
    fn brightness_gain_does_not_break_it() {
        for g in [0.7, 1.3] {
            let frames = two((1.7, -2.2), g);
            let (rms, _, ok, _) = run(&frames, ROI, &TrackParams::default());
            assert!(rms < 0.005 && ok == 1.0, "gain {g}: {rms}");
        }
    }

    #[test]
    fn every_gradient_and_interpolation_tracks_a_shift() {
        let frames = two((3.3, -1.6), 1.0);
        for &g in Gradient::ALL {
            for &i in Interp::ALL {
                let p = TrackParams {
                    gradient: g,
                    interp: i,
                    ..Default::default()
                };
                let (rms, _, _, _) = run(&frames, ROI, &p);
                assert!(rms < 0.03, "{g} {i}: {rms}");
            }
        }
        for m in [Method::Template, Method::TemplateSsd] {
            let p = TrackParams {
                method: m,
                ..Default::default()
            };
            let (rms, _, _, _) = run(&frames, ROI, &p);
            assert!(rms < 0.2, "{m}: {rms}");
        }
    }

    #[test]
    fn every_feature_kind_finds_points() {
        for &k in FeatureKind::ALL {
            let frames = two((2.0, 1.0), 1.0);
            let p = TrackParams {
                features: k,
                ..Default::default()
            };
            let (rms, _, _, _) = run(&frames, ROI, &p);
            assert!(rms < 0.01, "{k}: {rms}");
        }
    }

    #[test]
    fn low_texture_is_rejected() {
        let mut img = ImageF32::new(100, 100);
        img.data_mut().fill(128.0);
        // A faint ramp and 1-level dither: nothing trackable.
        for y in 0..100 {
            for x in 0..100 {
                img.set(
                    x,
                    y,
                    128.0 + 0.01 * x as f32 + ((x * 7 + y * 13) % 2) as f32,
                );
            }
        }
        let f = Frame::from_f32_u8(&img);
        let roi = Roi {
            x: 30,
            y: 30,
            w: 40,
            h: 40,
        };
        let e = TargetTracker::new(&f, roi, &TrackParams::default()).err();
        assert!(matches!(e, Some(TrackError::NoTexture { .. })), "{e:?}");
    }

    #[test]
    fn occluded_target_is_lost_then_found_again() {
        let tex = Texture::new(9, 60, 0.9);
        let mut frames = Vec::new();
        for k in 0..8 {
            let d = (0.4 * k as f64, -0.25 * k as f64);
            let mut f = tex.frame(160, 160, d.0, d.1, 1.0, 0.0, k).to_f32();
            if (3..5).contains(&k) {
                // A flat board covers the whole target.
                for y in 30..130 {
                    for x in 30..130 {
                        f.set(x, y, 90.0);
                    }
                }
            }
            frames.push((Frame::from_f32_u8(&f), d));
        }
        let mut t = TargetTracker::new(&frames[0].0, ROI, &TrackParams::default()).unwrap();
        for (k, (f, d)) in frames.iter().enumerate().skip(1) {
            let m = t.track(f).unwrap();
            if (3..5).contains(&k) {
                assert_eq!(m.status, Status::Lost, "frame {k}: {m:?}");
            } else {
                assert_eq!(m.status, Status::Ok, "frame {k}: {m:?}");
                let e = ((m.dx_px - d.0).powi(2) + (m.dy_px - d.1).powi(2)).sqrt();
                assert!(e < 0.01, "frame {k}: error {e}");
            }
        }
    }

    #[test]
    fn a_sudden_jump_is_reacquired() {
        let tex = Texture::new(4, 60, 0.9);
        let truth = [
            (0.0, 0.0),
            (0.5, 0.3),
            (1.0, 0.6),
            (41.0, -37.0),
            (41.5, -37.2),
        ];
        let frames: Vec<_> = truth
            .iter()
            .enumerate()
            .map(|(k, &d)| (tex.frame(220, 220, d.0, d.1, 1.0, 0.0, k as u64), d))
            .collect();
        let roi = Roi {
            x: 80,
            y: 80,
            w: 60,
            h: 60,
        };
        let (rms, _, ok, ms) = run(&frames, roi, &TrackParams::default());
        assert!(rms < 0.01 && ok == 1.0, "{rms} {ms:?}");
    }

    #[test]
    fn results_are_deterministic() {
        let frames = two((2.3, 4.1), 1.0);
        let a = run(&frames, ROI, &TrackParams::default()).3;
        let b = run(&frames, ROI, &TrackParams::default()).3;
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
    }

    #[test]
    fn reference_region_removes_camera_shake() {
        // Target and background both move with the camera; the target moves 1.5 px more in x.
        let tex = Texture::new(6, 60, 0.9);
        let shake = [(0.0, 0.0), (2.1, -1.3), (-1.7, 2.4)];
        let mut frames = Vec::new();
        for (k, s) in shake.iter().enumerate() {
            let mut img = tex.frame(200, 120, s.0, s.1, 1.0, 0.0, 0).to_f32();
            let own = if k == 0 { 0.0 } else { 1.5 };
            let moved = tex.frame(200, 120, s.0 + own, s.1, 1.0, 0.0, 0).to_f32();
            for y in 20..100 {
                for x in 110..190 {
                    img.set(x, y, moved.get(x, y));
                }
            }
            frames.push(Frame::from_f32_u8(&img));
        }
        let target = Roi {
            x: 125,
            y: 35,
            w: 50,
            h: 50,
        };
        let reference = Roi {
            x: 15,
            y: 30,
            w: 60,
            h: 60,
        };
        let mut tr = Tracker::new(
            &frames[0],
            &[target],
            Some(reference),
            &TrackParams::default(),
        )
        .unwrap();
        for f in &frames[1..] {
            let s = &tr.track(f).unwrap()[0];
            assert!(
                (s.dx_px - 1.5).abs() < 0.01 && s.dy_px.abs() < 0.01,
                "{s:?}"
            );
            assert_eq!(s.status, Status::Ok);
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(12))]
        #[test]
        fn a_known_shift_comes_back(dx in -6.0f64..6.0, dy in -6.0f64..6.0) {
            let frames = two((dx, dy), 1.0);
            let (rms, _, ok, _) = run(&frames, ROI, &TrackParams::default());
            proptest::prop_assert!(rms < 0.005 && ok == 1.0, "({dx}, {dy}): {rms}");
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may panic on failure.
mod field_conditions {
    use crate::synth::{build, Scale};
    use crate::track::{Status, TrackParams, Tracker};

    /// Tracks the Small version of `name` with the defaults: (largest error of an ok sample,
    /// share of ok samples), fully occluded samples left out.
    fn run(name: &str) -> (f64, f64) {
        let seq = build(name, Scale::Small).unwrap();
        let frames: Vec<_> = seq.frames().collect();
        let p = TrackParams::default();
        let mut tr = Tracker::new(&frames[0], seq.rois(), seq.reference_roi(), &p).unwrap();
        let (mut worst, mut ok, mut n) = (0.0f64, 0usize, 0usize);
        for (k, f) in frames.iter().enumerate().skip(1) {
            for s in tr.track(f).unwrap() {
                if seq.occluded(k, s.target) {
                    continue;
                }
                n += 1;
                if s.status == Status::Ok {
                    let (tx, ty) = seq.truth(k, s.target);
                    worst = worst.max((s.dx_px - tx).hypot(s.dy_px - ty));
                    ok += 1;
                }
            }
        }
        (worst, ok as f64 / n.max(1) as f64)
    }

    /// The failure users cannot forgive is an ok sample that is wrong: on every one of these
    /// conditions each ok sample is within 0.1 px of the truth. The floors on the ok share
    /// are about two thirds of what the tracker achieves at Small scale (40x40 px regions, so
    /// few points), so that a change that flags far more than it needs to fails too.
    #[test]
    fn ok_samples_are_right_under_field_conditions() {
        for (name, floor) in [
            // Half a period and more between frames: the ambiguous samples are suspect.
            ("grating-fast", 0.2),
            // Occluders over up to 70 % of the target.
            ("partial-occlusion", 0.3),
            // Gain x0.5..x2 with clipping and gamma jumps.
            ("exposure-steps", 0.1),
            // JPEG and noise: the small region's windows are too noisy to be ok at all.
            ("jpeg-noise", 0.0),
        ] {
            let (worst, share) = run(name);
            assert!(worst <= 0.1, "{name}: an ok sample is {worst:.3} px off");
            assert!(share >= floor, "{name}: only {:.1} % ok", 100.0 * share);
        }
    }
}
