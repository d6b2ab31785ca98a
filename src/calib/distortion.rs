//! Lens distortion: OpenCV's Brown–Conrady model (radial k1, k2, k3, tangential p1, p2, and
//! the optional rational k4, k5, k6 of 8-coefficient calibrations) with a pinhole camera matrix,
//! and its iterative inverse.
//!
//! With normalised ideal coordinates `x = (u - cx) / fx`, `y = (v - cy) / fy` and `r² = x² + y²`:
//!
//! ```text
//! radial = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)
//! x_d = x radial + 2 p1 x y + p2 (r² + 2 x²)
//! y_d = y radial + p1 (r² + 2 y²) + 2 p2 x y
//! ```
//!
//! and the distorted pixel is `(fx x_d + cx, fy y_d + cy)`. Undistorted points are returned in
//! pixels of the same camera matrix (OpenCV's `undistortPoints` with `P = K`), so a scale
//! measured on undistorted points applies to them directly.

use super::{finite, positive, CalibError};

/// Camera matrix and distortion coefficients in OpenCV's convention (zero skew).
///
/// Invariant: every value finite, `fx`, `fy` > 0 (checked by [`Distortion::new`] and the loaders).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "RawDistortion")]
pub struct Distortion {
    /// Focal length along x, px.
    pub fx: f64,
    /// Focal length along y, px.
    pub fy: f64,
    /// Principal point x, px.
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
    /// Radial coefficient of r², dimensionless.
    pub k1: f64,
    /// Radial coefficient of r⁴, dimensionless.
    pub k2: f64,
    /// First tangential coefficient, dimensionless.
    pub p1: f64,
    /// Second tangential coefficient, dimensionless.
    pub p2: f64,
    /// Radial coefficient of r⁶, dimensionless (0 for 4-coefficient calibrations).
    pub k3: f64,
    /// Rational-model denominator coefficient of r² (8-coefficient calibrations; else 0).
    pub k4: f64,
    /// Rational-model denominator coefficient of r⁴ (8-coefficient calibrations; else 0).
    pub k5: f64,
    /// Rational-model denominator coefficient of r⁶ (8-coefficient calibrations; else 0).
    pub k6: f64,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDistortion {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    k1: f64,
    k2: f64,
    p1: f64,
    p2: f64,
    #[serde(default)]
    k3: f64,
    #[serde(default)]
    k4: f64,
    #[serde(default)]
    k5: f64,
    #[serde(default)]
    k6: f64,
}

impl TryFrom<RawDistortion> for Distortion {
    type Error = CalibError;
    fn try_from(r: RawDistortion) -> Result<Self, CalibError> {
        let d = Distortion {
            fx: r.fx,
            fy: r.fy,
            cx: r.cx,
            cy: r.cy,
            k1: r.k1,
            k2: r.k2,
            p1: r.p1,
            p2: r.p2,
            k3: r.k3,
            k4: r.k4,
            k5: r.k5,
            k6: r.k6,
        };
        d.validate()?;
        Ok(d)
    }
}

/// Largest number of fixed-point iterations (OpenCV's scheme) before Newton steps take over.
const MAX_FIXED_POINT_ITERATIONS: usize = 100;
/// Largest number of Newton steps after the fixed-point iteration.
const MAX_NEWTON_ITERATIONS: usize = 30;
/// Iteration stops once the re-distorted point is this close to the input, px.
const STOP_RESIDUAL_PX: f64 = 1e-10;
/// A result further than this from the input when re-distorted is an error, px.
const MAX_RESIDUAL_PX: f64 = 1e-6;

impl Distortion {
    /// From a 3x3 camera matrix `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]` and 4, 5 or 8
    /// coefficients `k1 k2 p1 p2 [k3 [k4 k5 k6]]` (OpenCV's order).
    pub fn new(camera_matrix: [[f64; 3]; 3], coeffs: &[f64]) -> Result<Self, CalibError> {
        let k = camera_matrix;
        let flat = k.iter().flatten().copied();
        if flat.clone().any(|v| !v.is_finite()) {
            return Err(CalibError::Usage {
                reason: format!("camera matrix {k:?} holds a value that is not finite"),
            });
        }
        let zero = |v: f64| v.abs() <= 1e-9 * k[0][0].abs().max(1.0);
        if !zero(k[0][1]) || !zero(k[1][0]) || !zero(k[2][0]) || !zero(k[2][1]) {
            return Err(CalibError::Usage {
                reason: format!(
                    "camera matrix {k:?} is not of the form [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (skew is not supported)"
                ),
            });
        }
        if (k[2][2] - 1.0).abs() > 1e-9 {
            return Err(CalibError::Usage {
                reason: format!("camera matrix {k:?}: element [2][2] must be 1"),
            });
        }
        let c = |i: usize| coeffs.get(i).copied().unwrap_or(0.0);
        if !matches!(coeffs.len(), 4 | 5 | 8) {
            return Err(CalibError::Usage {
                reason: format!(
                    "{} distortion coefficients given; expected 4, 5 or 8 (k1 k2 p1 p2 [k3 [k4 k5 k6]]); thin-prism and tilt models (12, 14) are not supported",
                    coeffs.len()
                ),
            });
        }
        let d = Distortion {
            fx: k[0][0],
            fy: k[1][1],
            cx: k[0][2],
            cy: k[1][2],
            k1: c(0),
            k2: c(1),
            p1: c(2),
            p2: c(3),
            k3: c(4),
            k4: c(5),
            k5: c(6),
            k6: c(7),
        };
        d.validate()?;
        Ok(d)
    }

