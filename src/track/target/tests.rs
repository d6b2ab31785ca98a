//! The target tracker end to end on generated scenes.
#![allow(clippy::unwrap_used)] // Tests may panic on failure.

use super::{Measurement, Status, TargetTracker};
use crate::track::image::ImageF32;
use crate::track::testscene::Texture;
use crate::track::{
    FeatureKind, Frame, Gradient, Interp, Method, Roi, TrackError, TrackParams, Tracker,
};

/// Tracks `frames` (with the truth per frame) and returns (rms, max error, ok share).
fn run(
    frames: &[(Frame, (f64, f64))],
    roi: Roi,
    p: &TrackParams,
) -> (f64, f64, f64, Vec<Measurement>) {
    let mut t = TargetTracker::new(&frames[0].0, roi, p).unwrap();
    let (mut se, mut mx, mut ok) = (0.0, 0.0f64, 0usize);
    let mut ms = Vec::new();
    for (f, (tx, ty)) in &frames[1..] {
        let m = t.track(f).unwrap();
        let e = ((m.dx_px - tx).powi(2) + (m.dy_px - ty).powi(2)).sqrt();
        se += e * e;
        mx = mx.max(e);
        ok += (m.status == Status::Ok) as usize;
        ms.push(m);
    }
    let n = (frames.len() - 1) as f64;
    ((se / n).sqrt(), mx, ok as f64 / n, ms)
}

fn sine_frames(n: usize, amp: f64, noise: f64, gain_ramp: f64) -> Vec<(Frame, (f64, f64))> {
    let tex = Texture::new(7, 60, 0.9);
    (0..n)
        .map(|k| {
            let t = k as f64 / 60.0;
            let d = (
                0.3 * amp * (std::f64::consts::TAU * 0.5 * t).sin(),
                amp * (std::f64::consts::TAU * 0.5 * t).sin(),
            );
            let g = 1.0 + gain_ramp * (k as f64 / n as f64);
            (tex.frame(160, 160, d.0, d.1, g, noise, k as u64), d)
        })
        .collect()
}

fn two(d: (f64, f64), gain: f64) -> Vec<(Frame, (f64, f64))> {
    let tex = Texture::new(3, 60, 0.9);
    vec![
        (tex.frame(160, 160, 0.0, 0.0, 1.0, 0.0, 0), (0.0, 0.0)),
        (tex.frame(160, 160, d.0, d.1, gain, 0.0, 1), d),
    ]
}

const ROI: Roi = Roi {
    x: 48,
    y: 48,
    w: 64,
    h: 64,
};

#[test]
fn zero_motion_gives_zero() {
    let tex = Texture::new(5, 60, 0.9);
    let f = tex.frame(160, 160, 0.0, 0.0, 1.0, 0.0, 0);
    let frames: Vec<_> = (0..4).map(|_| (f.clone(), (0.0, 0.0))).collect();
    for m in [
        Method::Lk,
        Method::Pyramid,
        Method::Warp,
        Method::PyramidWarp,
    ] {
        let p = TrackParams {
            method: m,
            ..Default::default()
        };
        let (rms, _, ok, _) = run(&frames, ROI, &p);
        assert!(rms < 1e-4, "{m}: {rms}");
        assert_eq!(ok, 1.0, "{m}");
    }
}

#[test]
fn half_pixel_shift_comes_back() {
    let frames = two((0.5, 0.5), 1.0);
    let p = TrackParams::default();
    let (rms, _, ok, _) = run(&frames, ROI, &p);
    assert!(rms < 0.003 && ok == 1.0, "pyramid-warp {rms}");
    let lk = TrackParams::for_method(Method::Lk);
    let (rms, _, _, _) = run(&frames, ROI, &lk);
    assert!(rms < 0.003, "lk {rms}");
}

#[test]
fn twenty_pixels_needs_the_pyramid_and_one_level_lk_says_so() {
    let frames = two((20.0, 20.0), 1.0);
    let (rms, _, ok, _) = run(&frames, ROI, &TrackParams::default());
    assert!(rms < 0.01 && ok == 1.0, "{rms}");
    let lk = TrackParams {
        method: Method::Lk,
        reacquire: false,
        ..Default::default()
    };
    let (rms, _, ok, ms) = run(&frames, ROI, &lk);
    // Traditional LK cannot reach 20 px; it must not claim it did.
    assert!(rms > 1.0, "{rms}");
    assert!(ok == 0.0, "{:?}", ms[0]);
    // With re-acquisition, even the one-level solver gets there.
    let lk = TrackParams {
        method: Method::Lk,
        ..Default::default()
    };
    let (rms, _, _, _) = run(&frames, ROI, &lk);
    assert!(rms < 0.05, "{rms}");
}

#[test]
fn a_sine_through_a_brightness_ramp_stays_accurate() {
    let frames = sine_frames(60, 12.0, 0.0, 0.3);
    let roi = Roi {
        x: 40,
        y: 40,
        w: 80,
        h: 80,
    };
    let (rms, max, ok, _) = run(&frames, roi, &TrackParams::default());
    assert!(
        rms < 0.005 && max < 0.01 && ok == 1.0,
        "rms {rms} max {max} ok {ok}"
    );
}

