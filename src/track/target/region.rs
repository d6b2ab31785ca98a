//! A region of a frame prepared for tracking: read, smoothed, its pyramid, channels and
//! interpolation coefficients, in buffers that are reused from frame to frame.

use crate::track::filter::{
    correlate_cols, correlate_rows, gaussian_blur, gaussian_derivative_kernel, gaussian_kernel,
};
use crate::track::image::ImageF32;
use crate::track::interp::bspline_prefilter;
use crate::track::noise::noise_sigma_in;
use crate::track::pyramid::Pyramid;
use crate::track::{Frame, Gradient, Interp, TrackParams};
/// A region of a frame prepared for tracking: smoothed pyramid, channels, coefficients.
#[derive(Clone, Debug, Default)]
pub(super) struct Region {
    /// Frame coordinates of level-0 pixel (0, 0).
    pub(super) ox: i64,
    pub(super) oy: i64,
    pub(super) raw: ImageF32,
    pub(super) pyr: Pyramid,
    /// `[level][channel]` channel images (intensity, or the two derivative images).
    pub(super) channels: Vec<Vec<ImageF32>>,
    /// `[level][channel]` interpolation sources (spline coefficients for the B-spline).
    pub(super) coeffs: Vec<Vec<ImageF32>>,
    pub(super) tmp: ImageF32,
    pub(super) line: Vec<f32>,
    /// Standard deviation of the white noise of `raw` (grey levels; see
    /// [`noise_sigma_in`]), estimated when the region is prepared with coefficients.
    pub(super) noise_px: f64,
    noise_buf: Vec<f32>,
}

impl Region {
    /// Reads and prepares the region with origin `(ox, oy)`, size `w` x `h`, levels `0..=top`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn prepare(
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
        if with_coeffs {
            // About 1000 samples: a noise figure within about 4 % (the median of 1000) for a
            // few microseconds (4000 cost 10 % of the 4-target speed bench).
            let step = ((w * h) as f64 / 1000.0).sqrt().floor().max(1.0) as usize;
            // Over the part inside the frame only: the padding has no noise.
            let (fw, fh) = (frame.width() as i64, frame.height() as i64);
            let rect = (
                (-ox).clamp(0, w as i64) as usize,
                (-oy).clamp(0, h as i64) as usize,
                (fw - ox).clamp(0, w as i64) as usize,
                (fh - oy).clamp(0, h as i64) as usize,
            );
            self.noise_px = noise_sigma_in(&self.raw, rect, step, &mut self.noise_buf);
        }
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

pub(super) fn channel_count(p: &TrackParams) -> usize {
    if p.gradient == Gradient::SobelSecond {
        2
    } else {
        1
    }
}

/// `v` rounded up to a multiple of `m`.
pub(super) fn round_up(v: i64, m: i64) -> i64 {
    (v + m - 1).div_euclid(m) * m
}

/// A `w` x `h` copy of `src` from `(x, y)`, edge pixels repeated past its border.
pub(super) fn crop(src: &ImageF32, x: usize, y: usize, w: usize, h: usize) -> ImageF32 {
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
