//! The vocabulary the catalogue's recipes are written in: a [`Scene`] of a frame size, rate
//! and length, to which layers (a moving or still background, objects, occluders) and
//! conditions (camera shake, roll and zoom, brightness, tone curve, shadow, noise, JPEG) are
//! added, then finished with its description, target regions and truth. Also the paths the
//! recipes move things along, the textures they paint with, and the regions they track.

use std::f64::consts::TAU;

use super::rng::SplitMix64;
use super::scene::{Content, Layer, SoftBox};
use super::sequence::{BitDepth, Sequence, ShadowEdge};
use super::spectrum::Spectrum;
use super::texture::{self, SpeckleStyle};
use super::{Scale, SynthError};
use crate::track::template::fft_len;
use crate::track::{ImageF32, Roi};

/// Extra canvas beyond the largest displacement on every side, px, so that content wrapping
/// around a non-periodic canvas never reaches the frame.
const GUARD_PX: usize = 32;
/// Gaussian low-pass applied to shifted textures (and their Nyquist bins removed), px.
const BAND_SIGMA_PX: f64 = 0.5;
/// Feather of object and occluder masks (Gaussian standard deviation), px.
pub(super) const FEATHER_PX: f64 = 1.5;
/// Inset of a target region inside its object, px: alpha there is above 0.998.
pub(super) const ROI_INSET_PX: u32 = 4;

/// A path: one displacement per frame, px.
pub(super) type Path = Vec<(f64, f64)>;
/// An object's whole-pixel core in frame 0: (x, y, w, h).
pub(super) type Core = (i64, i64, usize, usize);
/// Paints a canvas of the given size.
pub(super) type Paint<'a> = Box<dyn FnOnce(usize, usize) -> Result<ImageF32, SynthError> + 'a>;

/// A sequence being put together. Starts without layers, still camera, gain 1, no noise, 8-bit.
pub(super) struct Scene {
    seq: Sequence,
}

impl Scene {
    /// An empty `width` x `height` scene of `len` frames at `fps`, seeded from `name`.
    pub(super) fn new(
        name: &'static str,
        width: usize,
        height: usize,
        fps: f64,
        len: usize,
    ) -> Self {
        Scene {
            seq: Sequence {
                name,
                description: String::new(),
                width,
                height,
                fps,
                len,
                rois: Vec::new(),
                reference_roi: None,
                truth_px: Vec::new(),
                camera_px: vec![(0.0, 0.0); len],
                occluders: Vec::new(),
                gains: vec![1.0; len],
                gammas: vec![1.0; len],
                shadow: None,
                rotation_rad: vec![0.0; len],
                zoom: vec![1.0; len],
                jpeg_quality: vec![0; len],
                noise_sigma: 0.0,
                bit_depth: BitDepth::U8,
                seed: seed_of(name),
                layers: Vec::new(),
                spins: Vec::new(),
                h264: None,
            },
        }
    }

    /// The scene's own seed (from its name).
    pub(super) fn seed(&self) -> u64 {
        self.seq.seed
    }

    /// Frames.
    pub(super) fn len(&self) -> usize {
        self.seq.len
    }

    /// Frame width, px.
    pub(super) fn width(&self) -> usize {
        self.seq.width
    }

    /// Frame height, px.
    pub(super) fn height(&self) -> usize {
        self.seq.height
    }

    /// Frame rate, Hz.
    pub(super) fn fps(&self) -> f64 {
        self.seq.fps
    }

    /// The path `f(t)` with `t` the time of each frame, s.
    pub(super) fn path(&self, f: impl Fn(f64) -> (f64, f64)) -> Path {
        times(self.seq.len, self.seq.fps).map(f).collect()
    }

    /// A textured layer covering the whole frame, moving along `path_px`. The canvas is the
    /// frame plus the largest displacement plus [`GUARD_PX`] on each side, rounded up to a
    /// fast FFT size that is a multiple of `multiple` (the period of a periodic texture).
    pub(super) fn moving_background(
        &mut self,
        path_px: Path,
        multiple: usize,
        paint: Paint,
    ) -> Result<&mut Self, SynthError> {
        let (width, height) = (self.seq.width, self.seq.height);
        let (mx, my) = max_abs(&path_px);
        let cw = fft_len(width + 2 * (mx.ceil() as usize + GUARD_PX), multiple);
        let ch = fft_len(height + 2 * (my.ceil() as usize + GUARD_PX), multiple);
        let canvas = paint(cw, ch)?;
        self.seq.layers.push(Layer {
            content: Content::Texture {
                spectrum: Spectrum::new(&canvas, Some(BAND_SIGMA_PX)),
                origin_px: (-(((cw - width) / 2) as i64), -(((ch - height) / 2) as i64)),
            },
            mask: None,
            path_px,
            blur_px: Vec::new(),
        });
        Ok(self)
    }

