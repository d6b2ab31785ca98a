#![allow(clippy::unwrap_used)] // Tests may panic on failure.

use super::*;
use crate::synth::{build, Scale};
use crate::track::{Status, TargetTracker, TrackParams, Tracker};

#[test]
fn the_noise_gain_is_what_white_noise_puts_into_the_gradient() {
    // Unit white noise through smoothing, prefilter and spline derivative: the variance of
    // the gradient matches the impulse response's sum of squares.
    for sigma in [0.7f32, 1.0, 1.5] {
        let n = 160;
        let mut g = crate::track::rng::SplitMix64::new(7);
        let mut img = ImageF32::new(n, n);
        for v in img.data_mut() {
            *v = g.normal_pair().0 as f32;
        }
        let c = smoothed_coefficients(&img, sigma);
        let (mut s, mut m) = (0.0, 0.0);
        for y in 20..n - 20 {
            for x in 20..n - 20 {
                s += spline_gradient(&c, x, y).0.powi(2);
                m += 1.0;
            }
        }
        let (measured, model) = (s / m, noise_gain(sigma));
        assert!(
            (measured / model - 1.0).abs() < 0.08,
            "sigma {sigma}: measured {measured}, model {model}"
        );
    }
}

#[test]
fn only_a_noise_limited_target_gets_the_dense_fit() {
    let p = TrackParams::default();
    for (name, dense) in [
        ("dark-step", true),
        ("dark-10", true),
        ("mts-sine", false),
        ("photo-sine", false),
    ] {
        let seq = build(name, Scale::Full).unwrap();
        let f0 = seq.frame(0);
        for roi in seq.rois() {
            let t = TargetTracker::new(&f0, *roi, &p).unwrap();
            assert_eq!(t.dense.is_some(), dense, "{name}");
            if let Some(d) = &t.dense {
                // The smoothing chosen is the candidate with the least predicted error.
                let var = |f: f32| {
                    figures(&f0, *roi, f, seq.noise_sigma() as f64)
                        .and_then(|g| g.predicted_var())
                        .unwrap()
                };
                let best = var(d.smooth_px);
                assert!(SMOOTH_FACTORS.iter().all(|f| var(*f) >= best), "{name}");
                // The prediction is near the Cramer-Rao floor of a 72 px region at this
                // noise, 0.03 to 0.09 px (docs/tracker.md).
                let sd = best.sqrt() * seq.noise_sigma() as f64;
                assert!((0.02..0.1).contains(&sd), "{name}: {sd}");
            }
        }
    }
}

/// RMS error, RMS claimed sigma, ok share and ok samples off by more than 0.1 px of the
/// defaults over `name` at full scale.
fn score(name: &str) -> (f64, f64, f64, usize) {
    let seq = build(name, Scale::Full).unwrap();
    let p = TrackParams::default();
    let f0 = seq.frame(0);
    let mut tr = Tracker::new(&f0, seq.rois(), seq.reference_roi(), &p).unwrap();
    let (mut e2, mut s2, mut n, mut ok, mut off, mut all) = (0.0, 0.0, 0usize, 0, 0, 0);
    for k in 1..seq.len() {
        for s in tr.track(&seq.frame(k)).unwrap() {
            all += 1;
            if s.status == Status::Lost {
                continue;
            }
            let (tx, ty) = seq.truth(k, s.target);
            let e = (s.dx_px - tx).hypot(s.dy_px - ty);
            e2 += e * e;
            s2 += s.sigma_px.powi(2);
            n += 1;
            if s.status == Status::Ok {
                ok += 1;
                off += (e > 0.1) as usize;
            }
        }
    }
    let n = n.max(1) as f64;
    (
        (e2 / n).sqrt(),
        (s2 / n).sqrt(),
        ok as f64 / all.max(1) as f64,
        off,
    )
}

#[test]
fn the_dense_fit_claims_an_honest_sigma_in_low_light() {
    for name in ["dark-step", "low-light", "dark-10"] {
        let (rms, claimed, ok, off) = score(name);
        eprintln!(
            "{name}: RMS {rms:.4} px, claimed {claimed:.4} px, {:.1} % ok, {off} ok off",
            100.0 * ok
        );
        assert_eq!(off, 0, "{name}: ok samples off by > 0.1 px");
        let ratio = rms / claimed;
        assert!(
            (1.0 / 1.5..=1.5).contains(&ratio),
            "{name}: measured / claimed {ratio:.2}"
        );
    }
}

#[test]
fn the_dense_fit_is_closer_to_the_truth_than_the_windows() {
    // The same targets tracked with and without the dense fit, every frame at full scale.
    let p = TrackParams::default();
    for name in ["dark-step", "low-light", "dark-10"] {
        let seq = build(name, Scale::Full).unwrap();
        let f0 = seq.frame(0);
        let mut e2 = [0.0f64; 2];
        for (t, roi) in seq.rois().iter().enumerate() {
            let mut with = TargetTracker::new(&f0, *roi, &p).unwrap();
            let mut without = TargetTracker::new(&f0, *roi, &p).unwrap();
            without.dense = None;
            for k in 1..seq.len() {
                let f = seq.frame(k);
                let truth = seq.truth(k, t);
                for (i, tr) in [&mut with, &mut without].into_iter().enumerate() {
                    let m = tr.track(&f).unwrap();
                    e2[i] += (m.dx_px - truth.0).powi(2) + (m.dy_px - truth.1).powi(2);
                }
            }
        }
        let n = ((seq.len() - 1) * seq.rois().len()) as f64;
        let (dense, windows) = ((e2[0] / n).sqrt(), (e2[1] / n).sqrt());
        eprintln!("{name}: dense {dense:.4} px, windows {windows:.4} px RMS");
        assert!(
            dense < windows,
            "{name}: dense {dense} vs windows {windows}"
        );
    }
}
