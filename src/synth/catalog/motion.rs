//! Known motions under a still camera: a whole texture shifted (the paper's single-shift and
//! shaking-table tests, a brightness ramp, periodic bricks, two photographs) and an object
//! falling freely over a still background.

use std::f64::consts::TAU;

use crate::synth::recipe::{
    centred_roi, inset_roi, photo, photo_scene, ramp, speckle, Scene, ROI_INSET_PX,
};
use crate::synth::sequence::Sequence;
use crate::synth::texture::{self, BrickStyle, SpeckleStyle};
use crate::synth::{BitDepth, Scale, SynthError};
use crate::track::ImageF32;

fn patch(name: &'static str, shift_px: f64, scale: Scale) -> Result<Sequence, SynthError> {
    let side = match scale {
        Scale::Small => 128,
        Scale::Full => 256,
    };
    let path = vec![(0.0, 0.0), (shift_px, shift_px)];
    let mut s = Scene::new(name, side, side, 30.0, 2);
    s.moving_background(path.clone(), 16, speckle(s.seed(), SpeckleStyle::FINE))?;
    let description = format!(
        "Two {side}x{side} frames of a fine speckle; the whole image moves by \
         ({shift_px}, {shift_px}) px in frame 1 (band-limited Fourier shift). One 64x64 \
         region in the middle. Paper Table 2 single-shift test."
    );
    Ok(s.finish(
        description,
        vec![centred_roi(side, side, 64, 64)],
        vec![path],
    ))
}

pub(super) fn patch_half(scale: Scale) -> Result<Sequence, SynthError> {
    patch("patch-0.5", 0.5, scale)
}

pub(super) fn patch_twenty(scale: Scale) -> Result<Sequence, SynthError> {
    patch("patch-20", 20.0, scale)
}

pub(super) fn patch_half_u16(scale: Scale) -> Result<Sequence, SynthError> {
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
    let mut s = Scene::new(name, w, h, fps, len);
    let path = s.path(|t| (0.0, MTS_AMPLITUDE_PX * (TAU * MTS_FREQ_HZ * t).sin()));
    s.moving_background(path.clone(), 16, speckle(s.seed(), SpeckleStyle::FINE))?
        .noise(noise_sigma);
    let description = format!(
        "Paper's shaking-table (MTS) test: a speckle target filling the {w}x{h} frame \
         moves y = {MTS_AMPLITUDE_PX} px * sin(2 pi {MTS_FREQ_HZ} Hz t), {fps} fps, {len} \
         frames; one {roi_side}x{roi_side} region in the middle{}.",
        if noise_sigma > 0.0 {
            format!("; Gaussian noise sigma {noise_sigma} grey levels")
        } else {
            String::new()
        }
    );
    Ok(s.finish(
        description,
        vec![centred_roi(w, h, roi_side, roi_side)],
        vec![path],
    ))
}

pub(super) fn mts_sine(scale: Scale) -> Result<Sequence, SynthError> {
    mts("mts-sine", 0.0, scale)
}

pub(super) fn mts_sine_noise(scale: Scale) -> Result<Sequence, SynthError> {
    mts("mts-sine-noise", 2.0, scale)
}

// ---------------------------------------------------------------------------------------------
// free-fall

pub(super) fn free_fall(scale: Scale) -> Result<Sequence, SynthError> {
    // (frame w, frame h, frames, object core, acceleration px/s^2)
    let (w, h, len, core, accel) = match scale {
        Scale::Small => (72, 504, 9, (16, 8, 40, 40), 49_000.0),
        Scale::Full => (256, 1344, 25, (92, 16, 72, 72), 15_400.0),
    };
    let fps = 60.0;
    let mut s = Scene::new("free-fall", w, h, fps, len);
    let path = s.path(|t| (0.0, 0.5 * accel * t * t));
    let last_step = path[len - 1].1 - path[len - 2].1;
    let seed = s.seed();
    s.still_speckle_background()
        .object(core, path.clone(), speckle(seed, SpeckleStyle::FINE))?;
    let description = format!(
        "A {}x{} fine-speckle object falls from rest over a static coarse-speckle \
         background: y = a t^2 / 2 with a = {accel} px/s^2, {fps} fps, {len} frames, \
         {w}x{h} frame; the last step is {last_step:.1} px/frame. The region is the object \
         (inset {ROI_INSET_PX} px) in frame 0.",
        core.2, core.3
    );
    Ok(s.finish(description, vec![inset_roi(core)], vec![path]))
}

// ---------------------------------------------------------------------------------------------
// sine-brightness

