//! The standard error of a whole-region template match (the `template` and `template-ssd`
//! methods), so that their ok means what the default's does: within `ok_error_px` at three
//! standard errors.
//!
//! A template match's error has two parts that no score at the peak shows:
//! - **The sub-pixel fit's bias.** A parabola through three integer scores is biased towards
//!   the nearest integer ("pixel locking"), by an amount that depends on the texture's
//!   spectrum and on the true fraction: up to a tenth of a pixel on smooth textures. A ZNCC
//!   of 0.99 says nothing about it.
//! - **Noise.** What the frame's noise does to the peak's place, which grows as the noise
//!   grows or the contrast falls (ZNCC is blind to a gain: a scene at half the light is the
//!   same scene with twice the noise).
//!
//! Both are measured once, at setup, on the target's own frame-0 texture: the region is moved
//! by 16 known sub-pixel shifts (a 4 x 4 grid over the pixel cell, by the cubic B-spline
//! interpolant), matched exactly as a frame is ([`super::TargetTracker::template_match`]'s
//! smoothing, score and fit), first as it is (the bias) and then with fresh white noise at
//! frame 0's measured level, twice per shift; and, at a quarter of the shifts, turned by 1
//! degree and zoomed by 1 % either way (model errors a translation-only match cannot
//! describe), which gives what a loss of correlation costs in error. Nothing is fitted to
//! any sequence. Per frame, the noise part is scaled by the frame's noise-to-contrast
//! against frame 0's; correlation lost beyond what the interpolation loses at the match's own
//! sub-pixel fraction (frame 0's region moved by it, per frame) and what that noise loses (a
//! turn, blur, a partial occlusion, light across the region) costs what the model trials' did
//! per square root of loss (at least what noise's does); and for inter-coded frames the motion
//! vectors' rounding ([`CodedMotion`]) is added in quadrature.

use crate::track::filter::gaussian_blur;
use crate::track::image::ImageF32;
use crate::track::interp::{bspline_coefficients, sample_window, weights};
use crate::track::noise::{noise_sigma, CodedMotion};
use crate::track::rng::SplitMix64;
use crate::track::template::{score_map, Score, ScoreMap};
use crate::track::{Frame, Interp, Roi};

/// Shifts per axis of the setup's trial grid: fractions `(i + 1/2) / GRID - 1/2`.
const GRID: usize = 4;
/// Noisy trials per shift.
const DRAWS: usize = 2;
/// Integer placements searched either side of the true one in a trial.
const REACH: i64 = 2;
/// Taps of the cubic B-spline either side of a sample.
const TAPS: i64 = 2;
/// Every how many grid shifts (by `ix + iy`) the model trials run.
const MODEL_EVERY: usize = 4;
/// The model trials' linear parts `(a, b)` (`[[1 + a, -b], [b, 1 + a]]` about the region's
/// centre): a turn of 1 degree either way and a zoom of 1 % either way, model errors of the
/// size a structure's frame shows and a translation-only match cannot describe.
const MODEL_TRIALS: [(f64, f64); 4] = [
    (-1.523e-4, 0.017_452),
    (-1.523e-4, -0.017_452),
    (0.01, 0.0),
    (-0.01, 0.0),
];
/// The least loss of correlation counted for frame 0's noise (a region without measurable
/// noise would otherwise make any loss look like a model error beyond all proportion).
const MIN_NOISE_LOSS: f64 = 1e-4;

/// What a whole-region match of one target is uncertain by.
#[derive(Clone, Debug)]
pub(super) struct TemplateSigma {
    /// RMS radial error of the noise-free match over the sub-pixel fractions, px.
    bias_px: f64,
    /// RMS radial error that frame 0's noise level adds, px.
    noise_px: f64,
    /// What frame 0's noise level adds, on average over the sub-pixel fractions, to the loss
    /// of correlation (`1 - ZNCC`) at the trials' integer peaks.
    loss_noise: f64,
    /// Error (px) per square root of a loss of correlation that the frame's noise does not
    /// explain: what the model trials (a turn, a zoom) cost per loss, at least what noise
    /// costs.
    model_per_loss: f64,
    /// Frame 0's noise over its contrast in the region (the per-frame scale's reference).
    setup_nsr: f64,
    /// The codec's rounding of the target's motion (inter-coded frames only).
    coded: CodedMotion,
    /// Frame 0's region shifted by a frame's own sub-pixel fraction, for the loss of
    /// correlation the interpolation alone brings at that fraction.
    clean: CleanTrial,
    raw: ImageF32,
    buf: Vec<f32>,
}

