//! The scale factor: millimetres on the structure per pixel of the image, SF = Z/f = D/d
//! (the paper's Eq. 3), separately along image x and y.

use super::{finite, positive, CalibError};

/// Millimetres per (undistorted) pixel along image x and image y.
///
/// Invariant: both values are finite and > 0 (every constructor and the TOML loader check it).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "RawScale")]
pub struct Scale {
    /// Millimetres on the target plane per pixel along image x, mm/px.
    pub mm_per_px_x: f64,
    /// Millimetres on the target plane per pixel along image y, mm/px.
    pub mm_per_px_y: f64,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScale {
    mm_per_px_x: f64,
    mm_per_px_y: f64,
}

impl TryFrom<RawScale> for Scale {
    type Error = CalibError;
    fn try_from(r: RawScale) -> Result<Self, CalibError> {
        Scale::new(r.mm_per_px_x, r.mm_per_px_y)
    }
}

impl Scale {
    /// A scale with separate x and y factors, both finite and > 0.
    pub fn new(mm_per_px_x: f64, mm_per_px_y: f64) -> Result<Self, CalibError> {
        Ok(Self {
            mm_per_px_x: positive("mm_per_px_x", mm_per_px_x)?,
            mm_per_px_y: positive("mm_per_px_y", mm_per_px_y)?,
        })
    }

    /// The same factor along x and y.
    pub fn uniform(mm_per_px: f64) -> Result<Self, CalibError> {
        let s = positive("mm_per_px", mm_per_px)?;
        Ok(Self {
            mm_per_px_x: s,
            mm_per_px_y: s,
        })
    }

    /// SF = D/d: a length of `length_mm` on the structure spans the image points `p1_px` and
    /// `p2_px`. Isotropic (one segment gives one factor).
    pub fn from_known_length(
        p1_px: (f64, f64),
        p2_px: (f64, f64),
        length_mm: f64,
    ) -> Result<Self, CalibError> {
        finite("x1_px", p1_px.0)?;
        finite("y1_px", p1_px.1)?;
        finite("x2_px", p2_px.0)?;
        finite("y2_px", p2_px.1)?;
        let length_mm = positive("length_mm", length_mm)?;
        let d_px = (p2_px.0 - p1_px.0).hypot(p2_px.1 - p1_px.1);
        if d_px < 1e-9 {
            return Err(CalibError::SamePoints {
                x_px: p1_px.0,
                y_px: p1_px.1,
            });
        }
        Self::uniform(length_mm / d_px)
    }

    /// SF = Z/f: a camera at `distance_mm` from the target plane (looking at it square on) with
    /// a lens of focal length `focal_mm` and sensor pixels `pixel_pitch_um_x` x
    /// `pixel_pitch_um_y` micrometres: mm per px = Z * pitch / f.
    pub fn from_geometry(
        distance_mm: f64,
        focal_mm: f64,
        pixel_pitch_um_x: f64,
        pixel_pitch_um_y: f64,
    ) -> Result<Self, CalibError> {
        let z = positive("distance_mm", distance_mm)?;
        let f = positive("focal_mm", focal_mm)?;
        let px = positive("pixel_pitch_um_x", pixel_pitch_um_x)?;
        let py = positive("pixel_pitch_um_y", pixel_pitch_um_y)?;
        Self::new(z * px * 1e-3 / f, z * py * 1e-3 / f)
    }

    /// SF = Z/f with the focal length already in pixels (`fx`, `fy` of a camera matrix).
    pub fn from_geometry_px(
        distance_mm: f64,
        focal_px_x: f64,
        focal_px_y: f64,
    ) -> Result<Self, CalibError> {
        let z = positive("distance_mm", distance_mm)?;
        let fx = positive("fx", focal_px_x)?;
        let fy = positive("fy", focal_px_y)?;
        Self::new(z / fx, z / fy)
    }

    /// Pixels per millimetre along x and y (the inverse factors).
    pub fn px_per_mm(&self) -> (f64, f64) {
        (1.0 / self.mm_per_px_x, 1.0 / self.mm_per_px_y)
    }

    /// A pixel displacement converted to millimetres.
    pub fn apply(&self, d_px: (f64, f64)) -> (f64, f64) {
        (d_px.0 * self.mm_per_px_x, d_px.1 * self.mm_per_px_y)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests may panic on failure
    use super::*;

    #[test]
    fn known_length_is_d_over_d() {
        let s = Scale::from_known_length((10.0, 20.0), (13.0, 24.0), 50.0).unwrap();
        assert_eq!(s.mm_per_px_x, 10.0);
        assert_eq!(s.mm_per_px_y, 10.0);
        assert_eq!(s.px_per_mm(), (0.1, 0.1));
    }

    #[test]
    fn geometry_is_z_pitch_over_f() {
        // 10 m away, 50 mm lens, 5 um x 4 um pixels: 1 mm/px and 0.8 mm/px.
        let s = Scale::from_geometry(10_000.0, 50.0, 5.0, 4.0).unwrap();
        assert!((s.mm_per_px_x - 1.0).abs() < 1e-12);
        assert!((s.mm_per_px_y - 0.8).abs() < 1e-12);
        let s = Scale::from_geometry_px(10_000.0, 10_000.0, 12_500.0).unwrap();
        assert_eq!((s.mm_per_px_x, s.mm_per_px_y), (1.0, 0.8));
    }

    #[test]
    fn bad_input_names_the_value_and_range() {
        let e = Scale::from_known_length((1.0, 1.0), (1.0, 1.0), 5.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("same point") && e.contains("distinct"), "{e}");
        let e = Scale::from_known_length((0.0, 0.0), (1.0, 1.0), -5.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("length_mm = -5") && e.contains("> 0"), "{e}");
        let e = Scale::from_known_length((f64::NAN, 0.0), (1.0, 1.0), 5.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("x1_px") && e.contains("finite"), "{e}");
        let e = Scale::from_geometry(1000.0, 0.0, 5.0, 5.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("focal_mm = 0"), "{e}");
        assert!(Scale::uniform(f64::INFINITY).is_err());
        assert!(Scale::new(1.0, 0.0).is_err());
    }
}
