//! The named sequences. Each builder picks sizes for the [`Scale`], computes every path
//! (truth, camera, layers) up front, and assembles the layers; frames are rendered lazily.

use std::f64::consts::TAU;

use super::rng::SplitMix64;
use super::scene::{Content, Layer, SoftBox};
use super::sequence::{BitDepth, Sequence};
use super::spectrum::Spectrum;
use super::texture::{self, BrickStyle, SpeckleStyle};
use super::{Scale, SynthError};
use crate::track::{ImageF32, Roi};

/// Extra canvas beyond the largest displacement on every side, px, so that content wrapping
/// around a non-periodic canvas never reaches the frame.
const GUARD_PX: usize = 32;
/// Gaussian low-pass applied to shifted textures (and their Nyquist bins removed), px.
const BAND_SIGMA_PX: f64 = 0.5;
/// Feather of object and occluder masks (Gaussian standard deviation), px.
const FEATHER_PX: f64 = 1.5;
/// Inset of a target region inside its object, px: alpha there is above 0.998.
const ROI_INSET_PX: u32 = 4;

/// One builder per name, in catalogue order.
type Builder = fn(Scale) -> Result<Sequence, SynthError>;
pub(super) const CATALOGUE: &[(&str, Builder)] = &[
    ("patch-0.5", patch_half),
    ("patch-20", patch_twenty),
    ("mts-sine", mts_sine),
    ("mts-sine-noise", mts_sine_noise),
    ("free-fall", free_fall),
    ("sine-brightness", sine_brightness),
    ("bricks-sine", bricks_sine),
    ("photo-sine", photo_sine),
    ("shake", shake),
    ("occlusion", occlusion),
    ("fast-jumps", fast_jumps),
    ("brick-photo-sine", brick_photo_sine),
    ("patch-0.5-u16", patch_half_u16),
    ("shadow-sweep", shadow_sweep),
    ("exposure-steps", exposure_steps),
    ("grating-fast", grating_fast),
    ("blur-fast", blur_fast),
    ("partial-occlusion", partial_occlusion),
    ("shake-rotate", shake_rotate),
    ("jpeg-noise", jpeg_noise),
    ("dusk", dusk),
    ("modal-free-decay", super::modal::free_decay_scaled),
    ("modal-random", super::modal::random_scaled),
];

/// FNV-1a of the name: each sequence gets its own fixed seed.
fn seed_of(name: &str) -> u64 {
    name.bytes().fold(0xCBF2_9CE4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01B3)
    })
}

/// Smallest `n >= min_len` that is a multiple of `multiple` and has no prime factor above 5
/// (fast FFT sizes).
fn fft_len(min_len: usize, multiple: usize) -> usize {
    let m = multiple.max(1);
    let mut n = min_len.div_ceil(m).max(1) * m;
    loop {
        let mut r = n;
        for p in [2, 3, 5] {
            while r % p == 0 {
                r /= p;
            }
        }
        if r == 1 {
            return n;
        }
        n += m;
    }
}

fn max_abs(path: &[(f64, f64)]) -> (f64, f64) {
    path.iter().fold((0.0, 0.0), |(a, b), &(x, y)| {
        (a.max(x.abs()), b.max(y.abs()))
    })
}

fn times(n: usize, fps: f64) -> impl Iterator<Item = f64> {
    (0..n).map(move |k| k as f64 / fps)
}

/// A textured layer covering the whole frame, moving along `path_px`. The canvas is the frame
/// plus the largest displacement plus [`GUARD_PX`] on each side, rounded up to a fast FFT size
/// that is a multiple of `multiple` (the period of a periodic texture). `make` builds the
/// canvas texture for the given size.
fn moving_background(
    width: usize,
    height: usize,
    path_px: Vec<(f64, f64)>,
    multiple: usize,
    make: impl FnOnce(usize, usize) -> Result<ImageF32, SynthError>,
) -> Result<Layer, SynthError> {
    let (mx, my) = max_abs(&path_px);
    let cw = fft_len(width + 2 * (mx.ceil() as usize + GUARD_PX), multiple);
    let ch = fft_len(height + 2 * (my.ceil() as usize + GUARD_PX), multiple);
    let canvas = make(cw, ch)?;
    Ok(Layer {
        content: Content::Texture {
            spectrum: Spectrum::new(&canvas, Some(BAND_SIGMA_PX)),
            origin_px: (-(((cw - width) / 2) as i64), -(((ch - height) / 2) as i64)),
        },
        mask: None,
        path_px,
        blur_px: Vec::new(),
    })
}

/// A square-cornered object of whole pixels `core` (x, y, w, h in frame 0) with a feathered
/// edge, textured by `make(canvas_w, canvas_h)`; the canvas is the core plus room for the
/// feather, and only the part under the mask is ever seen.
fn object(
    core: (i64, i64, usize, usize),
    path_px: Vec<(f64, f64)>,
    make: impl FnOnce(usize, usize) -> Result<ImageF32, SynthError>,
) -> Result<Layer, SynthError> {
    let (x, y, w, h) = core;
    let pad = (6.5 * FEATHER_PX + 1.0).ceil() as usize + 8;
    let cw = fft_len(w + 2 * pad, 8);
    let ch = fft_len(h + 2 * pad, 8);
    let canvas = make(cw, ch)?;
    Ok(Layer {
        content: Content::Texture {
            spectrum: Spectrum::new(&canvas, Some(BAND_SIGMA_PX)),
            origin_px: (x - ((cw - w) / 2) as i64, y - ((ch - h) / 2) as i64),
        },
        mask: Some(SoftBox::pixels(x, y, w, h, FEATHER_PX)),
        path_px,
        blur_px: Vec::new(),
    })
}

/// The target region inside an object core.
fn inset_roi(core: (i64, i64, usize, usize)) -> Roi {
    let (x, y, w, h) = core;
    Roi {
        x: x as u32 + ROI_INSET_PX,
        y: y as u32 + ROI_INSET_PX,
        w: w as u32 - 2 * ROI_INSET_PX,
        h: h as u32 - 2 * ROI_INSET_PX,
    }
}

/// A region of `w` x `h` centred in the frame.
fn centred_roi(width: usize, height: usize, w: u32, h: u32) -> Roi {
    Roi {
        x: (width as u32 - w) / 2,
        y: (height as u32 - h) / 2,
        w,
        h,
    }
}

/// The parts every sequence has; [`finish`] adds defaults and checks it.
struct Parts {
    name: &'static str,
    description: String,
    width: usize,
    height: usize,
    fps: f64,
    len: usize,
    rois: Vec<Roi>,
    truth_px: Vec<Vec<(f64, f64)>>,
    layers: Vec<Layer>,
}

/// Assembles a sequence without shake, gain or noise (callers then set those fields).
fn assemble(p: Parts) -> Sequence {
    Sequence {
        name: p.name,
        description: p.description,
        width: p.width,
        height: p.height,
        fps: p.fps,
        len: p.len,
        rois: p.rois,
        reference_roi: None,
        truth_px: p.truth_px,
        camera_px: vec![(0.0, 0.0); p.len],
        occluders: Vec::new(),
        gains: vec![1.0; p.len],
        gammas: vec![1.0; p.len],
        shadow: None,
        rotation_rad: vec![0.0; p.len],
        zoom: vec![1.0; p.len],
        jpeg_quality: vec![0; p.len],
        noise_sigma: 0.0,
        bit_depth: BitDepth::U8,
        seed: seed_of(p.name),
        layers: p.layers,
    }
}