/// Frame 0's region (its cubic B-spline coefficients with the trials' margin), the template
/// and the smoothing: what a noise-free, unturned copy of the region at a sub-pixel fraction
/// would score.
#[derive(Clone, Debug)]
struct CleanTrial {
    coeffs: ImageF32,
    tmpl: ImageF32,
    smooth_sigma_px: f32,
    /// Margin of the shifted window around the region, px; the coefficients' own pad.
    margin: i64,
    pad: i64,
    size: (usize, usize),
    shifted: ImageF32,
    tmp: ImageF32,
    img: ImageF32,
    map: ScoreMap,
    buf: Vec<f32>,
}

impl CleanTrial {
    /// The loss of correlation (`1 - ZNCC`) of frame 0's region moved by the fraction `f`
    /// (each within half a pixel) against the template, at the whole-pixel offset the frame's
    /// match is judged at; `None` outside the coefficients.
    fn loss(&mut self, f: (f64, f64)) -> Option<f64> {
        let (sw, sh) = self.size;
        if self.shifted.width() != sw || self.shifted.height() != sh {
            self.shifted = ImageF32::new(sw, sh);
        }
        let base = (self.pad - self.margin) as f64;
        if !sample_window(
            &self.coeffs,
            Interp::BSpline,
            base - f.0,
            base - f.1,
            sw,
            sh,
            self.shifted.data_mut(),
            &mut self.buf,
        ) {
            return None;
        }
        gaussian_blur(
            &self.shifted,
            self.smooth_sigma_px,
            &mut self.tmp,
            &mut self.img,
        );
        let m = self.margin;
        score_map(
            &self.img,
            &self.tmpl,
            Score::Zncc,
            m,
            m,
            m,
            m,
            1,
            &mut self.map,
        );
        let z = *self.map.scores.first()?;
        z.is_finite().then(|| (1.0 - z as f64).max(0.0))
    }

    fn heap_bytes(&self) -> usize {
        self.coeffs.heap_bytes()
            + self.tmpl.heap_bytes()
            + self.shifted.heap_bytes()
            + self.tmp.heap_bytes()
            + self.img.heap_bytes()
            + 4 * (self.map.scores.capacity() + self.buf.capacity())
    }
}

/// The cubic B-spline interpolant of the coefficients `c` at `(x, y)`; `None` where a tap
/// falls outside.
fn spline_at(c: &ImageF32, x: f64, y: f64) -> Option<f32> {
    let (fx, fy) = (x.floor(), y.floor());
    let (bx, by) = (fx as i64 - 1, fy as i64 - 1);
    if bx < 0 || by < 0 || bx + 3 >= c.width() as i64 || by + 3 >= c.height() as i64 {
        return None;
    }
    let wx = weights(Interp::BSpline, (x - fx) as f32);
    let wy = weights(Interp::BSpline, (y - fy) as f32);
    let mut v = 0.0f32;
    for (j, wyj) in wy.iter().enumerate() {
        let mut row = 0.0f32;
        for (i, wxi) in wx.iter().enumerate() {
            row += wxi * c.get(bx as usize + i, by as usize + j);
        }
        v += wyj * row;
    }
    Some(v)
}

/// Noise over contrast (standard deviation) of `img`; infinite for a flat image.
fn noise_to_contrast(img: &ImageF32, buf: &mut Vec<f32>) -> f64 {
    let n = img.data().len().max(1) as f64;
    let mean = img.data().iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = img
        .data()
        .iter()
        .map(|&v| (v as f64 - mean).powi(2))
        .sum::<f64>()
        / n;
    let step = ((n / 1000.0).sqrt().floor() as usize).max(1);
    let noise = noise_sigma(img, step, buf);
    if var > 0.0 {
        noise / var.sqrt()
    } else {
        f64::INFINITY
    }
}

