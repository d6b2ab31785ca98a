//! Noise: the tracker's noise estimate on frames with known added noise, and honest
//! uncertainties on noisy sequences (ok samples within 0.1 px; the claimed sigma within a
//! factor 1.5 of the measured error).
#![allow(clippy::unwrap_used)] // Tests may panic on failure.

mod child;

use dispwatch::cmd::bench_accuracy::delivered_frames;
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

/// The first `n` frames of `seq` as the tracker would see them: H.264 sequences go through
/// ffmpeg and back (each round trip in its own temporary folder).
fn delivered(seq: &synth::Sequence, n: usize) -> Vec<dispwatch::track::Frame> {
    delivered_frames(seq).unwrap().into_iter().take(n).collect()
}

/// The defaults, told that H.264 sequences are inter-coded (as the source reports it).
fn params_for(seq: &synth::Sequence) -> TrackParams {
    TrackParams {
        inter_coded: seq.h264().is_some(),
        ..TrackParams::default()
    }
}

/// RMS error, RMS claimed sigma, ok samples, ok samples more than 0.1 px off.
fn calibration(name: &str, frames: usize) -> (f64, f64, usize, usize) {
    let seq = synth::build(name, Scale::Full).unwrap();
    let frames = delivered(&seq, frames);
    let p = params_for(&seq);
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

/// The goal of issue 18 item 4 under H.264: at most 1 % of ok samples more than 0.1 px off,
/// on CRF 23, 28 and 20 (slow drift), the IP-camera baseline stream (`h264-ip`) and a rolling
/// camera seen through a reference region (`h264-roll`). The
/// tracker knows the frames are inter-coded, and each sample's sigma carries the quarter-pel
/// rounding of the motion vectors for the target's recent motion (docs/tracker.md, "Noise").
/// That bound is the codec's worst case: the coded residual corrects part of it, more at low
/// CRF, so the claimed sigma may be up to 2.5 times the measured error (CRF 23 reads 2.0),
/// never too small by more than 1.5.
#[test]
fn h264_ok_samples_are_within_0_1_px() {
    if !child::require_tools(&["ffmpeg"]) {
        return;
    }
    for name in H264_SEQUENCES {
        let (rms, sigma, ok, off) = calibration(name, 120);
        eprintln!(
            "{name}: measured {rms:.4} px RMS, claimed {sigma:.4} px ({:.2}), {off} of {ok} ok off",
            rms / sigma
        );
        assert!(
            off as f64 <= 0.01 * ok as f64,
            "{name}: {off} of {ok} ok samples more than 0.1 px off"
        );
        assert!(
            (1.0 / 2.5..=1.5).contains(&(rms / sigma)),
            "{name}: measured {rms:.4} px RMS, claimed {sigma:.4} px"
        );
        let (_, _, worst) = ok_errors(name, 120);
        assert!(
            worst <= 0.1 + 0.05,
            "{name}: an ok sample {worst:.3} px off"
        );
    }
}

/// Raw frames keep today's sigma: the codec term is only for inter-coded sources.
#[test]
fn the_codec_term_only_applies_to_inter_coded_frames() {
    let seq = synth::build("noise-3", Scale::Small).unwrap();
    let frames = delivered(&seq, 40);
    let sig = |inter: bool| {
        let p = TrackParams {
            inter_coded: inter,
            ..TrackParams::default()
        };
        let mut tr = Tracker::new(&frames[0], seq.rois(), seq.reference_roi(), &p).unwrap();
        let mut s2 = Vec::new();
        for f in &frames[1..] {
            for s in tr.track(f).unwrap() {
                s2.push(s.sigma_px);
            }
        }
        s2
    };
    let (raw, inter) = (sig(false), sig(true));
    let default = TrackParams::default();
    assert!(!default.inter_coded);
    // noise-3 moves by up to 0.1 px a frame: the inter-coded sigma is larger, by at least
    // the bound in most frames; never smaller.
    let mut larger = 0;
    for (r, i) in raw.iter().zip(&inter) {
        assert!(i >= r, "{i} < {r}");
        larger += (*i > r.hypot(0.05)) as usize;
    }
    assert!(2 * larger > raw.len(), "{larger} of {}", raw.len());
}

const H264_SEQUENCES: [&str; 5] = ["h264", "h264-crf28", "h264-drift", "h264-ip", "h264-roll"];

/// Ok samples: how many, how many more than 0.1 px off, and the largest error among them.
fn ok_errors(name: &str, frames: usize) -> (usize, usize, f64) {
    let seq = synth::build(name, Scale::Full).unwrap();
    let frames = delivered(&seq, frames);
    let p = params_for(&seq);
    let mut tr = Tracker::new(&frames[0], seq.rois(), seq.reference_roi(), &p).unwrap();
    let (mut ok, mut off, mut worst) = (0usize, 0usize, 0.0f64);
    for (k, f) in frames.iter().enumerate().skip(1) {
        for s in tr.track(f).unwrap() {
            if s.status != Status::Ok {
                continue;
            }
            let (tx, ty) = seq.truth(k, s.target);
            let e = (s.dx_px - tx).hypot(s.dy_px - ty);
            ok += 1;
            off += (e > 0.1) as usize;
            worst = worst.max(e);
        }
    }
    (ok, off, worst)
}
