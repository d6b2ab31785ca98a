//! Sequences with known vibration modes, for the vibration analysis (`crate::vibration`):
//! a free decay of two modes, and the response of two modes to white-noise excitation.
//!
//! The whole frame is a fine speckle moving vertically along the modal displacement (a deck
//! seen side-on), with Gaussian sensor noise of 1 grey level so that the tracker has a real
//! noise floor. The modes are exact:
//! - **free decay** (`modal-free-decay`): the response to an impact at `t = 0`,
//!   `y(t) = sum_i A_i exp(-zeta_i w_i t) sin(w_i sqrt(1 - zeta_i^2) t)` (zero at frame 0, as
//!   every catalogue truth is); modes 1.8 Hz / 5.2 Hz, damping 1 % / 2 %, amplitudes 1 px /
//!   0.3 px.
//! - **random excitation** (`modal-random`): each mode is the impulse-invariant resonator
//!   `y[n] = 2 r cos(w_d T) y[n-1] - r^2 y[n-2] + e[n]`, `r = exp(-zeta w T)`, driven by
//!   white Gaussian `e`, whose poles are exactly the mode's (`exp((-zeta w +- i w_d) T)`),
//!   scaled to its RMS: 1.8 Hz and 5.2 Hz, both 2 % damped, 0.3 px and 0.05 px RMS. The value at
//!   frame 0 is subtracted (a constant offset).
//!
//! In the catalogue `Scale::Small` keeps the unit-test size (60 frames); `Scale::Full` is the
//! real record (60 s and 120 s at 30 fps). [`free_decay`] and [`random_response`] build any size
//! and length, for the end-to-end tests.

use std::f64::consts::TAU;

use super::rng::SplitMix64;
use super::scene::{Content, Layer};
use super::sequence::{BitDepth, Sequence};
use super::spectrum::Spectrum;
use super::texture::{self, SpeckleStyle};
use super::{Scale, SynthError};
use crate::track::template::fft_len;
use crate::track::Roi;

/// One mode of a generated sequence.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModeSpec {
    /// Undamped natural frequency, Hz.
    pub frequency_hz: f64,
    /// Damping ratio (fraction of critical).
    pub damping: f64,
    /// Free decay: the amplitude of the impulse response, px. Random: the RMS, px.
    pub amplitude_px: f64,
}

/// The free-decay modes of `modal-free-decay`.
pub const FREE_DECAY_MODES: [ModeSpec; 2] = [
    ModeSpec {
        frequency_hz: 1.8,
        damping: 0.01,
        amplitude_px: 1.0,
    },
    ModeSpec {
        frequency_hz: 5.2,
        damping: 0.02,
        amplitude_px: 0.3,
    },
];

/// The modes of `modal-random` (amplitudes are RMS).
pub const RANDOM_MODES: [ModeSpec; 2] = [
    ModeSpec {
        frequency_hz: 1.8,
        damping: 0.02,
        amplitude_px: 0.3,
    },
    ModeSpec {
        frequency_hz: 5.2,
        damping: 0.02,
        amplitude_px: 0.05,
    },
];

/// Sensor noise of the modal sequences, grey levels.
pub const NOISE_SIGMA: f32 = 1.0;

/// Free decay (impulse response) of `modes` at `len` frames of `fps`, px.
pub fn free_decay_path(modes: &[ModeSpec], fps: f64, len: usize) -> Vec<f64> {
    (0..len)
        .map(|k| {
            let t = k as f64 / fps;
            modes
                .iter()
                .map(|m| {
                    let w = TAU * m.frequency_hz;
                    let wd = w * (1.0 - m.damping * m.damping).sqrt();
                    m.amplitude_px * (-m.damping * w * t).exp() * (wd * t).sin()
                })
                .sum()
        })
        .collect()
}

