//! Ok samples stay right on the catalogue's hardest field conditions.
#![allow(clippy::unwrap_used)] // Tests may panic on failure.

use crate::synth::{build, Scale};
use crate::track::{Status, TrackParams, Tracker};

/// Tracks the Small version of `name` with the defaults: (largest error of an ok sample,
/// share of ok samples), fully occluded samples left out.
fn run(name: &str) -> (f64, f64) {
    let seq = build(name, Scale::Small).unwrap();
    let frames: Vec<_> = seq.frames().collect();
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
/// are about two thirds of what the tracker achieves at Small scale (40x40 px regions, so
/// few points), so that a change that flags far more than it needs to fails too.
#[test]
fn ok_samples_are_right_under_field_conditions() {
    for (name, floor) in [
        // Half a period and more between frames: the ambiguous samples are suspect.
        ("grating-fast", 0.2),
        // Occluders over up to 70 % of the target.
        ("partial-occlusion", 0.3),
        // Gain x0.5..x2 with clipping and gamma jumps.
        ("exposure-steps", 0.1),
        // JPEG and noise: the small region's windows are too noisy to be ok at all.
        ("jpeg-noise", 0.0),
    ] {
        let (worst, share) = run(name);
        assert!(worst <= 0.1, "{name}: an ok sample is {worst:.3} px off");
        assert!(share >= floor, "{name}: only {:.1} % ok", 100.0 * share);
    }
}
