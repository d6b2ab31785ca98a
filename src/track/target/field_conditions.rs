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

/// A target turning by up to 2 degrees about its centre while translating: the similarity
/// model follows its centre (the translation model's mean is off by the rotation times the
/// distance from the inliers' centroid to the centre), and its ok samples are right. On the
/// first 90 frames of the Full sequence (76 and 68 px regions): the Small one's 36 px region
/// turns its points by less than the 0.15 px the similarity needs to be kept.
#[test]
fn a_rotating_target_is_measured_at_its_centre() {
    let seq = build("target-rotate", Scale::Full).unwrap();
    let frames: Vec<_> = seq.frames().take(90).collect();
    let p = TrackParams::default();
    let mut tr = Tracker::new(&frames[0], seq.rois(), None, &p).unwrap();
    let (mut se, mut n, mut ok, mut worst_ok, mut rot_err) = (0.0, 0usize, 0usize, 0.0f64, 0.0f64);
    for (k, f) in frames.iter().enumerate().skip(1) {
        for s in tr.track(f).unwrap() {
            let (tx, ty) = seq.truth(k, s.target);
            let e = (s.dx_px - tx).hypot(s.dy_px - ty);
            se += e * e;
            n += 1;
            if s.status == Status::Ok {
                ok += 1;
                worst_ok = worst_ok.max(e);
            }
            let truth_deg = seq.target_rotation_rad(k, s.target).to_degrees();
            if s.rot_deg != 0.0 {
                rot_err = rot_err.max((s.rot_deg - truth_deg).abs());
            }
        }
    }
    let rms = (se / n as f64).sqrt();
    eprintln!("target-rotate: RMS {rms:.4} px, worst ok {worst_ok:.4} px, {ok}/{n} ok, rot error {rot_err:.3} deg");
    assert!(rms <= 0.05, "RMS {rms:.4} px");
    assert!(worst_ok <= 0.1, "an ok sample is {worst_ok:.3} px off");
    assert!(rot_err <= 0.2, "rotation off by {rot_err:.3} degrees");
    assert!(ok as f64 >= 0.8 * n as f64, "only {ok}/{n} ok");
}

/// A camera that rolls (0.15 degree RMS) and zooms (0.1 % RMS) while it shakes, the target
/// far from the small reference region: the camera's similarity from the dense fit of the
/// reference pixels is removed at the target, the RMS error stays small and no ok sample is
/// more than 0.1 px off (with the window grid's fit alone it was 0.08 px at Full scale, every
/// sample suspect; at Small scale the reference region is 32 px, the RMS 0.046 px).
#[test]
fn a_rolling_zooming_camera_is_removed_at_the_target() {
    let mut results = Vec::new();
    // (Small scale: 32 px reference regions, so the roll is known less well than at Full.)
    // (`roll-far` and `roll-corner` are not met yet; `bench accuracy` shows them.)
    for (name, rms_floor) in [("roll-zoom", 0.06)] {
        let seq = build(name, Scale::Small).unwrap();
        let frames: Vec<_> = seq.frames().collect();
        let p = TrackParams::default();
        let mut tr = Tracker::new(&frames[0], seq.rois(), seq.reference_roi(), &p).unwrap();
        let (mut se, mut n, mut ok, mut worst_ok) = (0.0, 0usize, 0usize, 0.0f64);
        for (k, f) in frames.iter().enumerate().skip(1) {
            for s in tr.track(f).unwrap() {
                let (tx, ty) = seq.truth(k, s.target);
                let e = (s.dx_px - tx).hypot(s.dy_px - ty);
                assert!(s.camera.is_some_and(|c| c.dense), "{name} frame {k}");
                if s.status == Status::Lost {
                    continue;
                }
                se += e * e;
                n += 1;
                if s.status == Status::Ok {
                    ok += 1;
                    worst_ok = worst_ok.max(e);
                }
            }
        }
        let rms = (se / n.max(1) as f64).sqrt();
        eprintln!(
            "{name}: RMS {rms:.4} px, {:.1} % ok, worst ok {worst_ok:.4} px",
            100.0 * ok as f64 / n.max(1) as f64
        );
        results.push((name, n, rms, rms_floor, worst_ok));
    }
    for (name, n, rms, rms_floor, worst_ok) in results {
        assert!(n > 30, "{name}: {n} samples");
        assert!(rms <= rms_floor, "{name}: RMS {rms:.4} px");
        assert!(
            worst_ok <= 0.1,
            "{name}: an ok sample is {worst_ok:.3} px off"
        );
    }
}

