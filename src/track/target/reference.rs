//! Reference setup: choosing a target's feature points in frame 0, their windows at every
//! pyramid level, and the templates the search, the cross-check and the alias check need.

use super::alias::find_aliases;
use super::attempt::median;
use super::region::{channel_count, crop, round_up, Region};
use super::TargetTracker;
use crate::track::centroid;
use crate::track::corners::{self, CornerParams};
use crate::track::filter::{gradient, gradient_noise_gain};
use crate::track::image::ImageF32;
use crate::track::lk::{LevelTemplate, LkScratch};
use crate::track::motion::MotionModel;
use crate::track::noise::noise_sigma_in;
use crate::track::template::{Score, ScoreMap};
use crate::track::{FeatureKind, Frame, Gradient, Method, Roi, TrackError, TrackParams};
/// A feature point: its position in frame 0 and its reference windows per level.
#[derive(Clone, Debug)]
pub(super) struct TrackPoint {
    pub(super) x: f64,
    pub(super) y: f64,
    pub(super) levels: Vec<Option<LevelTemplate>>,
    /// Where its full-resolution window, matched unturned, reads a turn
    /// ([`super::ladder::window_lever`]); `None` without a full-resolution window. Set once
    /// the points are chosen: the lever fits of every frame read it.
    pub(super) lever: Option<((f64, f64), (f64, f64))>,
}

/// A target's windows must have at least this mean smallest eigenvalue (grey²/px²) to count as
/// textured; below it, noise dominates the gradients (the fixed floor, kept for every region
/// that has windows above it, so that those are set up exactly as before).
const MIN_TEXTURE: f32 = 0.5;

/// With noise-adaptive setup, a window counts as textured when its smallest eigenvalue is at
/// least this many times what the measured white noise alone puts into the structure tensor
/// (`noise² x` [`gradient_noise_gain`]): the texture's own gradient energy then stands at least
/// twice the noise's. A region of pure noise reads about 1 and is refused.
const TEXTURE_SNR: f64 = 3.0;

/// The relative floor never goes below this (grey²/px²): a region whose noise reads zero (a
/// flat, noiseless patch) still needs some texture.
const MIN_TEXTURE_ABS: f64 = 0.02;

/// A region is noise-limited when the white noise alone would move one window by more than
/// this (px, 1 sigma: `noise / sqrt(window pixels x smallest eigenvalue)`). Every clean
/// sequence of the catalogue is at 0.003 to 0.0104 px with the default 21 px window at full
/// scale, but `photo-sine` at small scale reads 0.024 px: the noise estimate also answers to
/// fine texture, so the limit keeps a margin above that (noise-3 at 0.021 and dusk at 0.028
/// are therefore not adapted; low-light at 0.076 and dark-10 are).
pub(super) const NOISE_LIMITED_PX: f64 = 0.03;

/// A noise-limited region's window grows until one window's noise error is about this, px
/// (the middle of the clean catalogue's 0.003 to 0.0104 px).
pub(super) const NOISE_AIM_PX: f64 = 0.0075;

/// Largest window the noise adaptation chooses, px (the region's size limits it further).
pub(super) const MAX_ADAPTED_WINDOW_PX: u32 = 61;

/// The texture floor of [`TargetTracker::build`].
#[derive(Clone, Copy, Debug, PartialEq)]
enum TextureFloor {
    /// [`MIN_TEXTURE`] whatever the noise.
    Fixed,
    /// [`TEXTURE_SNR`] times the measured noise's share of the structure tensor.
    Relative,
}

/// The window side (odd, px) that brings one window's noise error from `noise_err_px` at the
/// window `window_px` down to [`NOISE_AIM_PX`]: the LK error of a window scales like
/// `noise / sqrt(sum of gradient² over it)`, that is like one over its side for a texture of
/// even density, so the side grows in proportion. `window_px` itself when the region is not
/// noise-limited ([`NOISE_LIMITED_PX`]); at most [`MAX_ADAPTED_WINDOW_PX`].
pub(super) fn adapted_window_px(window_px: u32, noise_err_px: f64) -> u32 {
    if !noise_err_px.is_finite() || noise_err_px <= NOISE_LIMITED_PX {
        return window_px;
    }
    let w = (window_px as f64 * noise_err_px / NOISE_AIM_PX).min(MAX_ADAPTED_WINDOW_PX as f64);
    let w = (w.round() as u32) | 1;
    w.clamp(window_px, MAX_ADAPTED_WINDOW_PX.max(window_px))
}

