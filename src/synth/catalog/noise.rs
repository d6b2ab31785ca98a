//! Noise and compression on a texture the tracker was not developed on (a coarse speckle, not
//! the astronaut photograph): stronger H.264 than `h264`, gentler H.264 with long key-frame
//! intervals under a slow sub-pixel drift, a darker scene than `low-light`, and strong sensor
//! noise at normal contrast. For checking that the noise handling is general.

use std::f64::consts::TAU;

use crate::synth::recipe::{photo_layout, speckle, Path, Scene};
use crate::synth::sequence::Sequence;
use crate::synth::texture::SpeckleStyle;
use crate::synth::{Scale, SynthError};
use crate::track::Roi;

/// Coarse speckle (blobs of 3 to 7 px radius) within grey levels 60..200.
const COARSE: SpeckleStyle = SpeckleStyle {
    min_radius_px: 3.0,
    max_radius_px: 7.0,
    fill: 0.8,
    mean: 130.0,
    half_range: 70.0,
};

/// The coarse speckle filling the frame of [`photo_layout`], moving along `f(t)`.
fn speckle_scene(
    name: &'static str,
    scale: Scale,
    seed: u64,
    f: impl Fn(f64) -> (f64, f64),
) -> Result<(Scene, Vec<Roi>, Path), SynthError> {
    let (w, h, len, _, rois) = photo_layout(scale, 40, 240);
    let mut s = Scene::new(name, w, h, 30.0, len);
    let path = s.path(f);
    s.moving_background(path.clone(), 16, speckle(seed, COARSE))?;
    Ok((s, rois, path))
}

/// H.264 at CRF 28 with a key frame every 30 frames, sensor noise sigma 1.
pub(super) fn h264_crf28(scale: Scale) -> Result<Sequence, SynthError> {
    let (mut s, rois, path) = speckle_scene("h264-crf28", scale, 28, |t| {
        (
            3.5 * (TAU * 0.25 * t).sin() + 0.5 * (TAU * 1.3 * t).sin(),
            2.5 * (TAU * 0.55 * t).sin(),
        )
    })?;
    let (w, h, fps, len, n_rois) = (s.width(), s.height(), s.fps(), s.len(), rois.len());
    s.noise(1.0).h264(28, 30);
    let description = format!(
        "A coarse speckle (blobs of 3 to 7 px radius, grey levels 60 to 200) filling the \
         {w}x{h} frame moves x = 3.5 px sin(2 pi 0.25 Hz t) + 0.5 px sin(2 pi 1.3 Hz t), \
         y = 2.5 px sin(2 pi 0.55 Hz t) with sensor noise (sigma 1 grey level); `dispwatch \
         bench accuracy` encodes it as H.264 (libx264, CRF 28, yuv420p, a key frame every 30 \
         frames) and decodes it again before tracking. {fps} fps, {len} frames, {n_rois} \
         region(s) with the same truth."
    );
    Ok(s.finish_shared(description, rois, path))
}

/// A dark scene: the speckle spans about 0 to 10 grey levels, sensor noise sigma 1.
pub(super) fn dark_10(scale: Scale) -> Result<Sequence, SynthError> {
    let (mut s, rois, path) = speckle_scene("dark-10", scale, 10, |t| {
        (
            2.0 * (TAU * 0.4 * t).sin(),
            3.0 * (TAU * 0.3 * t).sin() + 0.4 * (TAU * 1.9 * t).sin(),
        )
    })?;
    let (w, h, fps, len, n_rois) = (s.width(), s.height(), s.fps(), s.len(), rois.len());
    s.gains(vec![10.0 / 200.0; len]).noise(1.0);
    let description = format!(
        "A coarse speckle filling the {w}x{h} frame moves x = 2 px sin(2 pi 0.4 Hz t), y = 3 \
         px sin(2 pi 0.3 Hz t) + 0.4 px sin(2 pi 1.9 Hz t) in a dark scene: scaled to span \
         about 0 to 10 grey levels, with sensor noise of sigma 1 grey level and 8-bit \
         quantisation. {fps} fps, {len} frames, {n_rois} region(s) with the same truth."
    );
    Ok(s.finish_shared(description, rois, path))
}

/// Strong sensor noise (sigma 3 grey levels) at normal contrast.
pub(super) fn noise_3(scale: Scale) -> Result<Sequence, SynthError> {
    let (mut s, rois, path) = speckle_scene("noise-3", scale, 3, |t| {
        (
            4.5 * (TAU * 0.2 * t).sin() + 0.3 * (TAU * 2.3 * t).sin(),
            1.5 * (TAU * 0.5 * t).sin(),
        )
    })?;
    let (w, h, fps, len, n_rois) = (s.width(), s.height(), s.fps(), s.len(), rois.len());
    s.noise(3.0);
    let description = format!(
        "A coarse speckle (grey levels 60 to 200) filling the {w}x{h} frame moves x = 4.5 px \
         sin(2 pi 0.2 Hz t) + 0.3 px sin(2 pi 2.3 Hz t), y = 1.5 px sin(2 pi 0.5 Hz t) with \
         strong sensor noise (sigma 3 grey levels). {fps} fps, {len} frames, {n_rois} \
         region(s) with the same truth."
    );
    Ok(s.finish_shared(description, rois, path))
}