    /// A still background image of the frame's size.
    pub(super) fn still_background(&mut self, image: ImageF32) -> &mut Self {
        let len = self.seq.len;
        self.seq.layers.push(Layer {
            content: Content::Still(image),
            mask: None,
            path_px: vec![(0.0, 0.0); len],
            blur_px: Vec::new(),
        });
        self
    }

    /// The still coarse speckle most object scenes stand on (seeded `seed ^ 1`).
    pub(super) fn still_speckle_background(&mut self) -> &mut Self {
        let (w, h, seed) = (self.seq.width, self.seq.height, self.seq.seed);
        self.still_background(texture::speckle(w, h, seed ^ 1, &SpeckleStyle::COARSE))
    }

    /// The brick photograph's `w` x `h` crop at `(x, y)` as a still background.
    pub(super) fn still_bricks_background(
        &mut self,
        x: usize,
        y: usize,
    ) -> Result<&mut Self, SynthError> {
        let (w, h) = (self.seq.width, self.seq.height);
        let bricks = texture::brick_photo()?;
        Ok(self.still_background(texture::crop_tapered(&bricks, x, y, w, h, 0)?))
    }

    /// A square-cornered object of whole pixels `core` with a feathered edge, moving along
    /// `path_px`; the canvas is the core plus room for the feather, and only the part under the
    /// mask is ever seen.
    pub(super) fn object(
        &mut self,
        core: Core,
        path_px: Path,
        paint: Paint,
    ) -> Result<&mut Self, SynthError> {
        self.blurred_object(core, path_px, Vec::new(), paint)
    }

    /// [`Scene::object`] with motion blur: `blur_px[k]` is the exposure's sweep at frame `k`.
    pub(super) fn blurred_object(
        &mut self,
        core: Core,
        path_px: Path,
        blur_px: Path,
        paint: Paint,
    ) -> Result<&mut Self, SynthError> {
        let (x, y, w, h) = core;
        let pad = (6.5 * FEATHER_PX + 1.0).ceil() as usize + 8;
        let cw = fft_len(w + 2 * pad, 8);
        let ch = fft_len(h + 2 * pad, 8);
        let canvas = paint(cw, ch)?;
        self.seq.layers.push(Layer {
            content: Content::Texture {
                spectrum: Spectrum::new(&canvas, Some(BAND_SIGMA_PX)),
                origin_px: (x - ((cw - w) / 2) as i64, y - ((ch - h) / 2) as i64),
            },
            mask: Some(SoftBox::pixels(x, y, w, h, FEATHER_PX)),
            path_px,
            blur_px,
        });
        Ok(self)
    }

    /// An [`Scene::object`] that occludes the targets (counted by `covered_fraction`).
    pub(super) fn occluding_object(
        &mut self,
        core: Core,
        path_px: Path,
        paint: Paint,
    ) -> Result<&mut Self, SynthError> {
        self.object(core, path_px, paint)?;
        self.seq.occluders.push(self.seq.layers.len() - 1);
        Ok(self)
    }

    /// A flat occluder of grey `level` over whole pixels `core`, moving along `path_px`.
    pub(super) fn flat_occluder(&mut self, level: f32, core: Core, path_px: Path) -> &mut Self {
        let (x, y, w, h) = core;
        self.seq.layers.push(Layer {
            content: Content::Flat(level),
            mask: Some(SoftBox::pixels(x, y, w, h, FEATHER_PX)),
            path_px,
            blur_px: Vec::new(),
        });
        self.seq.occluders.push(self.seq.layers.len() - 1);
        self
    }

    /// The camera shakes along `camera_px`; `reference` lies on the static background.
    pub(super) fn shaken(&mut self, camera_px: Path, reference: Roi) -> &mut Self {
        self.seq.camera_px = camera_px;
        self.seq.reference_roi = Some(reference);
        self
    }

