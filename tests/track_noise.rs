//! Noise: the tracker's noise estimate on frames with known added noise, and honest
//! uncertainties on noisy sequences (ok samples within 0.1 px; the claimed sigma within a
//! factor 1.5 of the measured error).
#![allow(clippy::unwrap_used)] // Tests may panic on failure.

use dispwatch::synth::{self, Scale};
use dispwatch::track::noise::noise_sigma;
use dispwatch::track::{ImageF32, Status, TrackParams, Tracker};

#[test]
fn noise_estimate_matches_the_added_sensor_noise() {
    let mut buf = Vec::new();
    for name in ["mts-sine-noise", "noise-3", "jpeg-noise"] {
        let seq = synth::build(name, Scale::Small).unwrap();
        let added = seq.noise_sigma() as f64;
        assert!(added > 0.0, "{name}");
        let f = seq.frame(3);
        let mut img = ImageF32::default();
        f.read_region(0, 0, f.width(), f.height(), &mut img);
        let est = noise_sigma(&img, 1, &mut buf);
        if name == "jpeg-noise" {
            // JPEG removes much of the noise: the estimate sees what is left, less than added.
            assert!(
                est < added && est > 0.1,
                "{name}: added {added}, estimated {est}"
            );
        } else {
            // 8-bit rounding adds 1/12 grey² of its own.
            let expect = (added * added + 1.0 / 12.0).sqrt();
            assert!(
                (est / expect - 1.0).abs() < 0.15,
                "{name}: added {added}, estimated {est}"
            );
        }
    }
}

/// RMS error, RMS claimed sigma, ok samples, ok samples more than 0.1 px off.
fn calibration(name: &str, frames: usize) -> (f64, f64, usize, usize) {
    let seq = synth::build(name, Scale::Full).unwrap();
    let frames: Vec<_> = seq.frames().take(frames).collect();
    let p = TrackParams::default();
    let mut tr = Tracker::new(&frames[0], seq.rois(), seq.reference_roi(), &p).unwrap();
    let (mut e2, mut s2, mut n, mut ok, mut off) = (0.0, 0.0, 0usize, 0usize, 0usize);
    for (k, f) in frames.iter().enumerate().skip(1) {
        for s in tr.track(f).unwrap() {
            if s.status == Status::Lost {
                continue;
            }
            let (tx, ty) = seq.truth(k, s.target);
            let e = (s.dx_px - tx).hypot(s.dy_px - ty);
            assert!(s.sigma_px.is_finite(), "{name} frame {k}");
            e2 += e * e;
            s2 += s.sigma_px * s.sigma_px;
            n += 1;
            if s.status == Status::Ok {
                ok += 1;
                off += (e > 0.1) as usize;
            }
        }
    }
    assert!(n > 0, "{name}: nothing measured");
    ((e2 / n as f64).sqrt(), (s2 / n as f64).sqrt(), ok, off)
}

/// On the Full sequences (the Small ones' 40 px regions crowd their windows so that the
/// scatter figure, magnified by the windows' correlation, makes sigma about 1.7 times too
/// large: pessimistic, which is the safe side, but not what this checks).
#[test]
fn sigma_is_honest_under_strong_noise() {
    for name in ["noise-3", "mts-sine-noise"] {
        let (rms, sigma, ok, off) = calibration(name, 120);
        let ratio = rms / sigma;
        assert!(
            (1.0 / 1.5..=1.5).contains(&ratio),
            "{name}: measured {rms:.4} px RMS, claimed {sigma:.4} px"
        );
        assert_eq!(
            off, 0,
            "{name}: {off} of {ok} ok samples more than 0.1 px off"
        );
    }
}
