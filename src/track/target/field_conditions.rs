//! Ok samples stay right on the catalogue's hardest field conditions.
#![allow(clippy::unwrap_used)] // Tests may panic on failure.

use crate::synth::{build, Scale};
use crate::track::{Status, TrackParams, Tracker};

/// Tracks the first `frames` frames of `name` at `scale` with the defaults: (largest error of
/// an ok sample, share of ok samples), fully occluded samples left out.
fn run(name: &str, scale: Scale, frames: usize) -> (f64, f64) {
    let seq = build(name, scale).unwrap();
    let frames: Vec<_> = seq.frames().take(frames).collect();
    let p = TrackParams::default();
    let mut tr = Tracker::new(&frames[0], seq.rois(), seq.reference_roi(), &p).unwrap();
    let (mut worst, mut ok, mut n) = (0.0f64, 0usize, 0usize);
    for (k, f) in frames.iter().enumerate().skip(1) {
        for s in tr.track(f).unwrap() {
            if seq.occluded(k, s.target) {
                continue;
            }
            n += 1;
            if s.status == Status::Ok {
                let (tx, ty) = seq.truth(k, s.target);
                worst = worst.max((s.dx_px - tx).hypot(s.dy_px - ty));
                ok += 1;
            }
        }
    }
    (worst, ok as f64 / n.max(1) as f64)
}

/// The failure users cannot forgive is an ok sample that is wrong: on every one of these
/// conditions each ok sample is within 0.1 px of the truth. The floors on the ok share
/// are about two thirds of what the tracker achieves, so that a change that flags far more
/// than it needs to fails too. Small scale has 40x40 px regions, so few points; JPEG and
/// noise leave the windows of so small a region too noisy to be ok at all, so that case runs
/// on the first frames of the Full sequence (two 72 px regions), where ok samples exist.
#[test]
fn ok_samples_are_right_under_field_conditions() {
    let mut shares = Vec::new();
    for (name, scale, frames, floor) in [
        // Half a period and more between frames: the ambiguous samples are suspect.
        ("grating-fast", Scale::Small, usize::MAX, 0.2),
        // Occluders over up to 70 % of the target.
        ("partial-occlusion", Scale::Small, usize::MAX, 0.3),
        // Gain x0.5..x2 with clipping and gamma jumps.
        ("exposure-steps", Scale::Small, usize::MAX, 0.1),
        // JPEG of quality 60-75 and sensor noise.
        ("jpeg-noise", Scale::Full, 60, 0.66),
    ] {
        let (worst, share) = run(name, scale, frames);
        eprintln!(
            "{name}: worst ok error {worst:.3} px, {:.1} % ok",
            100.0 * share
        );
        shares.push((name, worst, share, floor));
    }
    for (name, worst, share, floor) in shares {
        assert!(worst <= 0.1, "{name}: an ok sample is {worst:.3} px off");
        assert!(share >= floor, "{name}: only {:.1} % ok", 100.0 * share);
    }
}
