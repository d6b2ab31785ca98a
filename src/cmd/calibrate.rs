//! `dispwatch calibrate`: measure the pixel-to-millimetre scale from a checkerboard, a known
//! length or the camera geometry, and write it as the TOML that `analyze --calibration` and
//! the daemon config accept.
//!
//! With two or more checkerboard images it calibrates the camera itself (camera matrix and
//! Brown–Conrady distortion, [`crate::calib::intrinsics`]), writes OpenCV's YAML beside the
//! TOML, and takes the scale from the board in the first image, undistorted with the new lens.
//! `--plane` (or four `--plane-point`s) adds the structure's plane, so each target's millimetres
//! use the local scale and direction at its own place.

use std::path::{Path, PathBuf};

use crate::calib::camera_file::load_camera_file;
use crate::calib::checkerboard::detect_checkerboard_frame;
use crate::calib::homography::{fit_homography, jacobian};
use crate::calib::intrinsics::{board_points_mm, calibrate_camera, CameraCalibParams};
use crate::calib::{
    measure_board, BoardSize, CalibError, Calibration, CheckerboardParams, Distortion, Plane, Scale,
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

/// A marked point on the structure's plane: its image position and its plane coordinates,
/// `U,V,X_MM,Y_MM`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanePoint {
    /// Where the point is seen, px.
    pub image_px: (f64, f64),
    /// Its coordinates on the plane, mm.
    pub plane_mm: (f64, f64),
}

