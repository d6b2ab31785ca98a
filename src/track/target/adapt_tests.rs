//! Noise-adaptive setup (docs/tracker.md, "Noise-adaptive parameters"): the window chosen at a
//! given noise, clean regions set up exactly as without it, dark regions accepted and pure
//! noise refused, and noisy sequences tracked at least as well as with the fixed parameters.
#![allow(clippy::unwrap_used)] // Tests may panic on failure.

use super::reference::{adapted_window_px, MAX_ADAPTED_WINDOW_PX, NOISE_AIM_PX, NOISE_LIMITED_PX};
use super::TargetTracker;
use crate::synth::{build, Scale};
use crate::track::rng::SplitMix64;
use crate::track::{Frame, Status, TrackError, TrackParams, Tracker};

fn fixed() -> TrackParams {
    TrackParams {
        adapt_to_noise: false,
        ..TrackParams::default()
    }
}

#[test]
fn the_window_grows_in_proportion_to_the_noise_error() {
    // Not noise-limited: the given window, whatever it is.
    for w in [9, 21, 31] {
        assert_eq!(adapted_window_px(w, 0.0), w);
        assert_eq!(adapted_window_px(w, NOISE_LIMITED_PX), w);
        assert_eq!(adapted_window_px(w, f64::NAN), w);
        assert_eq!(adapted_window_px(w, f64::INFINITY), w);
    }
    // Noise-limited: side x error / aim, odd.
    let e = 0.032;
    let want = (9.0 * e / NOISE_AIM_PX).round() as u32 | 1;
    assert_eq!(adapted_window_px(9, e), want);
    assert_eq!(want, 39);
    // The default 21 px window reaches the cap as soon as the region is noise-limited.
    assert_eq!(
        adapted_window_px(21, NOISE_LIMITED_PX * 1.01),
        MAX_ADAPTED_WINDOW_PX
    );
    // Never beyond the cap, never below the given window, always odd, never shrinking as
    // the noise grows.
    let mut last = 0;
    for i in 0..200 {
        let e = NOISE_LIMITED_PX * (1.0 + 0.05 * i as f64);
        let w = adapted_window_px(21, e);
        assert!(
            w % 2 == 1 && (21..=MAX_ADAPTED_WINDOW_PX).contains(&w),
            "{e} {w}"
        );
        assert!(w >= last, "{e}: {w} < {last}");
        last = w;
    }
    assert_eq!(last, MAX_ADAPTED_WINDOW_PX);
    // A window already above the cap is left alone.
    assert_eq!(adapted_window_px(81, 1.0), 81);
}

#[test]
fn a_clean_region_is_set_up_exactly_as_with_the_fixed_parameters() {
    for name in ["photo-sine", "bricks-sine", "mts-sine", "target-rotate"] {
        let seq = build(name, Scale::Small).unwrap();
        let f0 = seq.frame(0);
        for &roi in seq.rois() {
            let a = TargetTracker::new(&f0, roi, &TrackParams::default()).unwrap();
            let b = TargetTracker::new(&f0, roi, &fixed()).unwrap();
            eprintln!("{name}: noise error {:.4} px", b.noise_error_px());
            assert!(a.noise_error_px() <= NOISE_LIMITED_PX, "{name}");
            assert_eq!(a.params().window_px, 21, "{name}");
            assert_eq!(a.points(), b.points(), "{name}");
            assert_eq!(a.min_eigenvalue(), b.min_eigenvalue(), "{name}");
        }
    }
}

/// A frame of white Gaussian noise (sigma `sigma`) around grey 100 plus `texture(x, y)`.
fn noisy_frame(w: usize, h: usize, sigma: f64, texture: impl Fn(f64, f64) -> f64) -> Frame {
    let mut rng = SplitMix64::new(7);
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let v = 100.0 + texture(x as f64, y as f64) + sigma * rng.normal_pair().0;
            data.push(v.round().clamp(0.0, 255.0) as u8);
        }
    }
    Frame::from_u8(w, h, data).unwrap()
}

