//! `dispwatch calibrate`: measure the pixel-to-millimetre scale from a checkerboard, a known
//! length or the camera geometry, and write it as the TOML that `analyze --calibration` and
//! the daemon config accept.

use std::path::{Path, PathBuf};

use crate::calib::camera_file::load_camera_file;
use crate::calib::checkerboard::detect_checkerboard_frame;
use crate::calib::{
    measure_board, BoardSize, CalibError, Calibration, CheckerboardParams, Distortion, Scale,
};
use crate::capture::files::load_frame;
use crate::track::Frame;

/// Two image points and the true distance between them: `X1,Y1,X2,Y2,MM`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KnownLength {
    /// First point, px.
    pub p1_px: (f64, f64),
    /// Second point, px.
    pub p2_px: (f64, f64),
    /// True distance between them on the structure, mm.
    pub length_mm: f64,
}

/// Comma-separated numbers, spaces allowed around them; `None` when any is not a number.
fn parse_numbers(s: &str) -> Option<Vec<f64>> {
    s.split(',').map(|p| p.trim().parse::<f64>().ok()).collect()
}

impl std::str::FromStr for KnownLength {
    type Err = CalibError;
    fn from_str(s: &str) -> Result<Self, CalibError> {
        let bad = || CalibError::BadArgument {
            text: s.to_string(),
            what: "known length",
            expected: "X1,Y1,X2,Y2,MM (two image points in px and their distance in mm)",
        };
        let v = parse_numbers(s).ok_or_else(bad)?;
        match v[..] {
            [x1, y1, x2, y2, mm] => Ok(Self {
                p1_px: (x1, y1),
                p2_px: (x2, y2),
                length_mm: mm,
            }),
            _ => Err(bad()),
        }
    }
}

/// Sensor pixel pitch: one value for square pixels or `X,Y`, micrometres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PixelPitch {
    /// Pitch along x, um.
    pub x_um: f64,
    /// Pitch along y, um.
    pub y_um: f64,
}

impl std::str::FromStr for PixelPitch {
    type Err = CalibError;
    fn from_str(s: &str) -> Result<Self, CalibError> {
        let bad = || CalibError::BadArgument {
            text: s.to_string(),
            what: "pixel pitch",
            expected: "UM or X_UM,Y_UM (micrometres, e.g. 3.45 or 3.45,3.45)",
        };
        let v = parse_numbers(s).ok_or_else(bad)?;
        match v[..] {
            [p] => Ok(Self { x_um: p, y_um: p }),
            [x, y] => Ok(Self { x_um: x, y_um: y }),
            _ => Err(bad()),
        }
    }
}

/// Arguments of `dispwatch calibrate`. Choose exactly one method: `--checkerboard` with
/// `--square-mm`, `--known-length`, or `--distance-mm` with `--focal-mm` and
/// `--pixel-pitch-um` (or with `--distortion`, whose camera matrix gives the focal length in px).
#[derive(clap::Args, Clone, Debug, Default, PartialEq)]
pub struct CalibrateArgs {
    /// Image showing the checkerboard or the known length (png, tif, jpg, bmp, pgm).
    pub image: Option<PathBuf>,
    /// Measure a checkerboard with this many inner corners (squares minus one per side).
    #[arg(long, value_name = "COLSxROWS")]
    pub checkerboard: Option<BoardSize>,
    /// Side of one checkerboard square, mm.
    #[arg(long, value_name = "MM")]
    pub square_mm: Option<f64>,
    /// Two image points and their true distance: SF = D/d.
    #[arg(long, value_name = "X1,Y1,X2,Y2,MM", allow_hyphen_values = true)]
    pub known_length: Option<KnownLength>,
    /// Distance from the camera to the target plane, mm: SF = Z/f.
    #[arg(long, value_name = "MM")]
    pub distance_mm: Option<f64>,
    /// Lens focal length, mm.
    #[arg(long, value_name = "MM")]
    pub focal_mm: Option<f64>,
    /// Sensor pixel pitch, um (one value, or X,Y).
    #[arg(long, value_name = "UM")]
    pub pixel_pitch_um: Option<PixelPitch>,
    /// Camera matrix and distortion coefficients (OpenCV YAML or JSON), applied before the scale.
    #[arg(long, value_name = "FILE")]
    pub distortion: Option<PathBuf>,
    /// Write the calibration TOML here (else it is printed after the report).
    #[arg(long, value_name = "FILE.toml")]
    pub out: Option<PathBuf>,
}

