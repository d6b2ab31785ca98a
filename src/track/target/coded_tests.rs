//! Inter-coded frames (H.264 and its kin): every target gets the dense fit of its whole
//! region, which averages the blocks' own errors over every pixel once (docs/tracker.md,
//! "What the H.264 error is made of"). The frames here are coded in Rust: each 8 px block of
//! a P frame is the texture moved by the block's own rounded vector (off by up to 1/8 px per
//! axis, independently from block to block and frame to frame) plus a block offset, so no
//! ffmpeg is needed.
#![allow(clippy::unwrap_used)] // Tests may panic on failure.

use super::TargetTracker;
use crate::track::image::ImageF32;
use crate::track::rng::SplitMix64;
use crate::track::testscene::Texture;
use crate::track::{Frame, Roi, TrackParams};

const W: usize = 128;
const BLOCK: usize = 8;

/// `tex` moved by `(dx, dy)`, each `BLOCK` px block moved further by its own error (uniform
/// within 1/8 px per axis) and raised by its own offset (uniform within 1.5 grey), 8-bit.
/// `coded = false`: the exact picture.
fn frame(tex: &Texture, dx: f64, dy: f64, coded: bool, rng: &mut SplitMix64) -> Frame {
    let mut img = ImageF32::new(W, W);
    let mut u = || rng.uniform(-1.0, 1.0);
    for by in (0..W).step_by(BLOCK) {
        for bx in (0..W).step_by(BLOCK) {
            let (ex, ey, dc) = if coded {
                (u() / 8.0, u() / 8.0, 1.5 * u())
            } else {
                (0.0, 0.0, 0.0)
            };
            for y in by..by + BLOCK {
                for x in bx..bx + BLOCK {
                    let v = tex.at(x as f64 - dx - ex, y as f64 - dy - ey) + dc;
                    img.set(x, y, v as f32);
                }
            }
        }
    }
    Frame::from_f32_u8(&img)
}

fn coded_params() -> TrackParams {
    TrackParams {
        inter_coded: true,
        ..TrackParams::default()
    }
}

#[test]
fn an_inter_coded_target_gets_the_dense_fit_and_a_raw_one_does_not() {
    let tex = Texture::new(3, 40, 0.8);
    let mut rng = SplitMix64::new(1);
    let f0 = frame(&tex, 0.0, 0.0, false, &mut rng);
    let roi = Roi {
        x: 28,
        y: 28,
        w: 72,
        h: 72,
    };
    let raw = TargetTracker::new(&f0, roi, &TrackParams::default()).unwrap();
    assert!(raw.dense.is_none(), "a clean raw region gets no dense fit");
    let coded = TargetTracker::new(&f0, roi, &coded_params()).unwrap();
    assert!(
        coded.dense.is_some(),
        "an inter-coded region gets the dense fit"
    );
    // The windows are those of the raw setup: only the refinement is added.
    assert_eq!(raw.points(), coded.points());
    // Non-iterative methods have no dense fit, coded or not.
    let lk = TrackParams {
        inter_coded: true,
        ..TrackParams::for_method(crate::track::Method::Pyramid)
    };
    assert!(TargetTracker::new(&f0, roi, &lk).unwrap().dense.is_none());
}

#[test]
fn the_dense_fit_averages_block_errors_better_than_the_windows() {
    // The same target on the same coded frames, with and without the dense fit, over three
    // textures.
    let roi = Roi {
        x: 28,
        y: 28,
        w: 72,
        h: 72,
    };
    let p = coded_params();
    let mut e2 = [0.0f64; 2];
    let mut count = 0usize;
    for seed in [11u64, 12, 13] {
        let tex = Texture::new(seed, 40, 0.8);
        let mut rng = SplitMix64::new(seed);
        let f0 = frame(&tex, 0.0, 0.0, false, &mut rng);
        let mut with = TargetTracker::new(&f0, roi, &p).unwrap();
        let mut without = TargetTracker::new(&f0, roi, &p).unwrap();
        without.dense = None;
        let mut own = [0.0f64; 2];
        for k in 1..=40 {
            let t = k as f64;
            let truth = (1.3 * (0.31 * t).sin(), 0.9 * (0.23 * t).cos() - 0.9);
            let f = frame(&tex, truth.0, truth.1, true, &mut rng);
            for (i, tr) in [&mut with, &mut without].into_iter().enumerate() {
                let m = tr.track(&f).unwrap();
                own[i] += (m.dx_px - truth.0).powi(2) + (m.dy_px - truth.1).powi(2);
            }
            count += 1;
        }
        eprintln!(
            "texture {seed}: dense {:.4} px, windows {:.4} px RMS",
            (own[0] / 40.0).sqrt(),
            (own[1] / 40.0).sqrt()
        );
        e2[0] += own[0];
        e2[1] += own[1];
    }
    let n = count as f64;
    let (dense, windows) = ((e2[0] / n).sqrt(), (e2[1] / n).sqrt());
    eprintln!("coded blocks: dense {dense:.4} px, windows {windows:.4} px RMS");
    assert!(
        dense < 0.9 * windows,
        "dense {dense:.4} px vs windows {windows:.4} px"
    );
}
