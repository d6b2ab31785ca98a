//! Checkerboard detection on scenes that are not kind: strong tilt, barrel distortion, uneven
//! lighting and a shadow, blur, JPEG, clutter (another checker pattern in the background), the
//! board near the image edge, and a board larger than asked for. Corner accuracy is checked
//! against the renders' exact truth.

#![allow(clippy::unwrap_used)] // tests may panic on failure

use dispwatch::calib::synthetic::BoardRender;
use dispwatch::calib::{detect_checkerboard, BoardSize, CheckerboardParams, Distortion};
use dispwatch::track::ImageF32;
use nalgebra::{Matrix3, Rotation3, Vector3};

/// Board mm -> image px for a camera of focal length `f_px` (principal point at the centre of
/// a 640x480 image) looking at the board from `distance_mm`, the board turned by `tilt_deg`
/// about its horizontal axis and `yaw_deg` about its vertical one, then `roll_deg` in its
/// plane, its centre seen at `offset_px` from the image centre.
fn camera_homography(
    size: BoardSize,
    square_mm: f64,
    f_px: f64,
    distance_mm: f64,
    (tilt_deg, yaw_deg, roll_deg): (f64, f64, f64),
    offset_px: (f64, f64),
) -> Matrix3<f64> {
    let k = Matrix3::new(f_px, 0.0, 319.5, 0.0, f_px, 239.5, 0.0, 0.0, 1.0);
    let r = Rotation3::from_euler_angles(
        tilt_deg.to_radians(),
        yaw_deg.to_radians(),
        roll_deg.to_radians(),
    )
    .into_inner();
    let (xc, yc) = (
        (size.cols - 1) as f64 * square_mm / 2.0,
        (size.rows - 1) as f64 * square_mm / 2.0,
    );
    let t = Vector3::new(
        offset_px.0 * distance_mm / f_px,
        offset_px.1 * distance_mm / f_px,
        distance_mm,
    ) - r * Vector3::new(xc, yc, 0.0);
    let m = Matrix3::from_columns(&[r.column(0).into_owned(), r.column(1).into_owned(), t]);
    k * m
}

fn barrel() -> Distortion {
    Distortion::new(
        [[540.0, 0.0, 322.0], [0.0, 540.0, 236.0], [0.0, 0.0, 1.0]],
        &[-0.27, 0.05, 0.0015, -0.0003, 0.0],
    )
    .unwrap()
}

/// Round trip through a JPEG of `quality`.
fn jpeg(img: &ImageF32, quality: u8) -> ImageF32 {
    let (w, h) = (img.width(), img.height());
    let data: Vec<u8> = img.data().iter().map(|v| v.round() as u8).collect();
    let mut buf = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, quality)
        .encode(&data, w as u32, h as u32, image::ExtendedColorType::L8)
        .unwrap();
    let back = image::load_from_memory(&buf).unwrap().to_luma8();
    ImageF32::from_vec(w, h, back.into_raw().into_iter().map(f32::from).collect()).unwrap()
}

/// Darkens a soft-edged band (a shadow across the board) by `factor`.
fn shadow(img: &mut ImageF32, x0: f64, x1: f64, factor: f64) {
    for y in 0..img.height() {
        for x in 0..img.width() {
            let u = x as f64 + 0.3 * y as f64;
            let inside = ((u - x0) / 8.0).clamp(0.0, 1.0) * ((x1 - u) / 8.0).clamp(0.0, 1.0);
            let g = 1.0 - (1.0 - factor) * inside;
            img.set(x, y, (img.get(x, y) as f64 * g) as f32);
        }
    }
}

/// Paints a small 5x5-square checker pattern (4x4 inner corners) with `square_px` squares at
/// `(x0, y0)`: the monitor in the background of a lab photograph.
fn clutter_checker(img: &mut ImageF32, x0: usize, y0: usize, square_px: usize) {
    for y in 0..5 * square_px {
        for x in 0..5 * square_px {
            let dark = ((x / square_px) + (y / square_px)) % 2 == 0;
            let (px, py) = (x0 + x, y0 + y);
            if px < img.width() && py < img.height() {
                img.set(px, py, if dark { 20.0 } else { 230.0 });
            }
        }
    }
}

fn rms_error(found: &[(f64, f64)], truth: &[(f64, f64)]) -> f64 {
    assert_eq!(found.len(), truth.len());
    let s: f64 = found
        .iter()
        .zip(truth)
        .map(|(a, b)| (a.0 - b.0).powi(2) + (a.1 - b.1).powi(2))
        .sum();
    (s / found.len() as f64).sqrt()
}

