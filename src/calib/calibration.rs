//! A complete calibration: scale plus optional lens distortion, and its TOML form
//!
//! ```toml
//! # written by dispwatch calibrate
//! [scale]
//! mm_per_px_x = 0.1234
//! mm_per_px_y = 0.1236
//!
//! [distortion]   # optional
//! fx = 900.0
//! # ... fy, cx, cy, k1, k2, p1, p2, k3 (k4, k5, k6 for 8-coefficient calibrations)
//!
//!
//! [plane]       # optional: the structure's plane
//! # plane millimetres -> undistorted image pixels, row-major
//! homography = [[1.21, 0.02, 330.0], [-0.01, 1.19, 250.0], [1e-5, 2e-4, 1.0]]
//! ```
//!
//! which `analyze --calibration FILE` and the daemon config accept. Unknown keys are errors.
//!
//! With a `[plane]`, every displacement is measured on the structure's plane at the point's own
//! place: both positions are undistorted and mapped to plane millimetres through the inverse
//! homography, so a scale that changes across the image (a camera looking at the plane at an
//! angle) is followed exactly, and x/y are the plane's axes (the board's rows and columns).
//! Without one, `[scale]` (the local scale where the board was) applies everywhere.

use std::path::Path;

use nalgebra::Matrix3;

use super::homography::map_point;
use super::{CalibError, Distortion, Scale};

/// The structure's plane: a homography from plane millimetres to undistorted image pixels.
///
/// Invariant: finite and invertible (checked when parsed and by [`Plane::new`]).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "RawPlane", into = "RawPlane")]
pub struct Plane {
    to_image: Matrix3<f64>,
    to_plane: Matrix3<f64>,
}

#[derive(Clone, Copy, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPlane {
    /// Row-major 3x3, plane mm -> undistorted px.
    homography: [[f64; 3]; 3],
}

impl TryFrom<RawPlane> for Plane {
    type Error = CalibError;
    fn try_from(r: RawPlane) -> Result<Self, CalibError> {
        let h = r.homography;
        Plane::new(Matrix3::new(
            h[0][0], h[0][1], h[0][2], h[1][0], h[1][1], h[1][2], h[2][0], h[2][1], h[2][2],
        ))
    }
}

impl From<Plane> for RawPlane {
    fn from(p: Plane) -> Self {
        let h = p.to_image;
        RawPlane {
            homography: [
                [h[(0, 0)], h[(0, 1)], h[(0, 2)]],
                [h[(1, 0)], h[(1, 1)], h[(1, 2)]],
                [h[(2, 0)], h[(2, 1)], h[(2, 2)]],
            ],
        }
    }
}

impl Plane {
    /// From the homography plane mm -> undistorted image px; scaled so that `h[(2, 2)] = 1`
    /// when that is not zero.
    pub fn new(h: Matrix3<f64>) -> Result<Self, CalibError> {
        let bad = |reason: &str| CalibError::Degenerate {
            reason: format!("[plane] homography {reason}"),
        };
        if h.iter().any(|v| !v.is_finite()) {
            return Err(bad("has a value that is not a finite number"));
        }
        let h = if h[(2, 2)].abs() > 1e-300 {
            h / h[(2, 2)]
        } else {
            h
        };
        let det = h.determinant();
        let scale = h.fixed_view::<2, 2>(0, 0).norm().powi(2);
        if det.abs().partial_cmp(&(1e-12 * scale.max(1e-300))) != Some(std::cmp::Ordering::Greater)
        {
            return Err(bad("is singular (the plane is seen edge on)"));
        }
        let inv = h.try_inverse().ok_or_else(|| bad("is not invertible"))?;
        Ok(Self {
            to_image: h,
            to_plane: inv,
        })
    }

    /// Plane mm -> undistorted image px.
    pub fn homography(&self) -> &Matrix3<f64> {
        &self.to_image
    }

    /// The plane point, mm, seen at undistorted pixel `p_px`.
    pub fn to_plane_mm(&self, p_px: (f64, f64)) -> (f64, f64) {
        map_point(&self.to_plane, p_px)
    }

