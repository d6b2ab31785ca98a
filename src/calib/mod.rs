//! Pixels to millimetres: the scale factor SF = Z/f = D/d (the paper's Eq. 3), measured from a
//! known length, from the camera geometry or from a checkerboard, plus optional lens distortion.
//!
//! Pure numeric code except [`camera_file`] (OpenCV YAML / JSON camera files) and the TOML
//! load/save of [`Calibration`].
//!
//! Layout: [`scale`] ([`Scale`], the three constructors), [`distortion`] (the OpenCV
//! Brown–Conrady model and its iterative inverse), [`camera_file`] (loading it), [`checkerboard`]
//! (inner-corner detection, sub-pixel refinement, grid ordering), [`homography`] (normalised
//! DLT), [`board_scale`] (corner spacing and the homography's local scale at the board centre),
//! [`calibration`] ([`Calibration`]: px displacement -> mm, TOML), [`synthetic`] (rendered boards
//! for tests and demos).
//!
//! Every scale is in undistorted pixels: when a [`Distortion`] is given, points are undistorted
//! first (corners before the board is measured, tracked points before the scale is applied).

pub mod board_scale;
pub mod calibration;
pub mod camera_file;
pub mod checkerboard;
pub mod distortion;
pub mod homography;
pub mod intrinsics;
pub mod scale;
pub mod synthetic;

use std::path::PathBuf;

pub use board_scale::{measure_board, BoardScale, BoardWarning, Spacing};
pub use calibration::{Calibration, Plane};
pub use checkerboard::{
    detect_checkerboard, detect_checkerboard_frame, BoardSize, Checkerboard, CheckerboardParams,
};
pub use distortion::Distortion;
pub use scale::Scale;

/// What can go wrong in calibration.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum CalibError {
    #[error("{name} = {value} is out of range: expected {expected}")]
    BadValue {
        name: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("the two points of the known length are the same point ({x_px}, {y_px}); they must be distinct")]
    SamePoints { x_px: f64, y_px: f64 },
    #[error("'{text}' is not a valid {what}: expected {expected}")]
    BadArgument {
        text: String,
        what: &'static str,
        expected: &'static str,
    },
    #[error("no checkerboard of {cols}x{rows} inner corners found{detail}")]
    NoBoard {
        cols: usize,
        rows: usize,
        detail: String,
    },
    #[error("the corner fit is degenerate: {reason}")]
    Degenerate { reason: String },
    #[error("undistorting ({u_px}, {v_px}) did not converge after {iterations} iterations (residual {residual_px:e} px); the point may lie outside the region where the distortion model is invertible")]
    UndistortDiverged {
        u_px: f64,
        v_px: f64,
        iterations: usize,
        residual_px: f64,
    },
    #[error("{path}: line {line}: key '{key}': {reason}")]
    CameraFile {
        path: PathBuf,
        line: usize,
        key: String,
        reason: String,
    },
    #[error(
        "{path}: no key '{keys}' found (needed: the camera matrix and the distortion coefficients)"
    )]
    CameraFileMissing { path: PathBuf, keys: String },
    #[error("cannot read {path}: {reason}")]
    Read { path: PathBuf, reason: String },
    #[error("cannot write {path}: {reason}")]
    Write { path: PathBuf, reason: String },
    #[error("{path}: {reason}")]
    Toml { path: PathBuf, reason: String },
    #[error("{reason}")]
    Usage { reason: String },
}

/// Checks that `value` is finite and strictly positive.
pub(crate) fn positive(name: &'static str, value: f64) -> Result<f64, CalibError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(CalibError::BadValue {
            name,
            value,
            expected: "a finite number > 0",
        })
    }
}

/// Checks that `value` is finite.
pub(crate) fn finite(name: &'static str, value: f64) -> Result<f64, CalibError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(CalibError::BadValue {
            name,
            value,
            expected: "a finite number",
        })
    }
}