    /// The camera rolls (rad) and zooms (factor) about the frame centre, per frame.
    pub(super) fn roll_zoom(&mut self, rotation_rad: Vec<f64>, zoom: Vec<f64>) -> &mut Self {
        self.seq.rotation_rad = rotation_rad;
        self.seq.zoom = zoom;
        self
    }

    /// Brightness gain per frame.
    pub(super) fn gains(&mut self, gains: Vec<f64>) -> &mut Self {
        self.seq.gains = gains;
        self
    }

    /// Tone-curve gamma per frame.
    pub(super) fn gammas(&mut self, gammas: Vec<f64>) -> &mut Self {
        self.seq.gammas = gammas;
        self
    }

    /// A soft shadow edge sweeping over the frame.
    pub(super) fn shadow(&mut self, shadow: ShadowEdge) -> &mut Self {
        self.seq.shadow = Some(shadow);
        self
    }

    /// Gaussian sensor noise, grey levels.
    pub(super) fn noise(&mut self, sigma: f32) -> &mut Self {
        self.seq.noise_sigma = sigma;
        self
    }

    /// The last layer added (the target `target`'s object) also turns about `centre_px`
    /// (frame px at zero displacement) by `angle_rad` per frame.
    pub(super) fn spin_last(
        &mut self,
        target: usize,
        centre_px: (f64, f64),
        angle_rad: Vec<f64>,
    ) -> &mut Self {
        let layer = self.seq.layers.len().saturating_sub(1);
        self.seq.spins.push(super::sequence::Spin {
            layer,
            target,
            centre_px,
            angle_rad,
        });
        self
    }

    /// The frames are to go through H.264 (libx264, yuv420p) at `crf` with a key frame every
    /// `gop` frames before tracking.
    pub(super) fn h264(&mut self, crf: u8, gop: u32) -> &mut Self {
        self.seq.h264 = Some(super::sequence::H264 { crf, gop });
        self
    }

    /// Every frame stored as a JPEG of this quality and decoded again.
    pub(super) fn jpeg(&mut self, quality: Vec<u8>) -> &mut Self {
        self.seq.jpeg_quality = quality;
        self
    }

    /// The finished sequence: what it shows, its target regions and each one's truth.
    pub(super) fn finish(
        mut self,
        description: String,
        rois: Vec<Roi>,
        truth: Vec<Path>,
    ) -> Sequence {
        self.seq.description = description;
        self.seq.rois = rois;
        self.seq.truth_px = truth;
        self.seq
    }

    /// [`Scene::finish`] with every region sharing one truth.
    pub(super) fn finish_shared(
        self,
        description: String,
        rois: Vec<Roi>,
        truth: Path,
    ) -> Sequence {
        let n = rois.len();
        self.finish(description, rois, vec![truth; n])
    }
}

/// The astronaut photograph filling the frame of [`photo_layout`], moving along `f(t)`: the
/// scene, its regions and the path they share.
pub(super) fn photo_scene(
    name: &'static str,
    scale: Scale,
    len_small: usize,
    len_full: usize,
    f: impl Fn(f64) -> (f64, f64),
) -> Result<(Scene, Vec<Roi>, Path), SynthError> {
    let (w, h, len, centre, rois) = photo_layout(scale, len_small, len_full);
    let mut s = Scene::new(name, w, h, 30.0, len);
    let path = s.path(f);
    let astronaut = texture::astronaut()?;
    s.moving_background(path.clone(), 16, photo(&astronaut, centre))?;
    Ok((s, rois, path))
}

// ---------------------------------------------------------------------------------------------
// Paint

/// A speckle of `style` seeded with `seed`.
pub(super) fn speckle<'a>(seed: u64, style: SpeckleStyle) -> Paint<'a> {
    Box::new(move |w, h| Ok(texture::speckle(w, h, seed, &style)))
}

/// A checkerboard marker of `square_px` squares (grey levels 35 and 215), a corner at the
/// canvas centre.
pub(super) fn checkerboard<'a>(square_px: f64) -> Paint<'a> {
    Box::new(move |w, h| Ok(texture::checkerboard(w, h, square_px, 35.0, 215.0)))
}

/// A crop of `photo` centred on `centre` (clamped into the photo), edge-tapered.
pub(super) fn photo(photo: &ImageF32, centre: (usize, usize)) -> Paint<'_> {
    Box::new(move |w, h| photo_canvas(photo, centre, w, h))
}

