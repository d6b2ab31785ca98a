//! Inter-coded frames with a reference region: the camera's estimate carries the motion
//! vectors' rounding of the reference region's blocks, which need not be the target's. The
//! frames are coded in Rust: the whole picture moves with the camera, and the target's and the
//! reference region's surroundings are each off by their own common error within 1/8 px per
//! axis (what one rounded vector per region does), new in every frame.
#![allow(clippy::unwrap_used)] // Tests may panic on failure.

use super::Tracker;
use crate::track::image::ImageF32;
use crate::track::rng::SplitMix64;
use crate::track::testscene::Texture;
use crate::track::{Frame, Roi, TrackParams};

const W: usize = 256;
const H: usize = 160;
const TARGET: Roi = Roi {
    x: 28,
    y: 44,
    w: 72,
    h: 72,
};
const REFERENCE: Roi = Roi {
    x: 160,
    y: 48,
    w: 64,
    h: 64,
};
/// Pixels left of this column take the target's error, the rest the reference region's.
const SPLIT_X: usize = 130;

/// `tex` moved by the camera's `shift`, the left part further by `e_t` and the right part by
/// `e_r`, 8-bit.
fn frame(tex: &Texture, shift: (f64, f64), e_t: (f64, f64), e_r: (f64, f64)) -> Frame {
    let mut img = ImageF32::new(W, H);
    for y in 0..H {
        for x in 0..W {
            let e = if x < SPLIT_X { e_t } else { e_r };
            let v = tex.at(x as f64 - shift.0 - e.0, y as f64 - shift.1 - e.1);
            img.set(x, y, v as f32);
        }
    }
    Frame::from_f32_u8(&img)
}

/// Measured RMS error (px, radial) over RMS claimed sigma of the static target seen through a
/// shaking camera, `frames` frames.
fn calibration(params: &TrackParams, seed: u64, frames: usize) -> (f64, f64) {
    let tex = Texture::new(seed, 40, 0.8);
    let mut rng = SplitMix64::new(seed ^ 0x5eed);
    let f0 = frame(&tex, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0));
    let mut tr = Tracker::new(&f0, &[TARGET], Some(REFERENCE), params).unwrap();
    let (mut e2, mut s2, mut n) = (0.0f64, 0.0f64, 0usize);
    let mut q = || (rng.uniform(-0.125, 0.125), rng.uniform(-0.125, 0.125));
    for k in 1..=frames {
        let t = k as f64;
        let shift = (2.0 * (0.9 * t).sin(), 1.5 * (1.7 * t + 0.4).sin());
        let (e_t, e_r) = (q(), q());
        let out = tr.track(&frame(&tex, shift, e_t, e_r)).unwrap();
        let s = &out[0];
        // The target is static: its displacement after the camera is removed is its error.
        e2 += s.dx_px * s.dx_px + s.dy_px * s.dy_px;
        s2 += s.sigma_px * s.sigma_px;
        n += 1;
    }
    ((e2 / n as f64).sqrt(), (s2 / n as f64).sqrt())
}

#[test]
fn the_cameras_codec_term_keeps_the_sigma_of_a_corrected_target_calibrated() {
    let coded = TrackParams {
        inter_coded: true,
        ..TrackParams::default()
    };
    let (mut e2, mut s2) = (0.0, 0.0);
    for seed in [3u64, 4] {
        let (e, s) = calibration(&coded, seed, 40);
        eprintln!(
            "texture {seed}: error {e:.4} px RMS, sigma {s:.4} px RMS, ratio {:.2}",
            e / s
        );
        e2 += e * e;
        s2 += s * s;
    }
    let ratio = (e2 / s2).sqrt();
    // The error is the difference of two independent roundings: 1/8 / sqrt(3) per axis each,
    // 0.144 px radial. Without the camera's term the claim is the target's alone (0.102 px):
    // measured / claimed 1.4.
    let expected = 2f64.sqrt() * (2.0 * (0.125f64 / 3f64.sqrt()).powi(2)).sqrt();
    let measured = (e2 / 2.0).sqrt();
    assert!(
        (measured - expected).abs() < 0.3 * expected,
        "the frames are not what this test means: {measured:.4} px RMS, expected about {expected:.4}"
    );
    assert!(
        (0.6..=1.2).contains(&ratio),
        "measured / claimed sigma {ratio:.2}: the camera's codec term is missing or too large"
    );
}

#[test]
fn raw_frames_get_no_codec_term_from_the_camera() {
    // The same shaking camera without coding errors: the claimed sigma stays the measurement's
    // own, far below the vector quantum, and the samples are ok.
    let tex = Texture::new(5, 40, 0.8);
    let f0 = frame(&tex, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0));
    let mut tr = Tracker::new(&f0, &[TARGET], Some(REFERENCE), &TrackParams::default()).unwrap();
    for k in 1..=10 {
        let t = k as f64;
        let shift = (2.0 * (0.9 * t).sin(), 1.5 * (1.7 * t + 0.4).sin());
        let out = tr
            .track(&frame(&tex, shift, (0.0, 0.0), (0.0, 0.0)))
            .unwrap();
        let s = &out[0];
        assert!(s.sigma_px < 0.03, "frame {k}: sigma {:.4}", s.sigma_px);
        assert_eq!(s.status, crate::track::Status::Ok, "frame {k}");
    }
}

#[test]
fn codec_blocks_give_the_least_squares_roll_error_of_their_roundings() {
    use super::CodecBlocks;
    // A 64 px region on the 16 px grid: 16 whole blocks at +-8 and +-24 px from its centre,
    // sum r^2 = 16 * 640 px^2, so one block's rounding `t` becomes `t r / sqrt(10240)` at `r`.
    let aligned = CodecBlocks::new(&[Roi {
        x: 32,
        y: 16,
        w: 64,
        h: 64,
    }]);
    assert!((aligned.centroid.0 - 64.0).abs() < 1e-12 && (aligned.centroid.1 - 48.0).abs() < 1e-12);
    let at = (64.0 + 300.0, 48.0);
    let want = 0.1 * 300.0 / 10240f64.sqrt();
    assert!((aligned.roll_zoom_px(at, 0.1) - want).abs() < 1e-12);
    // At the centroid, nothing; one block alone pins no roll, so it makes none.
    assert_eq!(aligned.roll_zoom_px((64.0, 48.0), 0.1), 0.0);
    let one = CodecBlocks::new(&[Roi {
        x: 16,
        y: 16,
        w: 16,
        h: 16,
    }]);
    assert_eq!(one.roll_zoom_px((500.0, 500.0), 0.1), 0.0);
    // Two regions far apart pin the roll better than one of them; a region off the grid
    // (partial blocks weigh less) still gives a finite figure centred on the region.
    let pair = CodecBlocks::new(&[
        Roi {
            x: 32,
            y: 16,
            w: 64,
            h: 64,
        },
        Roi {
            x: 432,
            y: 16,
            w: 64,
            h: 64,
        },
    ]);
    assert!(pair.roll_zoom_px(at, 0.1) < 0.2 * aligned.roll_zoom_px(at, 0.1));
    let off = CodecBlocks::new(&[Roi {
        x: 37,
        y: 21,
        w: 50,
        h: 42,
    }]);
    assert!((off.centroid.0 - 62.0).abs() < 1e-9 && (off.centroid.1 - 42.0).abs() < 1e-9);
    assert!(off.roll_zoom_px(at, 0.1).is_finite() && off.roll_zoom_px(at, 0.1) > want);
    assert_eq!(CodecBlocks::new(&[]).roll_zoom_px(at, 0.1), 0.0);
}