impl TemplateSigma {
    /// Measures the match's bias and noise error on frame 0's region `roi` (whose smoothed
    /// template is `tmpl`, smoothing `smooth_sigma_px`, score `score`), with white noise of
    /// `noise0` grey in the frames.
    pub(super) fn calibrate(
        frame0: &Frame,
        roi: Roi,
        tmpl: &ImageF32,
        score: Score,
        smooth_sigma_px: f32,
        noise0: f64,
    ) -> Self {
        let (w, h) = (roi.w as usize, roi.h as usize);
        // The synthetic frame: the region, the trial's reach and the smoothing's reach.
        let blur_reach = (3.0 * smooth_sigma_px.max(0.0) as f64).ceil() as i64 + 1;
        let m = REACH + 1 + blur_reach;
        let (sw, sh) = (w + 2 * m as usize, h + 2 * m as usize);
        let pad = m + TAPS + 1;
        let mut raw = ImageF32::default();
        frame0.read_region(
            roi.x as i64 - pad,
            roi.y as i64 - pad,
            w + 2 * pad as usize,
            h + 2 * pad as usize,
            &mut raw,
        );
        let mut buf = Vec::new();
        let setup_nsr = {
            let mut inner = ImageF32::default();
            frame0.read_region(roi.x as i64, roi.y as i64, w, h, &mut inner);
            noise_to_contrast(&inner, &mut buf)
        };
        let mut coeffs = ImageF32::default();
        bspline_coefficients(&raw, &mut coeffs, &mut buf);
        // Frame 0's own noise is in the template and, shifted, in every trial, where it
        // mostly cancels; a real frame's noise is independent of the template's: sqrt(2)
        // of frame 0's level stands for both.
        let added = noise0.max(0.0) * std::f64::consts::SQRT_2;
        let mut rng = SplitMix64::for_item(0x7E3A_5169, ((roi.x as u64) << 32) | roi.y as u64);
        let mut shifted = ImageF32::new(sw, sh);
        let mut tmp = ImageF32::default();
        let mut img = ImageF32::default();
        let mut map = ScoreMap::default();
        // The region's centre in raw pixels (frame 0's), about which a model trial turns.
        let (cx, cy) = (
            pad as f64 + (w as f64 - 1.0) / 2.0,
            pad as f64 + (h as f64 - 1.0) / 2.0,
        );
        let mut trial = |sx: f64,
                         sy: f64,
                         (a, b): (f64, f64),
                         sigma: f64,
                         rng: &mut SplitMix64|
         -> ((f64, f64), f64) {
            // Content at frame-0 position p lands at c + s + [[1 + a, -b], [b, 1 + a]] (p - c):
            // a shift alone reads the interpolant on a shifted grid, a turn or zoom pixel by
            // pixel through the inverse map.
            let ok = if a == 0.0 && b == 0.0 {
                sample_window(
                    &coeffs,
                    Interp::BSpline,
                    (pad - m) as f64 - sx,
                    (pad - m) as f64 - sy,
                    sw,
                    sh,
                    shifted.data_mut(),
                    &mut buf,
                )
            } else {
                let det = (1.0 + a).powi(2) + b * b;
                let (ia, ib) = ((1.0 + a) / det, -b / det);
                let mut inside = true;
                for j in 0..sh {
                    for i in 0..sw {
                        let (qx, qy) = (
                            (pad - m) as f64 + i as f64 - sx - cx,
                            (pad - m) as f64 + j as f64 - sy - cy,
                        );
                        let (px, py) = (cx + ia * qx - ib * qy, cy + ib * qx + ia * qy);
                        match spline_at(&coeffs, px, py) {
                            Some(v) => shifted.set(i, j, v),
                            None => inside = false,
                        }
                    }
                }
                inside
            };
            if !ok {
                return ((f64::INFINITY, f64::INFINITY), 1.0);
            }
            if sigma > 0.0 {
                let d = shifted.data_mut();
                for pair in d.chunks_mut(2) {
                    let (a, b) = rng.normal_pair();
                    pair[0] += (a * sigma) as f32;
                    if let Some(v) = pair.get_mut(1) {
                        *v += (b * sigma) as f32;
                    }
                }
            }
            gaussian_blur(&shifted, smooth_sigma_px, &mut tmp, &mut img);
            score_map(
                &img,
                tmpl,
                score,
                m - REACH,
                m - REACH,
                m + REACH,
                m + REACH,
                1,
                &mut map,
            );
            let Some(b) = map.best() else {
                return ((f64::INFINITY, f64::INFINITY), 1.0);
            };
            let e = (b.x - m as f64 - sx, b.y - m as f64 - sy);
            // The correlation at the integer peak, as a frame's match is judged.
            let (ix, iy) = (b.x.round() as i64, b.y.round() as i64);
            let z = if score == Score::Zncc {
                b.score
            } else {
                score_map(&img, tmpl, Score::Zncc, ix, iy, ix, iy, 1, &mut map);
                map.scores.first().copied().unwrap_or(-1.0)
            };
            (e, 1.0 - z as f64)
        };
        let frac = |i: usize| (i as f64 + 0.5) / GRID as f64 - 0.5;
        let (mut bias2, mut noise2, mut nb, mut nn) = (0.0, 0.0, 0usize, 0usize);
        let (mut loss_clean, mut loss_noisy) = (0.0, 0.0);
        let mut model = Vec::new();
        let still = (0.0, 0.0);
        for iy in 0..GRID {
            for ix in 0..GRID {
                let (sx, sy) = (frac(ix), frac(iy));
                let (e0, l0) = trial(sx, sy, still, 0.0, &mut rng);
                bias2 += e0.0 * e0.0 + e0.1 * e0.1;
                loss_clean += l0;
                nb += 1;
                for _ in 0..DRAWS {
                    let (e, l) = trial(sx, sy, still, added, &mut rng);
                    // What the noise moved the match by, from where the bias put it.
                    noise2 += (e.0 - e0.0).powi(2) + (e.1 - e0.1).powi(2);
                    loss_noisy += l;
                    nn += 1;
                }
                if (ix + iy) % MODEL_EVERY == 0 {
                    for lin in MODEL_TRIALS {
                        let (e, l) = trial(sx, sy, lin, 0.0, &mut rng);
                        model.push(((e.0 - e0.0).powi(2) + (e.1 - e0.1).powi(2), l - l0));
                    }
                }
            }
        }
        let loss_clean = loss_clean / nb.max(1) as f64;
        let loss_noisy = loss_noisy / nn.max(1) as f64;
        let loss_noise = (loss_noisy - loss_clean).max(MIN_NOISE_LOSS);
        let noise_px = (noise2 / nn.max(1) as f64).sqrt();
        // Error per square root of lost correlation: noise's, and the model trials' (the
        // larger is what an unexplained loss is taken to cost).
        let (e2, l) = model
            .iter()
            .fold((0.0, 0.0), |(e, l), &(de, dl)| (e + de, l + dl.max(0.0)));
        let per_loss = if l > 0.0 && e2.is_finite() {
            (e2 / l).sqrt()
        } else {
            0.0
        };
        Self {
            bias_px: (bias2 / nb.max(1) as f64).sqrt(),
            noise_px,
            loss_noise,
            model_per_loss: per_loss.max(noise_px / loss_noise.sqrt()),
            setup_nsr,
            coded: CodedMotion::default(),
            clean: CleanTrial {
                coeffs,
                tmpl: tmpl.clone(),
                smooth_sigma_px,
                margin: m,
                pad,
                size: (sw, sh),
                shifted,
                tmp,
                img,
                map,
                buf: Vec::new(),
            },
            raw: ImageF32::default(),
            buf,
        }
    }