/// Checks the invariants every catalogue sequence keeps: paths as long as the sequence, truth
/// zero at frame 0, and every target (and the reference region) inside the frame at every
/// frame.
pub(super) fn check(seq: &Sequence) -> Result<(), SynthError> {
    let bad = |reason: String| SynthError::BadSequence {
        name: seq.name.to_string(),
        reason,
    };
    let n = seq.len;
    if n == 0
        || seq.camera_px.len() != n
        || seq.gains.len() != n
        || seq.gammas.len() != n
        || seq.rotation_rad.len() != n
        || seq.zoom.len() != n
        || seq.jpeg_quality.len() != n
        || seq.shadow.as_ref().is_some_and(|s| s.pos_px.len() != n)
    {
        return Err(bad(format!("paths do not all have {n} frames")));
    }
    if seq
        .layers
        .iter()
        .any(|l| l.path_px.len() != n || !(l.blur_px.is_empty() || l.blur_px.len() == n))
    {
        return Err(bad(format!("a layer path does not have {n} frames")));
    }
    if seq.truth_px.len() != seq.rois.len() || seq.truth_px.iter().any(|t| t.len() != n) {
        return Err(bad(
            "one truth path of the sequence length per target".into()
        ));
    }
    let inside = |roi: &Roi, dx: f64, dy: f64| {
        let x0 = roi.x as f64 + dx;
        let y0 = roi.y as f64 + dy;
        x0 >= 0.0
            && y0 >= 0.0
            && x0 + roi.w as f64 <= seq.width as f64
            && y0 + roi.h as f64 <= seq.height as f64
    };
    for (t, roi) in seq.rois.iter().enumerate() {
        if seq.truth_px[t][0] != (0.0, 0.0) {
            return Err(bad(format!("truth of target {t} at frame 0 is not (0, 0)")));
        }
        for k in 0..n {
            let (tx, ty) = seq.truth_px[t][k];
            let (cx, cy) = seq.camera_px[k];
            if !inside(roi, tx + cx, ty + cy) {
                return Err(bad(format!(
                    "target {t} ({roi}) leaves the {}x{} frame at frame {k}",
                    seq.width, seq.height
                )));
            }
        }
    }
    if let Some(r) = &seq.reference_roi {
        for (k, &(cx, cy)) in seq.camera_px.iter().enumerate() {
            if !inside(r, cx, cy) {
                return Err(bad(format!(
                    "reference region {r} leaves the frame at frame {k}"
                )));
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// patch-0.5, patch-20, patch-0.5-u16

fn patch(name: &'static str, shift_px: f64, scale: Scale) -> Result<Sequence, SynthError> {
    let side = match scale {
        Scale::Small => 128,
        Scale::Full => 256,
    };
    let path = vec![(0.0, 0.0), (shift_px, shift_px)];
    let seed = seed_of(name);
    let bg = moving_background(side, side, path.clone(), 16, |w, h| {
        Ok(texture::speckle(w, h, seed, &SpeckleStyle::FINE))
    })?;
    Ok(assemble(Parts {
        name,
        description: format!(
            "Two {side}x{side} frames of a fine speckle; the whole image moves by \
             ({shift_px}, {shift_px}) px in frame 1 (band-limited Fourier shift). One 64x64 \
             region in the middle. Paper Table 2 single-shift test."
        ),
        width: side,
        height: side,
        fps: 30.0,
        len: 2,
        rois: vec![centred_roi(side, side, 64, 64)],
        truth_px: vec![path],
        layers: vec![bg],
    }))
}

fn patch_half(scale: Scale) -> Result<Sequence, SynthError> {
    patch("patch-0.5", 0.5, scale)
}

fn patch_twenty(scale: Scale) -> Result<Sequence, SynthError> {
    patch("patch-20", 20.0, scale)
}

fn patch_half_u16(scale: Scale) -> Result<Sequence, SynthError> {
    let mut s = patch("patch-0.5-u16", 0.5, scale)?;
    s.bit_depth = BitDepth::U16;
    s.description.push_str(" 16-bit frames (value x 257).");
    Ok(s)
}

// ---------------------------------------------------------------------------------------------
// mts-sine, mts-sine-noise

/// Amplitude of the paper's shaking-table (MTS) test, px.
const MTS_AMPLITUDE_PX: f64 = 39.37;
const MTS_FREQ_HZ: f64 = 0.5;

fn mts(name: &'static str, noise_sigma: f32, scale: Scale) -> Result<Sequence, SynthError> {
    let (w, h, len, roi_side) = match scale {
        Scale::Small => (96, 160, 60, 40),
        Scale::Full => (320, 240, 600, 80),
    };
    let fps = 60.0;
    let path: Vec<(f64, f64)> = times(len, fps)
        .map(|t| (0.0, MTS_AMPLITUDE_PX * (TAU * MTS_FREQ_HZ * t).sin()))
        .collect();
    let seed = seed_of(name);
    let bg = moving_background(w, h, path.clone(), 16, |cw, ch| {
        Ok(texture::speckle(cw, ch, seed, &SpeckleStyle::FINE))
    })?;
    let mut s = assemble(Parts {
        name,
        description: format!(
            "Paper's shaking-table (MTS) test: a speckle target filling the {w}x{h} frame \
             moves y = {MTS_AMPLITUDE_PX} px * sin(2 pi {MTS_FREQ_HZ} Hz t), {fps} fps, {len} \
             frames; one {roi_side}x{roi_side} region in the middle{}.",
            if noise_sigma > 0.0 {
                format!("; Gaussian noise sigma {noise_sigma} grey levels")
            } else {
                String::new()
            }
        ),
        width: w,
        height: h,
        fps,
        len,
        rois: vec![centred_roi(w, h, roi_side, roi_side)],
        truth_px: vec![path],
        layers: vec![bg],
    });
    s.noise_sigma = noise_sigma;
    Ok(s)
}

fn mts_sine(scale: Scale) -> Result<Sequence, SynthError> {
    mts("mts-sine", 0.0, scale)
}

fn mts_sine_noise(scale: Scale) -> Result<Sequence, SynthError> {
    mts("mts-sine-noise", 2.0, scale)
}

// ---------------------------------------------------------------------------------------------
// free-fall

fn free_fall(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "free-fall";
    // (frame w, frame h, frames, object core, acceleration px/s^2)
    let (w, h, len, core, accel) = match scale {
        Scale::Small => (72, 504, 9, (16, 8, 40, 40), 49_000.0),
        Scale::Full => (256, 1344, 25, (92, 16, 72, 72), 15_400.0),
    };
    let fps = 60.0;
    let path: Vec<(f64, f64)> = times(len, fps)
        .map(|t| (0.0, 0.5 * accel * t * t))
        .collect();
    let last_step = path[len - 1].1 - path[len - 2].1;
    let seed = seed_of(name);
    let bg = Layer {
        content: Content::Still(texture::speckle(w, h, seed ^ 1, &SpeckleStyle::COARSE)),
        mask: None,
        path_px: vec![(0.0, 0.0); len],
        blur_px: Vec::new(),
    };
    let obj = object(core, path.clone(), |cw, ch| {
        Ok(texture::speckle(cw, ch, seed, &SpeckleStyle::FINE))
    })?;
    Ok(assemble(Parts {
        name,
        description: format!(
            "A {}x{} fine-speckle object falls from rest over a static coarse-speckle \
             background: y = a t^2 / 2 with a = {accel} px/s^2, {fps} fps, {len} frames, \
             {w}x{h} frame; the last step is {last_step:.1} px/frame. The region is the object \
             (inset {ROI_INSET_PX} px) in frame 0.",
            core.2, core.3
        ),
        width: w,
        height: h,
        fps,
        len,
        rois: vec![inset_roi(core)],
        truth_px: vec![path],
        layers: vec![bg, obj],
    }))
}

// ---------------------------------------------------------------------------------------------
// sine-brightness

/// Piecewise-linear brightness gain through `(frame, gain)` nodes.
fn gain_ramp(len: usize, nodes: &[(usize, f64)]) -> Vec<f64> {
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

fn sine_brightness(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "sine-brightness";
    let (side, len) = match scale {
        Scale::Small => (128, 60),
        Scale::Full => (256, 360),
    };
    let fps = 30.0;
    let path: Vec<(f64, f64)> = times(len, fps)
        .map(|t| (10.0 * (TAU * 1.0 * t).sin(), 10.0 * (TAU * 0.5 * t).sin()))
        .collect();
    let seed = seed_of(name);
    let bg = moving_background(side, side, path.clone(), 16, |cw, ch| {
        Ok(texture::speckle(cw, ch, seed, &SpeckleStyle::FINE))
    })?;
    // Flat, up 30 % over a quarter of the sequence (3 s at Full), back, down 30 %, back.
    let at = |f: f64| ((len - 1) as f64 * f).round() as usize;
    let nodes = [
        (0, 1.0),
        (at(0.1), 1.0),
        (at(0.35), 1.3),
        (at(0.6), 1.0),
        (at(0.85), 0.7),
        (len - 1, 1.0),
    ];
    let mut s = assemble(Parts {
        name,
        description: format!(
            "A speckle filling the {side}x{side} frame moves x = 10 px sin(2 pi 1 Hz t), \
             y = 10 px sin(2 pi 0.5 Hz t), {fps} fps, {len} frames, while the brightness of \
             the whole image ramps 1.0 -> 1.3 -> 1.0 -> 0.7 -> 1.0 (each ramp a quarter of the \
             sequence, 3 s at full scale). Speckle grey levels stay within 40..190, so +30 % \
             does not saturate. One 64x64 region in the middle."
        ),
        width: side,
        height: side,
        fps,
        len,
        rois: vec![centred_roi(side, side, 64, 64)],
        truth_px: vec![path],
        layers: vec![bg],
    });
    s.gains = gain_ramp(len, &nodes);
    Ok(s)
}

// ---------------------------------------------------------------------------------------------
// bricks-sine

fn bricks_sine(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "bricks-sine";
    let (side, len, amp_x, amp_y, roi_side) = match scale {
        Scale::Small => (128, 30, 40.0, 20.0, 32),
        Scale::Full => (256, 240, 72.0, 40.0, 64),
    };
    let fps = 60.0;
    let freq = 0.5;
    let style = BrickStyle::default();
    let period = style.brick_w_px.max(2 * style.brick_h_px);
    let path: Vec<(f64, f64)> = times(len, fps)
        .map(|t| {
            let s = (TAU * freq * t).sin();
            (amp_x * s, amp_y * s)
        })
        .collect();
    let seed = seed_of(name);
    let bg = moving_background(side, side, path.clone(), period, |cw, ch| {
        Ok(texture::bricks(cw, ch, seed, &style))
    })?;
    Ok(assemble(Parts {
        name,
        description: format!(
            "A periodic brick wall (bricks {}x{} px with {} px mortar, running bond, so the \
             pattern repeats every {} px in x, {} px in y and along ({}, {})) fills the \
             {side}x{side} frame and moves x = {amp_x} px sin(2 pi {freq} Hz t), y = {amp_y} \
             px sin(2 pi {freq} Hz t), {fps} fps, {len} frames: several periods, so a tracker \
             that slips by one period shows it. One {roi_side}x{roi_side} region in the middle.",
            style.brick_w_px,
            style.brick_h_px,
            style.mortar_px,
            style.brick_w_px,
            2 * style.brick_h_px,
            style.brick_w_px / 2,
            style.brick_h_px
        ),
        width: side,
        height: side,
        fps,
        len,
        rois: vec![centred_roi(side, side, roi_side, roi_side)],
        truth_px: vec![path],
        layers: vec![bg],
    }))
}

// ---------------------------------------------------------------------------------------------
// photo-sine, brick-photo-sine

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

fn photo_sine(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "photo-sine";
    // Frame centre in photo coordinates and the regions (frame coordinates).
    let (w, h, len, centre, rois) = match scale {
        Scale::Small => (
            128,
            96,
            30,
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
            300,
            (232, 250),
            vec![
                // Chin and the left of the neck ring.
                Roi {
                    x: 98,
                    y: 10,
                    w: 72,
                    h: 72,
                },
                // Name tag and zip.
                Roi {
                    x: 168,
                    y: 170,
                    w: 72,
                    h: 64,
                },
            ],
        ),
    };
    let fps = 30.0;
    let path: Vec<(f64, f64)> = times(len, fps)
        .map(|t| {
            (
                0.4 * (TAU * 2.0 * t).sin() + 4.0 * (TAU * 0.25 * t).sin(),
                0.25 * (TAU * 1.5 * t).sin() + 2.5 * (TAU * 0.4 * t).sin(),
            )
        })
        .collect();
    let photo = texture::astronaut()?;
    let bg = moving_background(w, h, path.clone(), 16, |cw, ch| {
        photo_canvas(&photo, centre, cw, ch)
    })?;
    let n_rois = rois.len();
    Ok(assemble(Parts {
        name,
        description: format!(
            "A natural photograph (NASA astronaut portrait, public domain) filling the {w}x{h} \
             frame moves x = 0.4 px sin(2 pi 2 Hz t) + 4 px sin(2 pi 0.25 Hz t), y = 0.25 px \
             sin(2 pi 1.5 Hz t) + 2.5 px sin(2 pi 0.4 Hz t): sub-pixel and few-pixel motions \
             mixed, {fps} fps, {len} frames, {n_rois} region(s) (all share the same truth)."
        ),
        width: w,
        height: h,
        fps,
        len,
        rois,
        truth_px: vec![path; n_rois],
        layers: vec![bg],
    }))
}

fn brick_photo_sine(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "brick-photo-sine";
    let (side, len, amp_x, amp_y, roi_side) = match scale {
        Scale::Small => (128, 30, 30.0, 6.0, 40),
        Scale::Full => (256, 240, 50.0, 10.0, 64),
    };
    let fps = 60.0;
    let freq = 0.5;
    let path: Vec<(f64, f64)> = times(len, fps)
        .map(|t| {
            let s = (TAU * freq * t).sin();
            (amp_x * s, amp_y * s)
        })
        .collect();
    let photo = texture::brick_photo()?;
    let bg = moving_background(side, side, path.clone(), 16, |cw, ch| {
        photo_canvas(&photo, (256, 256), cw, ch)
    })?;
    Ok(assemble(Parts {
        name,
        description: format!(
            "A real brick-wall photograph (CC0; bricks about 30 px wide, seen in perspective) \
             fills the {side}x{side} frame and moves x = {amp_x} px sin(2 pi {freq} Hz t), \
             y = {amp_y} px sin(2 pi {freq} Hz t), {fps} fps, {len} frames: a real periodic \
             texture moving more than one period. One {roi_side}x{roi_side} region in the \
             middle."
        ),
        width: side,
        height: side,
        fps,
        len,
        rois: vec![centred_roi(side, side, roi_side, roi_side)],
        truth_px: vec![path],
        layers: vec![bg],
    }))
}

// ---------------------------------------------------------------------------------------------
// shake

/// Camera shake: per axis three sines of random frequency (1.5-6 Hz), amplitude and phase,
/// plus white jitter, shifted so that frame 0 is at (0, 0).
fn shake_path(len: usize, fps: f64, seed: u64, amplitude_px: f64) -> Vec<(f64, f64)> {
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

/// What `shake` and `shake-rotate` share: sizes (w, h, frames, object core, reference
/// region), the target's own motion (x = ax sin(2 pi 0.8 Hz t), y = ay sin(2 pi 1.2 Hz t),
/// amplitudes returned too) and the camera's shake path, seeded from `name`, at 60 fps.
struct ShakeLayout {
    w: usize,
    h: usize,
    len: usize,
    core: (i64, i64, usize, usize),
    amp: (f64, f64),
    reference: Roi,
    fps: f64,
    seed: u64,
    truth: Vec<(f64, f64)>,
    camera: Vec<(f64, f64)>,
}

fn shake_layout(name: &str, scale: Scale) -> ShakeLayout {
    let (w, h, len, core, (ax, ay), reference) = match scale {
        Scale::Small => (
            128,
            96,
            60,
            (16, 28, 40, 40),
            (3.0, 8.0),
            Roi {
                x: 84,
                y: 32,
                w: 32,
                h: 32,
            },
        ),
        Scale::Full => (
            320,
            240,
            300,
            (56, 76, 88, 88),
            (6.0, 15.0),
            Roi {
                x: 216,
                y: 88,
                w: 64,
                h: 64,
            },
        ),
    };
    let fps = 60.0;
    let seed = seed_of(name);
    let truth: Vec<(f64, f64)> = times(len, fps)
        .map(|t| (ax * (TAU * 0.8 * t).sin(), ay * (TAU * 1.2 * t).sin()))
        .collect();
    let camera = shake_path(len, fps, seed ^ 2, 3.0);
    ShakeLayout {
        w,
        h,
        len,
        core,
        amp: (ax, ay),
        reference,
        fps,
        seed,
        truth,
        camera,
    }
}

fn shake(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "shake";
    let ShakeLayout {
        w,
        h,
        len,
        core,
        amp: (ax, ay),
        reference,
        fps,
        seed,
        truth,
        camera,
    } = shake_layout(name, scale);
    let obj_path: Vec<(f64, f64)> = truth
        .iter()
        .zip(&camera)
        .map(|(t, c)| (t.0 + c.0, t.1 + c.1))
        .collect();
    let bg = moving_background(w, h, camera.clone(), 16, |cw, ch| {
        Ok(texture::speckle(cw, ch, seed ^ 1, &SpeckleStyle::COARSE))
    })?;
    let obj = object(core, obj_path, |cw, ch| {
        Ok(texture::speckle(cw, ch, seed, &SpeckleStyle::FINE))
    })?;
    let (cmx, cmy) = max_abs(&camera);
    let mut s = assemble(Parts {
        name,
        description: format!(
            "A {}x{} fine-speckle target on a coarse-speckle background moves x = {ax} px \
             sin(2 pi 0.8 Hz t), y = {ay} px sin(2 pi 1.2 Hz t) while the whole image shakes \
             (three random 1.5-6 Hz sines plus white jitter per axis, up to {cmx:.1} px in x and \
             {cmy:.1} px in y). {w}x{h}, {fps} fps, {len} frames. The reference region lies on \
             the static background; truth is the target relative to the background.",
            core.2, core.3
        ),
        width: w,
        height: h,
        fps,
        len,
        rois: vec![inset_roi(core)],
        truth_px: vec![truth],
        layers: vec![bg, obj],
    });
    s.camera_px = camera;
    s.reference_roi = Some(reference);
    Ok(s)
}

// ---------------------------------------------------------------------------------------------
// occlusion

fn occlusion(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "occlusion";
    // (w, h, frames, object core, y amplitude, bar width, bar speed px/frame, bar start frame)
    let (w, h, len, core, amp_y, bar_w, speed, start) = match scale {
        Scale::Small => (128, 96, 60, (44, 28, 40, 40), 6.0, 44, 2.0, 5),
        Scale::Full => (320, 240, 240, (124, 84, 72, 72), 20.0, 80, 3.0, 60),
    };
    let fps = 30.0;
    let seed = seed_of(name);
    let truth: Vec<(f64, f64)> = times(len, fps)
        .map(|t| (0.0, amp_y * (TAU * 0.5 * t).sin()))
        .collect();
    let bg = Layer {
        content: Content::Still(texture::speckle(w, h, seed ^ 1, &SpeckleStyle::COARSE)),
        mask: None,
        path_px: vec![(0.0, 0.0); len],
        blur_px: Vec::new(),
    };
    let obj = object(core, truth.clone(), |cw, ch| {
        Ok(texture::speckle(cw, ch, seed, &SpeckleStyle::FINE))
    })?;
    // A flat dark bar, full frame height, starting just left of the frame and sweeping right.
    let bar_x0 = -(bar_w as i64) - 10;
    let bar = Layer {
        content: Content::Flat(60.0),
        mask: Some(SoftBox::pixels(bar_x0, -20, bar_w, h + 40, FEATHER_PX)),
        path_px: (0..len)
            .map(|k| (speed * k.saturating_sub(start) as f64, 0.0))
            .collect(),
        blur_px: Vec::new(),
    };
    let mut s = assemble(Parts {
        name,
        description: format!(
            "A {}x{} fine-speckle target on a static coarse-speckle background moves y = \
             {amp_y} px sin(2 pi 0.5 Hz t); from frame {start} a flat opaque bar {bar_w} px \
             wide sweeps left to right at {speed} px/frame, covering part of the target for \
             many frames and all of it for a few ({w}x{h}, {fps} fps, {len} frames). \
             `occluded(k, 0)` is true while the whole region is covered; truth is unchanged.",
            core.2, core.3
        ),
        width: w,
        height: h,
        fps,
        len,
        rois: vec![inset_roi(core)],
        truth_px: vec![truth],
        layers: vec![bg, obj, bar],
    });
    s.occluders = vec![2];
    Ok(s)
}

// ---------------------------------------------------------------------------------------------
// fast-jumps

/// Single-frame steps: `(frame, (dx, dy))`, px.
type Jumps = &'static [(usize, (f64, f64))];

fn fast_jumps(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "fast-jumps";
    // (w, h, frames, object core, photo centre of the object texture, jumps)
    let (w, h, len, core, face, jumps): (usize, usize, usize, _, _, Jumps) = match scale {
        Scale::Small => (
            128,
            96,
            48,
            (44, 28, 40, 40),
            (225, 115),
            &[
                (8, (30.25, 0.0)),
                (16, (0.0, -20.5)),
                (24, (-60.5, 10.25)),
                (32, (20.0, 15.0)),
                (40, (10.25, -4.75)),
            ],
        ),
        Scale::Full => (
            320,
            240,
            120,
            (124, 84, 72, 72),
            (225, 115),
            &[
                (20, (40.25, 0.0)),
                (40, (0.0, 55.5)),
                (60, (-80.75, -30.25)),
                (80, (30.5, -65.25)),
                (100, (10.0, 40.0)),
            ],
        ),
    };
    let fps = 30.0;
    let mut truth = Vec::with_capacity(len);
    let mut pos = (0.0, 0.0);
    for k in 0..len {
        for &(_, (sx, sy)) in jumps.iter().filter(|(kj, _)| *kj == k) {
            pos = (pos.0 + sx, pos.1 + sy);
        }
        truth.push(pos);
    }
    let photo = texture::astronaut()?;
    let bricks = texture::brick_photo()?;
    let bg = Layer {
        content: Content::Still(texture::crop_tapered(&bricks, 96, 136, w, h, 0)?),
        mask: None,
        path_px: vec![(0.0, 0.0); len],
        blur_px: Vec::new(),
    };
    let obj = object(core, truth.clone(), |cw, ch| {
        photo_canvas(&photo, face, cw, ch)
    })?;
    let steps: Vec<String> = jumps
        .iter()
        .map(|(k, (x, y))| format!("({x}, {y}) at frame {k}"))
        .collect();
    Ok(assemble(Parts {
        name,
        description: format!(
            "A {}x{} patch of a photograph (the astronaut's face) rests, then jumps in single \
             frames by {}, over a static brick-photo background ({w}x{h}, {fps} fps, {len} \
             frames).",
            core.2,
            core.3,
            steps.join(", ")
        ),
        width: w,
        height: h,
        fps,
        len,
        rois: vec![inset_roi(core)],
        truth_px: vec![truth],
        layers: vec![bg, obj],
    }))
}

// ---------------------------------------------------------------------------------------------
// Field conditions: shadow-sweep, exposure-steps, grating-fast, blur-fast, partial-occlusion,
// shake-rotate, jpeg-noise, dusk

/// Piecewise-linear 2-D path through `(frame, (x, y))` nodes (held before the first and after
/// the last).
fn path_nodes(len: usize, nodes: &[(usize, (f64, f64))]) -> Vec<(f64, f64)> {
    let xs: Vec<(usize, f64)> = nodes.iter().map(|&(k, (x, _))| (k, x)).collect();
    let ys: Vec<(usize, f64)> = nodes.iter().map(|&(k, (_, y))| (k, y)).collect();
    gain_ramp(len, &xs)
        .into_iter()
        .zip(gain_ramp(len, &ys))
        .collect()
}

/// Piecewise-constant values: `(frame, value)` nodes, each held until the next.
fn steps(len: usize, nodes: &[(usize, f64)]) -> Vec<f64> {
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

/// The photo-sine layout: frame size, photo centre and target regions per scale.
fn photo_layout(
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

fn shadow_sweep(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "shadow-sweep";
    let (w, h, len, centre, rois) = photo_layout(scale, 40, 300);
    let fps = 30.0;
    let path: Vec<(f64, f64)> = times(len, fps)
        .map(|t| {
            (
                6.0 * (TAU * 0.3 * t).sin() + 0.3 * (TAU * 2.1 * t).sin(),
                4.0 * (TAU * 0.45 * t).sin(),
            )
        })
        .collect();
    let photo = texture::astronaut()?;
    let bg = moving_background(w, h, path.clone(), 16, |cw, ch| {
        photo_canvas(&photo, centre, cw, ch)
    })?;
    // The edge of a girder's shadow, 20 degrees off vertical, with an 8 px penumbra, darkening
    // by 55 %: it sweeps across the whole frame in the first half and back in the second.
    let (soft, depth) = (8.0, 0.55);
    let ang = 20f64.to_radians();
    let normal = (ang.cos(), ang.sin());
    let lo = -4.0 * soft;
    let hi = normal.0 * w as f64 + normal.1 * h as f64 + 4.0 * soft;
    let half = (len - 1) as f64 / 2.0;
    let pos_px: Vec<f64> = (0..len)
        .map(|k| {
            let u = 1.0 - (k as f64 - half).abs() / half;
            // Frame 0 is unshadowed (the edge beyond the far corner); it sweeps in and back.
            hi - (hi - lo) * u
        })
        .collect();
    let speed = 2.0 * (hi - lo) / (len - 1) as f64;
    let n_rois = rois.len();
    let mut s = assemble(Parts {
        name,
        description: format!(
            "The astronaut photograph filling the {w}x{h} frame moves x = 6 px sin(2 pi 0.3 Hz \
             t) + 0.3 px sin(2 pi 2.1 Hz t), y = 4 px sin(2 pi 0.45 Hz t) while a soft shadow \
             edge (20 degrees off vertical, {soft} px penumbra, {:.0} % darker inside) sweeps \
             across the whole frame and back at {speed:.1} px/frame: non-uniform lighting \
             inside the windows, not a global gain. {fps} fps, {len} frames, {n_rois} \
             region(s) with the same truth.",
            100.0 * depth
        ),
        width: w,
        height: h,
        fps,
        len,
        rois,
        truth_px: vec![path; n_rois],
        layers: vec![bg],
    });
    s.shadow = Some(super::sequence::ShadowEdge {
        normal,
        pos_px,
        soft_px: soft,
        depth,
    });
    Ok(s)
}

fn exposure_steps(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "exposure-steps";
    let (w, h, len, centre, rois) = photo_layout(scale, 40, 300);
    let fps = 30.0;
    let path: Vec<(f64, f64)> = times(len, fps)
        .map(|t| {
            (
                5.0 * (TAU * 0.4 * t).sin(),
                3.0 * (TAU * 0.25 * t).sin() + 0.3 * (TAU * 3.0 * t).sin(),
            )
        })
        .collect();
    let photo = texture::astronaut()?;
    let bg = moving_background(w, h, path.clone(), 16, |cw, ch| {
        photo_canvas(&photo, centre, cw, ch)
    })?;
    // (fraction of the sequence, gain, gamma): abrupt jumps, held for a while each.
    const PLAN: [(f64, f64, f64); 12] = [
        (0.0, 1.0, 1.0),
        (0.08, 0.5, 1.0),
        (0.16, 1.4, 0.8),
        (0.24, 2.0, 0.8),
        (0.32, 0.7, 1.25),
        (0.40, 1.0, 1.0),
        (0.48, 1.8, 1.0),
        (0.56, 0.5, 0.8),
        (0.64, 1.2, 1.25),
        (0.72, 2.0, 1.0),
        (0.80, 0.6, 1.25),
        (0.88, 1.0, 0.8),
    ];
    let at = |f: f64| ((len - 1) as f64 * f).round() as usize;
    let gains = steps(len, &PLAN.map(|(f, g, _)| (at(f), g)));
    let gammas = steps(len, &PLAN.map(|(f, _, g)| (at(f), g)));
    let n_rois = rois.len();
    let mut s = assemble(Parts {
        name,
        description: format!(
            "The astronaut photograph filling the {w}x{h} frame moves x = 5 px sin(2 pi 0.4 Hz \
             t), y = 3 px sin(2 pi 0.25 Hz t) + 0.3 px sin(2 pi 3 Hz t) while auto-exposure \
             jumps between frames: gain x0.5 to x2 (highlights clip at 255) and tone-curve \
             gamma 0.8 to 1.25, each setting held for {} frames. {fps} fps, {len} frames, \
             {n_rois} region(s) with the same truth.",
            at(0.08)
        ),
        width: w,
        height: h,
        fps,
        len,
        rois,
        truth_px: vec![path; n_rois],
        layers: vec![bg],
    });
    s.gains = gains;
    s.gammas = gammas;
    Ok(s)
}

fn grating_fast(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "grating-fast";
    let style = texture::GratingStyle::default();
    let p = style.period_x_px as f64;
    let py = style.period_y_px as f64;
    // (w, h, frames, roi side, single-frame steps (frame, (dx, dy)), run (from, to, dx/frame))
    #[allow(clippy::type_complexity)]
    let (w, h, len, roi_side, jumps, run): (
        usize,
        usize,
        usize,
        u32,
        Vec<(usize, (f64, f64))>,
        (usize, usize, f64),
    ) = match scale {
        Scale::Small => (
            128,
            128,
            45,
            40,
            vec![
                (5, (0.55 * p, 0.0)),
                (10, (-0.6 * p, 0.0)),
                (15, (1.0 * p, 0.0)),
                (20, (-1.25 * p, 0.0)),
                (25, (0.0, 0.55 * py)),
                (30, (0.0, -0.625 * py)),
            ],
            (35, 39, 0.6 * p),
        ),
        Scale::Full => (
            320,
            240,
            240,
            64,
            vec![
                (30, (0.45 * p, 0.0)),
                (50, (-0.5 * p, 0.0)),
                (70, (0.55 * p, 0.0)),
                (90, (0.6 * p, 0.0)),
                (110, (-0.7 * p, 0.0)),
                (130, (1.0 * p, 0.0)),
                (150, (-1.25 * p, 0.0)),
                (170, (0.75 * p, 0.0)),
                (190, (0.0, 0.55 * py)),
                (200, (0.0, -0.625 * py)),
            ],
            (210, 220, 0.6 * p),
        ),
    };
    let fps = 30.0;
    let mut pos = (0.0, 0.0);
    let mut steps_x = Vec::with_capacity(len);
    for k in 0..len {
        for &(_, (sx, sy)) in jumps.iter().filter(|(kj, _)| *kj == k) {
            pos = (pos.0 + sx, pos.1 + sy);
        }
        if (run.0..run.1).contains(&k) {
            pos.0 += run.2;
        } else if (run.1..2 * run.1 - run.0).contains(&k) {
            pos.0 -= run.2;
        }
        steps_x.push(pos);
    }
    let path: Vec<(f64, f64)> = times(len, fps)
        .zip(steps_x)
        .map(|(t, (x, y))| {
            (
                x + 3.0 * (TAU * 0.25 * t).sin(),
                y + 1.5 * (TAU * 0.4 * t).sin(),
            )
        })
        .collect();
    let seed = seed_of(name);
    let period = style.period_x_px.max(style.period_y_px);
    let bg = moving_background(w, h, path.clone(), period, |cw, ch| {
        let mut g = texture::grating(cw, ch, &style);
        // Rust and dirt: a faint fine speckle (12 % of the bar contrast) is all that tells
        // one period from the next.
        let dirt = texture::speckle(cw, ch, seed, &SpeckleStyle::FINE);
        let f = 0.12 * (style.gap_level - style.bar_level) / (2.0 * SpeckleStyle::FINE.half_range);
        for (v, d) in g.data_mut().iter_mut().zip(dirt.data()) {
            *v += (f * (*d as f64 - SpeckleStyle::FINE.mean)) as f32;
        }
        Ok(g)
    })?;
    let list: Vec<String> = jumps
        .iter()
        .map(|(k, (x, y))| format!("({x:.1}, {y:.1}) at frame {k}"))
        .collect();
    let mut s = assemble(Parts {
        name,
        description: format!(
            "A railing (dark bars {} px wide every {} px, rails {} px high every {} px, a faint \
             dirt speckle at 12 % of its contrast) fills the {w}x{h} frame. It moves by a slow \
             sine (3 px at 0.25 Hz in x, 1.5 px at 0.4 Hz in y) plus single-frame steps near \
             and beyond half a period: {}; then {:.1} px/frame for {} frames and back. The \
             nearest match after a step of more than half a period is the wrong bar: such \
             samples must be right or flagged. {fps} fps, {len} frames, Gaussian noise sigma \
             1, one {roi_side}x{roi_side} region in the middle.",
            style.bar_px,
            style.period_x_px,
            style.rail_px,
            style.period_y_px,
            list.join(", "),
            run.2,
            run.1 - run.0
        ),
        width: w,
        height: h,
        fps,
        len,
        rois: vec![centred_roi(w, h, roi_side, roi_side)],
        truth_px: vec![path],
        layers: vec![bg],
    });
    s.noise_sigma = 1.0;
    Ok(s)
}

fn blur_fast(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "blur-fast";
    // (w, h, frames, object core, step lengths px, room |x|, |y| px)
    let (w, h, len, core, (smin, smax), room) = match scale {
        Scale::Small => (192, 160, 40, (76, 60, 40, 40), (30.0, 70.0), (66.0, 50.0)),
        Scale::Full => (
            512,
            384,
            120,
            (220, 156, 72, 72),
            (30.0, 150.0),
            (200.0, 140.0),
        ),
    };
    let fps = 30.0;
    // Exposure as a share of the frame interval: the blur is this share of each step.
    let exposure = 0.1;
    let seed = seed_of(name);
    let mut g = SplitMix64::new(seed ^ 3);
    let mut truth = vec![(0.0, 0.0); len];
    let mut step = (0.0, 0.0);
    for k in 5..len {
        let prev = truth[k - 1];
        step = if k % 4 == 0 {
            // A sudden reversal.
            (-step.0, -step.1)
        } else {
            let a = g.uniform(0.0, TAU);
            let l = g.uniform(smin, smax);
            (l * a.cos(), l * a.sin())
        };
        // Bounce off the edges of the room.
        if (prev.0 + step.0).abs() > room.0 {
            step.0 = -step.0;
        }
        if (prev.1 + step.1).abs() > room.1 {
            step.1 = -step.1;
        }
        let next = (
            (prev.0 + step.0).clamp(-room.0, room.0),
            (prev.1 + step.1).clamp(-room.1, room.1),
        );
        step = (next.0 - prev.0, next.1 - prev.1);
        truth[k] = next;
    }
    let blur: Vec<(f64, f64)> = (0..len)
        .map(|k| {
            if k == 0 {
                (0.0, 0.0)
            } else {
                (
                    exposure * (truth[k].0 - truth[k - 1].0),
                    exposure * (truth[k].1 - truth[k - 1].1),
                )
            }
        })
        .collect();
    let photo = texture::astronaut()?;
    let bricks = texture::brick_photo()?;
    let bg = Layer {
        content: Content::Still(texture::crop_tapered(&bricks, 0, 512 - h, w, h, 0)?),
        mask: None,
        path_px: vec![(0.0, 0.0); len],
        blur_px: Vec::new(),
    };
    let mut obj = object(core, truth.clone(), |cw, ch| {
        photo_canvas(&photo, (225, 115), cw, ch)
    })?;
    obj.blur_px = blur;
    let steps_len: Vec<f64> = (1..len)
        .map(|k| (truth[k].0 - truth[k - 1].0).hypot(truth[k].1 - truth[k - 1].1))
        .filter(|&l| l > 0.0)
        .collect();
    let lmin = steps_len.iter().copied().fold(f64::MAX, f64::min);
    let lmax = steps_len.iter().copied().fold(0.0, f64::max);
    Ok(assemble(Parts {
        name,
        description: format!(
            "A {}x{} patch of a photograph (the astronaut's face) rests for 5 frames, then \
             moves every frame by {lmin:.0} to {lmax:.0} px in random directions, every fourth \
             step a sudden reversal, over a static brick-photo background, with motion blur \
             along each step ({:.0} % of the frame interval exposed, so up to {:.0} px of blur \
             centred on the truth). {w}x{h}, {fps} fps, {len} frames.",
            core.2,
            core.3,
            100.0 * exposure,
            exposure * lmax
        ),
        width: w,
        height: h,
        fps,
        len,
        rois: vec![inset_roi(core)],
        truth_px: vec![truth],
        layers: vec![bg, obj],
    }))
}

fn partial_occlusion(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "partial-occlusion";
    // Frame, frames, object core, motion amplitudes, timeline scale (frames per unit).
    let (w, h, len, core, (ax, ay), u) = match scale {
        Scale::Small => (128, 96, 60, (44, 28, 40, 40), (2.0, 4.0), 0.2),
        Scale::Full => (320, 240, 300, (124, 84, 72, 72), (3.0, 10.0), 1.0),
    };
    let fps = 30.0;
    let seed = seed_of(name);
    let truth: Vec<(f64, f64)> = times(len, fps)
        .map(|t| (ax * (TAU * 0.7 * t).sin(), ay * (TAU * 0.4 * t).sin()))
        .collect();
    let bg = Layer {
        content: Content::Still(texture::speckle(w, h, seed ^ 1, &SpeckleStyle::COARSE)),
        mask: None,
        path_px: vec![(0.0, 0.0); len],
        blur_px: Vec::new(),
    };
    let photo = texture::astronaut()?;
    let obj = object(core, truth.clone(), |cw, ch| {
        photo_canvas(&photo, (225, 115), cw, ch)
    })?;
    let (cx, cy, cw, ch) = (core.0 as f64, core.1 as f64, core.2 as f64, core.3 as f64);
    let (wi, hi) = (w as i64, h as i64);
    let f = |k: f64| ((k * u).round() as usize).min(len - 1);
    let vehicle = |seed: u64, mean: f64| {
        move |cw: usize, ch: usize| {
            let style = SpeckleStyle {
                mean,
                half_range: 40.0,
                ..SpeckleStyle::COARSE
            };
            Ok(texture::speckle(cw, ch, seed, &style))
        }
    };
    // (a) a van from the left: its front stops over 45 % of the target, then backs out.
    let van_w = (cw * 1.6) as usize;
    let van_x = -(van_w as i64) - 10;
    let van_shift = cx - van_x as f64 - van_w as f64 + 0.45 * cw;
    let van = object(
        (van_x, (cy - 0.6 * ch) as i64, van_w, (2.2 * ch) as usize),
        path_nodes(
            len,
            &[
                (f(20.0), (0.0, 0.0)),
                (f(35.0), (van_shift, 0.0)),
                (f(75.0), (van_shift, 0.0)),
                (f(90.0), (0.0, 0.0)),
            ],
        ),
        vehicle(seed ^ 5, 80.0),
    )?;
    // (b) a truck from the right over 65 %, leaving to the right.
    let truck_x = wi + 10;
    let truck_shift = cx + 0.35 * cw - truck_x as f64;
    let truck = object(
        (
            truck_x,
            (cy - 0.5 * ch) as i64,
            (cw * 2.0) as usize,
            (2.0 * ch) as usize,
        ),
        path_nodes(
            len,
            &[
                (f(110.0), (0.0, 0.0)),
                (f(120.0), (truck_shift, 0.0)),
                (f(150.0), (truck_shift, 0.0)),
                (f(160.0), (0.0, 0.0)),
            ],
        ),
        vehicle(seed ^ 6, 150.0),
    )?;
    // (c) a roof rising from below over about 30 % (20-50 % as the target moves).
    let roof_y = hi + 10;
    let roof_shift = cy + 0.7 * ch - roof_y as f64;
    let roof = object(
        (-10, roof_y, w + 20, (ch * 1.5) as usize),
        path_nodes(
            len,
            &[
                (f(180.0), (0.0, 0.0)),
                (f(190.0), (0.0, roof_shift)),
                (f(230.0), (0.0, roof_shift)),
                (f(240.0), (0.0, 0.0)),
            ],
        ),
        vehicle(seed ^ 7, 100.0),
    )?;
    // (d) a bird crossing the target diagonally, fast, and (e) a sign lowered from above over
    // 55 %.
    let bird_w = (cw * 0.28) as usize;
    let bird_h = (ch * 0.18) as usize;
    let bird_start = (cx - 2.0 * cw, cy - 1.2 * ch);
    let bird_end = (cx + 2.0 * cw, cy + 1.6 * ch);
    let bird = Layer {
        content: Content::Flat(35.0),
        mask: Some(SoftBox::pixels(
            bird_start.0 as i64,
            bird_start.1 as i64,
            bird_w,
            bird_h,
            FEATHER_PX,
        )),
        path_px: path_nodes(
            len,
            &[
                (f(245.0), (0.0, 0.0)),
                (
                    f(265.0),
                    (bird_end.0 - bird_start.0, bird_end.1 - bird_start.1),
                ),
            ],
        )
        .into_iter()
        .enumerate()
        .map(|(k, p)| if k >= f(265.0) { (0.0, -500.0) } else { p })
        .collect(),
        blur_px: Vec::new(),
    };
    let sign_h = (ch * 1.2) as usize;
    let sign_y = -(sign_h as i64) - 10;
    let sign_shift = cy + 0.55 * ch - (sign_y + sign_h as i64) as f64;
    let sign = object(
        ((cx - 0.3 * cw) as i64, sign_y, (cw * 1.6) as usize, sign_h),
        path_nodes(
            len,
            &[
                (f(268.0), (0.0, 0.0)),
                (f(276.0), (0.0, sign_shift)),
                (f(292.0), (0.0, sign_shift)),
                (f(299.0), (0.0, 0.0)),
            ],
        ),
        vehicle(seed ^ 8, 190.0),
    )?;
    let mut s = assemble(Parts {
        name,
        description: format!(
            "A {}x{} patch of the astronaut photograph moves x = {ax} px sin(2 pi 0.7 Hz t), \
             y = {ay} px sin(2 pi 0.4 Hz t) over a static coarse speckle while textured \
             occluders cover part of it for stretches, never all: a van from the left over 45 \
             %, a truck from the right over 65 %, a roof from below over 20-50 %, a bird \
             crossing diagonally, a sign lowered from above over 55 % ({w}x{h}, {fps} fps, \
             {len} frames).",
            core.2, core.3
        ),
        width: w,
        height: h,
        fps,
        len,
        rois: vec![inset_roi(core)],
        truth_px: vec![truth],
        layers: vec![bg, obj, van, truck, roof, bird, sign],
    });
    s.occluders = vec![2, 3, 4, 5, 6];
    Ok(s)
}

fn shake_rotate(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "shake-rotate";
    let ShakeLayout {
        w,
        h,
        len,
        core,
        amp: (ax, ay),
        reference,
        fps,
        seed,
        truth,
        camera,
    } = shake_layout(name, scale);
    // Roll and zoom: the same kind of shake, scaled to peaks of 0.5 degree and 0.3 %.
    let rz = shake_path(len, fps, seed ^ 4, 1.0);
    let (mr, mz) = max_abs(&rz);
    let rot_max = 0.5f64.to_radians();
    let rotation: Vec<f64> = rz.iter().map(|p| p.0 / mr.max(1e-9) * rot_max).collect();
    let zoom: Vec<f64> = rz
        .iter()
        .map(|p| 1.0 + p.1 / mz.max(1e-9) * 0.003)
        .collect();
    let obj_path: Vec<(f64, f64)> = truth
        .iter()
        .zip(&camera)
        .map(|(t, c)| (t.0 + c.0, t.1 + c.1))
        .collect();
    let bricks = texture::brick_photo()?;
    let bg = moving_background(w, h, camera.clone(), 16, |cw, ch| {
        photo_canvas(&bricks, (256, 256), cw, ch)
    })?;
    let obj = object(core, obj_path, |cw, ch| {
        Ok(texture::speckle(cw, ch, seed, &SpeckleStyle::FINE))
    })?;
    let (cmx, cmy) = max_abs(&camera);
    let mut s = assemble(Parts {
        name,
        description: format!(
            "A {}x{} fine-speckle target on the brick photograph moves x = {ax} px sin(2 pi \
             0.8 Hz t), y = {ay} px sin(2 pi 1.2 Hz t) while the camera shakes (up to \
             {cmx:.1} px in x, {cmy:.1} px in y), rolls up to 0.5 degree and zooms by up to \
             0.3 % about the frame centre (random 1.5-6 Hz sines plus jitter). {w}x{h}, {fps} \
             fps, {len} frames. The reference region lies on the static background, far from \
             the target; truth is the target's own translation in the scene.",
            core.2, core.3
        ),
        width: w,
        height: h,
        fps,
        len,
        rois: vec![inset_roi(core)],
        truth_px: vec![truth],
        layers: vec![bg, obj],
    });
    s.camera_px = camera;
    s.reference_roi = Some(reference);
    s.rotation_rad = rotation;
    s.zoom = zoom;
    Ok(s)
}

fn jpeg_noise(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "jpeg-noise";
    let (w, h, len, centre, rois) = photo_layout(scale, 40, 300);
    let fps = 30.0;
    let path: Vec<(f64, f64)> = times(len, fps)
        .map(|t| {
            (
                6.0 * (TAU * 0.3 * t).sin() + 0.4 * (TAU * 2.0 * t).sin(),
                4.0 * (TAU * 0.4 * t).sin() + 0.25 * (TAU * 1.5 * t).sin(),
            )
        })
        .collect();
    let photo = texture::astronaut()?;
    let bg = moving_background(w, h, path.clone(), 16, |cw, ch| {
        photo_canvas(&photo, centre, cw, ch)
    })?;
    let mut g = SplitMix64::new(seed_of(name) ^ 9);
    let quality: Vec<u8> = (0..len).map(|_| g.uniform(60.0, 75.99) as u8).collect();
    let n_rois = rois.len();
    let mut s = assemble(Parts {
        name,
        description: format!(
            "The astronaut photograph filling the {w}x{h} frame moves x = 6 px sin(2 pi 0.3 Hz \
             t) + 0.4 px sin(2 pi 2 Hz t), y = 4 px sin(2 pi 0.4 Hz t) + 0.25 px sin(2 pi 1.5 \
             Hz t) with sensor noise (sigma 2.5 grey levels), and every frame is stored as a \
             baseline JPEG of quality 60 to 75 and decoded again, the way many cameras deliver \
             them (8x8 blocks, ringing, lost fine detail). {fps} fps, {len} frames, {n_rois} \
             region(s) with the same truth."
        ),
        width: w,
        height: h,
        fps,
        len,
        rois,
        truth_px: vec![path; n_rois],
        layers: vec![bg],
    });
    s.noise_sigma = 2.5;
    s.jpeg_quality = quality;
    Ok(s)
}

fn dusk(scale: Scale) -> Result<Sequence, SynthError> {
    let name = "dusk";
    let (w, h, len, centre, rois) = photo_layout(scale, 40, 300);
    let fps = 30.0;
    let path: Vec<(f64, f64)> = times(len, fps)
        .map(|t| {
            (
                4.0 * (TAU * 0.35 * t).sin() + 0.3 * (TAU * 2.5 * t).sin(),
                3.0 * (TAU * 0.5 * t).sin(),
            )
        })
        .collect();
    let photo = texture::astronaut()?;
    let bg = moving_background(w, h, path.clone(), 16, |cw, ch| {
        photo_canvas(&photo, centre, cw, ch)
    })?;
    // The light fades to 6 % over the sequence while the sensor noise stays.
    let gains: Vec<f64> = (0..len)
        .map(|k| 0.06f64.powf(k as f64 / (len - 1) as f64))
        .collect();
    let n_rois = rois.len();
    let mut s = assemble(Parts {
        name,
        description: format!(
            "The astronaut photograph filling the {w}x{h} frame moves x = 4 px sin(2 pi 0.35 \
             Hz t) + 0.3 px sin(2 pi 2.5 Hz t), y = 3 px sin(2 pi 0.5 Hz t) while the light \
             fades exponentially to 6 % (dusk) under constant sensor noise (sigma 1.5 grey \
             levels): the contrast falls until noise and 8-bit quantisation dominate. {fps} \
             fps, {len} frames, {n_rois} region(s) with the same truth."
        ),
        width: w,
        height: h,
        fps,
        len,
        rois,
        truth_px: vec![path; n_rois],
        layers: vec![bg],
    });
    s.gains = gains;
    s.noise_sigma = 1.5;
    Ok(s)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may panic on failure.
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
    fn gain_ramp_hits_its_nodes() {
        let g = gain_ramp(11, &[(0, 1.0), (5, 2.0), (10, 0.0)]);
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
}