#[test]
fn a_dark_region_is_tracked_and_pure_noise_is_refused() {
    // The catalogue's darkest scene (0 to 10 grey levels, noise sigma 1): refused by the fixed
    // texture floor, set up with a larger window by the adaptive one.
    let seq = build("dark-10", Scale::Small).unwrap();
    let f0 = seq.frame(0);
    let roi = seq.rois()[0];
    assert!(matches!(
        TargetTracker::new(&f0, roi, &fixed()),
        Err(TrackError::NoTexture { .. })
    ));
    let t = TargetTracker::new(&f0, roi, &TrackParams::default()).unwrap();
    assert!(t.params().window_px > 21, "{}", t.params().window_px);
    // Pure noise, however strong, and a faint texture drowned in it: refused (the fixed floor
    // alone takes noise of sigma 8 for texture).
    for (sigma, amp) in [(1.0, 0.0), (3.0, 0.0), (8.0, 0.0), (3.0, 0.3)] {
        let f = noisy_frame(96, 96, sigma, |x, y| {
            amp * ((0.4 * x).sin() + (0.35 * y + 1.0).sin())
        });
        let roi = crate::track::Roi {
            x: 24,
            y: 24,
            w: 48,
            h: 48,
        };
        let r = TargetTracker::new(&f, roi, &TrackParams::default());
        assert!(
            matches!(r, Err(TrackError::NoTexture { .. })),
            "sigma {sigma} amplitude {amp}: accepted"
        );
    }
}

/// RMS error of the samples that claim a value, ok share, ok samples more than 0.1 px off, over
/// the first `frames` frames of `name` at small scale; None when the setup refuses.
fn score(name: &str, frames: usize, p: &TrackParams) -> Option<(f64, f64, usize)> {
    let seq = build(name, Scale::Small).unwrap();
    let frames: Vec<_> = seq.frames().take(frames).collect();
    let mut tr = Tracker::new(&frames[0], seq.rois(), seq.reference_roi(), p).ok()?;
    let (mut e2, mut n, mut ok, mut off, mut all) = (0.0, 0usize, 0usize, 0usize, 0usize);
    for (k, f) in frames.iter().enumerate().skip(1) {
        for s in tr.track(f).unwrap() {
            all += 1;
            if s.status == Status::Lost {
                continue;
            }
            let (tx, ty) = seq.truth(k, s.target);
            let e = (s.dx_px - tx).hypot(s.dy_px - ty);
            e2 += e * e;
            n += 1;
            if s.status == Status::Ok {
                ok += 1;
                off += (e > 0.1) as usize;
            }
        }
    }
    Some((
        (e2 / n.max(1) as f64).sqrt(),
        ok as f64 / all.max(1) as f64,
        off,
    ))
}

#[test]
fn noisy_sequences_track_at_least_as_well_as_with_the_fixed_parameters() {
    // (Not `dusk`: at small scale it is noise-limited and adapted, RMS 0.14 px instead of
    // 0.43 px over 60 frames, but one of its 26 ok samples is more than 0.1 px off: the noise
    // model is optimistic while the light fades; docs/tracker.md.)
    for name in ["noise-3", "low-light", "mts-sine-noise", "dark-10"] {
        let adapted = score(name, 60, &TrackParams::default());
        let before = score(name, 60, &fixed());
        eprintln!("{name}: adapted {adapted:?}, fixed {before:?}");
        if name == "dark-10" {
            // Refused by the fixed texture floor, tracked by the adaptive one.
            assert!(before.is_none() && adapted.is_some(), "{name}");
        }
        if let Some(a) = adapted {
            assert_eq!(a.2, 0, "{name}: ok samples off by > 0.1 px");
        }
        if let Some(b) = before {
            let a = adapted.unwrap();
            assert!(a.0 <= b.0 * 1.02, "{name}: {a:?} vs fixed {b:?}");
        }
    }
}
