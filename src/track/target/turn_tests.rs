//! The standard error of targets that turn while their similarity is not kept yet.
#![allow(clippy::unwrap_used)] // Tests may panic on failure.

use crate::synth::{build, Scale};
use crate::track::{Status, TrackParams, Tracker};

/// Tracks the first `frames` frames of `name` (Full scale) with the defaults: (RMS error, RMS
/// of the claimed sigma, largest error of an ok sample), lost samples left out; panics when
/// fewer than half the samples are not lost.
pub(super) fn calibration(name: &str, frames: usize) -> (f64, f64, f64) {
    let (rms, sigma, worst_ok, _) = calibration_with(name, frames, &TrackParams::default());
    (rms, sigma, worst_ok)
}

/// [`calibration`] with the parameters `p`, also returning the share of ok samples.
pub(super) fn calibration_with(name: &str, frames: usize, p: &TrackParams) -> (f64, f64, f64, f64) {
    let seq = build(name, Scale::Full).unwrap();
    let frames: Vec<_> = seq.frames().take(frames).collect();
    let mut ok = 0usize;
    let mut tr = Tracker::new(&frames[0], seq.rois(), seq.reference_roi(), p).unwrap();
    let (mut e2, mut s2, mut n, mut worst_ok) = (0.0, 0.0, 0usize, 0.0f64);
    for (k, f) in frames.iter().enumerate().skip(1) {
        for s in tr.track(f).unwrap() {
            if s.status == Status::Lost {
                continue;
            }
            let (tx, ty) = seq.truth(k, s.target);
            let e = (s.dx_px - tx).hypot(s.dy_px - ty);
            e2 += e * e;
            s2 += s.sigma_px * s.sigma_px;
            n += 1;
            if s.status == Status::Ok {
                worst_ok = worst_ok.max(e);
                ok += 1;
            }
        }
    }
    let all = (frames.len() - 1) * seq.rois().len();
    assert!(2 * n >= all, "{name}: {n} of {all} samples not lost");
    let share = ok as f64 / all.max(1) as f64;
    let n = n.max(1) as f64;
    ((e2 / n).sqrt(), (s2 / n).sqrt(), worst_ok, share)
}

/// The first frames of a turning target, before its turn is significant enough for the
/// similarity to be kept: the translation consensus reads the displacement of its inliers'
/// centroid, which the turn moves away from the region's centre, and its windows, matched
/// unturned, see the turn in their own way. The claimed sigma must count both and no more:
/// within a factor 1.3 of the measured RMS error either way (issue 18 asks 1.5). Before, the
/// turn's field counted as scatter on `target-rotate` (claimed 0.09 px at 0.4 degree, error 0.01;
/// measured / claimed 0.17 over these frames) while on `target-sweep`'s slow start the
/// centre's offset was not counted (error 0.28 px, claimed 0.12; 2.3).
#[test]
fn the_sigma_of_a_turning_target_is_calibrated_before_its_turn_is_kept() {
    let mut rows = Vec::new();
    // (target-sweep: the bricks turn from 0 degrees at zero rate, the similarity is kept from
    // about frame 29 at 0.9 degree; target-rotate: kept from frame 4 or 5.)
    // (rotate-roll: photographs turning under a rolling camera, whose windows' plain
    // similarity hid the turn in their levers' scatter, z 1.4: measured / claimed 2.7 over
    // the first 30 frames of one target; rotate-photo: 1.50 over its first 60.)
    for (name, frames) in [
        ("target-sweep", 40),
        ("target-rotate", 30),
        ("rotate-roll", 30),
        ("rotate-photo", 60),
    ] {
        let (rms, sigma, worst_ok) = calibration(name, frames);
        eprintln!(
            "{name}: RMS {rms:.4} px, claimed sigma {sigma:.4} px (measured / claimed {:.2}), worst ok {worst_ok:.4} px",
            rms / sigma
        );
        rows.push((name, rms, sigma, worst_ok));
    }
    for (name, rms, sigma, worst_ok) in rows {
        let ratio = rms / sigma;
        assert!(
            (1.0 / 1.3..=1.3).contains(&ratio),
            "{name}: measured / claimed {ratio:.2} (RMS {rms:.4} px, sigma {sigma:.4} px)"
        );
        assert!(
            worst_ok <= 0.1,
            "{name}: an ok sample is {worst_ok:.3} px off"
        );
    }
}

/// Photographic targets turning by 2 degrees (`rotate-photo`). Their windows read only part of
/// a turn they are not turned with (an edge does not see the turn along it), so a similarity
/// fitted to the windows' displacements alone took the turn 20 % short in the frames it was
/// first kept (0.79 degree for 0.96), and the centre, placed by it, was 0.08-0.12 px off while
/// the sample claimed 0.005-0.009 px and said ok (4 such samples). Fitted with each window's own
/// view of the turn (its lever), the turn is read whole at once.
#[test]
fn a_photographic_target_is_placed_by_the_whole_turn_its_windows_see() {
    let (rms, sigma, worst_ok) = calibration("rotate-photo", 60);
    eprintln!(
        "rotate-photo: RMS {rms:.4} px, claimed sigma {sigma:.4} px (measured / claimed {:.2}), worst ok {worst_ok:.4} px",
        rms / sigma
    );
    assert!(
        worst_ok <= 0.05,
        "an ok sample is {worst_ok:.3} px off (claimed sigma {sigma:.4} px)"
    );
}