const METHODS: &str = "--checkerboard COLSxROWS --square-mm S, --known-length X1,Y1,X2,Y2,MM, or --distance-mm Z with --focal-mm F --pixel-pitch-um P";

fn load_image(image: &Option<PathBuf>, method: &str) -> Result<(PathBuf, Frame), CalibError> {
    let path = image.clone().ok_or_else(|| CalibError::Usage {
        reason: format!("{method} needs the IMAGE argument"),
    })?;
    let frame = load_frame(&path).map_err(|e| CalibError::Read {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    Ok((path, frame))
}

/// Runs the command: returns the report (and the TOML when `--out` is not given); writes the
/// TOML to `--out` otherwise.
pub fn run(args: &CalibrateArgs) -> Result<String, CalibError> {
    let geometry =
        args.distance_mm.is_some() || args.focal_mm.is_some() || args.pixel_pitch_um.is_some();
    let chosen = [
        args.checkerboard.is_some(),
        args.known_length.is_some(),
        geometry,
    ];
    let n = chosen.iter().filter(|&&c| c).count();
    if n != 1 {
        return Err(CalibError::Usage {
            reason: format!(
                "choose exactly one calibration method ({} given): {METHODS}",
                if n == 0 { "none" } else { "more than one" }
            ),
        });
    }
    if args.square_mm.is_some() && args.checkerboard.is_none() {
        return Err(CalibError::Usage {
            reason: "--square-mm only applies to --checkerboard".to_string(),
        });
    }
    let distortion = args
        .distortion
        .as_deref()
        .map(load_camera_file)
        .transpose()?;
    let mut report = String::new();
    let mut note = String::new();
    let scale = if let Some(size) = args.checkerboard {
        checkerboard(args, size, distortion.as_ref(), &mut report, &mut note)?
    } else if let Some(kl) = args.known_length {
        known_length(args, kl, distortion.as_ref(), &mut report, &mut note)?
    } else {
        geometry_scale(args, distortion.as_ref(), &mut report, &mut note)?
    };
    match (&args.distortion, &distortion) {
        (Some(p), Some(d)) => {
            report += &format!(
            "lens distortion: {} (fx {:.1} px, fy {:.1} px, k1 {:+.4}), applied before the scale\n",
            p.display(),
            d.fx,
            d.fy,
            d.k1
        )
        }
        _ => report += "lens distortion: none given (pixels taken as undistorted)\n",
    }
    let (px_x, px_y) = scale.px_per_mm();
    report += &format!(
        "scale x: {:.6} mm/px ({:.4} px/mm)\nscale y: {:.6} mm/px ({:.4} px/mm)\n",
        scale.mm_per_px_x, px_x, scale.mm_per_px_y, px_y
    );
    let calibration = Calibration { scale, distortion };
    let mut toml = calibration.to_toml_string();
    if let Some(end) = toml.find('\n') {
        toml.insert_str(end + 1, &note);
    }
    match &args.out {
        Some(path) => {
            write_file(path, &toml)?;
            report += &format!("wrote {}\n", path.display());
        }
        None => {
            report += "\n";
            report += &toml;
        }
    }
    Ok(report)
}

fn write_file(path: &Path, text: &str) -> Result<(), CalibError> {
    std::fs::write(path, text).map_err(|e| CalibError::Write {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

fn checkerboard(
    args: &CalibrateArgs,
    size: BoardSize,
    distortion: Option<&Distortion>,
    report: &mut String,
    note: &mut String,
) -> Result<Scale, CalibError> {
    let square_mm = args.square_mm.ok_or_else(|| CalibError::Usage {
        reason: "--checkerboard needs --square-mm S (the side of one square in mm)".to_string(),
    })?;
    crate::calib::positive("square_mm", square_mm)?;
    let (path, frame) = load_image(&args.image, "--checkerboard")?;
    let board = detect_checkerboard_frame(&frame, size, &CheckerboardParams::default())?;
    let m = measure_board(&board, square_mm, distortion)?;
    *report += &format!(
        "method: checkerboard of {size} inner corners, {square_mm} mm squares, in {} ({}x{} px)\n",
        path.display(),
        frame.width(),
        frame.height()
    );
    *report += &format!(
        "corners found: {} (smoothing {} px); fit to a flat board: {:.3} px RMS\n",
        m.corners_px.len(),
        board.sigma_px,
        m.reprojection_rms_px
    );
    for (name, s) in [("rows", &m.along_rows), ("columns", &m.along_cols)] {
        *report += &format!(
            "spacing along board {name:<7} {:.4} px (spread {:.3} %) -> {:.6} mm/px\n",
            s.mean_px,
            s.relative_spread * 100.0,
            s.mm_per_px
        );
    }
    *report += &format!(
        "homography scale at the board centre ({:.1}, {:.1}) px: x {:.6} mm/px, y {:.6} mm/px (used)\n",
        m.centre_px.0, m.centre_px.1, m.centre_mm_per_px_x, m.centre_mm_per_px_y
    );
    for w in &m.warnings {
        *report += &format!("warning: {w}\n");
    }
    *note = format!(
        "# from a {size} checkerboard ({square_mm} mm squares) in {}: homography scale at the board centre ({:.1}, {:.1}) px\n",
        path.display(),
        m.centre_px.0,
        m.centre_px.1
    );
    m.scale()
}

fn known_length(
    args: &CalibrateArgs,
    kl: KnownLength,
    distortion: Option<&Distortion>,
    report: &mut String,
    note: &mut String,
) -> Result<Scale, CalibError> {
    if let Some(path) = &args.image {
        let (_, frame) = load_image(&Some(path.clone()), "--known-length")?;
        let (w, h) = (frame.width() as f64, frame.height() as f64);
        for p in [kl.p1_px, kl.p2_px] {
            if !(p.0 >= -0.5 && p.1 >= -0.5 && p.0 <= w - 0.5 && p.1 <= h - 0.5) {
                return Err(CalibError::Usage {
                    reason: format!(
                        "--known-length point ({}, {}) lies outside the {w}x{h} image {}",
                        p.0,
                        p.1,
                        path.display()
                    ),
                });
            }
        }
    }
    let (p1, p2) = match distortion {
        Some(d) => (d.undistort_point(kl.p1_px)?, d.undistort_point(kl.p2_px)?),
        None => (kl.p1_px, kl.p2_px),
    };
    let scale = Scale::from_known_length(p1, p2, kl.length_mm)?;
    let d_px = (p2.0 - p1.0).hypot(p2.1 - p1.1);
    *report += &format!(
        "method: known length {} mm between ({}, {}) and ({}, {}) px: {:.4} px apart\n",
        kl.length_mm, kl.p1_px.0, kl.p1_px.1, kl.p2_px.0, kl.p2_px.1, d_px
    );
    *note = format!(
        "# from a known length of {} mm over {:.4} px (SF = D/d)\n",
        kl.length_mm, d_px
    );
    Ok(scale)
}

fn geometry_scale(
    args: &CalibrateArgs,
    distortion: Option<&Distortion>,
    report: &mut String,
    note: &mut String,
) -> Result<Scale, CalibError> {
    let z = args.distance_mm.ok_or_else(|| CalibError::Usage {
        reason: "the camera-geometry method needs --distance-mm Z".to_string(),
    })?;
    match (args.focal_mm, args.pixel_pitch_um, distortion) {
        (Some(f), Some(pitch), _) => {
            let s = Scale::from_geometry(z, f, pitch.x_um, pitch.y_um)?;
            *report += &format!(
                "method: camera geometry, Z = {z} mm, f = {f} mm, pixel pitch {} x {} um (SF = Z/f)\n",
                pitch.x_um, pitch.y_um
            );
            *note = format!(
                "# from Z = {z} mm, f = {f} mm, pitch {} x {} um (SF = Z/f)\n",
                pitch.x_um, pitch.y_um
            );
            Ok(s)
        }
        (None, None, Some(d)) => {
            let s = Scale::from_geometry_px(z, d.fx, d.fy)?;
            *report += &format!(
                "method: camera geometry, Z = {z} mm, focal length from the camera matrix (fx {} px, fy {} px)\n",
                d.fx, d.fy
            );
            *note = format!(
                "# from Z = {z} mm and the camera matrix fx = {} px, fy = {} px (SF = Z/f)\n",
                d.fx, d.fy
            );
            Ok(s)
        }
        _ => Err(CalibError::Usage {
            reason: "the camera-geometry method needs --distance-mm with both --focal-mm and --pixel-pitch-um (or with --distortion, whose camera matrix gives the focal length in px)".to_string(),
        }),
    }
}