#[test]
fn brightness_gain_does_not_break_it() {
    for g in [0.7, 1.3] {
        let frames = two((1.7, -2.2), g);
        let (rms, _, ok, _) = run(&frames, ROI, &TrackParams::default());
        assert!(rms < 0.005 && ok == 1.0, "gain {g}: {rms}");
    }
}

#[test]
fn every_gradient_and_interpolation_tracks_a_shift() {
    let frames = two((3.3, -1.6), 1.0);
    for &g in Gradient::ALL {
        for &i in Interp::ALL {
            let p = TrackParams {
                gradient: g,
                interp: i,
                ..Default::default()
            };
            let (rms, _, _, _) = run(&frames, ROI, &p);
            assert!(rms < 0.03, "{g} {i}: {rms}");
        }
    }
    for m in [Method::Template, Method::TemplateSsd] {
        let p = TrackParams {
            method: m,
            ..Default::default()
        };
        let (rms, _, _, _) = run(&frames, ROI, &p);
        assert!(rms < 0.2, "{m}: {rms}");
    }
}

#[test]
fn every_feature_kind_finds_points() {
    for &k in FeatureKind::ALL {
        let frames = two((2.0, 1.0), 1.0);
        let p = TrackParams {
            features: k,
            ..Default::default()
        };
        let (rms, _, _, _) = run(&frames, ROI, &p);
        assert!(rms < 0.01, "{k}: {rms}");
    }
}

#[test]
fn low_texture_is_rejected() {
    let mut img = ImageF32::new(100, 100);
    img.data_mut().fill(128.0);
    // A faint ramp and 1-level dither: nothing trackable.
    for y in 0..100 {
        for x in 0..100 {
            img.set(
                x,
                y,
                128.0 + 0.01 * x as f32 + ((x * 7 + y * 13) % 2) as f32,
            );
        }
    }
    let f = Frame::from_f32_u8(&img);
    let roi = Roi {
        x: 30,
        y: 30,
        w: 40,
        h: 40,
    };
    let e = TargetTracker::new(&f, roi, &TrackParams::default()).err();
    assert!(matches!(e, Some(TrackError::NoTexture { .. })), "{e:?}");
}

#[test]
fn occluded_target_is_lost_then_found_again() {
    let tex = Texture::new(9, 60, 0.9);
    let mut frames = Vec::new();
    for k in 0..8 {
        let d = (0.4 * k as f64, -0.25 * k as f64);
        let mut f = tex.frame(160, 160, d.0, d.1, 1.0, 0.0, k).to_f32();
        if (3..5).contains(&k) {
            // A flat board covers the whole target.
            for y in 30..130 {
                for x in 30..130 {
                    f.set(x, y, 90.0);
                }
            }
        }
        frames.push((Frame::from_f32_u8(&f), d));
    }
    let mut t = TargetTracker::new(&frames[0].0, ROI, &TrackParams::default()).unwrap();
    for (k, (f, d)) in frames.iter().enumerate().skip(1) {
        let m = t.track(f).unwrap();
        if (3..5).contains(&k) {
            assert_eq!(m.status, Status::Lost, "frame {k}: {m:?}");
        } else {
            assert_eq!(m.status, Status::Ok, "frame {k}: {m:?}");
            let e = ((m.dx_px - d.0).powi(2) + (m.dy_px - d.1).powi(2)).sqrt();
            assert!(e < 0.01, "frame {k}: error {e}");
        }
    }
}

/// A periodic target hidden for long (a truck in front of a checkerboard marker for 50
/// frames) and found again where it was: that is where the motion says it is (a still
/// target does not go a period while hidden), so it is ok again at once, not doubted for the
/// rest of the run.
#[test]
fn a_periodic_target_hidden_for_long_is_ok_again_where_it_was() {
    let board = crate::synth::texture::checkerboard(160, 160, 14.0, 35.0, 215.0);
    let mut t =
        TargetTracker::new(&Frame::from_f32_u8(&board), ROI, &TrackParams::default()).unwrap();
    assert!(!t.alias_lags_px().is_empty(), "a checkerboard has aliases");
    for k in 1..70u64 {
        let mut f = board.clone();
        let hidden = (5..55).contains(&k);
        if hidden {
            for y in 0..160 {
                for x in 0..160 {
                    f.set(x, y, 90.0);
                }
            }
        }
        let m = t.track(&Frame::from_f32_u8(&f)).unwrap();
        if hidden {
            assert_eq!(m.status, Status::Lost, "frame {k}: {m:?}");
        } else {
            assert_eq!(m.status, Status::Ok, "frame {k}: {m:?}");
            assert!(m.dx_px.hypot(m.dy_px) < 0.01, "frame {k}: {m:?}");
        }
    }
}

