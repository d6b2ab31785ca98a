//! Detection on synthetic renders of known geometry.

#![allow(clippy::unwrap_used)] // tests may panic on failure

use super::*;
use crate::calib::board_scale::measure_board;
use crate::calib::synthetic::{board_homography, noise_image, BoardRender};

struct Case {
    size: (usize, usize),
    px_per_square: f64,
    angle_deg: f64,
    tilt_per_mm: (f64, f64),
    blur_px: f64,
    noise: f64,
    gain: (f64, f64),
    samples_per_axis: usize,
}

impl Case {
    fn new(size: (usize, usize), px_per_square: f64, angle_deg: f64) -> Self {
        Self {
            size,
            px_per_square,
            angle_deg,
            tilt_per_mm: (0.0, 0.0),
            blur_px: 0.0,
            noise: 0.0,
            gain: (1.0, 1.0),
            // 8x8: with 4x4 an axis-aligned edge is quantised to 1/4 px, a bias of the render
            // itself of up to 0.125 px.
            samples_per_axis: 8,
        }
    }
}

const SQUARE_MM: f64 = 25.0;

/// Renders the case, detects and measures; returns (worst corner error px, scale error of the
/// homography scale along x and y relative to truth, the measurement, RMS corner error px).
fn run_rms(case: &Case) -> (f64, f64, crate::calib::BoardScale, f64) {
    let size = BoardSize::new(case.size.0, case.size.1).unwrap();
    let px_per_mm = case.px_per_square / SQUARE_MM;
    let extent = (size.cols + 2) as f64 * case.px_per_square * 1.5;
    let (w, h) = ((extent + 60.0) as usize, (extent * 0.85 + 60.0) as usize);
    let hm = board_homography(
        size,
        SQUARE_MM,
        px_per_mm,
        case.angle_deg,
        (w as f64 / 2.0 + 3.3, h as f64 / 2.0 - 2.7),
        case.tilt_per_mm,
    );
    let mut r = BoardRender::new(w, h, size, SQUARE_MM, hm);
    r.samples_per_axis = case.samples_per_axis;
    r.blur_sigma_px = case.blur_px;
    r.noise_std = case.noise;
    r.gain_left_right = case.gain;
    let img = r.render();
    let board = detect_checkerboard(&img, size, &CheckerboardParams::default())
        .unwrap_or_else(|e| panic!("{e}"));
    let truth = r.true_corners_px();
    let mut worst: f64 = 0.0;
    let mut sq = 0.0;
    for p in &board.corners_px {
        let d = truth
            .iter()
            .map(|t| (t.0 - p.0).hypot(t.1 - p.1))
            .fold(f64::INFINITY, f64::min);
        worst = worst.max(d);
        sq += d * d;
    }
    let rms = (sq / truth.len() as f64).sqrt();
    // Corner 0 is the top-left one for boards within ±45° of upright.
    let c0 = board.corners_px[0];
    let t0 = truth[0];
    assert!((c0.0 - t0.0).hypot(c0.1 - t0.1) < 1.0, "{c0:?} vs {t0:?}");
    let m = measure_board(&board, SQUARE_MM, None).unwrap();
    // The true local scale at the board centre is 1 / px_per_mm along any image direction.
    let true_mm_per_px = 1.0 / px_per_mm;
    let ex = (m.centre_mm_per_px_x / true_mm_per_px - 1.0).abs();
    let ey = (m.centre_mm_per_px_y / true_mm_per_px - 1.0).abs();
    (worst, ex.max(ey), m, rms)
}

fn run(case: &Case) -> (f64, f64, crate::calib::BoardScale) {
    let (worst, err, m, rms) = run_rms(case);
    println!(
        "  corner RMS {rms:.4} px, worst {worst:.4} px, scale error {:.4} %",
        err * 100.0
    );
    (worst, err, m)
}

#[test]
fn square_on_boards_at_three_rotations_and_scales() {
    for (size, pps, angle) in [
        ((9, 6), 20.0, 0.0),
        ((9, 6), 14.0, 17.0),
        ((9, 6), 26.0, 40.0),
        ((7, 5), 30.0, 0.0),
        ((7, 5), 12.0, 40.0),
        ((7, 5), 18.0, -17.0),
    ] {
        let (corner_err, scale_err, m) = run(&Case::new(size, pps, angle));
        println!(
            "{size:?} {pps} px/sq {angle}°: corners {corner_err:.4} px, scale {:.4} %, spread {:.4} %",
            scale_err * 100.0,
            m.along_rows.relative_spread * 100.0
        );
        assert!(
            corner_err < 0.1,
            "{size:?} {angle}°: corner error {corner_err} px"
        );
        assert!(
            scale_err < 1e-3,
            "{size:?} {angle}°: scale error {scale_err}"
        );
        let spacing = m.spacing_scale().unwrap();
        let truth = SQUARE_MM / pps;
        assert!((spacing.mm_per_px_x / truth - 1.0).abs() < 1e-3);
        assert!((spacing.mm_per_px_y / truth - 1.0).abs() < 1e-3);
        assert!(m.warnings.is_empty(), "{:?}", m.warnings);
    }
}

