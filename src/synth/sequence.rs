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

/// A soft shadow edge (a girder's or a cable's shadow, the edge of a cloud's) crossing the
/// frame: the image is multiplied by `1 - depth * Phi((n . (x, y) - pos) / soft)`, so pixels on
/// the `+normal` side of the edge are darkened by `depth` and the edge is a Gaussian ramp of
/// standard deviation `soft_px`.
#[derive(Clone, Debug, PartialEq)]
pub struct ShadowEdge {
    /// Unit normal of the edge, pointing into the shadow.
    pub normal: (f64, f64),
    /// `[frame]`: position of the edge along the normal (`n . (x, y)` of its middle), px.
    pub pos_px: Vec<f64>,
    /// Softness (Gaussian standard deviation of the penumbra), px.
    pub soft_px: f64,
    /// Darkening in the full shadow (0 = none, 1 = black).
    pub depth: f64,
}

impl ShadowEdge {
    /// The brightness factor at frame pixel `(x, y)` of frame `k`.
    pub fn factor(&self, k: usize, x: f64, y: f64) -> f64 {
        let pos = self.pos_px.get(k).copied().unwrap_or(f64::NEG_INFINITY);
        let t = (self.normal.0 * x + self.normal.1 * y - pos) / (self.soft_px.max(1e-6));
        let phi = 0.5 * (1.0 + super::scene::erf(t / std::f64::consts::SQRT_2));
        1.0 - self.depth * phi
    }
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
    /// Indices into `layers` of the layers that occlude the targets.
    pub(super) occluders: Vec<usize>,
    /// `[frame]`: brightness gain applied to the whole image.
    pub(super) gains: Vec<f64>,
    /// `[frame]`: tone curve after the gain, `255 (v / 255)^gamma` (1 = linear).
    pub(super) gammas: Vec<f64>,
    /// A shadow edge moving across the frame (applied before the gain).
    pub(super) shadow: Option<ShadowEdge>,
    /// `[frame]`: camera roll about the frame centre, radians (+ turns +x towards +y).
    pub(super) rotation_rad: Vec<f64>,
    /// `[frame]`: camera zoom about the frame centre (1 = none).
    pub(super) zoom: Vec<f64>,
    /// `[frame]`: JPEG quality the 8-bit frame is compressed with and decoded from (0 = none).
    pub(super) jpeg_quality: Vec<u8>,
    pub(super) noise_sigma: f32,
    pub(super) bit_depth: BitDepth,
    pub(super) seed: u64,
    /// Back to front.
    pub(super) layers: Vec<Layer>,
    /// Layers that also turn about a point of their own (a target rotating about its centre).
    pub(super) spins: Vec<Spin>,
    /// The H.264 encoding the frames are meant to go through (done by the bench, which can
    /// run ffmpeg; the generator itself stays pure). `None` = delivered as rendered.
    pub(super) h264: Option<H264>,
}

/// A layer that turns about a point besides moving along its path: a target rotating about
/// its own centre (a solar tracker's torsion, a rotating sign).
#[derive(Clone, Debug)]
pub(super) struct Spin {
    /// Index into `layers`.
    pub(super) layer: usize,
    /// The target whose region the layer carries.
    pub(super) target: usize,
    /// Centre of rotation at zero displacement, frame px; it moves with the layer's path.
    pub(super) centre_px: (f64, f64),
    /// Angle per frame, rad (+ turns +x towards +y, as the camera roll).
    pub(super) angle_rad: Vec<f64>,
}