/// The turning photographs at dusk (`rotate-dark`): noise-limited, each target has one or two
/// 61 px windows, too few for their similarity to see the turn, and their mean was the
/// displacement of their centroid (and of their levers), off the centre by 0.3-0.5 px at 2
/// degrees: 0.27 px RMS with a claimed sigma of 0.07 (measured / claimed 3.9). The dense fit
/// of the whole region sees the turn: the centre's displacement is its.
#[test]
fn a_turning_target_in_low_light_is_placed_by_the_dense_fit_of_its_region() {
    let (rms, sigma, worst_ok) = calibration("rotate-dark", 150);
    let ratio = rms / sigma;
    eprintln!(
        "rotate-dark: RMS {rms:.4} px, claimed sigma {sigma:.4} px (measured / claimed {ratio:.2}), worst ok {worst_ok:.4} px"
    );
    assert!(rms < 0.08, "RMS {rms:.4} px");
    assert!(
        (1.0 / 1.5..=1.5).contains(&ratio),
        "measured / claimed {ratio:.2} (RMS {rms:.4} px, sigma {sigma:.4} px)"
    );
    assert!(worst_ok <= 0.1, "an ok sample is {worst_ok:.3} px off");
}

/// The same turning photographs with the full-resolution `warp` and the one-solve `lk`: their
/// windows read the turn in part, the plain similarity explained them poorly, and its inliers
/// were chosen by it, so a late turn was kept on half the windows (0.64 degree for 1.73) and
/// never counted as clean: `warp` had 23.8 % of its ok samples 0.1-0.5 px off. The points
/// are now taken again by their residuals from the lever fit.
#[test]
fn a_turn_the_plain_fit_explains_poorly_is_taken_again_by_the_levers() {
    let seq = build("rotate-photo", Scale::Full).unwrap();
    let frames: Vec<_> = seq.frames().take(80).collect();
    for method in [crate::track::Method::Warp, crate::track::Method::Lk] {
        let p = TrackParams {
            method,
            ..TrackParams::default()
        };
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
                worst = worst.max(e);
                off += usize::from(e > 0.1);
            }
        }
        eprintln!("rotate-photo {method}: {ok} ok, {off} off by > 0.1 px, worst ok {worst:.4} px");
        assert!(ok > 100, "{method}: only {ok} ok samples");
        assert_eq!(off, 0, "{method}: {off} of {ok} ok samples > 0.1 px off");
    }
}

/// `target-sweep`'s brick photograph turns to 10 degrees: a cross-check with the unturned
/// template disputed half its samples (1.2-2.2 px away while they were 0.006 px right); read
/// on a grid turned with the target, it agrees with a right result and still disputes one
/// 1.5 px off.
#[test]
fn the_crosscheck_of_a_turned_target_is_read_turned_and_still_disputes_a_wrong_result() {
    use crate::track::{Frame, TargetTracker};
    let seq = build("target-sweep", Scale::Full).unwrap();
    let frames: Vec<Frame> = seq.frames().take(151).collect();
    let p = TrackParams::default();
    let mut t = TargetTracker::new(&frames[0], seq.rois()[0], &p).unwrap();
    let mut m = None;
    for f in &frames[1..] {
        m = Some(t.track(f).unwrap());
    }
    let m = m.unwrap();
    let rot = (m.quality.rot_deg as f64).to_radians();
    let truth = seq.truth(150, 0);
    assert!(
        rot.to_degrees() > 8.0,
        "turned {} degrees",
        rot.to_degrees()
    );
    assert!((m.dx_px - truth.0).hypot(m.dy_px - truth.1) < 0.05, "{m:?}");
    assert_eq!(m.status, Status::Ok, "{m:?}");
    let right = t.crosscheck(m.dx_px, m.dy_px, rot).unwrap();
    assert!(right < 0.3, "right result disputed by {right} px");
    let wrong = t.crosscheck(m.dx_px + 1.5, m.dy_px, rot).unwrap();
    assert!((wrong - 1.5).abs() < 0.3, "1.5 px off read as {wrong} px");
    // The unturned template, as before: the right result looked more than 1 px off.
    let unturned = t.crosscheck(m.dx_px, m.dy_px, 0.0).unwrap();
    assert!(unturned > p.crosscheck_px as f64, "{unturned}");
}

/// The whole sweep: ok almost throughout, none off.
#[test]
fn a_target_sweeping_to_10_degrees_is_ok_where_it_is_right() {
    let (rms, sigma, worst_ok, ok) = calibration_with("target-sweep", 300, &TrackParams::default());
    assert!(worst_ok <= 0.05, "an ok sample {worst_ok} px off");
    assert!(
        ok >= 0.85,
        "{:.1} % ok (47 % with the unturned cross-check)",
        100.0 * ok
    );
    assert!(rms / sigma < 1.5 && rms / sigma > 0.5, "{rms} {sigma}");
}