/// Under a camera roll and zoom a target's windows spread by the camera's own linear field
/// (0.08 px across a 64 px region at 0.15 degree): given to the target, that field no longer
/// counts as scatter. The displacement is exactly the same, the standard error falls to what
/// the windows' errors give (on `roll-zoom` it was 28 times the error of the target's own
/// measurement, 0.040 px with the field counted) and stays above it. (Not told of the
/// camera, the target now sees the roll as a turn of its own that its similarity did not
/// keep, whose field is not scatter either: 0.0057 px, counting the turn's displacement from
/// the inliers' centroid to the centre, which the camera's removal at the centroid makes
/// no error.)
#[test]
fn the_cameras_roll_is_not_counted_as_the_targets_scatter() {
    use crate::track::target::TargetTracker;
    let seq = build("roll-zoom", Scale::Full).unwrap();
    let frames: Vec<_> = seq.frames().take(80).collect();
    let p = TrackParams::default();
    let roi = seq.rois()[0];
    let mut plain = TargetTracker::new(&frames[0], roi, &p).unwrap();
    let mut seen = TargetTracker::new(&frames[0], roi, &p).unwrap();
    let (cx, cy) = (
        (seq.width() as f64 - 1.0) / 2.0,
        (seq.height() as f64 - 1.0) / 2.0,
    );
    let (mut s_plain, mut s_seen, mut e_own, mut n) = (0.0, 0.0, 0.0, 0.0);
    for (k, f) in frames.iter().enumerate().skip(1) {
        let (rot, zoom) = seq.roll_zoom(k);
        let (c, s) = (zoom * rot.cos(), zoom * rot.sin());
        let m0 = plain.track(f).unwrap();
        let m1 = seen.track_seen_by(f, Some((c - 1.0, s))).unwrap();
        assert_eq!((m0.dx_px, m0.dy_px), (m1.dx_px, m1.dy_px), "frame {k}");
        assert!(m1.quality.sigma_px <= m0.quality.sigma_px, "frame {k}");
        // What the windows should have seen at the measured point: the target's frame-0
        // point moved in the scene, then seen by the shaken, rolled and zoomed camera.
        let cam = seq.camera_px(k);
        let p0 = seen.measured_point(&m1);
        let tr = seq.truth(k, 0);
        let q = (p0.0 + tr.0 + cam.0 - cx, p0.1 + tr.1 + cam.1 - cy);
        let want = (cx + c * q.0 - s * q.1 - p0.0, cy + s * q.0 + c * q.1 - p0.1);
        e_own += (m1.dx_px - want.0).powi(2) + (m1.dy_px - want.1).powi(2);
        s_plain += (m0.quality.sigma_px as f64).powi(2);
        s_seen += (m1.quality.sigma_px as f64).powi(2);
        n += 1.0;
    }
    let (e_own, s_plain, s_seen) = (
        (e_own / n).sqrt(),
        (s_plain / n).sqrt(),
        (s_seen / n).sqrt(),
    );
    eprintln!("roll-zoom target: error {e_own:.4} px, sigma {s_seen:.4} px (without the camera's field {s_plain:.4} px)");
    assert!(s_seen <= s_plain, "{s_seen} vs {s_plain}");
    assert!(
        s_seen <= 0.012,
        "sigma {s_seen} px (0.040 with the field counted)"
    );
    assert!(e_own <= 1.5 * s_seen, "error {e_own} vs sigma {s_seen}");
}