impl TargetTracker {
    /// Chooses the feature points of `roi` in `frame0` and stores their reference windows.
    /// Errors when the region does not fit, is too small, or has no usable texture.
    ///
    /// With `params.adapt_to_noise` (the default) the window follows the measured noise of
    /// the region (docs/tracker.md, "Noise-adaptive parameters"): a region that is not
    /// noise-limited is set up exactly with `params`; a noise-limited one gets a larger window
    /// ([`adapted_window_px`]) and a texture floor relative to its noise, so that a dark but
    /// clean region is tracked and an untextured noisy one is still refused. Inter-coded
    /// frames ([`TrackParams::inter_coded`]) keep the windows of that rule and add the dense
    /// fit of the whole region for every target ([`Self::with_dense_fit`]).
    pub fn new(frame0: &Frame, roi: Roi, params: &TrackParams) -> Result<Self, TrackError> {
        Self::build_adapted(frame0, roi, params).map(|t| t.with_template_sigma(frame0))
    }

    /// A template method's target with its match's standard error measured on frame 0
    /// ([`super::template_sigma`]); any other unchanged.
    fn with_template_sigma(mut self, frame0: &Frame) -> Self {
        let score = match self.params.method {
            Method::Template => Score::Zncc,
            Method::TemplateSsd => Score::Ssd,
            _ => return self,
        };
        self.template_sigma = Some(super::template_sigma::TemplateSigma::calibrate(
            frame0,
            self.roi,
            &self.xcheck_tmpl,
            score,
            self.params.smooth_sigma_px,
            self.setup_noise_px,
        ));
        self
    }

    /// [`Self::new`] without the template methods' error model: points, windows and the
    /// noise-adapted choices.
    fn build_adapted(frame0: &Frame, roi: Roi, params: &TrackParams) -> Result<Self, TrackError> {
        let first = Self::build(frame0, roi, params, TextureFloor::Fixed);
        // (The two derivative channels of `sobel2` are not one image's noise: not adapted.)
        if !params.adapt_to_noise || channel_count(params) > 1 {
            return first;
        }
        let probe = match first {
            Ok(t) if t.noise_error_px() <= NOISE_LIMITED_PX => {
                let err = t.noise_error_px();
                return Ok(t.with_dense_fit(frame0, err));
            }
            Ok(t) => t,
            Err(TrackError::NoTexture { .. }) => {
                Self::build(frame0, roi, params, TextureFloor::Relative)?
            }
            Err(e) => return Err(e),
        };
        let err = probe.noise_error_px();
        let window_px = adapted_window_px(params.window_px, err);
        let chosen = if window_px == params.window_px {
            probe
        } else {
            let adapted = TrackParams {
                window_px,
                ..params.clone()
            };
            match Self::build(frame0, roi, &adapted, TextureFloor::Relative) {
                Ok(t) if t.noise_error_px() < err => t,
                // No window stands above the noise: the fixed floor let noise pass for texture.
                Err(e @ TrackError::NoTexture { .. }) => return Err(e),
                _ => probe,
            }
        };
        Ok(chosen.with_dense_fit(frame0, err))
    }

    /// A noise-limited target (`noise_err_px` above [`NOISE_LIMITED_PX`]) or one whose frames
    /// are inter-coded ([`TrackParams::inter_coded`]) with the dense fit of its whole region
    /// prepared; any other unchanged. Under H.264 and its kin the error of a window is the
    /// blocks' (the motion vectors' rounding per block, the quantised residual's ringing and
    /// block edges): the overlapping windows weight the region's centre in every window and
    /// its edges in one, the dense fit every pixel once, so it averages more blocks
    /// (docs/tracker.md, "What the H.264 error is made of": `h264` 0.060 -> 0.046 px RMS).
    fn with_dense_fit(mut self, frame0: &Frame, noise_err_px: f64) -> Self {
        let iterative = matches!(self.params.method, Method::Warp | Method::PyramidWarp);
        let wanted = noise_err_px > NOISE_LIMITED_PX || self.params.inter_coded;
        if wanted && iterative {
            self.dense = super::dense::DenseTarget::new(
                frame0,
                self.roi,
                self.params.smooth_sigma_px,
                self.reference.noise_px,
            );
        }
        self
    }