    /// The undistorted pixel where plane point `p_mm` is seen.
    pub fn to_image_px(&self, p_mm: (f64, f64)) -> (f64, f64) {
        map_point(&self.to_image, p_mm)
    }
}

/// Scale plus optional lens distortion: tracked pixel displacements -> millimetres.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// Millimetres per undistorted pixel.
    pub scale: Scale,
    /// Lens model applied to tracked points before the scale; `None` for a distortion-free
    /// (or already rectified) image.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distortion: Option<Distortion>,
    /// The structure's plane; when given, displacements are measured on it (see the module
    /// doc) and `scale` is only the local scale where the board was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plane: Option<Plane>,
}

impl Calibration {
    /// A calibration without lens distortion.
    pub fn new(scale: Scale) -> Self {
        Self {
            scale,
            distortion: None,
            plane: None,
        }
    }

    /// The displacement in mm of a point tracked from `ref_point_px` (in the reference frame)
    /// by `disp_px`: both positions are undistorted, subtracted, and the difference is scaled.
    /// Without distortion this is `disp_px` times the scale. With a [`Plane`], both undistorted
    /// positions are mapped to the plane and the result is in plane millimetres along its axes.
    pub fn displacement_mm(
        &self,
        ref_point_px: (f64, f64),
        disp_px: (f64, f64),
    ) -> Result<(f64, f64), CalibError> {
        let moved_px = (ref_point_px.0 + disp_px.0, ref_point_px.1 + disp_px.1);
        let (a, b) = match &self.distortion {
            Some(d) => (
                d.undistort_point(ref_point_px)?,
                d.undistort_point(moved_px)?,
            ),
            None if self.plane.is_none() => return Ok(self.scale.apply(disp_px)),
            None => (ref_point_px, moved_px),
        };
        match &self.plane {
            Some(plane) => {
                let (pa, pb) = (plane.to_plane_mm(a), plane.to_plane_mm(b));
                let d = (pb.0 - pa.0, pb.1 - pa.1);
                if !(d.0.is_finite() && d.1.is_finite()) {
                    return Err(CalibError::Degenerate {
                        reason: format!(
                            "the point ({:.1}, {:.1}) px lies on the [plane]'s horizon",
                            ref_point_px.0, ref_point_px.1
                        ),
                    });
                }
                Ok(d)
            }
            None => Ok(self.scale.apply((b.0 - a.0, b.1 - a.1))),
        }
    }

