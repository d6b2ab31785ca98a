//! A synthetic image sequence: its scene, its targets and the exact truth of their motion.

use super::rng::SplitMix64;
use super::scene::Layer;
use crate::track::{Frame, ImageF32, Roi};

/// Sample depth of the generated frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BitDepth {
    /// 8-bit frames (`Frame::from_f32_u8`: round, clamp to 0..255).
    U8,
    /// 16-bit frames: the 8-bit-scale value times 257, rounded, clamped to 0..65535.
    U16,
}

/// A deterministic synthetic sequence with exactly known target motion.
///
/// Frames are generated on demand by [`Sequence::frame`]; the same index always gives the same
/// frame (noise is seeded by the frame index). Coordinates: `+x` right, `+y` down, px.
#[derive(Clone, Debug)]
pub struct Sequence {
    pub(super) name: &'static str,
    pub(super) description: String,
    pub(super) width: usize,
    pub(super) height: usize,
    pub(super) fps: f64,
    pub(super) len: usize,
    pub(super) rois: Vec<Roi>,
    pub(super) reference_roi: Option<Roi>,
    /// `[target][frame]`: displacement relative to the static scene, px.
    pub(super) truth_px: Vec<Vec<(f64, f64)>>,
    /// `[frame]`: whole-image (camera) displacement, px.
    pub(super) camera_px: Vec<(f64, f64)>,
    /// Index into `layers` of a layer that occludes the targets.
    pub(super) occluder: Option<usize>,
    /// `[frame]`: brightness gain applied to the whole image.
    pub(super) gains: Vec<f64>,
    pub(super) noise_sigma: f32,
    pub(super) bit_depth: BitDepth,
    pub(super) seed: u64,
    /// Back to front.
    pub(super) layers: Vec<Layer>,
}

impl Sequence {
    /// The catalogue name (see [`super::names`]).
    pub fn name(&self) -> &str {
        self.name
    }