impl std::str::FromStr for PlanePoint {
    type Err = CalibError;
    fn from_str(s: &str) -> Result<Self, CalibError> {
        let bad = || CalibError::BadArgument {
            text: s.to_string(),
            what: "plane point",
            expected: "U,V,X_MM,Y_MM (image point in px, its plane coordinates in mm)",
        };
        let v = parse_numbers(s).ok_or_else(bad)?;
        match v[..] {
            [u, v, x, y] if [u, v, x, y].iter().all(|a| a.is_finite()) => Ok(Self {
                image_px: (u, v),
                plane_mm: (x, y),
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
    /// Image showing the checkerboard or the known length (png, tif, jpg, bmp, pgm). With
    /// `--checkerboard`, two or more images of the board in different poses calibrate the
    /// camera (lens distortion too); the first should show the board on the structure.
    pub images: Vec<PathBuf>,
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
    /// With several images: write OpenCV's camera YAML here (default: `--out` with `.yml`).
    #[arg(long, value_name = "FILE.yml")]
    pub yaml: Option<PathBuf>,
    /// The (first) checkerboard lies on the structure: store its plane, so every target is
    /// converted with the local scale and direction at its own place.
    #[arg(long)]
    pub plane: bool,
    /// A marked point on the structure's plane (give four or more; no checkerboard needed).
    #[arg(long, value_name = "U,V,X_MM,Y_MM", allow_hyphen_values = true)]
    pub plane_point: Vec<PlanePoint>,
    /// With `--checkerboard`: write the first image's refined corners here as CSV
    /// (`col,row,x_px,y_px`, image pixels as found, before any undistortion).
    #[arg(long, value_name = "FILE.csv")]
    pub corners_out: Option<PathBuf>,
}

const METHODS: &str = "--checkerboard COLSxROWS --square-mm S, --known-length X1,Y1,X2,Y2,MM, --distance-mm Z with --focal-mm F --pixel-pitch-um P, or four --plane-point U,V,X_MM,Y_MM";

fn load_image(image: Option<&PathBuf>, method: &str) -> Result<(PathBuf, Frame), CalibError> {
    let path = image.cloned().ok_or_else(|| CalibError::Usage {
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
        !args.plane_point.is_empty(),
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
    if args.corners_out.is_some() && args.checkerboard.is_none() {
        return Err(CalibError::Usage {
            reason: "--corners-out writes checkerboard corners: it needs --checkerboard"
                .to_string(),
        });
    }
    if args.plane && args.checkerboard.is_none() {
        return Err(CalibError::Usage {
            reason: "--plane takes the plane of the checkerboard: it needs --checkerboard"
                .to_string(),
        });
    }
    if args.images.len() > 1 && args.checkerboard.is_none() {
        return Err(CalibError::Usage {
            reason: format!(
                "{} images given: only --checkerboard takes more than one",
                args.images.len()
            ),
        });
    }
    if args.yaml.is_some() && args.images.len() < 2 {
        return Err(CalibError::Usage {
            reason: "--yaml writes a camera calibration, which needs --checkerboard with two or more images".to_string(),
        });
    }
    let mut distortion = args
        .distortion
        .as_deref()
        .map(load_camera_file)
        .transpose()?;
    let mut report = String::new();
    let mut note = String::new();
    let mut plane = None;
    let mut yaml = None;
    if args.checkerboard.is_some() && args.images.len() > 1 {
        if distortion.is_some() {
            return Err(CalibError::Usage {
                reason: "--distortion is estimated when several images are given; give one image to use a known lens".to_string(),
            });
        }
        let (camera, text) = camera_calibration(args, &mut report)?;
        distortion = Some(camera);
        yaml = Some(text);
    }
    let scale = if let Some(size) = args.checkerboard {
        checkerboard(
            args,
            size,
            distortion.as_ref(),
            &mut report,
            &mut note,
            &mut plane,
        )?
    } else if !args.plane_point.is_empty() {
        plane_points(
            args,
            distortion.as_ref(),
            &mut report,
            &mut note,
            &mut plane,
        )?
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
        (None, Some(d)) => {
            report += &format!(
                "lens distortion: estimated above (fx {:.1} px, fy {:.1} px, k1 {:+.4}), applied before the scale\n",
                d.fx, d.fy, d.k1
            )
        }
        _ => report += "lens distortion: none given (pixels taken as undistorted)\n",
    }
    let (px_x, px_y) = scale.px_per_mm();
    report += &format!(
        "scale x: {:.6} mm/px ({:.4} px/mm)\nscale y: {:.6} mm/px ({:.4} px/mm)\n",
        scale.mm_per_px_x, px_x, scale.mm_per_px_y, px_y
    );
    if plane.is_some() {
        report += "structure plane: stored; each target is converted with the local scale and direction at its own place (plane axes)\n";
    }
    let calibration = Calibration {
        scale,
        distortion,
        plane,
    };
    let mut toml = calibration.to_toml_string();
    if let Some(end) = toml.find('\n') {
        toml.insert_str(end + 1, &note);
    }
    if let Some(text) = &yaml {
        let path = args
            .yaml
            .clone()
            .or_else(|| args.out.as_ref().map(|p| p.with_extension("yml")));
        if let Some(path) = path {
            write_file(&path, text)?;
            report += &format!("wrote {} (OpenCV camera YAML)\n", path.display());
        }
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
    plane: &mut Option<Plane>,
) -> Result<Scale, CalibError> {
    let square_mm = square_mm(args)?;
    let (path, frame) = load_image(args.images.first(), "--checkerboard")?;
    let board = detect_checkerboard_frame(&frame, size, &CheckerboardParams::default())?;
    if let Some(out) = &args.corners_out {
        let mut csv = String::from("col,row,x_px,y_px\n");
        for (i, (x, y)) in board.corners_px.iter().enumerate() {
            csv += &format!("{},{},{x:.4},{y:.4}\n", i % size.cols, i / size.cols);
        }
        write_file(out, &csv)?;
    }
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
    if args.plane {
        *plane = Some(Plane::new(m.homography_mm_to_px)?);
    }
    m.scale()
}

fn square_mm(args: &CalibrateArgs) -> Result<f64, CalibError> {
    let square_mm = args.square_mm.ok_or_else(|| CalibError::Usage {
        reason: "--checkerboard needs --square-mm S (the side of one square in mm)".to_string(),
    })?;
    crate::calib::positive("square_mm", square_mm)
}

/// Several checkerboard images: detects the board in each (a view where it is not found is
/// reported and left out), calibrates the camera, reports the fit. Returns the lens and the
/// OpenCV YAML.
fn camera_calibration(
    args: &CalibrateArgs,
    report: &mut String,
) -> Result<(Distortion, String), CalibError> {
    let Some(size) = args.checkerboard else {
        return Err(CalibError::Usage {
            reason: "a camera calibration needs --checkerboard".to_string(),
        });
    };
    let square_mm = square_mm(args)?;
    let mut views = Vec::new();
    let mut names = Vec::new();
    let mut image_size = None;
    *report += &format!(
        "camera calibration: {} images of a {size} checkerboard, {square_mm} mm squares\n",
        args.images.len()
    );
    for path in &args.images {
        let (path, frame) = load_image(Some(path), "--checkerboard")?;
        let dims = (frame.width(), frame.height());
        match image_size {
            None => image_size = Some(dims),
            Some(d) if d != dims => {
                return Err(CalibError::Usage {
                    reason: format!(
                        "{} is {}x{} px but the first image is {}x{} px: one camera, one size",
                        path.display(),
                        dims.0,
                        dims.1,
                        d.0,
                        d.1
                    ),
                })
            }
            Some(_) => {}
        }
        match detect_checkerboard_frame(&frame, size, &CheckerboardParams::default()) {
            Ok(b) => {
                views.push(b.corners_px);
                names.push(path);
            }
            Err(e) => *report += &format!("  {}: left out: {e}\n", path.display()),
        }
    }
    if views.len() < 2 {
        return Err(CalibError::Usage {
            reason: format!(
                "the board was found in {} of the {} images; a camera calibration needs at least 2",
                views.len(),
                args.images.len()
            ),
        });
    }
    if names.first() != args.images.first() {
        return Err(CalibError::Usage {
            reason: "the board was not found in the first image, which gives the scale".to_string(),
        });
    }
    let dims = image_size.unwrap_or((0, 0));
    let params = CameraCalibParams::default();
    let fit = calibrate_camera(
        &board_points_mm(size.cols, size.rows, square_mm),
        &views,
        dims,
        &params,
    )?;
    let d = &fit.camera;
    *report += &format!(
        "camera matrix: fx {:.2} px, fy {:.2} px, cx {:.2} px, cy {:.2} px\n",
        d.fx, d.fy, d.cx, d.cy
    );
    *report += &format!(
        "distortion: k1 {:+.5}, k2 {:+.5}, p1 {:+.6}, p2 {:+.6}, k3 {:+.5}\n",
        d.k1, d.k2, d.p1, d.p2, d.k3
    );
    *report += &format!(
        "reprojection RMS: {:.3} px over {} views ({} Levenberg-Marquardt iterations)\n",
        fit.rms_px,
        views.len(),
        fit.iterations
    );
    let cov = &fit.coverage;
    *report += &format!(
        "coverage: the boards cover {:.0} % of the image{}\n",
        100.0 * cov.fraction,
        if cov.uncovered_corners.is_empty() {
            String::new()
        } else {
            format!(
                "; no view reaches the {} corner{}: the distortion there is extrapolated (k2 and k3 are poorly fixed), add views with the board near {}",
                cov.uncovered_corners.join(", "),
                if cov.uncovered_corners.len() == 1 { "" } else { "s" },
                if cov.uncovered_corners.len() == 1 { "it" } else { "them" }
            )
        }
    );
    for (i, (name, rms)) in names.iter().zip(&fit.view_rms_px).enumerate() {
        let flag = if fit.poor_views.contains(&i) {
            "  <- does not fit: re-take it or leave it out"
        } else {
            ""
        };
        *report += &format!(
            "  view {:>2}: {:.3} px  {}{flag}\n",
            i + 1,
            rms,
            name.display()
        );
    }
    if !fit.poor_views.is_empty() {
        *report += &format!(
            "warning: {} view(s) fit much worse than the others (more than {} x the median and {} px)\n",
            fit.poor_views.len(),
            params.poor_view_factor,
            params.poor_view_floor_px
        );
    }
    let yaml = fit.to_opencv_yaml((size.cols, size.rows), square_mm);
    Ok((fit.camera, yaml))
}

/// Four or more marked points of known plane coordinates: the plane homography, and the local
/// scale at the points' centroid as `[scale]`.
fn plane_points(
    args: &CalibrateArgs,
    distortion: Option<&Distortion>,
    report: &mut String,
    note: &mut String,
    plane: &mut Option<Plane>,
) -> Result<Scale, CalibError> {
    let pts = &args.plane_point;
    if pts.len() < 4 {
        return Err(CalibError::Usage {
            reason: format!(
                "--plane-point needs at least 4 points (no three on a line), got {}",
                pts.len()
            ),
        });
    }
    let image: Vec<(f64, f64)> = pts
        .iter()
        .map(|p| match distortion {
            Some(d) => d.undistort_point(p.image_px),
            None => Ok(p.image_px),
        })
        .collect::<Result<_, _>>()?;
    let plane_mm: Vec<(f64, f64)> = pts.iter().map(|p| p.plane_mm).collect();
    let h = fit_homography(&plane_mm, &image)?;
    let n = pts.len() as f64;
    let centre_mm = plane_mm
        .iter()
        .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
    let j_inv = jacobian(&h, centre_mm)
        .try_inverse()
        .ok_or_else(|| CalibError::Degenerate {
            reason: "the plane points give a singular homography (three on a line?)".to_string(),
        })?;
    let scale = Scale::new(
        j_inv[(0, 0)].hypot(j_inv[(1, 0)]),
        j_inv[(0, 1)].hypot(j_inv[(1, 1)]),
    )?;
    *report += &format!(
        "method: {} marked points on the structure's plane (homography)\n",
        pts.len()
    );
    *note = format!(
        "# from {} marked plane points: local scale at their centroid ({:.1}, {:.1}) mm\n",
        pts.len(),
        centre_mm.0,
        centre_mm.1
    );
    *plane = Some(Plane::new(h)?);
    Ok(scale)
}

fn known_length(
    args: &CalibrateArgs,
    kl: KnownLength,
    distortion: Option<&Distortion>,
    report: &mut String,
    note: &mut String,
) -> Result<Scale, CalibError> {
    if let Some(path) = args.images.first() {
        let (_, frame) = load_image(Some(path), "--known-length")?;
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