    /// What the white noise of frame 0 alone does to one typical window, px (1 sigma along
    /// its weakest direction): `noise / sqrt(window pixels x smallest eigenvalue)`, from the
    /// region's measured noise and its median window.
    pub fn noise_error_px(&self) -> f64 {
        let nch = channel_count(&self.params) as f64;
        let lam = (self.min_eig as f64 / nch).max(1e-12);
        self.setup_noise_px / (self.win_px * lam).sqrt()
    }

    /// The setup itself, with the texture floor `floor`.
    fn build(
        frame0: &Frame,
        roi: Roi,
        params: &TrackParams,
        floor: TextureFloor,
    ) -> Result<Self, TrackError> {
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
        let setup_noise_px = quiet_noise_px(&reference, frame0, ref_w, ref_h);
        // The smallest eigenvalue a window needs (grey²/px², per channel).
        let min_texture = match floor {
            TextureFloor::Relative if nch == 1 => {
                let gain = gradient_noise_gain(params.smooth_sigma_px, params.gradient);
                (TEXTURE_SNR * setup_noise_px.powi(2) * gain).max(MIN_TEXTURE_ABS) as f32
            }
            _ => MIN_TEXTURE,
        };
        let (mut grads_x, mut grads_y) = (Vec::new(), Vec::new());
        let mut tmp = ImageF32::default();
        for l in 0..=lmax {
            let (mut gx, mut gy) = (Vec::new(), Vec::new());
            for ch in 0..nch {
                let (mut a, mut b) = (ImageF32::default(), ImageF32::default());
                let op = if params.gradient == Gradient::SobelSecond {
                    Gradient::Sobel
                } else {
                    params.gradient
                };
                gradient(&reference.channels(l)[ch], op, &mut tmp, &mut a, &mut b);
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
                    reference.channels(l),
                    &grads_x[l],
                    &grads_y[l],
                );
                // A coarse level whose window has no texture left would only mislead.
                let floor = if nch > 1 {
                    min_texture * 0.05
                } else {
                    min_texture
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
                min_texture * 0.05
            } else {
                min_texture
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
                    lever: None,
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
        for p in &mut points {
            p.lever = p.levels[0].as_ref().map(super::ladder::window_lever);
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
        reference.keep_level0_coeffs_only();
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
            xcheck_turned: ImageF32::new(0, 0),
            min_eig,
            aliases,
            alias_reach,
            period_doubt: false,
            win_px,
            setup_noise_px,
            noise: None,
            dense: None,
            template_sigma: None,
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

/// Side of the blocks of [`quiet_noise_px`], px.
const NOISE_BLOCK_PX: usize = 16;

/// The white noise of the region's raw pixels for the setup's choices: the lower quartile of
/// the noise estimates of its 16 px blocks inside the frame (the region's own median figure
/// when it has fewer than four). Immerkær's operator also answers to fine texture; the quietest
/// blocks of a textured region hold the least of it, while in a noise-limited region every
/// block reads the noise (the quartile of 16x16 samples is about 5 % low).
fn quiet_noise_px(reg: &Region, frame: &Frame, ref_w: usize, ref_h: usize) -> f64 {
    // The raw pixels are read again: a prepared region keeps only its smoothed images.
    let mut raw = crate::track::image::ImageF32::default();
    frame.read_region(reg.ox, reg.oy, ref_w, ref_h, &mut raw);
    let (w, h) = (ref_w as i64, ref_h as i64);
    let (fw, fh) = (frame.width() as i64, frame.height() as i64);
    let x0 = (-reg.ox).clamp(0, w) as usize;
    let y0 = (-reg.oy).clamp(0, h) as usize;
    let x1 = (fw - reg.ox).clamp(0, w) as usize;
    let y1 = (fh - reg.oy).clamp(0, h) as usize;
    let b = NOISE_BLOCK_PX;
    let mut buf = Vec::new();
    let mut ests = Vec::new();
    let mut y = y0;
    while y + b <= y1 {
        let mut x = x0;
        while x + b <= x1 {
            ests.push(noise_sigma_in(&raw, (x, y, x + b, y + b), 1, &mut buf));
            x += b;
        }
        y += b;
    }
    if ests.len() < 4 {
        return reg.noise_px;
    }
    ests.sort_by(f64::total_cmp);
    ests[ests.len() / 4]
}