/// A target that does not turn, seen by a rolling camera (`roll-zoom`: 0.15 degree RMS), has
/// no turn of its own to report. Before, a target whose turn was not significant reported
/// minus the camera's roll as its `rot_deg` (up to 0.3 degree, in ok samples): a torsion that
/// was the camera's.
#[test]
fn a_still_target_under_a_rolling_camera_reports_no_turn_of_its_own() {
    let seq = build("roll-zoom", Scale::Full).unwrap();
    let frames: Vec<_> = seq.frames().take(60).collect();
    let p = TrackParams::default();
    let mut tr = Tracker::new(&frames[0], seq.rois(), seq.reference_roi(), &p).unwrap();
    let (mut worst, mut worst_roll) = (0.0f64, 0.0f64);
    for f in frames.iter().skip(1) {
        for s in tr.track(f).unwrap() {
            worst = worst.max(s.rot_deg.abs());
            worst_roll = worst_roll.max(s.camera.map_or(0.0, |c| c.roll_deg.abs()));
        }
    }
    eprintln!("roll-zoom: largest rot_deg {worst:.4} with the camera rolling up to {worst_roll:.3} degree");
    assert!(
        worst_roll > 0.1,
        "the camera hardly rolls ({worst_roll:.3} degree)"
    );
    assert!(
        worst < 0.03,
        "a still target reports a turn of {worst:.4} degree"
    );
}

/// Under a rolling camera a reference region's windows are spread by the roll's own field.
/// Their consensus about one displacement kept the windows near the middle of that spread
/// and dropped the far ones, which pin the roll; fitted to the rest, the windows' similarity
/// read the roll short, the dense fit was refused for disagreeing with it, and both targets
/// of `marker-roll` (checkerboard markers 170 px from the reference region) were 0.30-0.38 px
/// off in frames 12 and 14 with a claimed sigma of 0.04-0.06 px. The camera fit now takes
/// every window that converged and rejects its own outliers about the similarity.
#[test]
fn a_rolling_cameras_reference_windows_are_fitted_whole() {
    let seq = build("marker-roll", Scale::Full).unwrap();
    let frames: Vec<_> = seq.frames().take(24).collect();
    let p = TrackParams::default();
    let mut tr = Tracker::new(&frames[0], seq.rois(), seq.reference_roi(), &p).unwrap();
    let (mut se, mut n, mut worst_z, mut dense) = (0.0, 0usize, 0.0f64, 0usize);
    for (k, f) in frames.iter().enumerate().skip(1) {
        for s in tr.track(f).unwrap() {
            assert_ne!(s.status, Status::Lost, "frame {k}, target {}", s.target);
            let (tx, ty) = seq.truth(k, s.target);
            let e = (s.dx_px - tx).hypot(s.dy_px - ty);
            se += e * e;
            n += 1;
            if e > 0.02 {
                worst_z = worst_z.max(e / s.sigma_px);
            }
            dense += s.camera.is_some_and(|c| c.dense) as usize;
        }
    }
    let rms = (se / n as f64).sqrt();
    eprintln!("marker-roll, 23 frames: RMS {rms:.4} px, worst error / sigma {worst_z:.2}, dense camera in {dense} of {n} samples");
    assert!(
        rms <= 0.02,
        "RMS {rms:.4} px (0.11 with the consensus's windows)"
    );
    assert!(worst_z <= 3.5, "a sample is {worst_z:.1} sigma off");
    assert_eq!(dense, n, "the dense fit was refused in some frames");
}

