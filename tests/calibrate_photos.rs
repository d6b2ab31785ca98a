//! Real photographs (OpenCV's sample set, tests/data/calib/LICENSES.md): the board is found in
//! every one, in the right order, and its corners fit the reference lens.

#![allow(clippy::unwrap_used)] // tests may panic on failure

use std::path::{Path, PathBuf};

use dispwatch::calib::camera_file::load_camera_file;
use dispwatch::calib::homography::{fit_homography, map_point};
use dispwatch::calib::{detect_checkerboard_frame, BoardSize, Checkerboard, CheckerboardParams};
use dispwatch::capture::files::load_frame;

pub const PHOTOS: [&str; 4] = ["left01.jpg", "left03.jpg", "left08.jpg", "left12.jpg"];

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/calib")
        .join(name)
}

fn detect(name: &str) -> Checkerboard {
    let frame = load_frame(&data(name)).unwrap();
    assert_eq!((frame.width(), frame.height()), (640, 480));
    detect_checkerboard_frame(
        &frame,
        BoardSize::new(9, 6).unwrap(),
        &CheckerboardParams::default(),
    )
    .unwrap_or_else(|e| panic!("{name}: {e}"))
}

#[test]
fn the_board_is_found_in_every_photograph_and_fits_the_reference_lens() {
    let lens = load_camera_file(&data("left_intrinsics.yml")).unwrap();
    let board_mm: Vec<(f64, f64)> = (0..6)
        .flat_map(|r| (0..9).map(move |c| (c as f64 * 25.0, r as f64 * 25.0)))
        .collect();
    for name in PHOTOS {
        let board = detect(name);
        assert_eq!(board.corners_px.len(), 54, "{name}");
        // Undistorted with OpenCV's calibration of this camera, the corners lie on a plane:
        // a homography fits them to about OpenCV's own calibration RMS (0.2 px). A corner
        // off by a grid step, or a grid shifted onto the margin, would be pixels off.
        let ideal: Vec<(f64, f64)> = board
            .corners_px
            .iter()
            .map(|&p| lens.undistort_point(p).unwrap())
            .collect();
        let h = fit_homography(&board_mm, &ideal).unwrap();
        let rms = (ideal
            .iter()
            .zip(&board_mm)
            .map(|(p, m)| {
                let q = map_point(&h, *m);
                (q.0 - p.0).powi(2) + (q.1 - p.1).powi(2)
            })
            .sum::<f64>()
            / 54.0)
            .sqrt();
        assert!(
            rms < 0.3,
            "{name}: homography RMS {rms:.3} px after undistortion"
        );
        // Neighbours along a row are a square apart (no skipped or doubled corner).
        for r in 0..6 {
            for c in 0..8 {
                let (a, b) = (board.corner(c, r), board.corner(c + 1, r));
                let d = (b.0 - a.0).hypot(b.1 - a.1);
                assert!(
                    (15.0..60.0).contains(&d),
                    "{name}: ({c},{r}) step {d:.1} px"
                );
            }
        }
    }
}

#[test]
fn a_smaller_board_than_printed_is_not_taken_for_part_of_it() {
    // 8x5 windows of the 9x6 board are bordered by more squares: no 8x5 board is there.
    let frame = load_frame(&data("left01.jpg")).unwrap();
    let e = detect_checkerboard_frame(
        &frame,
        BoardSize::new(8, 5).unwrap(),
        &CheckerboardParams::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("no checkerboard of 8x5"), "{e}");
}