/// Detects and returns the RMS corner error against the truth. Checkerboards have no marked
/// origin, so the truth is compared in whichever of its readings the detector chose (the
/// one that starts nearest the detected corner 0).
fn detect_rms(render: &BoardRender, img: &ImageF32) -> f64 {
    let size = render.size;
    let board = detect_checkerboard(img, size, &CheckerboardParams::default())
        .unwrap_or_else(|e| panic!("{e}"));
    let truth = render.true_corners_px();
    let (c, r) = (size.cols, size.rows);
    let readings = [
        truth.clone(),
        truth.iter().rev().copied().collect::<Vec<_>>(),
    ];
    readings
        .iter()
        .map(|t| rms_error(&board.corners_px, t))
        .fold(f64::INFINITY, f64::min)
        .min({
            // A square board may also be read transposed.
            if c == r {
                let t: Vec<(f64, f64)> = (0..r)
                    .flat_map(|j| (0..c).map(move |i| (i, j)))
                    .map(|(i, j)| truth[i * c + j])
                    .collect();
                rms_error(&board.corners_px, &t)
            } else {
                f64::INFINITY
            }
        })
}

fn size96() -> BoardSize {
    BoardSize::new(9, 6).unwrap()
}

#[test]
fn tilted_45_degrees_through_barrel_distortion_with_a_lighting_gradient() {
    let size = size96();
    let h = camera_homography(size, 25.0, 540.0, 520.0, (45.0, 0.0, 8.0), (0.0, 10.0));
    let mut r = BoardRender::new(640, 480, size, 25.0, h);
    r.lens = Some(barrel());
    r.gain_left_right = (0.45, 1.15);
    r.blur_sigma_px = 0.8;
    r.noise_std = 2.0;
    let rms = detect_rms(&r, &r.render());
    assert!(rms < 0.06, "corner RMS {rms:.4} px");
}

#[test]
fn yawed_board_with_a_shadow_jpeg_and_a_checker_pattern_in_the_background() {
    let size = size96();
    let h = camera_homography(
        size,
        25.0,
        540.0,
        560.0,
        (-15.0, 40.0, -12.0),
        (40.0, -10.0),
    );
    let mut r = BoardRender::new(640, 480, size, 25.0, h);
    r.lens = Some(barrel());
    r.blur_sigma_px = 1.2;
    r.noise_std = 1.5;
    let mut img = r.render();
    shadow(&mut img, 250.0, 330.0, 0.45);
    clutter_checker(&mut img, 8, 330, 22);
    let img = jpeg(&img, 75);
    let rms = detect_rms(&r, &img);
    assert!(rms < 0.1, "corner RMS {rms:.4} px");
}

#[test]
fn board_near_the_image_corner_where_distortion_is_strongest() {
    let size = size96();
    let h = camera_homography(
        size,
        25.0,
        540.0,
        700.0,
        (20.0, -25.0, 5.0),
        (-238.0, -182.0),
    );
    let mut r = BoardRender::new(640, 480, size, 25.0, h);
    r.lens = Some(barrel());
    r.blur_sigma_px = 0.7;
    r.noise_std = 1.0;
    let truth = r.true_corners_px();
    let min_x = truth.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let min_y = truth.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    assert!(
        min_x < 40.0 && min_y < 40.0,
        "({min_x}, {min_y}): not near the edge"
    );
    let rms = detect_rms(&r, &jpeg(&r.render(), 85));
    assert!(rms < 0.1, "corner RMS {rms:.4} px");
}

#[test]
fn clean_renders_are_at_least_as_accurate_as_corner_subpix() {
    // Clean, sharp, 4x4-supersampled renders: the error left is the renderer's aliasing.
    let size = size96();
    for (k, angles) in [(30.0, 10.0, 0.0), (-35.0, -20.0, 30.0), (0.0, 45.0, -5.0)]
        .into_iter()
        .enumerate()
    {
        let h = camera_homography(size, 25.0, 700.0, 600.0, angles, (5.0 * k as f64, 0.0));
        let mut r = BoardRender::new(640, 480, size, 25.0, h);
        r.blur_sigma_px = 0.6;
        let rms = detect_rms(&r, &r.render());
        assert!(rms < 0.08, "view {k}: corner RMS {rms:.4} px");
    }
}

#[test]
fn a_board_larger_than_asked_for_is_refused_with_a_reason() {
    // An 11x8 board asked for as 9x6: every 9x6 window of it is bordered by more squares, so
    // none is a 9x6 board and the error says what was found.
    let big = BoardSize::new(11, 8).unwrap();
    let h = camera_homography(big, 22.0, 600.0, 600.0, (10.0, 15.0, 3.0), (0.0, 0.0));
    let r = BoardRender::new(640, 480, big, 22.0, h);
    let e = detect_checkerboard(&r.render(), size96(), &CheckerboardParams::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("no checkerboard of 9x6"), "{e}");
    assert!(e.contains("11x8"), "{e}");
    // Asked for its real size it is found.
    let rms = detect_rms(&r, &r.render());
    assert!(rms < 0.05, "corner RMS {rms:.4} px");
}
