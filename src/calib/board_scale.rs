//! The scale of a detected checkerboard, two ways:
//!
//! - **Corner spacing**: the mean distance between neighbouring corners along the board's rows
//!   and along its columns, each with its relative spread (std / mean). A board square to the
//!   camera has a spread near zero; a tilted board (perspective) has a spread of a few percent,
//!   which is reported as a warning.
//! - **Homography**: a plane-to-plane fit from board millimetres to image pixels (normalised
//!   DLT); its Jacobian at the board centre, inverted, gives millimetres per pixel for a one-pixel
//!   step along image x and image y. This is the local scale where the board is, correct under
//!   perspective and independent of the board's rotation, and it is what [`BoardScale::scale`]
//!   returns.

use nalgebra::Matrix3;

use super::checkerboard::{BoardSize, Checkerboard};
use super::homography::{fit_homography, jacobian, map_point};
use super::{positive, CalibError, Distortion, Scale};

/// Relative spread of corner spacing above which the board is reported as tilted.
pub const TILT_SPREAD_LIMIT: f64 = 0.01;
/// Reprojection RMS above which the corners are reported as not lying on a plane, px.
pub const REPROJECTION_LIMIT_PX: f64 = 0.3;

/// Corner spacing along one board direction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spacing {
    /// Mean distance between neighbouring corners, px.
    pub mean_px: f64,
    /// Standard deviation of that distance, px.
    pub std_px: f64,
    /// `std_px / mean_px`, dimensionless.
    pub relative_spread: f64,
    /// Square size over mean spacing, mm/px.
    pub mm_per_px: f64,
    /// Number of neighbour pairs measured.
    pub pairs: usize,
}

impl Spacing {
    fn from_distances(d: &[f64], square_mm: f64) -> Self {
        let n = d.len() as f64;
        let mean = d.iter().sum::<f64>() / n;
        let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        Self {
            mean_px: mean,
            std_px: var.sqrt(),
            relative_spread: var.sqrt() / mean,
            mm_per_px: square_mm / mean,
            pairs: d.len(),
        }
    }
}

/// Something about the board measurement the user should know.
#[derive(Clone, Debug, PartialEq)]
pub enum BoardWarning {
    /// Corner spacing varies by more than [`TILT_SPREAD_LIMIT`]: the board is not square to the
    /// camera (or bent). The homography scale at the board centre is still right for points
    /// near the board, but the scale changes across the field of view.
    Tilted {
        /// `"rows"` or `"columns"`.
        along: &'static str,
        /// Relative spread of the spacing, dimensionless.
        relative_spread: f64,
    },
    /// The corners do not fit a plane-to-plane mapping to within [`REPROJECTION_LIMIT_PX`]:
    /// uncorrected lens distortion, a bent board or a bad detection.
    PoorFit {
        /// RMS distance between the corners and the fitted homography, px.
        rms_px: f64,
    },
}

impl std::fmt::Display for BoardWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BoardWarning::Tilted {
                along,
                relative_spread,
            } => write!(
                f,
                "corner spacing along the board {along} varies by {:.2} % (more than {:.0} %): the board is tilted to the camera, so the scale changes across the image; the homography scale at the board centre is used",
                relative_spread * 100.0,
                TILT_SPREAD_LIMIT * 100.0
            ),
            BoardWarning::PoorFit { rms_px } => write!(
                f,
                "the corners fit a flat board with {rms_px:.2} px RMS error (more than {REPROJECTION_LIMIT_PX} px): lens distortion not corrected, a bent board, or a bad detection"
            ),
        }
    }
}

/// The measured scale of one board.
#[derive(Clone, Debug, PartialEq)]
pub struct BoardScale {
    /// Inner-corner counts.
    pub size: BoardSize,
    /// Side of one square, mm.
    pub square_mm: f64,
    /// The corners measured (undistorted when a distortion model was given), px, row-major.
    pub corners_px: Vec<(f64, f64)>,
    /// Spacing between neighbours along the board's rows.
    pub along_rows: Spacing,
    /// Spacing between neighbours along the board's columns.
    pub along_cols: Spacing,
    /// Board millimetres -> image pixels.
    pub homography_mm_to_px: Matrix3<f64>,
    /// RMS distance between the corners and the homography's prediction, px.
    pub reprojection_rms_px: f64,
    /// The board centre in the image, px.
    pub centre_px: (f64, f64),
    /// Millimetres on the board per pixel step along image x at the board centre, mm/px.
    pub centre_mm_per_px_x: f64,
    /// Millimetres on the board per pixel step along image y at the board centre, mm/px.
    pub centre_mm_per_px_y: f64,
    /// What the user should know (tilted board, poor fit).
    pub warnings: Vec<BoardWarning>,
}