/// White-noise response of `modes` (each scaled to its RMS over the record), seeded; the value
/// at frame 0 is subtracted.
pub fn random_path(modes: &[ModeSpec], fps: f64, len: usize, seed: u64) -> Vec<f64> {
    let mut rng = SplitMix64::new(seed);
    let mut total = vec![0.0; len];
    for m in modes {
        let w = TAU * m.frequency_hz;
        let a = m.damping * w;
        let wd = w * (1.0 - m.damping * m.damping).sqrt();
        let r = (-a / fps).exp();
        let (c1, c2) = (2.0 * r * (wd / fps).cos(), -r * r);
        // Start in the stationary state: run 20 decay times first.
        let warm = (20.0 * fps / a).ceil() as usize;
        let (mut y1, mut y2) = (0.0, 0.0);
        let mut y = Vec::with_capacity(len);
        for k in 0..warm + len {
            let v = c1 * y1 + c2 * y2 + rng.normal_pair().0;
            y2 = y1;
            y1 = v;
            if k >= warm {
                y.push(v);
            }
        }
        let mean = y.iter().sum::<f64>() / len.max(1) as f64;
        let rms = (y.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / len.max(1) as f64).sqrt();
        let s = if rms > 0.0 { m.amplitude_px / rms } else { 0.0 };
        for (t, v) in total.iter_mut().zip(&y) {
            *t += s * v;
        }
    }
    let y0 = total.first().copied().unwrap_or(0.0);
    total.iter_mut().for_each(|v| *v -= y0);
    total
}

/// A `side` x `side` frame of speckle moving vertically along `path_y_px`, one centred target
/// of `side / 2`.
fn speckle_sequence(
    name: &'static str,
    description: String,
    side: usize,
    fps: f64,
    path_y_px: Vec<f64>,
) -> Result<Sequence, SynthError> {
    speckle_sequence_seeded(name, description, side, fps, path_y_px, 0)
}

/// [`speckle_sequence`] whose sensor noise (and texture) also depends on `extra_seed` (0 = the
/// catalogue's).
fn speckle_sequence_seeded(
    name: &'static str,
    description: String,
    side: usize,
    fps: f64,
    path_y_px: Vec<f64>,
    extra_seed: u64,
) -> Result<Sequence, SynthError> {
    let len = path_y_px.len();
    if len == 0 || side < 48 {
        return Err(SynthError::BadSequence {
            name: name.to_string(),
            reason: format!("{len} frames of {side} px: need frames and at least 48 px"),
        });
    }
    let path: Vec<(f64, f64)> = path_y_px.iter().map(|&y| (0.0, y)).collect();
    let my = path_y_px.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let guard = 32;
    let cw = fft_len(side + 2 * guard, 8);
    let ch = fft_len(side + 2 * (my.ceil() as usize + guard), 8);
    let seed = name.bytes().fold(0xCBF2_9CE4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01B3)
    }) ^ extra_seed.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    let canvas = texture::speckle(cw, ch, seed, &SpeckleStyle::FINE);
    let layer = Layer {
        content: Content::Texture {
            spectrum: Spectrum::new(&canvas, Some(0.5)),
            origin_px: (-(((cw - side) / 2) as i64), -(((ch - side) / 2) as i64)),
        },
        mask: None,
        path_px: path.clone(),
        blur_px: Vec::new(),
    };
    let roi_side = (side / 2) as u32;
    let at = (side as u32 - roi_side) / 2;
    Ok(Sequence {
        name,
        description,
        width: side,
        height: side,
        fps,
        len,
        rois: vec![Roi {
            x: at,
            y: at,
            w: roi_side,
            h: roi_side,
        }],
        reference_roi: None,
        truth_px: vec![path],
        camera_px: vec![(0.0, 0.0); len],
        occluders: Vec::new(),
        gains: vec![1.0; len],
        gammas: vec![1.0; len],
        shadow: None,
        rotation_rad: vec![0.0; len],
        zoom: vec![1.0; len],
        jpeg_quality: vec![0; len],
        noise_sigma: NOISE_SIGMA,
        bit_depth: BitDepth::U8,
        seed,
        layers: vec![layer],
        spins: Vec::new(),
        h264: None,
    })
}