/// H.264 at CRF 20 with a key frame every 120 frames under a slow sub-pixel drift: most frames
/// are copies of a key frame moved by less than a pixel, sensor noise sigma 1.5.
pub(super) fn h264_drift(scale: Scale) -> Result<Sequence, SynthError> {
    let (mut s, rois, path) = speckle_scene("h264-drift", scale, 20, |t| {
        (
            0.12 * t + 0.08 * (TAU * 0.4 * t).sin(),
            -0.07 * t + 0.05 * (TAU * 0.9 * t).sin(),
        )
    })?;
    let (w, h, fps, len, n_rois) = (s.width(), s.height(), s.fps(), s.len(), rois.len());
    s.noise(1.5).h264(20, 120);
    let description = format!(
        "A coarse speckle (grey levels 60 to 200) filling the {w}x{h} frame drifts slowly: x = \
         0.12 px/s t + 0.08 px sin(2 pi 0.4 Hz t), y = -0.07 px/s t + 0.05 px sin(2 pi 0.9 Hz \
         t), with sensor noise (sigma 1.5 grey levels); `dispwatch bench accuracy` encodes it \
         as H.264 (libx264, CRF 20, yuv420p, a key frame every 120 frames) and decodes it \
         again before tracking. {fps} fps, {len} frames, {n_rois} region(s) with the same \
         truth."
    );
    Ok(s.finish_shared(description, rois, path))
}

/// Settles in steps: one second's step of `(0.35, -0.2)` px done in 0.2 s (smoothstep), held
/// for the rest of the second, with a 0.03 px sway in y at 0.3 Hz.
fn steps_and_holds(t: f64) -> (f64, f64) {
    let n = t.floor();
    let u = ((t - n) / 0.2).clamp(0.0, 1.0);
    let s = n + u * u * (3.0 - 2.0 * u);
    (0.35 * s, -0.2 * s + 0.03 * (TAU * 0.3 * t).sin())
}

/// H.264 as an IP camera's main stream might send it (CRF 25, a key frame every 50 frames)
/// of a fine speckle settling in steps and holding between them: the copies made
/// while it holds carry whatever the last moving frames' motion vectors left.
pub(super) fn h264_ip(scale: Scale) -> Result<Sequence, SynthError> {
    let (w, h, len, _, rois) = photo_layout(scale, 40, 240);
    let mut s = Scene::new("h264-ip", w, h, 30.0, len);
    let path = s.path(steps_and_holds);
    s.moving_background(path.clone(), 16, speckle(25, SpeckleStyle::FINE))?;
    let (fps, n_rois) = (s.fps(), rois.len());
    s.noise(1.0).h264(25, 50);
    let description = format!(
        "A fine speckle filling the {w}x{h} frame settles in steps: each second it \
         moves by (0.35, -0.2) px within 0.2 s (smoothstep) and holds still for the rest of \
         the second, with a 0.03 px sway in y (sin(2 pi 0.3 Hz t)); sensor noise sigma 1 \
         grey level. `dispwatch bench accuracy` encodes it as H.264 (libx264, CRF 25, \
         yuv420p, a key frame every 50 frames, libx264's default B-frames) and decodes it \
         again before tracking. {fps} fps, {len} frames, {n_rois} region(s) with the same \
         truth."
    );
    Ok(s.finish_shared(description, rois, path))
}

/// A dark fine speckle (about 5 to 25 grey levels, noise sigma 2) swaying and stepping: for
/// checking the low-light handling on another texture and motion than `low-light`'s.
pub(super) fn dark_step(scale: Scale) -> Result<Sequence, SynthError> {
    // A sway, and a step of (2.5, -1.5) px from one frame to the next at 1 s.
    let f = |t: f64| {
        let step = if t >= 1.0 { 1.0 } else { 0.0 };
        (
            1.5 * (TAU * 0.35 * t).sin() + 2.5 * step,
            2.0 * (TAU * 0.25 * t).sin() - 1.5 * step,
        )
    };
    let (w, h, len, _, rois) = photo_layout(scale, 40, 240);
    let mut s = Scene::new("dark-step", w, h, 30.0, len);
    let path = s.path(f);
    s.moving_background(path.clone(), 16, speckle(41, SpeckleStyle::FINE))?;
    let (fps, n_rois) = (s.fps(), rois.len());
    s.gains(vec![25.0 / 190.0; len]).noise(2.0);
    let description = format!(
        "A fine speckle (blobs of 2 to 4 px radius) filling the {w}x{h} frame sways x = 1.5 \
         px sin(2 pi 0.35 Hz t), y = 2 px sin(2 pi 0.25 Hz t) and steps by (2.5, -1.5) px \
         from one frame to the next at 1 s, in a dark scene: scaled to span about 5 to 25 \
         grey levels, with sensor noise of sigma 2 grey levels and 8-bit quantisation. {fps} \
         fps, {len} frames, {n_rois} region(s) with the same truth."
    );
    Ok(s.finish_shared(description, rois, path))
}