    /// Parses the TOML form; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<Self, CalibError> {
        toml::from_str(text).map_err(|e| CalibError::Toml {
            path: origin.to_path_buf(),
            reason: e.to_string().trim_end().to_string(),
        })
    }

    /// Reads a calibration TOML file.
    pub fn load_toml(path: &Path) -> Result<Self, CalibError> {
        let text = std::fs::read_to_string(path).map_err(|e| CalibError::Read {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Self::from_toml_str(&text, path)
    }

    /// The TOML form, values written with full round-trip precision.
    pub fn to_toml_string(&self) -> String {
        let mut s = String::from("# written by dispwatch calibrate\n[scale]\n");
        let (px_x, px_y) = self.scale.px_per_mm();
        s += &format!("# {:.4} px/mm along x, {:.4} px/mm along y\n", px_x, px_y);
        s += &format!("mm_per_px_x = {:?}\n", self.scale.mm_per_px_x);
        s += &format!("mm_per_px_y = {:?}\n", self.scale.mm_per_px_y);
        if let Some(d) = &self.distortion {
            s += "\n# lens distortion (OpenCV model), applied to tracked points before the scale\n";
            s += "[distortion]\n";
            let mut fields = vec![
                ("fx", d.fx),
                ("fy", d.fy),
                ("cx", d.cx),
                ("cy", d.cy),
                ("k1", d.k1),
                ("k2", d.k2),
                ("p1", d.p1),
                ("p2", d.p2),
                ("k3", d.k3),
            ];
            if d.is_rational() {
                fields.extend([("k4", d.k4), ("k5", d.k5), ("k6", d.k6)]);
            }
            for (k, v) in fields {
                s += &format!("{k} = {v:?}\n");
            }
        }
        if let Some(p) = &self.plane {
            let h = p.homography();
            s += "\n# the structure's plane: displacements are measured on it at each target's place\n";
            s += "[plane]\n# plane mm -> undistorted image px, row-major\nhomography = [";
            let rows: Vec<String> = (0..3)
                .map(|r| format!("[{:?}, {:?}, {:?}]", h[(r, 0)], h[(r, 1)], h[(r, 2)]))
                .collect();
            s += &rows.join(", ");
            s += "]\n";
        }
        s
    }

    /// Writes [`Calibration::to_toml_string`] to `path`.
    pub fn save_toml(&self, path: &Path) -> Result<(), CalibError> {
        std::fs::write(path, self.to_toml_string()).map_err(|e| CalibError::Write {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests may panic on failure
    use super::*;

    fn with_distortion() -> Calibration {
        Calibration {
            scale: Scale::new(0.1234, 0.123_612_345_678_9).unwrap(),
            distortion: Some(
                Distortion::new(
                    [[900.0, 0.0, 955.0], [0.0, 905.0, 545.0], [0.0, 0.0, 1.0]],
                    &[-0.28, 0.09, 0.0008, -0.0005, -0.012],
                )
                .unwrap(),
            ),
            plane: None,
        }
    }

    #[test]
    fn toml_round_trip_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("calib.toml");
        for c in [
            with_distortion(),
            Calibration::new(Scale::uniform(1.0).unwrap()),
        ] {
            c.save_toml(&p).unwrap();
            let text = std::fs::read_to_string(&p).unwrap();
            assert!(
                text.starts_with("# written by dispwatch calibrate\n[scale]\n"),
                "{text}"
            );
            assert_eq!(Calibration::load_toml(&p).unwrap(), c, "{text}");
        }
    }

    #[test]
    fn scale_only_file_parses() {
        let c = Calibration::from_toml_str(
            "[scale]\nmm_per_px_x = 0.5\nmm_per_px_y = 0.25\n",
            Path::new("c.toml"),
        )
        .unwrap();
        assert_eq!(
            c.displacement_mm((10.0, 10.0), (2.0, 4.0)).unwrap(),
            (1.0, 1.0)
        );
    }

    #[test]
    fn unknown_keys_and_bad_values_are_named() {
        let p = Path::new("c.toml");
        let e = Calibration::from_toml_str(
            "[scale]\nmm_per_px_x = 0.5\nmm_per_px_y = 0.25\nmm_per_px_z = 1.0\n",
            p,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("c.toml") && e.contains("mm_per_px_z"), "{e}");
        let e = Calibration::from_toml_str(
            "[scale]\nmm_per_px_x = 0.5\nmm_per_px_y = 0.25\n[lens]\nk1 = 0.1\n",
            p,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("lens"), "{e}");
        let e = Calibration::from_toml_str("[scale]\nmm_per_px_x = -0.5\nmm_per_px_y = 0.25\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("mm_per_px_x = -0.5") && e.contains("> 0"), "{e}");
        let e = Calibration::from_toml_str("[scale]\nmm_per_px_x = 0.5\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("mm_per_px_y"), "{e}");
    }

    #[test]
    fn displacement_is_measured_in_undistorted_pixels() {
        let c = with_distortion();
        let d = c.distortion.unwrap();
        // A point near the frame corner moves 10 px (ideal) to the right.
        let ideal_ref = (1700.0, 950.0);
        let ideal_new = (1710.0, 950.0);
        let obs_ref = d.distort_point(ideal_ref);
        let obs_new = d.distort_point(ideal_new);
        let disp = (obs_new.0 - obs_ref.0, obs_new.1 - obs_ref.1);
        let mm = c.displacement_mm(obs_ref, disp).unwrap();
        assert!((mm.0 - 10.0 * 0.1234).abs() < 1e-6, "{mm:?}");
        assert!(mm.1.abs() < 1e-6, "{mm:?}");
        // Raw pixels would be off by the local distortion (more than 10 % here).
        let raw = c.scale.apply(disp);
        assert!((raw.0 - mm.0).abs() > 0.1 * mm.0, "{raw:?} vs {mm:?}");
    }
}