fn describe(kind: &str, modes: &[ModeSpec], side: usize, fps: f64, len: usize) -> String {
    let m: Vec<String> = modes
        .iter()
        .map(|m| {
            format!(
                "{} Hz / {} % / {} px",
                m.frequency_hz,
                100.0 * m.damping,
                m.amplitude_px
            )
        })
        .collect();
    format!(
        "{kind} of two modes (frequency / damping / amplitude: {}) moving a {side}x{side} \
         speckle vertically, {fps} fps, {len} frames ({:.0} s), sensor noise {NOISE_SIGMA} grey \
         level; one centred target.",
        m.join(", "),
        len as f64 / fps
    )
}

/// `modal-free-decay` at any size and length.
pub fn free_decay(side: usize, fps: f64, len: usize) -> Result<Sequence, SynthError> {
    let path = free_decay_path(&FREE_DECAY_MODES, fps, len);
    let d = describe(
        "Free decay (impulse response)",
        &FREE_DECAY_MODES,
        side,
        fps,
        len,
    );
    speckle_sequence("modal-free-decay", d, side, fps, path)
}

/// `modal-random` at any size and length; `seed` picks the excitation.
pub fn random_response(
    side: usize,
    fps: f64,
    len: usize,
    seed: u64,
) -> Result<Sequence, SynthError> {
    let path = random_path(&RANDOM_MODES, fps, len, seed);
    let d = describe(
        "White-noise response (amplitudes RMS)",
        &RANDOM_MODES,
        side,
        fps,
        len,
    );
    speckle_sequence("modal-random", d, side, fps, path)
}

/// The same speckle standing still (only sensor noise moves it): what a mode detector must
/// find nothing in. `seed` picks the noise.
pub fn still(side: usize, fps: f64, len: usize, seed: u64) -> Result<Sequence, SynthError> {
    let d = format!(
        "A still {side}x{side} speckle, {fps} fps, {len} frames, sensor noise {NOISE_SIGMA} grey \
         level: no mode."
    );
    speckle_sequence_seeded("modal-still", d, side, fps, vec![0.0; len], seed)
}

/// Catalogue builder of `modal-free-decay`.
pub(super) fn free_decay_scaled(scale: Scale) -> Result<Sequence, SynthError> {
    match scale {
        Scale::Small => free_decay(96, 30.0, 60),
        Scale::Full => free_decay(160, 30.0, 1800),
    }
}

/// Catalogue builder of `modal-random`.
pub(super) fn random_scaled(scale: Scale) -> Result<Sequence, SynthError> {
    match scale {
        Scale::Small => random_response(96, 30.0, 60, 15),
        Scale::Full => random_response(160, 30.0, 3600, 15),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_have_the_stated_modes() {
        let p = free_decay_path(&FREE_DECAY_MODES, 30.0, 1800);
        assert_eq!(p[0], 0.0);
        let peak = p.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        assert!((0.9..1.3).contains(&peak), "{peak}");
        let r = random_path(&RANDOM_MODES, 30.0, 3600, 15);
        assert_eq!(r[0], 0.0);
        let m = r.iter().sum::<f64>() / r.len() as f64;
        let rms = (r.iter().map(|v| (v - m).powi(2)).sum::<f64>() / r.len() as f64).sqrt();
        let want = (0.3f64 * 0.3 + 0.05 * 0.05).sqrt();
        // The two modes are independent: their RMS add in quadrature, up to their correlation
        // over a finite record.
        assert!((rms / want - 1.0).abs() < 0.05, "{rms}");
        assert_ne!(r, random_path(&RANDOM_MODES, 30.0, 3600, 16));
    }

    #[test]
    fn catalogue_names_build() {
        for n in ["modal-free-decay", "modal-random"] {
            let s = super::super::build(n, Scale::Small).unwrap();
            assert_eq!(s.len(), 60);
        }
    }
}