impl BoardScale {
    /// The scale to use: the homography's local scale at the board centre along image x and y
    /// (right under perspective, unlike the mean spacing).
    pub fn scale(&self) -> Result<Scale, CalibError> {
        Scale::new(self.centre_mm_per_px_x, self.centre_mm_per_px_y)
    }

    /// The scale from the mean corner spacing (board rows -> x, board columns -> y); equal to
    /// [`BoardScale::scale`] for a board square to the camera and aligned with the image.
    pub fn spacing_scale(&self) -> Result<Scale, CalibError> {
        Scale::new(self.along_rows.mm_per_px, self.along_cols.mm_per_px)
    }
}

/// Measures `board` with squares of `square_mm`, undistorting the corners first when
/// `distortion` is given (the scale is then in undistorted pixels, as
/// [`super::Calibration::displacement_mm`] expects).
pub fn measure_board(
    board: &Checkerboard,
    square_mm: f64,
    distortion: Option<&Distortion>,
) -> Result<BoardScale, CalibError> {
    let square_mm = positive("square_mm", square_mm)?;
    let (cols, rows) = (board.size.cols, board.size.rows);
    if board.corners_px.len() != cols * rows || cols < 2 || rows < 2 {
        return Err(CalibError::Degenerate {
            reason: format!(
                "{} corners given for a {cols}x{rows} board",
                board.corners_px.len()
            ),
        });
    }
    let corners: Vec<(f64, f64)> = match distortion {
        Some(d) => board
            .corners_px
            .iter()
            .map(|&p| d.undistort_point(p))
            .collect::<Result<_, _>>()?,
        None => board.corners_px.clone(),
    };
    let at = |c: usize, r: usize| corners[r * cols + c];
    let dist = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).hypot(a.1 - b.1);
    let mut d_rows = Vec::with_capacity((cols - 1) * rows);
    let mut d_cols = Vec::with_capacity(cols * (rows - 1));
    for r in 0..rows {
        for c in 0..cols {
            if c + 1 < cols {
                d_rows.push(dist(at(c, r), at(c + 1, r)));
            }
            if r + 1 < rows {
                d_cols.push(dist(at(c, r), at(c, r + 1)));
            }
        }
    }
    let along_rows = Spacing::from_distances(&d_rows, square_mm);
    let along_cols = Spacing::from_distances(&d_cols, square_mm);

    let board_mm: Vec<(f64, f64)> = (0..rows)
        .flat_map(|r| (0..cols).map(move |c| (c as f64 * square_mm, r as f64 * square_mm)))
        .collect();
    let h = fit_homography(&board_mm, &corners)?;
    let sq_err: f64 = board_mm
        .iter()
        .zip(&corners)
        .map(|(&m, &p)| {
            let q = map_point(&h, m);
            (q.0 - p.0).powi(2) + (q.1 - p.1).powi(2)
        })
        .sum();
    let reprojection_rms_px = (sq_err / corners.len() as f64).sqrt();
    let centre_mm = (
        (cols - 1) as f64 * square_mm / 2.0,
        (rows - 1) as f64 * square_mm / 2.0,
    );
    let centre_px = map_point(&h, centre_mm);
    // d(mm)/d(px) = J⁻¹; its columns are the board displacements of unit image steps.
    let j_inv = jacobian(&h, centre_mm)
        .try_inverse()
        .ok_or_else(|| CalibError::Degenerate {
            reason: "the fitted homography is singular at the board centre".to_string(),
        })?;
    let centre_mm_per_px_x = j_inv[(0, 0)].hypot(j_inv[(1, 0)]);
    let centre_mm_per_px_y = j_inv[(0, 1)].hypot(j_inv[(1, 1)]);

    let mut warnings = Vec::new();
    for (along, s) in [("rows", &along_rows), ("columns", &along_cols)] {
        if s.relative_spread > TILT_SPREAD_LIMIT {
            warnings.push(BoardWarning::Tilted {
                along,
                relative_spread: s.relative_spread,
            });
        }
    }
    if reprojection_rms_px > REPROJECTION_LIMIT_PX {
        warnings.push(BoardWarning::PoorFit {
            rms_px: reprojection_rms_px,
        });
    }
    Ok(BoardScale {
        size: board.size,
        square_mm,
        corners_px: corners,
        along_rows,
        along_cols,
        homography_mm_to_px: h,
        reprojection_rms_px,
        centre_px,
        centre_mm_per_px_x,
        centre_mm_per_px_y,
        warnings,
    })
}