/// The same marker with only the region and its surroundings hidden (frames 5-14): the
/// search finds the checkerboard again outside the cover, periods away (56 px), where it
/// correlates as well as in place. Nothing but the motion can tell a checkerboard's periods
/// apart (they match to within 0.001 in frame 0), and it did not vouch for that one: the
/// target is not ok there, nor after the cover is gone (it stays a period off, in doubt).
#[test]
fn a_periodic_target_found_periods_away_is_never_ok_there() {
    let board = crate::synth::texture::checkerboard(160, 160, 14.0, 35.0, 215.0);
    for method in [Method::PyramidWarp, Method::Pyramid, Method::Template] {
        let p = TrackParams::for_method(method);
        let mut t = TargetTracker::new(&Frame::from_f32_u8(&board), ROI, &p).unwrap();
        let mut far = 0;
        for k in 1..30u64 {
            let mut f = board.clone();
            if (5..15).contains(&k) {
                for y in 30..130 {
                    for x in 30..130 {
                        f.set(x, y, 90.0);
                    }
                }
            }
            let m = t.track(&Frame::from_f32_u8(&f)).unwrap();
            let e = m.dx_px.hypot(m.dy_px);
            // (The template method cannot tell the board's periods apart even in place: it
            // is suspect throughout.)
            if k < 5 && method != Method::Template {
                assert_eq!(m.status, Status::Ok, "{method:?} frame {k}: {m:?}");
            }
            if m.status != Status::Lost && e > 10.0 {
                far += 1;
                // It says why: the period.
                assert!(
                    m.quality.doubts.contains(crate::track::Doubts::PERIOD),
                    "{method:?} frame {k}: {m:?}"
                );
            }
            assert_eq!(m.status, m.quality.doubts.status(), "{method:?} frame {k}");
            assert!(
                m.status != Status::Ok || e < 0.01,
                "{method:?} frame {k}: {m:?}"
            );
        }
        assert!(
            far > 0,
            "{method:?}: the board was never found periods away"
        );
        eprintln!("{method:?}: {far} samples found periods away");
    }
}

#[test]
fn a_sudden_jump_is_reacquired() {
    let tex = Texture::new(4, 60, 0.9);
    let truth = [
        (0.0, 0.0),
        (0.5, 0.3),
        (1.0, 0.6),
        (41.0, -37.0),
        (41.5, -37.2),
    ];
    let frames: Vec<_> = truth
        .iter()
        .enumerate()
        .map(|(k, &d)| (tex.frame(220, 220, d.0, d.1, 1.0, 0.0, k as u64), d))
        .collect();
    let roi = Roi {
        x: 80,
        y: 80,
        w: 60,
        h: 60,
    };
    let (rms, _, ok, ms) = run(&frames, roi, &TrackParams::default());
    assert!(rms < 0.01 && ok == 1.0, "{rms} {ms:?}");
}

#[test]
fn results_are_deterministic() {
    let frames = two((2.3, 4.1), 1.0);
    let a = run(&frames, ROI, &TrackParams::default()).3;
    let b = run(&frames, ROI, &TrackParams::default()).3;
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
}

#[test]
fn reference_region_removes_camera_shake() {
    // Target and background both move with the camera; the target moves 1.5 px more in x.
    let tex = Texture::new(6, 60, 0.9);
    let shake = [(0.0, 0.0), (2.1, -1.3), (-1.7, 2.4)];
    let mut frames = Vec::new();
    for (k, s) in shake.iter().enumerate() {
        let mut img = tex.frame(200, 120, s.0, s.1, 1.0, 0.0, 0).to_f32();
        let own = if k == 0 { 0.0 } else { 1.5 };
        let moved = tex.frame(200, 120, s.0 + own, s.1, 1.0, 0.0, 0).to_f32();
        for y in 20..100 {
            for x in 110..190 {
                img.set(x, y, moved.get(x, y));
            }
        }
        frames.push(Frame::from_f32_u8(&img));
    }
    let target = Roi {
        x: 125,
        y: 35,
        w: 50,
        h: 50,
    };
    let reference = Roi {
        x: 15,
        y: 30,
        w: 60,
        h: 60,
    };
    let mut tr = Tracker::new(
        &frames[0],
        &[target],
        Some(reference),
        &TrackParams::default(),
    )
    .unwrap();
    for f in &frames[1..] {
        let s = &tr.track(f).unwrap()[0];
        assert!(
            (s.dx_px - 1.5).abs() < 0.01 && s.dy_px.abs() < 0.01,
            "{s:?}"
        );
        assert_eq!(s.status, Status::Ok);
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(12))]
    #[test]
    fn a_known_shift_comes_back(dx in -6.0f64..6.0, dy in -6.0f64..6.0) {
        let frames = two((dx, dy), 1.0);
        let (rms, _, ok, _) = run(&frames, ROI, &TrackParams::default());
        proptest::prop_assert!(rms < 0.005 && ok == 1.0, "({dx}, {dy}): {rms}");
    }
}