#[test]
fn mild_perspective_uses_the_centre_scale_and_warns() {
    let mut case = Case::new((9, 6), 22.0, 17.0);
    case.tilt_per_mm = (0.0009, -0.0006);
    let (corner_err, scale_err, m) = run(&case);
    println!(
        "perspective: corners {corner_err:.4} px, scale {:.4} %, spread rows {:.2} %",
        scale_err * 100.0,
        m.along_rows.relative_spread * 100.0
    );
    assert!(corner_err < 0.1, "corner error {corner_err} px");
    assert!(scale_err < 1e-3, "scale error {scale_err}");
    assert!(
        m.warnings
            .iter()
            .any(|w| matches!(w, crate::calib::BoardWarning::Tilted { .. })),
        "{:?}",
        m.warnings
    );
}

#[test]
fn blur_noise_and_uneven_lighting() {
    let mut case = Case::new((9, 6), 20.0, 40.0);
    case.blur_px = 1.2;
    case.noise = 4.0;
    case.gain = (0.45, 1.1);
    case.tilt_per_mm = (0.0004, 0.0003);
    let (corner_err, scale_err, _, rms) = run_rms(&case);
    println!(
        "blur+noise+light: corners RMS {rms:.4} px, worst {corner_err:.4} px, scale {:.4} %",
        scale_err * 100.0
    );
    assert!(rms < 0.1, "corner RMS error {rms} px");
    assert!(corner_err < 0.25, "corner error {corner_err} px");
    assert!(scale_err < 1e-3, "scale error {scale_err}");
}

#[test]
fn blank_and_noise_images_are_a_clear_error() {
    let size = BoardSize::new(9, 6).unwrap();
    let p = CheckerboardParams::default();
    let blank = ImageF32::from_vec(320, 240, vec![128.0; 320 * 240]).unwrap();
    let e = detect_checkerboard(&blank, size, &p)
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("no checkerboard of 9x6 inner corners found"),
        "{e}"
    );
    let noise = noise_image(320, 240, 40.0, 7);
    let e = detect_checkerboard(&noise, size, &p)
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("no checkerboard of 9x6 inner corners found"),
        "{e}"
    );
}

#[test]
fn a_different_board_size_is_named() {
    let size = BoardSize::new(9, 6).unwrap();
    let hm = board_homography(size, SQUARE_MM, 0.8, 10.0, (200.0, 160.0), (0.0, 0.0));
    let img = BoardRender::new(400, 320, size, SQUARE_MM, hm).render();
    let e = detect_checkerboard(&img, BoardSize::new(7, 5).unwrap(), &Default::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("no checkerboard of 7x5 inner corners found")
            && e.contains("complete grid of 9x6"),
        "{e}"
    );
    // Asking for 6x9 finds the same board, read the other way round.
    let b = detect_checkerboard(&img, BoardSize::new(6, 9).unwrap(), &Default::default()).unwrap();
    assert_eq!(b.corners_px.len(), 54);
}

#[test]
fn board_size_parses() {
    assert_eq!(
        "9x6".parse::<BoardSize>().unwrap(),
        BoardSize::new(9, 6).unwrap()
    );
    assert_eq!(" 7X5 ".parse::<BoardSize>().unwrap().to_string(), "7x5");
    let e = "9x2".parse::<BoardSize>().unwrap_err().to_string();
    assert!(e.contains("'9x2'") && e.contains("COLSxROWS"), "{e}");
    assert!("nine".parse::<BoardSize>().is_err());
}

#[test]
fn a_second_smaller_board_does_not_confuse_the_detector() {
    let big = BoardSize::new(9, 6).unwrap();
    let small = BoardSize::new(4, 3).unwrap();
    let (w, h) = (560, 360);
    let hb = board_homography(big, SQUARE_MM, 0.8, 12.0, (190.0, 180.0), (0.0, 0.0));
    let hs = board_homography(small, 10.0, 1.6, -30.0, (460.0, 170.0), (0.0, 0.0));
    let a = BoardRender::new(w, h, big, SQUARE_MM, hb);
    let img_a = a.render();
    let img_b = BoardRender::new(w, h, small, 10.0, hs).render();
    let mut img = img_a.clone();
    for (o, &v) in img.data_mut().iter_mut().zip(img_b.data()) {
        if v != 110.0 {
            *o = v;
        }
    }
    let board = detect_checkerboard(&img, big, &CheckerboardParams::default()).unwrap();
    let truth = a.true_corners_px();
    for (p, t) in board.corners_px.iter().zip(&truth) {
        assert!((p.0 - t.0).hypot(p.1 - t.1) < 0.1, "{p:?} vs {t:?}");
    }
    let e = detect_checkerboard(&img_b, big, &CheckerboardParams::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("complete grid of 4x3") || e.contains("complete grid of 3x4"),
        "{e}"
    );
}