    /// One paragraph on what the sequence shows and tests.
    pub fn description(&self) -> &str {
        &self.description
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when there are no frames (never for catalogue sequences).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Frame width, px.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Frame height, px.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Frame rate, frames per second.
    pub fn fps(&self) -> f64 {
        self.fps
    }

    /// Time of frame `k`, s (frame 0 at 0 s).
    pub fn time_s(&self, k: usize) -> f64 {
        k as f64 / self.fps
    }

    /// Target regions: where each target is in frame 0.
    pub fn rois(&self) -> &[Roi] {
        &self.rois
    }

    /// A region on the static background, for camera-shake removal, when the sequence has one.
    pub fn reference_roi(&self) -> Option<Roi> {
        self.reference_roi
    }

    /// Standard deviation of the added Gaussian noise, grey levels (8-bit scale); 0 = none.
    pub fn noise_sigma(&self) -> f32 {
        self.noise_sigma
    }

    /// Sample depth of [`Sequence::frame`].
    pub fn bit_depth(&self) -> BitDepth {
        self.bit_depth
    }

    /// Exact displacement of `target` at frame `k` relative to frame 0 and to the static scene
    /// (camera shake removed), px, `(dx, dy)`.
    ///
    /// # Panics
    /// When `target >= rois().len()` or `k >= len()`.
    pub fn truth(&self, k: usize, target: usize) -> (f64, f64) {
        self.truth_px[target][k]
    }

    /// The whole truth path of `target`, one `(dx, dy)` per frame, px.
    ///
    /// # Panics
    /// When `target >= rois().len()`.
    pub fn truth_path(&self, target: usize) -> &[(f64, f64)] {
        &self.truth_px[target]
    }

    /// Whole-image (camera) displacement at frame `k`, px; `(0, 0)` without camera shake. What
    /// a tracker sees at a target is `truth + camera`.
    ///
    /// # Panics
    /// When `k >= len()`.
    pub fn camera_px(&self, k: usize) -> (f64, f64) {
        self.camera_px[k]
    }

    /// Brightness gain of frame `k` (1.0 = unchanged; the image is multiplied by it).
    ///
    /// # Panics
    /// When `k >= len()`.
    pub fn gain(&self, k: usize) -> f64 {
        self.gains[k]
    }

    /// The region of `target` at frame `k` in frame pixels, as continuous edges
    /// `(x0, y0, x1, y1)`.
    fn target_edges(&self, k: usize, target: usize) -> (f64, f64, f64, f64) {
        let roi = self.rois[target];
        let (tx, ty) = self.truth_px[target][k];
        let (cx, cy) = self.camera_px[k];
        let x0 = roi.x as f64 + tx + cx;
        let y0 = roi.y as f64 + ty + cy;
        (x0, y0, x0 + roi.w as f64 - 1.0, y0 + roi.h as f64 - 1.0)
    }

    /// Alpha of the occluder over the target's region at frame `k`, separated into its x and
    /// y factors at the region's pixel centres; `None` without an occluder.
    fn occluder_alpha(&self, k: usize, target: usize) -> Option<(Vec<f64>, Vec<f64>)> {
        let layer = self.layers.get(self.occluder?)?;
        let mask = layer.mask?;
        let (dx, dy) = layer.path_px[k];
        let roi = self.rois[target];
        let (x0, y0, _, _) = self.target_edges(k, target);
        let ax = (0..roi.w)
            .map(|i| mask.alpha_x(x0 + i as f64, dx))
            .collect();
        let ay = (0..roi.h)
            .map(|j| mask.alpha_y(y0 + j as f64, dy))
            .collect();
        Some((ax, ay))
    }

    /// True when an occluder covers the whole region of `target` at frame `k` (alpha at least
    /// 0.9 at every pixel): a tracker should report the target lost or suspect. Always false
    /// for sequences without an occluder.
    ///
    /// # Panics
    /// When `target >= rois().len()` or `k >= len()`.
    pub fn occluded(&self, k: usize, target: usize) -> bool {
        match self.occluder_alpha(k, target) {
            Some((ax, ay)) => {
                let min_x = ax.iter().copied().fold(1.0, f64::min);
                let min_y = ay.iter().copied().fold(1.0, f64::min);
                min_x * min_y >= 0.9
            }
            None => false,
        }
    }

    /// Fraction (0..=1) of the region of `target` at frame `k` hidden by an occluder (pixels
    /// with occluder alpha at least 0.5); 0 for sequences without an occluder.
    ///
    /// # Panics
    /// When `target >= rois().len()` or `k >= len()`.
    pub fn covered_fraction(&self, k: usize, target: usize) -> f64 {
        match self.occluder_alpha(k, target) {
            Some((ax, ay)) => {
                let covered = ay
                    .iter()
                    .map(|a| ax.iter().filter(|b| a * *b >= 0.5).count())
                    .sum::<usize>();
                covered as f64 / (ax.len() * ay.len()).max(1) as f64
            }
            None => 0.0,
        }
    }

    /// Frame `k` before quantisation: composited layers times the gain plus noise, 8-bit grey
    /// scale (may leave 0..255 before clamping).
    ///
    /// # Panics
    /// When `k >= len()`.
    pub fn frame_f32(&self, k: usize) -> ImageF32 {
        assert!(k < self.len, "frame {k} of a {}-frame sequence", self.len);
        let mut img = ImageF32::new(self.width, self.height);
        for layer in &self.layers {
            layer.draw(k, &mut img);
        }
        let gain = self.gains[k] as f32;
        if gain != 1.0 {
            img.data_mut().iter_mut().for_each(|v| *v *= gain);
        }
        if self.noise_sigma > 0.0 {
            let mut g = SplitMix64::for_item(self.seed, k as u64);
            let sigma = self.noise_sigma as f64;
            for pair in img.data_mut().chunks_mut(2) {
                let (z1, z2) = g.normal_pair();
                pair[0] += (sigma * z1) as f32;
                if let Some(v) = pair.get_mut(1) {
                    *v += (sigma * z2) as f32;
                }
            }
        }
        img
    }

    /// All frames in order, generated one at a time.
    pub fn frames(&self) -> impl Iterator<Item = Frame> + '_ {
        (0..self.len).map(|k| self.frame(k))
    }

    /// Frame `k`, quantised to [`Sequence::bit_depth`].
    ///
    /// # Panics
    /// When `k >= len()`.
    pub fn frame(&self, k: usize) -> Frame {
        let img = self.frame_f32(k);
        match self.bit_depth {
            BitDepth::U8 => Frame::from_f32_u8(&img),
            BitDepth::U16 => {
                let data = img
                    .data()
                    .iter()
                    .map(|&v| (v * 257.0).round().clamp(0.0, 65535.0) as u16)
                    .collect();
                // The size is non-zero and matches by construction, so this cannot fail; the
                // 8-bit fallback only keeps the function total.
                Frame::from_u16(self.width, self.height, data)
                    .unwrap_or_else(|_| Frame::from_f32_u8(&img))
            }
        }
    }
}