/// A photo crop of `cw` x `ch` centred on `centre` (clamped into the photo), edge-tapered.
fn photo_canvas(
    photo: &ImageF32,
    centre: (usize, usize),
    cw: usize,
    ch: usize,
) -> Result<ImageF32, SynthError> {
    let x0 = centre
        .0
        .saturating_sub(cw / 2)
        .min(photo.width().saturating_sub(cw));
    let y0 = centre
        .1
        .saturating_sub(ch / 2)
        .min(photo.height().saturating_sub(ch));
    texture::crop_tapered(photo, x0, y0, cw, ch, 16)
}

// ---------------------------------------------------------------------------------------------
// Regions

/// The target region inside an object core.
pub(super) fn inset_roi(core: Core) -> Roi {
    let (x, y, w, h) = core;
    Roi {
        x: x as u32 + ROI_INSET_PX,
        y: y as u32 + ROI_INSET_PX,
        w: w as u32 - 2 * ROI_INSET_PX,
        h: h as u32 - 2 * ROI_INSET_PX,
    }
}

/// A region of `w` x `h` centred in the frame.
pub(super) fn centred_roi(width: usize, height: usize, w: u32, h: u32) -> Roi {
    Roi {
        x: (width as u32 - w) / 2,
        y: (height as u32 - h) / 2,
        w,
        h,
    }
}

/// The astronaut-photograph layout: frame size, photo centre and target regions per scale
/// (one region at Small; the chin and neck ring, and the name tag and zip, at Full).
pub(super) fn photo_layout(
    scale: Scale,
    len_small: usize,
    len_full: usize,
) -> (usize, usize, usize, (usize, usize), Vec<Roi>) {
    match scale {
        Scale::Small => (
            128,
            96,
            len_small,
            (225, 200),
            vec![Roi {
                x: 44,
                y: 28,
                w: 40,
                h: 40,
            }],
        ),
        Scale::Full => (
            320,
            240,
            len_full,
            (232, 250),
            vec![
                Roi {
                    x: 98,
                    y: 10,
                    w: 72,
                    h: 72,
                },
                Roi {
                    x: 168,
                    y: 170,
                    w: 72,
                    h: 64,
                },
            ],
        ),
    }
}

// ---------------------------------------------------------------------------------------------
// Paths and schedules

/// Times of `n` frames at `fps`, s.
fn times(n: usize, fps: f64) -> impl Iterator<Item = f64> {
    (0..n).map(move |k| k as f64 / fps)
}

/// Largest |x| and |y| along a path.
pub(super) fn max_abs(path: &[(f64, f64)]) -> (f64, f64) {
    path.iter().fold((0.0, 0.0), |(a, b), &(x, y)| {
        (a.max(x.abs()), b.max(y.abs()))
    })
}

/// The sum of two paths, frame by frame.
pub(super) fn plus(a: &[(f64, f64)], b: &[(f64, f64)]) -> Path {
    a.iter()
        .zip(b)
        .map(|(p, q)| (p.0 + q.0, p.1 + q.1))
        .collect()
}

/// A position that changes only by `step(k, &mut pos)` at each frame `k`, from (0, 0).
pub(super) fn walk(len: usize, mut step: impl FnMut(usize, &mut (f64, f64))) -> Path {
    let mut pos = (0.0, 0.0);
    (0..len)
        .map(|k| {
            step(k, &mut pos);
            pos
        })
        .collect()
}

/// Adds the single-frame jumps `(frame, (dx, dy))` that fall on frame `k` to `pos`.
pub(super) fn jump(jumps: &[(usize, (f64, f64))], k: usize, pos: &mut (f64, f64)) {
    for &(_, (sx, sy)) in jumps.iter().filter(|(kj, _)| *kj == k) {
        *pos = (pos.0 + sx, pos.1 + sy);
    }
}

/// Piecewise-linear values through `(frame, value)` nodes (held before the first and after
/// the last).
pub(super) fn ramp(len: usize, nodes: &[(usize, f64)]) -> Vec<f64> {
    (0..len)
        .map(|k| {
            let after = nodes.iter().position(|&(kn, _)| kn >= k);
            match after {
                Some(0) => nodes[0].1,
                Some(i) => {
                    let (k0, g0) = nodes[i - 1];
                    let (k1, g1) = nodes[i];
                    g0 + (g1 - g0) * (k - k0) as f64 / (k1 - k0).max(1) as f64
                }
                None => nodes.last().map_or(1.0, |n| n.1),
            }
        })
        .collect()
}