pub(super) fn sine_brightness(scale: Scale) -> Result<Sequence, SynthError> {
    let (side, len) = match scale {
        Scale::Small => (128, 60),
        Scale::Full => (256, 360),
    };
    let fps = 30.0;
    let mut s = Scene::new("sine-brightness", side, side, fps, len);
    let path = s.path(|t| (10.0 * (TAU * 1.0 * t).sin(), 10.0 * (TAU * 0.5 * t).sin()));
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
    s.moving_background(path.clone(), 16, speckle(s.seed(), SpeckleStyle::FINE))?
        .gains(ramp(len, &nodes));
    let description = format!(
        "A speckle filling the {side}x{side} frame moves x = 10 px sin(2 pi 1 Hz t), \
         y = 10 px sin(2 pi 0.5 Hz t), {fps} fps, {len} frames, while the brightness of \
         the whole image ramps 1.0 -> 1.3 -> 1.0 -> 0.7 -> 1.0 (each ramp a quarter of the \
         sequence, 3 s at full scale). Speckle grey levels stay within 40..190, so +30 % \
         does not saturate. One 64x64 region in the middle."
    );
    Ok(s.finish(
        description,
        vec![centred_roi(side, side, 64, 64)],
        vec![path],
    ))
}

// ---------------------------------------------------------------------------------------------
// bricks-sine, photo-sine, brick-photo-sine

pub(super) fn bricks_sine(scale: Scale) -> Result<Sequence, SynthError> {
    let (side, len, amp_x, amp_y, roi_side) = match scale {
        Scale::Small => (128, 30, 40.0, 20.0, 32),
        Scale::Full => (256, 240, 72.0, 40.0, 64),
    };
    let (fps, freq) = (60.0, 0.5);
    let style = BrickStyle::default();
    let period = style.brick_w_px.max(2 * style.brick_h_px);
    let mut s = Scene::new("bricks-sine", side, side, fps, len);
    let path = s.path(|t| {
        let s = (TAU * freq * t).sin();
        (amp_x * s, amp_y * s)
    });
    let seed = s.seed();
    s.moving_background(
        path.clone(),
        period,
        Box::new(|cw: usize, ch: usize| -> Result<ImageF32, SynthError> {
            Ok(texture::bricks(cw, ch, seed, &style))
        }),
    )?;
    let description = format!(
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
    );
    Ok(s.finish(
        description,
        vec![centred_roi(side, side, roi_side, roi_side)],
        vec![path],
    ))
}

pub(super) fn photo_sine(scale: Scale) -> Result<Sequence, SynthError> {
    let (s, rois, path) = photo_scene("photo-sine", scale, 30, 300, |t| {
        (
            0.4 * (TAU * 2.0 * t).sin() + 4.0 * (TAU * 0.25 * t).sin(),
            0.25 * (TAU * 1.5 * t).sin() + 2.5 * (TAU * 0.4 * t).sin(),
        )
    })?;
    let (w, h, fps, len, n_rois) = (s.width(), s.height(), s.fps(), s.len(), rois.len());
    let description = format!(
        "A natural photograph (NASA astronaut portrait, public domain) filling the {w}x{h} \
         frame moves x = 0.4 px sin(2 pi 2 Hz t) + 4 px sin(2 pi 0.25 Hz t), y = 0.25 px \
         sin(2 pi 1.5 Hz t) + 2.5 px sin(2 pi 0.4 Hz t): sub-pixel and few-pixel motions \
         mixed, {fps} fps, {len} frames, {n_rois} region(s) (all share the same truth)."
    );
    Ok(s.finish_shared(description, rois, path))
}

pub(super) fn brick_photo_sine(scale: Scale) -> Result<Sequence, SynthError> {
    let (side, len, amp_x, amp_y, roi_side) = match scale {
        Scale::Small => (128, 30, 30.0, 6.0, 40),
        Scale::Full => (256, 240, 50.0, 10.0, 64),
    };
    let (fps, freq) = (60.0, 0.5);
    let mut s = Scene::new("brick-photo-sine", side, side, fps, len);
    let path = s.path(|t| {
        let s = (TAU * freq * t).sin();
        (amp_x * s, amp_y * s)
    });
    let bricks = texture::brick_photo()?;
    s.moving_background(path.clone(), 16, photo(&bricks, (256, 256)))?;
    let description = format!(
        "A real brick-wall photograph (CC0; bricks about 30 px wide, seen in perspective) \
         fills the {side}x{side} frame and moves x = {amp_x} px sin(2 pi {freq} Hz t), \
         y = {amp_y} px sin(2 pi {freq} Hz t), {fps} fps, {len} frames: a real periodic \
         texture moving more than one period. One {roi_side}x{roi_side} region in the \
         middle."
    );
    Ok(s.finish(
        description,
        vec![centred_roi(side, side, roi_side, roi_side)],
        vec![path],
    ))
}
