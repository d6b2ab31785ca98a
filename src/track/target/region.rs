//! A region of a frame prepared for tracking: read, smoothed, its pyramid, channels and
//! interpolation coefficients, in buffers that are reused from frame to frame.

use crate::track::filter::{
    correlate_cols, correlate_rows, gaussian_blur, gaussian_derivative_kernel, gaussian_kernel,
};
use crate::track::image::ImageF32;
use crate::track::interp::bspline_coefficients;
use crate::track::noise::noise_sigma_in;
use crate::track::pyramid::Pyramid;
use crate::track::{Frame, Gradient, Interp, TrackParams};
use std::cell::RefCell;
thread_local! {
    /// The raw region as read from the frame and the filters' scratch image: needed only
    /// while a region is prepared, so one pair per thread serves every target of a tracker
    /// (as fields they were two full-size images per target and region: 16 targets at 4K
    /// held 25 MiB of them).
    static SCRATCH: RefCell<(ImageF32, ImageF32)> = RefCell::new(Default::default());
}

/// Scratch images larger than this (a 1024x1024 region) are freed after use.
const MAX_KEPT_SCRATCH_BYTES: usize = 4 << 20;

/// A region of a frame prepared for tracking: smoothed pyramid, channels, coefficients.
#[derive(Clone, Debug, Default)]
pub(super) struct Region {
    /// Frame coordinates of level-0 pixel (0, 0).
    pub(super) ox: i64,
    pub(super) oy: i64,
    pub(super) pyr: Pyramid,
    /// `[level][channel]` derivative channel images of `sobel2`; empty for the intensity
    /// methods, whose one channel is the pyramid level itself (see [`Region::channels`]).
    channels: Vec<Vec<ImageF32>>,
    /// `[level][channel]` interpolation sources (spline coefficients for the B-spline).
    pub(super) coeffs: Vec<Vec<ImageF32>>,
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
        SCRATCH.with_borrow_mut(|(raw, tmp)| {
            self.prepare_with(frame, raw, tmp, (w, h, top), p, with_coeffs);
            // A reacquisition search reads a region up to 4x its radius on every side: such
            // a one-off is not kept for the rest of the thread's life.
            if raw.heap_bytes() > MAX_KEPT_SCRATCH_BYTES {
                *raw = ImageF32::default();
                *tmp = ImageF32::default();
            }
        });
    }

    fn prepare_with(
        &mut self,
        frame: &Frame,
        raw: &mut ImageF32,
        tmp: &mut ImageF32,
        (w, h, top): (usize, usize, usize),
        p: &TrackParams,
        with_coeffs: bool,
    ) {
        let (ox, oy) = (self.ox, self.oy);
        frame.read_region(ox, oy, w, h, raw);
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
            self.noise_px = noise_sigma_in(raw, rect, step, &mut self.noise_buf);
        }
        gaussian_blur(raw, p.smooth_sigma_px, tmp, self.pyr.base_mut());
        self.pyr.build_from_base(top);
        let nch = channel_count(p);
        if nch == 1 {
            // The pyramid level is the channel: no copy (a copy per level was a quarter of
            // a target's memory).
            self.channels.clear();
        } else {
            self.channels.resize_with(top + 1, Vec::new);
            self.channels.truncate(top + 1);
        }
        self.coeffs.resize_with(top + 1, Vec::new);
        for l in 0..=top {
            if nch > 1 {
                let chans = &mut self.channels[l];
                chans.resize_with(nch, ImageF32::default);
                let level = self.pyr.level(l);
                let d = gaussian_derivative_kernel(SOBEL2_SIGMA);
                let g = gaussian_kernel(SOBEL2_SIGMA);
                correlate_rows(level, &d, tmp);
                correlate_cols(tmp, &g, &mut chans[0]);
                correlate_rows(level, &g, tmp);
                correlate_cols(tmp, &d, &mut chans[1]);
            }
            if with_coeffs {
                let co = &mut self.coeffs[l];
                co.resize_with(nch, ImageF32::default);
                let chans = if nch == 1 {
                    std::slice::from_ref(self.pyr.level(l))
                } else {
                    &self.channels[l][..]
                };
                for (c, src) in co.iter_mut().zip(chans.iter()) {
                    if p.interp == Interp::BSpline {
                        // The same bits as a copy prefiltered in place, without the copy.
                        bspline_coefficients(src, c, &mut self.line);
                    } else {
                        c.clone_from(src);
                    }
                }
            }
        }
    }

    /// The channel images of level `l` (one for the intensity methods, the pyramid level
    /// itself; two derivative images for `sobel2`).
    ///
    /// # Panics
    /// When level `l` was not prepared.
    pub(super) fn channels(&self, l: usize) -> &[ImageF32] {
        if self.channels.is_empty() {
            std::slice::from_ref(self.pyr.level(l))
        } else {
            &self.channels[l]
        }
    }

    /// Frees everything but the level-0 interpolation coefficients, the origin and the noise
    /// figure: all a reference region is used for once its windows are built (the
    /// forward-backward check tracks back into level 0; the noise enters every sample's
    /// sigma). About 80 % of a reference region's memory.
    pub(super) fn keep_level0_coeffs_only(&mut self) {
        self.pyr = Pyramid::default();
        self.channels = Vec::new();
        self.coeffs.truncate(1);
        self.coeffs.shrink_to_fit();
        self.line = Vec::new();
        self.noise_buf = Vec::new();
    }

    /// Bytes this region holds on the heap (allocated capacity of every buffer).
    pub(super) fn heap_bytes(&self) -> usize {
        let imgs = |v: &Vec<Vec<ImageF32>>| -> usize {
            v.iter()
                .map(|l| l.iter().map(ImageF32::heap_bytes).sum::<usize>())
                .sum()
        };
        self.pyr.heap_bytes()
            + imgs(&self.channels)
            + imgs(&self.coeffs)
            + 4 * (self.line.capacity() + self.noise_buf.capacity())
    }
}

/// Sigma of the Gaussian derivative that makes the `sobel2` channels: variance 0.5, as the
/// paper states.
pub(super) const SOBEL2_SIGMA: f32 = std::f32::consts::FRAC_1_SQRT_2;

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