/// Piecewise-linear 2-D path through `(frame, (x, y))` nodes (held before the first and after
/// the last).
pub(super) fn path_nodes(len: usize, nodes: &[(usize, (f64, f64))]) -> Path {
    let xs: Vec<(usize, f64)> = nodes.iter().map(|&(k, (x, _))| (k, x)).collect();
    let ys: Vec<(usize, f64)> = nodes.iter().map(|&(k, (_, y))| (k, y)).collect();
    ramp(len, &xs).into_iter().zip(ramp(len, &ys)).collect()
}

/// Piecewise-constant values: `(frame, value)` nodes, each held until the next.
pub(super) fn steps(len: usize, nodes: &[(usize, f64)]) -> Vec<f64> {
    (0..len)
        .map(|k| {
            nodes
                .iter()
                .rev()
                .find(|&&(kn, _)| kn <= k)
                .map_or(1.0, |n| n.1)
        })
        .collect()
}

/// Camera shake: per axis three sines of random frequency (1.5-6 Hz), amplitude and phase,
/// plus white jitter, shifted so that frame 0 is at (0, 0).
pub(super) fn shake_path(len: usize, fps: f64, seed: u64, amplitude_px: f64) -> Path {
    let mut g = SplitMix64::new(seed);
    let mut axis = || -> Vec<f64> {
        let comps: Vec<(f64, f64, f64)> = (0..3)
            .map(|_| {
                (
                    g.uniform(0.4, 1.0) * amplitude_px / 2.1,
                    g.uniform(1.5, 6.0),
                    g.uniform(0.0, TAU),
                )
            })
            .collect();
        let raw: Vec<f64> = times(len, fps)
            .map(|t| {
                let jitter = 0.12 * amplitude_px * g.normal_pair().0;
                comps
                    .iter()
                    .map(|&(a, f, p)| a * (TAU * f * t + p).sin())
                    .sum::<f64>()
                    + jitter
            })
            .collect();
        let r0 = raw.first().copied().unwrap_or(0.0);
        raw.into_iter().map(|v| v - r0).collect()
    };
    let xs = axis();
    let ys = axis();
    xs.into_iter().zip(ys).collect()
}

// ---------------------------------------------------------------------------------------------
// Sizes and seeds

/// FNV-1a of the name: each sequence gets its own fixed seed.
fn seed_of(name: &str) -> u64 {
    name.bytes().fold(0xCBF2_9CE4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01B3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fft_len_is_smooth_and_a_multiple() {
        assert_eq!(fft_len(394, 16), 400);
        assert_eq!(fft_len(416, 32), 480);
        assert_eq!(fft_len(1, 8), 8);
        for n in [fft_len(333, 16), fft_len(1000, 32)] {
            assert_eq!(n % 16, 0);
        }
    }

    #[test]
    fn ramp_hits_its_nodes() {
        let g = ramp(11, &[(0, 1.0), (5, 2.0), (10, 0.0)]);
        assert_eq!(g[0], 1.0);
        assert!((g[5] - 2.0).abs() < 1e-12);
        assert!((g[3] - 1.6).abs() < 1e-12);
        assert!((g[10] - 0.0).abs() < 1e-12);
    }

    #[test]
    fn shake_starts_at_zero_and_stays_a_few_px() {
        let p = shake_path(300, 60.0, 7, 3.0);
        assert_eq!(p[0], (0.0, 0.0));
        let (mx, my) = max_abs(&p);
        assert!(mx > 0.5 && mx < 8.0 && my > 0.5 && my < 8.0, "{mx} {my}");
    }

    #[test]
    fn walk_applies_jumps_on_their_frames_only() {
        let jumps = [(1, (2.0, 0.0)), (3, (0.0, -1.0)), (3, (1.0, 0.0))];
        let p = walk(5, |k, pos| jump(&jumps, k, pos));
        assert_eq!(
            p,
            vec![(0.0, 0.0), (2.0, 0.0), (2.0, 0.0), (3.0, -1.0), (3.0, -1.0)]
        );
    }
}