    /// Checks the invariant: every value finite, focal lengths > 0.
    pub fn validate(&self) -> Result<(), CalibError> {
        positive("fx", self.fx)?;
        positive("fy", self.fy)?;
        for (name, v) in [
            ("cx", self.cx),
            ("cy", self.cy),
            ("k1", self.k1),
            ("k2", self.k2),
            ("p1", self.p1),
            ("p2", self.p2),
            ("k3", self.k3),
            ("k4", self.k4),
            ("k5", self.k5),
            ("k6", self.k6),
        ] {
            finite(name, v)?;
        }
        Ok(())
    }

    /// True when the rational coefficients k4..k6 are used.
    pub fn is_rational(&self) -> bool {
        self.k4 != 0.0 || self.k5 != 0.0 || self.k6 != 0.0
    }

    /// Distorts normalised ideal coordinates.
    fn distort_normalised(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = self.radial(r2);
        (
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    fn radial(&self, r2: f64) -> f64 {
        let r4 = r2 * r2;
        let r6 = r4 * r2;
        (1.0 + self.k1 * r2 + self.k2 * r4 + self.k3 * r6)
            / (1.0 + self.k4 * r2 + self.k5 * r4 + self.k6 * r6)
    }

    /// Central-difference Jacobian `[dxd/dx, dxd/dy, dyd/dx, dyd/dy]` of the normalised model
    /// (smooth and cheap to evaluate).
    fn jacobian_normalised(&self, x: f64, y: f64) -> [f64; 4] {
        let h = 1e-7 * (1.0 + x.abs().max(y.abs()));
        let (ax, ay) = self.distort_normalised(x + h, y);
        let (bx, by) = self.distort_normalised(x - h, y);
        let (cx, cy) = self.distort_normalised(x, y + h);
        let (dx, dy) = self.distort_normalised(x, y - h);
        [
            (ax - bx) / (2.0 * h),
            (cx - dx) / (2.0 * h),
            (ay - by) / (2.0 * h),
            (cy - dy) / (2.0 * h),
        ]
    }

    /// Where the lens images an ideal (undistorted) pixel `p_px`.
    pub fn distort_point(&self, p_px: (f64, f64)) -> (f64, f64) {
        let (x, y) = self.normalise(p_px);
        let (xd, yd) = self.distort_normalised(x, y);
        self.pixel_of(xd, yd)
    }

    fn normalise(&self, p_px: (f64, f64)) -> (f64, f64) {
        ((p_px.0 - self.cx) / self.fx, (p_px.1 - self.cy) / self.fy)
    }

    fn pixel_of(&self, x: f64, y: f64) -> (f64, f64) {
        (x * self.fx + self.cx, y * self.fy + self.cy)
    }

    fn residual_px(&self, x: f64, y: f64, xd: f64, yd: f64) -> f64 {
        let (ex, ey) = self.distort_normalised(x, y);
        ((ex - xd) * self.fx).hypot((ey - yd) * self.fy)
    }

    /// The ideal pixel that the lens images at the observed pixel `p_px`: the inverse of
    /// [`Distortion::distort_point`].
    ///
    /// OpenCV's fixed-point iteration `x = (x_d - tangential(x)) / radial(x)` first, then Newton
    /// steps when it has not converged (strong distortion far off centre). Errors when the
    /// re-distorted result is not within 1e-6 px of `p_px`, or when the only root found lies
    /// where the model folds over (beyond the radius where it stops being monotonic), so the
    /// point cannot have been imaged by this lens model.
    pub fn undistort_point(&self, p_px: (f64, f64)) -> Result<(f64, f64), CalibError> {
        let (xd, yd) = self.normalise(p_px);
        let (mut x, mut y) = (xd, yd);
        let mut iterations = 0;
        let mut residual = self.residual_px(x, y, xd, yd);
        while residual > STOP_RESIDUAL_PX && iterations < MAX_FIXED_POINT_ITERATIONS {
            iterations += 1;
            let r2 = x * x + y * y;
            let inv_radial = 1.0 / self.radial(r2);
            let dx = 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
            let dy = self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
            let (nx, ny) = ((xd - dx) * inv_radial, (yd - dy) * inv_radial);
            if !(nx.is_finite() && ny.is_finite()) {
                break;
            }
            x = nx;
            y = ny;
            residual = self.residual_px(x, y, xd, yd);
        }
        if residual > STOP_RESIDUAL_PX || !residual.is_finite() {
            if !residual.is_finite() {
                (x, y) = (xd, yd);
            }
            for _ in 0..MAX_NEWTON_ITERATIONS {
                iterations += 1;
                let (ex, ey) = self.distort_normalised(x, y);
                let (fx_, fy_) = (ex - xd, ey - yd);
                let [j11, j12, j21, j22] = self.jacobian_normalised(x, y);
                let det = j11 * j22 - j12 * j21;
                if !det.is_finite() || det.abs() < 1e-12 {
                    break;
                }
                x -= (j22 * fx_ - j12 * fy_) / det;
                y -= (-j21 * fx_ + j11 * fy_) / det;
                residual = self.residual_px(x, y, xd, yd);
                if residual <= STOP_RESIDUAL_PX || !residual.is_finite() {
                    break;
                }
            }
        }
        // A root where the model folds over (radial factor <= 0 or the mapping mirrored) solves
        // the equation but is not where the lens put the point.
        let [j11, j12, j21, j22] = self.jacobian_normalised(x, y);
        let unfolded = self.radial(x * x + y * y) > 0.0 && j11 * j22 - j12 * j21 > 0.0;
        if !(residual.is_finite() && residual <= MAX_RESIDUAL_PX && unfolded) {
            return Err(CalibError::UndistortDiverged {
                u_px: p_px.0,
                v_px: p_px.1,
                iterations,
                residual_px: residual,
            });
        }
        Ok(self.pixel_of(x, y))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests may panic on failure
    use super::*;

    /// A wide-angle action camera at 1920x1080 (barrel distortion, some tangential).
    pub(crate) fn action_cam() -> Distortion {
        Distortion::new(
            [[900.0, 0.0, 955.0], [0.0, 905.0, 545.0], [0.0, 0.0, 1.0]],
            &[-0.28, 0.09, 0.0008, -0.0005, -0.012],
        )
        .unwrap()
    }

    #[test]
    fn round_trip_over_the_whole_frame() {
        let d = action_cam();
        let mut worst: f64 = 0.0;
        for j in 0..=27 {
            for i in 0..=48 {
                let ideal = (i as f64 * 40.0, j as f64 * 40.0);
                let observed = d.distort_point(ideal);
                let back = d.undistort_point(observed).unwrap();
                worst = worst.max((back.0 - ideal.0).hypot(back.1 - ideal.1));
            }
        }
        assert!(worst < 1e-6, "worst round-trip error {worst:e} px");
    }

    #[test]
    fn rational_model_round_trip() {
        let d = Distortion::new(
            [[1000.0, 0.0, 640.0], [0.0, 1000.0, 360.0], [0.0, 0.0, 1.0]],
            &[2.1, 0.4, 0.001, 0.0, 0.01, 2.4, 0.9, 0.05],
        )
        .unwrap();
        assert!(d.is_rational());
        for &p in &[(0.0, 0.0), (1280.0, 720.0), (100.0, 650.0), (640.0, 360.0)] {
            let back = d.undistort_point(d.distort_point(p)).unwrap();
            assert!(
                (back.0 - p.0).hypot(back.1 - p.1) < 1e-6,
                "{p:?} -> {back:?}"
            );
        }
    }

    #[test]
    fn zero_coefficients_are_identity() {
        let d = Distortion::new(
            [[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]],
            &[0.0; 4],
        )
        .unwrap();
        assert_eq!(d.undistort_point((12.5, 400.25)).unwrap(), (12.5, 400.25));
    }

    #[test]
    fn folded_region_is_an_error_not_a_number() {
        // Strong barrel: r * (1 + k1 r²) peaks at r = 1/sqrt(3 * 0.5) ~ 0.816 (max 0.544),
        // so an observed radius of 0.8 has no inverse.
        let d = Distortion::new(
            [[1000.0, 0.0, 0.0], [0.0, 1000.0, 0.0], [0.0, 0.0, 1.0]],
            &[-0.5, 0.0, 0.0, 0.0],
        )
        .unwrap();
        let e = d.undistort_point((800.0, 0.0)).unwrap_err().to_string();
        assert!(e.contains("did not converge") && e.contains("800"), "{e}");
    }

    #[test]
    fn bad_matrices_and_counts_are_named() {
        let k = [[900.0, 0.0, 955.0], [0.0, 905.0, 545.0], [0.0, 0.0, 1.0]];
        let e = Distortion::new(k, &[0.1, 0.2, 0.3])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("3 distortion coefficients") && e.contains("4, 5 or 8"),
            "{e}"
        );
        let mut skew = k;
        skew[0][1] = 2.0;
        let e = Distortion::new(skew, &[0.0; 5]).unwrap_err().to_string();
        assert!(e.contains("skew"), "{e}");
        let mut neg = k;
        neg[1][1] = -5.0;
        let e = Distortion::new(neg, &[0.0; 5]).unwrap_err().to_string();
        assert!(e.contains("fy = -5"), "{e}");
    }
}
