//! The single-step and template methods' ok: within `ok_error_px` at three standard errors,
//! as the default's (docs/tracker.md, "Every method's sigma").
#![allow(clippy::unwrap_used)] // Tests may panic on failure.

use crate::synth::{build, Scale};
use crate::track::{Method, Status, TrackParams, Tracker};

/// Tracks the first `frames` frames of `name` at `scale` with `method`: (RMS error, RMS of
/// the claimed sigma, ok samples, ok samples more than 0.1 px off), lost samples left out.
fn run(name: &str, scale: Scale, method: Method, frames: usize) -> (f64, f64, usize, usize) {
    let p = TrackParams {
        method,
        ..TrackParams::default()
    };
    run_with(name, scale, &p, frames)
}

/// [`run`] with any parameters.
fn run_with(name: &str, scale: Scale, p: &TrackParams, frames: usize) -> (f64, f64, usize, usize) {
    let method = p.method;
    let seq = build(name, scale).unwrap();
    let frames: Vec<_> = seq.frames().take(frames).collect();
    let mut tr = Tracker::new(&frames[0], seq.rois(), seq.reference_roi(), p).unwrap();
    let (mut e2, mut s2, mut n, mut ok, mut off) = (0.0, 0.0, 0usize, 0usize, 0usize);
    for (k, f) in frames.iter().enumerate().skip(1) {
        for s in tr.track(f).unwrap() {
            if s.status == Status::Lost {
                continue;
            }
            let (tx, ty) = seq.truth(k, s.target);
            let e = (s.dx_px - tx).hypot(s.dy_px - ty);
            assert!(
                s.sigma_px > 0.0,
                "{name} {method} frame {k}: sigma {}",
                s.sigma_px
            );
            e2 += e * e;
            s2 += s.sigma_px * s.sigma_px;
            n += 1;
            if s.status == Status::Ok {
                ok += 1;
                if e > 0.1 {
                    off += 1;
                }
            }
        }
    }
    let n = n.max(1) as f64;
    ((e2 / n).sqrt(), (s2 / n).sqrt(), ok, off)
}

/// The template match's ok meant only a correlation of 0.9: on `dusk` (small) 85 % of its
/// ok samples were more than 0.1 px off, on `photo-sine` 39 %, on `target-rotate` 16 %. Its
/// sub-pixel fit's bias and the frame's noise are now its sigma, and ok needs 3 sigma within
/// 0.1 px; the claimed sigma of the ZNCC match follows the error within issue 18's factor 1.5
/// either way. (Within 2 while the interpolation's own loss of correlation was the setup's
/// mean over the sub-pixel fractions: `photo-sine` claimed 1.7x its error, 0.59.)
#[test]
fn a_template_match_is_ok_only_when_its_sigma_says_so() {
    for (name, scale, frames) in [
        ("dusk", Scale::Small, 40),
        ("photo-sine", Scale::Full, 60),
        ("target-rotate", Scale::Full, 60),
        ("low-light", Scale::Full, 60),
        ("shake", Scale::Full, 60),
    ] {
        for method in [Method::Template, Method::TemplateSsd] {
            let (rms, sigma, ok, off) = run(name, scale, method, frames);
            eprintln!(
                "{name} {method}: RMS {rms:.4} px, sigma {sigma:.4} (ratio {:.2}), ok {ok}, off {off}",
                rms / sigma
            );
            assert_eq!(
                off, 0,
                "{name} {method}: {off} of {ok} ok samples > 0.1 px off"
            );
            // (SSD is not gain-invariant: under a lighting change it matches elsewhere,
            // 10 px off on `dusk`, which no sub-pixel figure describes; it is suspect there.)
            let ratio = rms / sigma;
            // (On `target-rotate` the turn is a model error a translation-only match
            // cannot describe: counted as noise would be, its lost correlation claimed
            // 0.017 px for 0.071 measured and 14 ok samples were off; at what the setup's
            // turn and zoom trials cost per loss, 0.066.)
            if method == Method::Template {
                assert!(
                    (1.0 / 1.5..=1.5).contains(&ratio),
                    "{name} {method}: measured / claimed {ratio:.2}"
                );
            }
        }
    }
}