/// How a sequence is to be compressed as H.264 (libx264, yuv420p) and decoded again before
/// it is tracked, the way an IP camera delivers video.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct H264 {
    /// Constant rate factor (libx264's default is 23).
    pub crf: u8,
    /// Frames between key frames.
    pub gop: u32,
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

    /// Tone-curve exponent of frame `k` (1.0 = linear).
    ///
    /// # Panics
    /// When `k >= len()`.
    pub fn gamma(&self, k: usize) -> f64 {
        self.gammas[k]
    }

    /// Camera roll (radians) and zoom (1 = none) of frame `k` about the frame centre. With a
    /// roll or zoom, what a tracker sees at a target is no longer a pure translation: the
    /// truth stays the target's own translation in the scene.
    ///
    /// # Panics
    /// When `k >= len()`.
    pub fn roll_zoom(&self, k: usize) -> (f64, f64) {
        (self.rotation_rad[k], self.zoom[k])
    }

    /// Rotation of `target` about its region's centre at frame `k`, rad (0 for a target that
    /// only translates). Its truth displacement is that of the centre.
    ///
    /// # Panics
    /// When `k >= len()`.
    pub fn target_rotation_rad(&self, k: usize, target: usize) -> f64 {
        self.spins
            .iter()
            .find(|s| s.target == target)
            .map_or(0.0, |s| s.angle_rad[k])
    }

    /// The H.264 encoding the frames are meant to go through before tracking, if any (the
    /// accuracy bench runs it through ffmpeg; [`Sequence::frame`] returns the frames as
    /// rendered).
    pub fn h264(&self) -> Option<H264> {
        self.h264
    }

    /// JPEG quality frame `k` is stored with (0 = not compressed).
    ///
    /// # Panics
    /// When `k >= len()`.
    pub fn jpeg_quality(&self, k: usize) -> u8 {
        self.jpeg_quality[k]
    }

    /// The shadow edge crossing the frame, when the sequence has one.
    pub fn shadow(&self) -> Option<&ShadowEdge> {
        self.shadow.as_ref()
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

    /// Alpha of the occluders (combined: `1 - prod(1 - a_i)`) at every pixel of the target's
    /// region at frame `k`, row-major; `None` without occluders.
    fn occluder_alpha(&self, k: usize, target: usize) -> Option<Vec<f64>> {
        if self.occluders.is_empty() {
            return None;
        }
        let roi = self.rois[target];
        let (x0, y0, _, _) = self.target_edges(k, target);
        let (w, h) = (roi.w as usize, roi.h as usize);
        let mut clear = vec![1.0f64; w * h];
        for &i in &self.occluders {
            let Some(layer) = self.layers.get(i) else {
                continue;
            };
            let Some(mask) = layer.mask else {
                continue;
            };
            let (dx, dy) = layer.path_px[k];
            let ax: Vec<f64> = (0..w).map(|i| mask.alpha_x(x0 + i as f64, dx)).collect();
            for j in 0..h {
                let ay = mask.alpha_y(y0 + j as f64, dy);
                for (c, a) in clear[j * w..(j + 1) * w].iter_mut().zip(&ax) {
                    *c *= 1.0 - a * ay;
                }
            }
        }
        Some(clear.into_iter().map(|c| 1.0 - c).collect())
    }

    /// True when the occluders cover the whole region of `target` at frame `k` (alpha at least
    /// 0.9 at every pixel): a tracker should report the target lost or suspect. Always false
    /// for sequences without an occluder.
    ///
    /// # Panics
    /// When `target >= rois().len()` or `k >= len()`.
    pub fn occluded(&self, k: usize, target: usize) -> bool {
        self.occluder_alpha(k, target)
            .is_some_and(|a| a.iter().all(|&v| v >= 0.9))
    }

    /// Fraction (0..=1) of the region of `target` at frame `k` hidden by occluders (pixels
    /// with occluder alpha at least 0.5); 0 for sequences without an occluder.
    ///
    /// # Panics
    /// When `target >= rois().len()` or `k >= len()`.
    pub fn covered_fraction(&self, k: usize, target: usize) -> f64 {
        match self.occluder_alpha(k, target) {
            Some(a) => a.iter().filter(|&&v| v >= 0.5).count() as f64 / a.len().max(1) as f64,
            None => 0.0,
        }
    }

    /// Frame `k` before quantisation: composited layers (motion-blurred where a layer says
    /// so), rolled and zoomed by the camera, shadowed, times the gain, through the tone curve,
    /// plus noise; 8-bit grey scale (may leave 0..255 before clamping). JPEG compression, when
    /// the sequence has it, is applied by [`Sequence::frame`].
    ///
    /// # Panics
    /// When `k >= len()`.
    pub fn frame_f32(&self, k: usize) -> ImageF32 {
        assert!(k < self.len, "frame {k} of a {}-frame sequence", self.len);
        let (rot, zoom) = (self.rotation_rad[k], self.zoom[k]);
        let warped = rot != 0.0 || zoom != 1.0;
        // A roll or zoom needs the scene beyond the frame, as far as it reads.
        let m = if warped {
            warp_margin(self.width, self.height, rot, zoom)
        } else {
            0
        };
        let origin = (-m, -m);
        let mut img = ImageF32::new(self.width + 2 * m as usize, self.height + 2 * m as usize);
        for (i, layer) in self.layers.iter().enumerate() {
            let d = layer.path_px[k];
            if let Some(sp) = self.spins.iter().find(|s| s.layer == i) {
                let centre = (sp.centre_px.0 + d.0, sp.centre_px.1 + d.1);
                draw_spun(layer, d, origin, centre, sp.angle_rad[k], &mut img);
                continue;
            }
            let (bx, by) = layer.blur_at(k);
            let len = bx.hypot(by);
            if len < 1e-9 {
                layer.draw_at(d, origin, &mut img);
                continue;
            }
            // The exposure integral, sampled at most half a pixel apart.
            let n = ((2.0 * len).ceil() as usize + 1).clamp(2, 401);
            let mut acc = vec![0.0f32; img.data().len()];
            let mut tmp = ImageF32::default();
            for i in 0..n {
                let s = i as f64 / (n - 1) as f64 - 0.5;
                tmp.clone_from(&img);
                layer.draw_at((d.0 + s * bx, d.1 + s * by), origin, &mut tmp);
                acc.iter_mut().zip(tmp.data()).for_each(|(a, v)| *a += v);
            }
            let inv = 1.0 / n as f32;
            img.data_mut()
                .iter_mut()
                .zip(&acc)
                .for_each(|(v, a)| *v = a * inv);
        }
        if warped {
            img = warp_similarity(&img, m, self.width, self.height, rot, zoom);
        }
        if let Some(sh) = &self.shadow {
            for y in 0..self.height {
                let row = img.row_mut(y);
                for (x, v) in row.iter_mut().enumerate() {
                    *v *= sh.factor(k, x as f64, y as f64) as f32;
                }
            }
        }
        let gain = self.gains[k] as f32;
        if gain != 1.0 {
            img.data_mut().iter_mut().for_each(|v| *v *= gain);
        }
        let gamma = self.gammas[k];
        if gamma != 1.0 {
            img.data_mut().iter_mut().for_each(|v| {
                *v = (255.0 * (v.max(0.0) as f64 / 255.0).powf(gamma)) as f32;
            });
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
            BitDepth::U8 => {
                let f = Frame::from_f32_u8(&img);
                match self.jpeg_quality[k] {
                    0 => f,
                    q => jpeg_round_trip(&f, q).unwrap_or(f),
                }
            }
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

/// `src` (frame pixel `(0, 0)` at `src` pixel `(m, m)`) seen by a camera rolled by `rot` and
/// zoomed by `zoom` about the frame centre: output pixel `x` shows the scene at
/// `c + R(-rot) (x - c) / zoom`, resampled band-limited ([`resample_affine`]).
fn warp_similarity(
    src: &ImageF32,
    m: i64,
    width: usize,
    height: usize,
    rot: f64,
    zoom: f64,
) -> ImageF32 {
    let (cx, cy) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
    let (c, s) = (rot.cos() / zoom, rot.sin() / zoom);
    let m = m as f64;
    // sx = cx + c (x - cx) + s (y - cy) + m, sy = cy - s (x - cx) + c (y - cy) + m.
    let map = [
        [c, s, cx - c * cx - s * cy + m],
        [-s, c, cy + s * cx - c * cy + m],
    ];
    resample_affine(src, width, height, map)
}

/// The margin, px, a frame of `width` x `height` needs around it for a roll by `rot` and a
/// zoom by `zoom` about its centre to read only drawn pixels with the whole resampling
/// kernel: the largest displacement of a corner, plus the kernel's reach.
fn warp_margin(width: usize, height: usize, rot: f64, zoom: f64) -> i64 {
    let (cx, cy) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
    let (c, s) = (rot.cos() / zoom, rot.sin() / zoom);
    let mut reach = 0.0f64;
    for (u, v) in [(-cx, -cy), (cx, -cy), (-cx, cy), (cx, cy)] {
        let (du, dv) = (c * u + s * v - u, -s * u + c * v - v);
        reach = reach.max(du.abs()).max(dv.abs());
    }
    if !reach.is_finite() {
        return WARP_HALF + 2;
    }
    reach.ceil().min(4096.0) as i64 + WARP_HALF + 2
}

/// Half-width of the resampling kernel of a roll, zoom or spin, px: a Kaiser-windowed sinc
/// (beta [`WARP_BETA`]) of `2 * WARP_HALF` taps. Its displacement error is below 1e-4 of
/// the sub-pixel offset up to 2 rad/px and 1e-3 at 2.5 rad/px (the Lanczos-3 kernel used
/// before read small offsets of slowly varying detail 17 % short, 0.83 of the offset at
/// 0.05 rad/px and 0.89 at 0.5 rad/px, which made the tracker's fitted roll of the brick
/// photograph about 4 % low: docs/camera-motion.md).
const WARP_HALF: i64 = 12;
/// Kaiser window's shape parameter.
const WARP_BETA: f64 = 8.0;
/// Steps of the tabulated window over `0..=WARP_HALF`.
const WARP_TABLE: usize = 4096;

/// The Kaiser-windowed sinc kernel: the sinc exactly (one sine per sample), the window from
/// a table with linear interpolation (error below 1e-6).
struct Kernel {
    window: Vec<f64>,
}

impl Kernel {
    fn new() -> Self {
        // Modified Bessel function of the first kind, order 0, by its series.
        let i0 = |x: f64| {
            let (mut sum, mut term) = (1.0f64, 1.0f64);
            for k in 1..60 {
                term *= (x / (2.0 * k as f64)).powi(2);
                sum += term;
                if term < 1e-17 * sum {
                    break;
                }
            }
            sum
        };
        let norm = i0(WARP_BETA);
        let window = (0..=WARP_TABLE + 1)
            .map(|i| {
                let t = (i as f64 / WARP_TABLE as f64).min(1.0);
                i0(WARP_BETA * (1.0 - t * t).max(0.0).sqrt()) / norm
            })
            .collect();
        Kernel { window }
    }

    /// The normalised weights of the taps `first..first + 2 * WARP_HALF` for a sample at
    /// `s`; returns `first`.
    fn weights(&self, s: f64, w: &mut [f64; 2 * WARP_HALF as usize]) -> i64 {
        let i0 = s.floor();
        let f = s - i0;
        let first = i0 as i64 - WARP_HALF + 1;
        if f == 0.0 {
            w.iter_mut().for_each(|v| *v = 0.0);
            w[(WARP_HALF - 1) as usize] = 1.0;
            return first;
        }
        // sin(pi (f - j)) = (-1)^j sin(pi f) for the tap j whole pixels from floor(s).
        let sf = (std::f64::consts::PI * f).sin() / std::f64::consts::PI;
        let scale = WARP_TABLE as f64 / WARP_HALF as f64;
        let mut sum = 0.0;
        for (t, wt) in w.iter_mut().enumerate() {
            let j = t as i64 - WARP_HALF + 1;
            let x = f - j as f64;
            let sign = if j % 2 == 0 { 1.0 } else { -1.0 };
            let pos = x.abs() * scale;
            let k = (pos as usize).min(WARP_TABLE);
            let frac = pos - k as f64;
            let win = self.window[k] + frac * (self.window[k + 1] - self.window[k]);
            *wt = sign * sf / x * win;
            sum += *wt;
        }
        let inv = 1.0 / sum;
        w.iter_mut().for_each(|v| *v *= inv);
        first
    }
}

/// `src` resampled at an affine map of the output pixels: output pixel `(x, y)` shows
/// `src` at `(sx, sy) = (map[0][0] x + map[0][1] y + map[0][2], map[1][0] x + map[1][1] y +
/// map[1][2])`, read from the band-limited interpolant of `src` (a Kaiser-windowed sinc,
/// [`WARP_HALF`]; edge pixels repeated beyond `src`). In two one-dimensional passes (Catmull
/// and Smith): along the rows of `src` to the output's columns, then along the columns to
/// the output's rows; both passes interpolate along a line of a band-limited image, so the
/// result is that of the two-dimensional interpolant. Maps that turn by more than 60
/// degrees (not a camera's roll) are read tap by tap in two dimensions instead.
fn resample_affine(src: &ImageF32, width: usize, height: usize, map: [[f64; 3]; 2]) -> ImageF32 {
    let kernel = Kernel::new();
    let mut out = ImageF32::new(width, height);
    let (sw, sh) = (src.width() as i64, src.height() as i64);
    if width == 0 || height == 0 || sw == 0 || sh == 0 {
        return out;
    }
    let [[ax, bx, cx], [ay, by, cy]] = map;
    let taps = 2 * WARP_HALF as usize;
    let (mut wx, mut wy) = (
        [0.0f64; 2 * WARP_HALF as usize],
        [0.0f64; 2 * WARP_HALF as usize],
    );
    if by.abs() < 0.5 || map.iter().flatten().any(|v| !v.is_finite()) {
        if map.iter().flatten().any(|v| !v.is_finite()) {
            return out;
        }
        for y in 0..height {
            for x in 0..width {
                let (xf, yf) = (x as f64, y as f64);
                let fx = kernel.weights(ax * xf + bx * yf + cx, &mut wx);
                let fy = kernel.weights(ay * xf + by * yf + cy, &mut wy);
                let mut acc = 0.0f64;
                for (j, wyj) in wy.iter().enumerate() {
                    let row = src.row((fy + j as i64).clamp(0, sh - 1) as usize);
                    let mut r = 0.0f64;
                    for (i, wxi) in wx.iter().enumerate() {
                        r += wxi * row[(fx + i as i64).clamp(0, sw - 1) as usize] as f64;
                    }
                    acc += wyj * r;
                }
                out.set(x, y, acc as f32);
            }
        }
        return out;
    }
    // The source rows the second pass reads: sy over the output's corners, plus the reach.
    let corners = [
        (0.0, 0.0),
        (width as f64 - 1.0, 0.0),
        (0.0, height as f64 - 1.0),
    ];
    let far = (width as f64 - 1.0, height as f64 - 1.0);
    let (mut lo, mut hi) = (f64::MAX, f64::MIN);
    for (x, y) in corners.into_iter().chain(std::iter::once(far)) {
        let s = ay * x + by * y + cy;
        lo = lo.min(s);
        hi = hi.max(s);
    }
    let (row_lo, row_hi) = (
        lo.floor().max(-(1 << 20) as f64) as i64 - WARP_HALF,
        hi.floor().min((1 << 20) as f64) as i64 + WARP_HALF + 1,
    );
    let rows = (row_hi - row_lo + 1).max(1) as usize;
    // Pass 1: for each source row eta and output column x, the source at the column where
    // the output pixel whose sy is eta reads: y* = (eta - ay x - cy) / by.
    let mut mid = vec![0.0f64; width * rows];
    for r in 0..rows {
        let eta = row_lo + r as i64;
        let row = src.row(eta.clamp(0, sh - 1) as usize);
        for x in 0..width {
            let xf = x as f64;
            let ystar = (eta as f64 - ay * xf - cy) / by;
            let fx = kernel.weights(ax * xf + bx * ystar + cx, &mut wx);
            let mut acc = 0.0f64;
            if fx >= 0 && fx + (taps as i64) <= sw {
                let s = &row[fx as usize..fx as usize + taps];
                for (wxi, v) in wx.iter().zip(s) {
                    acc += wxi * *v as f64;
                }
            } else {
                for (i, wxi) in wx.iter().enumerate() {
                    acc += wxi * row[(fx + i as i64).clamp(0, sw - 1) as usize] as f64;
                }
            }
            mid[x * rows + r] = acc;
        }
    }
    // Pass 2: along each output column, at sy.
    for y in 0..height {
        let dst = out.row_mut(y);
        for (x, d) in dst.iter_mut().enumerate() {
            let sy = ay * x as f64 + by * y as f64 + cy;
            let fy = kernel.weights(sy, &mut wy) - row_lo;
            let col = &mid[x * rows..(x + 1) * rows];
            let mut acc = 0.0f64;
            for (j, wyj) in wy.iter().enumerate() {
                acc += wyj * col[(fy + j as i64).clamp(0, rows as i64 - 1) as usize];
            }
            *d = acc as f32;
        }
    }
    out
}

/// Composites `layer` (displaced by `d`) over `img` (pixel `(0, 0)` at frame pixel
/// `origin`) turned by `angle` about the frame point `centre`: output pixel `x` shows the
/// layer at `centre + R(-angle) (x - centre)`. The layer is drawn over black and over white
/// (with a margin, so that the turn reads drawn pixels with its whole kernel), which gives its
/// premultiplied colour and its alpha; both are resampled band-limited like a camera's roll
/// ([`resample_affine`]: the Lanczos-3 kernel used before moved slowly varying detail by only
/// 0.83-0.89 of a small sub-pixel offset) and composited (compositing is linear in the two,
/// so this is the turned layer composited).
fn draw_spun(
    layer: &Layer,
    d: (f64, f64),
    origin: (i64, i64),
    centre: (f64, f64),
    angle: f64,
    img: &mut ImageF32,
) {
    let (w, h) = (img.width(), img.height());
    if w == 0 || h == 0 {
        return;
    }
    let (cx, cy) = (centre.0 - origin.0 as f64, centre.1 - origin.1 as f64);
    let (c, s) = (angle.cos(), angle.sin());
    // The margin: the largest displacement of a corner of `img` by the turn, plus the
    // kernel's reach.
    let mut reach = 0.0f64;
    for (x, y) in [(0.0, 0.0), (w as f64 - 1.0, 0.0), (0.0, h as f64 - 1.0)]
        .into_iter()
        .chain(std::iter::once((w as f64 - 1.0, h as f64 - 1.0)))
    {
        let (u, v) = (x - cx, y - cy);
        reach = reach
            .max((c * u + s * v - u).abs())
            .max((-s * u + c * v - v).abs());
    }
    let m = if reach.is_finite() {
        reach.ceil().min(4096.0) as i64
    } else {
        0
    } + WARP_HALF
        + 2;
    let (pw, ph) = (w + 2 * m as usize, h + 2 * m as usize);
    let padded = (origin.0 - m, origin.1 - m);
    let mut black = ImageF32::new(pw, ph);
    layer.draw_at(d, padded, &mut black);
    let mut white = ImageF32::new(pw, ph);
    white.data_mut().iter_mut().for_each(|v| *v = 1.0);
    layer.draw_at(d, padded, &mut white);
    // alpha = 1 - (white - black), premultiplied colour = black.
    white
        .data_mut()
        .iter_mut()
        .zip(black.data())
        .for_each(|(wv, b)| *wv = 1.0 - (*wv - b));
    let alpha = white;
    // Output pixel (x, y) reads the padded images at (sx + m, sy + m), with sx = cx + c (x -
    // cx) + s (y - cy) and sy = cy - s (x - cx) + c (y - cy).
    let mf = m as f64;
    let map = [
        [c, s, cx - c * cx - s * cy + mf],
        [-s, c, cy + s * cx - c * cy + mf],
    ];
    let col = resample_affine(&black, w, h, map);
    let a = resample_affine(&alpha, w, h, map);
    for y in 0..h {
        let (cr, ar) = (col.row(y), a.row(y));
        let p = img.row_mut(y);
        for ((v, &cv), &av) in p.iter_mut().zip(cr).zip(ar) {
            let av = av.clamp(0.0, 1.0);
            if av <= 0.0 && cv == 0.0 {
                continue;
            }
            *v = *v * (1.0 - av) + cv;
        }
    }
}

/// `f` (8-bit) compressed as a baseline JPEG of quality `q` and decoded again, the way many
/// cameras deliver frames. `None` when the codec fails (never for valid frames).
fn jpeg_round_trip(f: &Frame, q: u8) -> Option<Frame> {
    let crate::track::FramePixels::U8(data) = f.pixels() else {
        return None;
    };
    let (w, h) = (f.width() as u32, f.height() as u32);
    let mut bytes = Vec::new();
    let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, q.clamp(1, 100));
    enc.encode(data, w, h, image::ExtendedColorType::L8).ok()?;
    let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Jpeg)
        .ok()?
        .into_luma8();
    if (img.width(), img.height()) != (w, h) {
        return None;
    }
    Frame::from_u8(f.width(), f.height(), img.into_raw()).ok()
}

/// The Lanczos-3 kernel (the synthesis tests' resampler of frame 0).
#[cfg(test)]
pub(super) fn lanczos3(x: f64) -> f64 {
    if x.abs() < 1e-12 {
        1.0
    } else if x.abs() >= 3.0 {
        0.0
    } else {
        let p = std::f64::consts::PI * x;
        3.0 * p.sin() * (p / 3.0).sin() / (p * p)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may panic on failure.
mod tests {
    use super::*;
    use crate::synth::scene::Content;
    use crate::synth::spectrum::Spectrum;
    use crate::track::rng::SplitMix64;
    use std::f64::consts::TAU;

    /// A periodic band-limited canvas: plane waves of whole cycles per `n` px, up to
    /// `max_cycles` (40 cycles per 128 px is 1.96 rad/px); `(cycles x, cycles y, amplitude,
    /// phase)`.
    fn waves(seed: u64, max_cycles: i64) -> Vec<(f64, f64, f64, f64)> {
        let mut g = SplitMix64::new(seed);
        (0..30)
            .map(|i| {
                // Most of the energy low, as in a photograph; a few fine waves.
                let top = if i < 20 { max_cycles / 4 } else { max_cycles };
                let pick = |g: &mut SplitMix64| g.uniform(-(top as f64), top as f64).round();
                let (nx, ny) = (pick(&mut g), pick(&mut g));
                (nx, ny, g.uniform(2.0, 8.0), g.uniform(0.0, TAU))
            })
            .collect()
    }

    fn canvas_at(w: &[(f64, f64, f64, f64)], n: f64, x: f64, y: f64) -> f64 {
        100.0
            + w.iter()
                .map(|&(a, b, amp, ph)| amp * (TAU * (a * x + b * y) / n + ph).cos())
                .sum::<f64>()
    }

    /// A 2-frame sequence of one moving textured layer (the canvas `w` of `n` x `n` px),
    /// rolled by `roll` and zoomed by `zoom` in frame 1.
    fn rolled(
        w: &[(f64, f64, f64, f64)],
        n: usize,
        shift: (f64, f64),
        roll: f64,
        zoom: f64,
    ) -> Sequence {
        let canvas: Vec<f32> = (0..n * n)
            .map(|i| canvas_at(w, n as f64, (i % n) as f64, (i / n) as f64) as f32)
            .collect();
        let canvas = ImageF32::from_vec(n, n, canvas).unwrap();
        Sequence {
            name: "rolled",
            description: String::new(),
            width: 96,
            height: 80,
            fps: 1.0,
            len: 2,
            rois: Vec::new(),
            reference_roi: None,
            truth_px: Vec::new(),
            camera_px: vec![(0.0, 0.0); 2],
            occluders: Vec::new(),
            gains: vec![1.0; 2],
            gammas: vec![1.0; 2],
            shadow: None,
            rotation_rad: vec![0.0, roll],
            zoom: vec![1.0, zoom],
            jpeg_quality: vec![0; 2],
            noise_sigma: 0.0,
            bit_depth: BitDepth::U8,
            seed: 1,
            layers: vec![Layer {
                content: Content::Texture {
                    spectrum: Spectrum::new(&canvas, None),
                    origin_px: (-16, -24),
                },
                mask: None,
                path_px: vec![(0.0, 0.0), shift],
                blur_px: Vec::new(),
            }],
            spins: Vec::new(),
            h264: None,
        }
    }

    #[test]
    fn a_rolled_and_zoomed_frame_is_the_band_limited_scene_rolled() {
        // Frame 1 against the scene evaluated exactly where each pixel looks: the frame
        // pixel x shows the scene at c + R(-roll) (x - c) / zoom, the layer's canvas at that
        // point minus its origin and shift. The Lanczos-3 resampling used before was off by
        // up to about 1 grey level here (and read small offsets short, the roll gain error
        // of docs/camera-motion.md).
        let n = 128;
        for (seed, roll_deg, zoom, shift) in [
            (1, 0.6, 1.003, (0.37, -0.21)),
            (2, -1.5, 0.996, (-2.6, 1.45)),
            (3, 0.05, 1.0, (0.0, 0.0)),
        ] {
            let w = waves(seed, 40);
            let s = rolled(&w, n, shift, f64::to_radians(roll_deg), zoom);
            let f = s.frame_f32(1);
            let (cx, cy) = (47.5, 39.5);
            let (c, sn) = (
                f64::to_radians(roll_deg).cos() / zoom,
                f64::to_radians(roll_deg).sin() / zoom,
            );
            let mut worst = 0.0f64;
            for y in 0..80 {
                for x in 0..96 {
                    let (u, v) = (x as f64 - cx, y as f64 - cy);
                    let (qx, qy) = (cx + c * u + sn * v, cy - sn * u + c * v);
                    let want = canvas_at(&w, n as f64, qx + 16.0 - shift.0, qy + 24.0 - shift.1);
                    worst = worst.max((f.get(x, y) as f64 - want).abs());
                }
            }
            eprintln!("roll {roll_deg} deg, zoom {zoom}: off by up to {worst:.5} grey levels");
            assert!(
                worst < 0.01,
                "roll {roll_deg} deg: off by up to {worst:.4} grey levels"
            );
        }
    }

    /// A 2-frame sequence of one textured layer (the canvas `w` of `n` x `n` px) over a flat
    /// grey, its region `mask` (everywhere with `None`), moved by `shift` and turned by
    /// `angle` about `centre` (frame px at zero displacement) in frame 1.
    fn spun(
        w: &[(f64, f64, f64, f64)],
        n: usize,
        shift: (f64, f64),
        angle: f64,
        centre: (f64, f64),
        mask: Option<crate::synth::scene::SoftBox>,
    ) -> Sequence {
        let mut s = rolled(w, n, shift, 0.0, 1.0);
        s.name = "spun";
        s.layers[0].mask = mask;
        s.layers.insert(
            0,
            Layer {
                content: Content::Flat(60.0),
                mask: None,
                path_px: vec![(0.0, 0.0); 2],
                blur_px: Vec::new(),
            },
        );
        s.spins = vec![Spin {
            layer: 1,
            target: 0,
            centre_px: centre,
            angle_rad: vec![0.0, angle],
        }];
        s
    }

    #[test]
    fn a_spun_target_is_the_band_limited_layer_turned() {
        // Frame 1 against the layer evaluated exactly where each pixel looks: pixel x shows
        // the layer at q = c + R(-angle) (x - c), c the centre moved with the layer, its
        // canvas at q minus its origin and shift, composited over the grey by the mask's
        // alpha at q minus the shift. The Lanczos-3 resampling used before read small offsets
        // of slowly varying detail short (0.83-0.89 of them) and was off by 0.09 to 1.2 grey
        // levels here even 16 px inside the frame (0.28 with the mask).
        let n = 128;
        for (seed, angle_deg, centre, shift, masked) in [
            (4, 2.0, (40.3, 37.8), (0.37, -0.21), false),
            (5, -3.5, (60.0, 20.5), (-2.6, 1.45), false),
            (6, 0.05, (47.5, 39.5), (0.0, 0.0), false),
            (7, 1.7, (47.0, 40.0), (0.61, 0.3), true),
        ] {
            // A feathered box is not band-limited with the fine waves inside it: the masked
            // case has coarser detail (10 cycles per 128 px at most, 0.5 rad/px).
            let w = waves(seed, if masked { 10 } else { 40 });
            let mask = masked.then(|| crate::synth::scene::SoftBox::pixels(22, 16, 52, 48, 1.5));
            let s = spun(&w, n, shift, f64::to_radians(angle_deg), centre, mask);
            let f = s.frame_f32(1);
            let (cx, cy) = (centre.0 + shift.0, centre.1 + shift.1);
            let (c, sn) = (
                f64::to_radians(angle_deg).cos(),
                f64::to_radians(angle_deg).sin(),
            );
            let mut worst = 0.0f64;
            for y in 0..80 {
                for x in 0..96 {
                    let (u, v) = (x as f64 - cx, y as f64 - cy);
                    let (qx, qy) = (cx + c * u + sn * v, cy - sn * u + c * v);
                    let tex = canvas_at(&w, n as f64, qx + 16.0 - shift.0, qy + 24.0 - shift.1);
                    let alpha =
                        mask.map_or(1.0, |m| m.alpha_x(qx, shift.0) * m.alpha_y(qy, shift.1));
                    let want = 60.0 * (1.0 - alpha) + alpha * tex;
                    worst = worst.max((f.get(x, y) as f64 - want).abs());
                }
            }
            eprintln!("spin {angle_deg} deg (mask {masked}): off by up to {worst:.5} grey levels");
            assert!(
                worst < 0.01,
                "spin {angle_deg} deg (mask {masked}): off by up to {worst:.4} grey levels"
            );
        }
    }
}
