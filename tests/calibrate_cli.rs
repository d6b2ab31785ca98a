//! `dispwatch calibrate` end to end: argument parsing, a rendered board on disk, the report and
//! the TOML it writes.

#![allow(clippy::unwrap_used)] // tests may panic on failure

use std::path::Path;

use clap::Parser;
use dispwatch::calib::synthetic::{board_homography, BoardRender};
use dispwatch::calib::{BoardSize, Calibration};
use dispwatch::cmd::calibrate::{run, CalibrateArgs};

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: CalibrateArgs,
}

fn parse(argv: &[&str]) -> CalibrateArgs {
    let mut v = vec!["calibrate"];
    v.extend_from_slice(argv);
    Cli::try_parse_from(v).unwrap().args
}

fn write_board(path: &Path, px_per_mm: f64, angle_deg: f64) {
    let size = BoardSize::new(9, 6).unwrap();
    let h = board_homography(size, 25.0, px_per_mm, angle_deg, (330.0, 250.0), (0.0, 0.0));
    let img = BoardRender::new(640, 480, size, 25.0, h).render();
    let data: Vec<u8> = img.data().iter().map(|v| v.round() as u8).collect();
    image::GrayImage::from_raw(640, 480, data)
        .unwrap()
        .save(path)
        .unwrap();
}

#[test]
fn checkerboard_writes_a_toml_that_loads() {
    let dir = tempfile::tempdir().unwrap();
    let img = dir.path().join("board.png");
    let out = dir.path().join("calib.toml");
    write_board(&img, 0.8, 17.0);
    let args = parse(&[
        img.to_str().unwrap(),
        "--checkerboard",
        "9x6",
        "--square-mm",
        "25",
        "--out",
        out.to_str().unwrap(),
    ]);
    let report = run(&args).unwrap();
    println!("{report}");
    assert!(report.contains("corners found: 54"), "{report}");
    assert!(report.contains("scale x: 1.2"), "{report}");
    assert!(report.contains("wrote"), "{report}");
    assert!(!report.contains("warning"), "{report}");
    let c = Calibration::load_toml(&out).unwrap();
    assert!((c.scale.mm_per_px_x / 1.25 - 1.0).abs() < 1e-3, "{c:?}");
    assert!((c.scale.mm_per_px_y / 1.25 - 1.0).abs() < 1e-3, "{c:?}");
    assert!(c.distortion.is_none());
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(
        text.starts_with("# written by dispwatch calibrate\n# from a 9x6"),
        "{text}"
    );
}

#[test]
fn blank_image_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let img = dir.path().join("blank.png");
    image::GrayImage::from_pixel(320, 240, image::Luma([128]))
        .save(&img)
        .unwrap();
    let args = parse(&[
        img.to_str().unwrap(),
        "--checkerboard",
        "9x6",
        "--square-mm",
        "25",
    ]);
    let e = run(&args).unwrap_err().to_string();
    assert!(
        e.starts_with("no checkerboard of 9x6 inner corners found"),
        "{e}"
    );
}

#[test]
fn known_length_and_geometry_print_the_toml() {
    let args = parse(&["--known-length", "10,20,13,24,50"]);
    let report = run(&args).unwrap();
    assert!(report.contains("scale x: 10.000000 mm/px"), "{report}");
    let toml_part = &report[report.find("# written").unwrap()..];
    let c = Calibration::from_toml_str(toml_part, Path::new("stdout")).unwrap();
    assert_eq!(c.scale.mm_per_px_x, 10.0);

    let args = parse(&[
        "--distance-mm",
        "10000",
        "--focal-mm",
        "50",
        "--pixel-pitch-um",
        "5,4",
    ]);
    let report = run(&args).unwrap();
    assert!(
        report.contains("scale x: 1.000000") && report.contains("scale y: 0.800000"),
        "{report}"
    );
}

#[test]
fn geometry_can_take_the_focal_length_from_a_camera_file() {
    let dir = tempfile::tempdir().unwrap();
    let cam = dir.path().join("cam.json");
    std::fs::write(
        &cam,
        r#"{"camera_matrix": [[1000, 0, 640], [0, 1000, 360], [0, 0, 1]], "dist_coeffs": [-0.1, 0.01, 0, 0]}"#,
    )
    .unwrap();
    let out = dir.path().join("c.toml");
    let args = parse(&[
        "--distance-mm",
        "5000",
        "--distortion",
        cam.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let report = run(&args).unwrap();
    assert!(report.contains("scale x: 5.000000"), "{report}");
    let c = Calibration::load_toml(&out).unwrap();
    assert_eq!(c.distortion.unwrap().k1, -0.1);
}

#[test]
fn method_choice_is_checked() {
    let e = run(&parse(&[])).unwrap_err().to_string();
    assert!(e.contains("exactly one") && e.contains("none given"), "{e}");
    let e = run(&parse(&[
        "x.png",
        "--checkerboard",
        "9x6",
        "--square-mm",
        "25",
        "--known-length",
        "0,0,1,1,5",
    ]))
    .unwrap_err()
    .to_string();
    assert!(e.contains("more than one"), "{e}");
    let e = run(&parse(&["x.png", "--checkerboard", "9x6"]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("--square-mm"), "{e}");
    let e = run(&parse(&["--distance-mm", "1000", "--focal-mm", "8"]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("--pixel-pitch-um"), "{e}");
    let e = run(&parse(&[
        "missing.png",
        "--checkerboard",
        "9x6",
        "--square-mm",
        "25",
    ]))
    .unwrap_err()
    .to_string();
    assert!(e.contains("missing.png"), "{e}");
    assert!(Cli::try_parse_from(["calibrate", "--checkerboard", "9by6"]).is_err());
    assert!(Cli::try_parse_from(["calibrate", "--known-length", "1,2,3"]).is_err());
}

#[test]
fn multi_view_reports_coverage_and_writes_the_first_views_corners() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/calib");
    let tmp = tempfile::tempdir().unwrap();
    let corners = tmp.path().join("corners.csv");
    let out = tmp.path().join("cam.toml");
    let photos: Vec<String> = ["left01.jpg", "left03.jpg", "left08.jpg", "left12.jpg"]
        .iter()
        .map(|n| data.join(n).display().to_string())
        .collect();
    let mut argv = vec!["--checkerboard", "9x6", "--square-mm", "25"];
    argv.extend(photos.iter().map(String::as_str));
    let corners_s = corners.display().to_string();
    let out_s = out.display().to_string();
    argv.extend(["--corners-out", &corners_s, "--out", &out_s]);
    let report = run(&parse(&argv)).unwrap();
    // Four photographs of a board in the middle of the frame leave the image corners
    // uncovered: the report says so and what to do.
    let line = report
        .lines()
        .find(|l| l.starts_with("coverage: the boards cover "))
        .unwrap_or_else(|| panic!("{report}"));
    assert!(
        line.contains("extrapolated") && line.contains("near"),
        "{line}"
    );
    let csv = std::fs::read_to_string(&corners).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows[0], "col,row,x_px,y_px");
    assert_eq!(rows.len(), 1 + 54, "{csv}");
    assert!(
        rows[1].starts_with("0,0,") && rows[54].starts_with("8,5,"),
        "{csv}"
    );
    // --corners-out needs a checkerboard.
    let e = run(&parse(&[
        "--known-length",
        "0,0,10,0,5",
        "--corners-out",
        "x.csv",
        "i.png",
    ]))
    .unwrap_err()
    .to_string();
    assert!(e.contains("--corners-out"), "{e}");
}