/// One linearisation (`lk`, and `pyramid` per level) is not converged when the start was
/// far: on `free-fall` 9 % of `lk`'s ok samples were more than 0.1 px off, on `shake` 8 %.
/// The step one more linearisation would take now counts in the sigma.
#[test]
fn a_single_step_result_counts_what_it_did_not_converge() {
    for (name, method) in [
        ("free-fall", Method::Lk),
        ("free-fall", Method::Pyramid),
        ("shake", Method::Lk),
        ("shake-rotate", Method::Lk),
    ] {
        let (rms, sigma, ok, off) = run(name, Scale::Full, method, 80);
        eprintln!("{name} {method}: RMS {rms:.4} px, sigma {sigma:.4}, ok {ok}, off {off}");
        assert_eq!(
            off, 0,
            "{name} {method}: {off} of {ok} ok samples > 0.1 px off"
        );
        assert!(ok > 0, "{name} {method}: nothing ok");
    }
}

/// The setup's two figures: the noise part follows the frames' noise (about in proportion),
/// the sub-pixel bias does not depend on it much, and a smoother texture (lower
/// frequencies: a flatter correlation peak) has the larger bias.
#[test]
fn the_setup_measures_the_bias_and_the_noise_of_the_match() {
    use crate::track::testscene::Texture;
    use crate::track::{Roi, TargetTracker};
    let roi = Roi {
        x: 40,
        y: 40,
        w: 48,
        h: 48,
    };
    let p = TrackParams {
        method: Method::Template,
        ..TrackParams::default()
    };
    let parts = |tex: &Texture, noise: f64| {
        let f = tex.frame(128, 128, 0.0, 0.0, 1.0, noise, 7);
        let t = TargetTracker::new(&f, roi, &p).unwrap();
        t.template_sigma.as_ref().unwrap().parts()
    };
    let sharp = Texture::new(3, 40, 0.9);
    let (b1, n1) = parts(&sharp, 1.0);
    let (b4, n4) = parts(&sharp, 4.0);
    eprintln!("sharp: bias {b1:.4}/{b4:.4} px, noise {n1:.4}/{n4:.4} px");
    assert!(
        n4 > 2.5 * n1 && n4 < 6.0 * n1,
        "noise part {n1} -> {n4} at 4x the noise"
    );
    assert!((b4 - b1).abs() < 0.5 * b1.max(b4), "bias {b1} -> {b4}");
    let smooth = Texture::new(3, 40, 0.3);
    let (bs, _) = parts(&smooth, 1.0);
    eprintln!("smooth: bias {bs:.4} px");
    assert!(bs > b1, "smooth texture bias {bs} <= sharp {b1}");
    // Only the template methods carry the model.
    let f = sharp.frame(128, 128, 0.0, 0.0, 1.0, 1.0, 7);
    let t = TargetTracker::new(&f, roi, &TrackParams::default()).unwrap();
    assert!(t.template_sigma.is_none());
}

/// `sobel2`'s two derivative channels had no white-noise model: its sigma was the windows'
/// scatter and residual only, 1.53 times too small on `low-light` and 1.30 on `dark-step`,
/// where 15 % of its ok samples were more than 0.1 px off. The same noise through the two
/// channels' kernels is now its model ([`crate::track::noise::NoiseModel::new_channels`]).
#[test]
fn the_sobel2_channels_have_a_noise_model() {
    let p = TrackParams {
        method: Method::Warp,
        gradient: crate::track::Gradient::SobelSecond,
        ..TrackParams::default()
    };
    for name in ["low-light", "dark-step"] {
        let (rms, sigma, ok, off) = run_with(name, Scale::Full, &p, 120);
        let ratio = rms / sigma;
        eprintln!("{name} sobel2: RMS {rms:.4} px, sigma {sigma:.4} (ratio {ratio:.2}), ok {ok}, off {off}");
        assert_eq!(off, 0, "{name}: {off} of {ok} ok samples > 0.1 px off");
        assert!(
            (1.0 / 1.5..=1.5).contains(&ratio),
            "{name}: measured / claimed {ratio:.2}"
        );
    }
}

/// A whole-region match slipped by whole periods of a railing and said ok: 12.6 % of the
/// `template` method's ok samples on `grating-fast` were off. Checked against the region's
/// aliases, at most 1 % are.
#[test]
fn a_template_match_is_checked_against_the_periods_of_the_texture() {
    let (rms, _, ok, off) = run("grating-fast", Scale::Full, Method::Template, 240);
    eprintln!("grating-fast template: RMS {rms:.3} px, ok {ok}, off {off}");
    assert!(ok > 0, "nothing ok");
    assert!(
        off as f64 <= 0.01 * ok as f64,
        "{off} of {ok} ok samples > 0.1 px off"
    );
}
