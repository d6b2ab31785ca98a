//! Light and the camera's processing: a sweeping shadow edge, auto-exposure jumps, JPEG with
//! sensor noise, and dusk.

use std::f64::consts::TAU;

use crate::synth::recipe::{photo_scene, steps};
use crate::synth::rng::SplitMix64;
use crate::synth::sequence::{Sequence, ShadowEdge};
use crate::synth::{Scale, SynthError};

pub(super) fn shadow_sweep(scale: Scale) -> Result<Sequence, SynthError> {
    let (mut s, rois, path) = photo_scene("shadow-sweep", scale, 40, 300, |t| {
        (
            6.0 * (TAU * 0.3 * t).sin() + 0.3 * (TAU * 2.1 * t).sin(),
            4.0 * (TAU * 0.45 * t).sin(),
        )
    })?;
    let (w, h, fps, len, n_rois) = (s.width(), s.height(), s.fps(), s.len(), rois.len());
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
    s.shadow(ShadowEdge {
        normal,
        pos_px,
        soft_px: soft,
        depth,
    });
    let description = format!(
        "The astronaut photograph filling the {w}x{h} frame moves x = 6 px sin(2 pi 0.3 Hz \
         t) + 0.3 px sin(2 pi 2.1 Hz t), y = 4 px sin(2 pi 0.45 Hz t) while a soft shadow \
         edge (20 degrees off vertical, {soft} px penumbra, {:.0} % darker inside) sweeps \
         across the whole frame and back at {speed:.1} px/frame: non-uniform lighting \
         inside the windows, not a global gain. {fps} fps, {len} frames, {n_rois} \
         region(s) with the same truth.",
        100.0 * depth
    );
    Ok(s.finish_shared(description, rois, path))
}

pub(super) fn exposure_steps(scale: Scale) -> Result<Sequence, SynthError> {
    let (mut s, rois, path) = photo_scene("exposure-steps", scale, 40, 300, |t| {
        (
            5.0 * (TAU * 0.4 * t).sin(),
            3.0 * (TAU * 0.25 * t).sin() + 0.3 * (TAU * 3.0 * t).sin(),
        )
    })?;
    let (w, h, fps, len, n_rois) = (s.width(), s.height(), s.fps(), s.len(), rois.len());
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
    s.gains(steps(len, &PLAN.map(|(f, g, _)| (at(f), g))))
        .gammas(steps(len, &PLAN.map(|(f, _, g)| (at(f), g))));
    let description = format!(
        "The astronaut photograph filling the {w}x{h} frame moves x = 5 px sin(2 pi 0.4 Hz \
         t), y = 3 px sin(2 pi 0.25 Hz t) + 0.3 px sin(2 pi 3 Hz t) while auto-exposure \
         jumps between frames: gain x0.5 to x2 (highlights clip at 255) and tone-curve \
         gamma 0.8 to 1.25, each setting held for {} frames. {fps} fps, {len} frames, \
         {n_rois} region(s) with the same truth.",
        at(0.08)
    );
    Ok(s.finish_shared(description, rois, path))
}

pub(super) fn jpeg_noise(scale: Scale) -> Result<Sequence, SynthError> {
    let (mut s, rois, path) = photo_scene("jpeg-noise", scale, 40, 300, |t| {
        (
            6.0 * (TAU * 0.3 * t).sin() + 0.4 * (TAU * 2.0 * t).sin(),
            4.0 * (TAU * 0.4 * t).sin() + 0.25 * (TAU * 1.5 * t).sin(),
        )
    })?;
    let (w, h, fps, len, n_rois) = (s.width(), s.height(), s.fps(), s.len(), rois.len());
    let mut g = SplitMix64::new(s.seed() ^ 9);
    let quality: Vec<u8> = (0..len).map(|_| g.uniform(60.0, 75.99) as u8).collect();
    s.noise(2.5).jpeg(quality);
    let description = format!(
        "The astronaut photograph filling the {w}x{h} frame moves x = 6 px sin(2 pi 0.3 Hz \
         t) + 0.4 px sin(2 pi 2 Hz t), y = 4 px sin(2 pi 0.4 Hz t) + 0.25 px sin(2 pi 1.5 \
         Hz t) with sensor noise (sigma 2.5 grey levels), and every frame is stored as a \
         baseline JPEG of quality 60 to 75 and decoded again, the way many cameras deliver \
         them (8x8 blocks, ringing, lost fine detail). {fps} fps, {len} frames, {n_rois} \
         region(s) with the same truth."
    );
    Ok(s.finish_shared(description, rois, path))
}

pub(super) fn dusk(scale: Scale) -> Result<Sequence, SynthError> {
    let (mut s, rois, path) = photo_scene("dusk", scale, 40, 300, |t| {
        (
            4.0 * (TAU * 0.35 * t).sin() + 0.3 * (TAU * 2.5 * t).sin(),
            3.0 * (TAU * 0.5 * t).sin(),
        )
    })?;
    let (w, h, fps, len, n_rois) = (s.width(), s.height(), s.fps(), s.len(), rois.len());
    // The light fades to 6 % over the sequence while the sensor noise stays.
    let gains = (0..len)
        .map(|k| 0.06f64.powf(k as f64 / (len - 1) as f64))
        .collect();
    s.gains(gains).noise(1.5);
    let description = format!(
        "The astronaut photograph filling the {w}x{h} frame moves x = 4 px sin(2 pi 0.35 \
         Hz t) + 0.3 px sin(2 pi 2.5 Hz t), y = 3 px sin(2 pi 0.5 Hz t) while the light \
         fades exponentially to 6 % (dusk) under constant sensor noise (sigma 1.5 grey \
         levels): the contrast falls until noise and 8-bit quantisation dominate. {fps} \
         fps, {len} frames, {n_rois} region(s) with the same truth."
    );
    Ok(s.finish_shared(description, rois, path))
}