#[test]
fn wide_angle_lens_off_centre_needs_the_distortion_model() {
    use crate::calib::Distortion;
    let size = BoardSize::new(7, 5).unwrap();
    let lens = Distortion::new(
        [[520.0, 0.0, 322.0], [0.0, 522.0, 238.0], [0.0, 0.0, 1.0]],
        &[-0.30, 0.10, 0.0005, -0.0004, -0.015],
    )
    .unwrap();
    // Ideal-pixel scale 0.8 px/mm, board centre well off the optical axis.
    let px_per_mm = 0.8;
    let hm = board_homography(size, SQUARE_MM, px_per_mm, 8.0, (455.0, 330.0), (0.0, 0.0));
    let mut r = BoardRender::new(640, 480, size, SQUARE_MM, hm);
    r.samples_per_axis = 3;
    r.lens = Some(lens);
    r.blur_sigma_px = 0.7;
    let img = r.render();
    let board = detect_checkerboard(&img, size, &CheckerboardParams::default()).unwrap();
    let truth = r.true_corners_px();
    let worst = board
        .corners_px
        .iter()
        .zip(&truth)
        .map(|(p, t)| (p.0 - t.0).hypot(p.1 - t.1))
        .fold(0.0, f64::max);
    let with = measure_board(&board, SQUARE_MM, Some(&lens)).unwrap();
    let without = measure_board(&board, SQUARE_MM, None).unwrap();
    let err = |m: &crate::calib::BoardScale| {
        (m.centre_mm_per_px_x * px_per_mm - 1.0)
            .abs()
            .max((m.centre_mm_per_px_y * px_per_mm - 1.0).abs())
    };
    println!(
        "wide angle: corners worst {worst:.4} px; scale error with the lens model {:.4} %, without {:.2} % (fit {:.3} / {:.3} px RMS)",
        err(&with) * 100.0,
        err(&without) * 100.0,
        with.reprojection_rms_px,
        without.reprojection_rms_px
    );
    assert!(worst < 0.1, "corner error {worst} px");
    assert!(err(&with) < 1e-3, "{}", err(&with));
    assert!(err(&without) > 1e-2, "{}", err(&without));
    assert!(with.warnings.is_empty(), "{:?}", with.warnings);
}

/// 85 boards: every 5° from -40° to 40°, 10 to 38 px per square, five board sizes, with blur,
/// noise, uneven lighting and perspective mixed in.
#[test]
fn sweep_of_rotations_scales_blur_noise_and_perspective() {
    let mut worst_corner: f64 = 0.0;
    let mut worst_scale: f64 = 0.0;
    for (k, angle) in (-40..=40).step_by(5).enumerate() {
        for (m, pps) in [10.0, 13.0, 19.0, 27.0, 38.0].into_iter().enumerate() {
            let sizes = [(9, 6), (7, 5), (5, 4), (11, 8), (6, 6)];
            let mut case = Case::new(sizes[(k + m) % sizes.len()], pps, angle as f64);
            case.blur_px = [0.0, 0.8, 1.5][(k + 2 * m) % 3];
            case.noise = [0.0, 2.0, 5.0][(2 * k + m) % 3];
            case.gain = [(1.0, 1.0), (0.5, 1.1), (1.2, 0.6)][(k + m) % 3];
            // About 10 % scale change across a 10-square board.
            let t = 0.0004 * SQUARE_MM / pps;
            case.tilt_per_mm = [(0.0, 0.0), (t, 0.0), (-t, t)][(k * 7 + m) % 3];
            // Fewer samples keep the sweep fast; off-axis edges are not quantised much.
            case.samples_per_axis = if angle % 90 == 0 { 8 } else { 4 };
            let (corner, scale, _, _) = run_rms(&case);
            assert!(
                corner < 0.2 && scale < 1e-3,
                "{:?} {pps} px/sq {angle}°: corner {corner} px, scale {scale}",
                case.size
            );
            worst_corner = worst_corner.max(corner);
            worst_scale = worst_scale.max(scale);
        }
    }
    println!(
        "sweep: worst corner {worst_corner:.4} px, worst scale error {:.4} %",
        worst_scale * 100.0
    );
}