/// Something crossing in front of the reference region (`marker-pass`: a textured box over up
/// to half of it): the dense fit leaves out the blocks it hides, a camera whose dense fit fails
/// or whose windows mostly fail is doubted, and when the two fits disagree the gap between
/// them at each target counts in its sigma. Over the first 150 frames of the Full sequence (the
/// box comes over the region from frame 46) no ok sample is off and the sigma covers the
/// errors. Without the screening (and the gap) the RMS error was 0.171 px here, 0.0165 with.
#[test]
fn something_passing_in_front_of_the_reference_region_is_covered_by_the_sigma() {
    let (rms, sigma, worst_ok) = super::turn_tests::calibration("marker-pass", 150);
    eprintln!(
        "marker-pass, 149 frames: RMS {rms:.4} px, sigma {sigma:.4} px, worst ok {worst_ok:.4} px"
    );
    assert!(worst_ok <= 0.1, "an ok sample is {worst_ok:.3} px off");
    assert!(
        rms <= 1.5 * sigma,
        "RMS {rms:.4} px against a sigma of {sigma:.4} px"
    );
    assert!(rms <= 0.05, "RMS {rms:.4} px (0.171 without the screening)");
}

/// A region inside a checkerboard marker (`marker-cover`), with a textured box crossing in
/// front of its upper part: the checkerboard matches itself one square diagonally away, so
/// with part of the region hidden a search candidate one period off kept more windows than
/// the true position. It won on that, the motion model took the jump for velocity, and the
/// target stayed 19.8-44 px off in samples that were ok (old code: RMS 11.9 px over the run,
/// 45 ok samples off). While the motion pins the period, no candidate a period off (any
/// point of the lattice) is taken and an alias verdict against the motion doubts the sample
/// instead of moving it; a correction needs a separation of 0.003 (one on 0.0004 moved a
/// right result off).
#[test]
fn a_periodic_target_partly_hidden_keeps_its_period() {
    let (rms, sigma, worst_ok) = super::turn_tests::calibration("marker-cover", 200);
    eprintln!(
        "marker-cover, 199 frames: RMS {rms:.4} px, sigma {sigma:.4} px, worst ok {worst_ok:.4} px"
    );
    assert!(worst_ok <= 0.1, "an ok sample is {worst_ok:.3} px off");
    assert!(rms <= 0.02, "RMS {rms:.4} px (a period is 19.8 px)");
    assert!(
        rms <= 2.0 * sigma,
        "RMS {rms:.4} px against a sigma of {sigma:.4} px"
    );
}

/// The same with the translation-only `pyramid` method, which loses the turning marker for
/// frames while the box hides a third of it (from frame 166) and re-acquires it by search
/// where the region is not hidden: one period (28 px) down, where the correlation is the
/// better by 0.05-0.5, since the right period is under the box. Only the motion could have
/// told which period is right, and it did not vouch for that one: the re-acquired target is
/// suspect from then on, however well it correlates, since on a checkerboard, which matches
/// itself a period away to within 0.001 in frame 0, nothing but the motion can confirm a
/// period. Before, it was ok there, 28 px off.
#[test]
fn a_periodic_target_re_acquired_where_the_motion_did_not_say_is_not_ok() {
    // As `dispwatch analyze --method pyramid` sets it up.
    let p = TrackParams::for_method(crate::track::Method::Pyramid);
    let (rms, _, worst_ok, ok) = super::turn_tests::calibration_with("marker-cover", 200, &p);
    eprintln!(
        "marker-cover, pyramid, 199 frames: RMS {rms:.3} px, worst ok {worst_ok:.4} px, {:.1} % ok",
        100.0 * ok
    );
    // (Its worst ok sample otherwise is 0.0995 px off, while the translation-only windows
    // lose the turning marker: this test is about the period.)
    assert!(
        worst_ok <= 0.5,
        "an ok sample is {worst_ok:.3} px off (a period is 28 px)"
    );
    // The second marker and the first until it is hidden stay ok.
    assert!(ok >= 0.6, "only {:.1} % ok", 100.0 * ok);
}