    /// The radial standard error (px) of the match `d` (displacement since frame 0) of the
    /// region `roi` in `frame`: the bias, the noise part scaled by this frame's
    /// noise-to-contrast at the match against frame 0's, and with `inter_coded` the motion
    /// vectors' rounding of `d`.
    pub(super) fn sigma(
        &mut self,
        frame: &Frame,
        roi: Roi,
        d: (f64, f64),
        zncc: f32,
        inter_coded: bool,
    ) -> f64 {
        if !(d.0.is_finite() && d.1.is_finite()) {
            return f64::INFINITY;
        }
        let (x, y) = (roi.x as f64 + d.0, roi.y as f64 + d.1);
        frame.read_region(
            x.round() as i64,
            y.round() as i64,
            roi.w as usize,
            roi.h as usize,
            &mut self.raw,
        );
        let nsr = noise_to_contrast(&self.raw, &mut self.buf);
        let by_noise = if self.setup_nsr > 0.0 && self.setup_nsr.is_finite() {
            nsr / self.setup_nsr
        } else {
            1.0
        };
        // A region that no longer looks like its template (a turn, blur, a partial
        // occlusion, light across it) loses more correlation than its noise explains: that
        // loss costs what the model trials' did, per square root of loss.
        // The interpolation's own loss is that of frame 0's region moved by this match's
        // sub-pixel fraction (near zero at whole pixels, largest at half ones). Taken as the
        // mean over the setup's fractions it hid a turn near whole pixels and charged
        // half-pixel matches for interpolation: `rotate-photo` had 37.8 % of ok samples more
        // than 0.1 px off (now 8 %: at a half-pixel fraction a small turn's loss does not add
        // to the interpolation's), `photo-sine` claimed 1.7x its error (now 1.4x).
        let f = (d.0 - d.0.round(), d.1 - d.1.round());
        let Some(clean) = self.clean.loss(f) else {
            return f64::INFINITY;
        };
        let loss = (1.0 - zncc as f64).max(0.0);
        let unexplained = (loss - clean - self.loss_noise * by_noise * by_noise).max(0.0);
        let own = self
            .bias_px
            .hypot(self.noise_px * by_noise)
            .hypot(self.model_per_loss * unexplained.sqrt());
        if !own.is_finite() {
            return f64::INFINITY;
        }
        if inter_coded {
            own.hypot(self.coded.sigma(d, own))
        } else {
            own
        }
    }

    /// Heap bytes held.
    pub(super) fn heap_bytes(&self) -> usize {
        self.raw.heap_bytes() + 4 * self.buf.capacity() + self.clean.heap_bytes()
    }

    /// The setup's figures: (bias, noise at frame 0's level), px.
    #[cfg(test)]
    pub(super) fn parts(&self) -> (f64, f64) {
        (self.bias_px, self.noise_px)
    }
}
