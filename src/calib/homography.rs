//! Plane-to-plane homographies: the normalised direct linear transform (Hartley & Zisserman,
//! Alg. 4.2), mapping a point and its local Jacobian.

use nalgebra::{DMatrix, Matrix2, Matrix3, Vector3};

use super::CalibError;

/// Hartley normalisation: moves the centroid to the origin and scales the mean distance from it
/// to sqrt(2). Returns the 3x3 transform.
fn normalising_transform(pts: &[(f64, f64)]) -> Result<Matrix3<f64>, CalibError> {
    let n = pts.len() as f64;
    let (mx, my) = pts
        .iter()
        .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
    let mean_dist = pts.iter().map(|p| (p.0 - mx).hypot(p.1 - my)).sum::<f64>() / n;
    if !(mean_dist.is_finite() && mean_dist > 1e-12) {
        return Err(CalibError::Degenerate {
            reason: "all points coincide".to_string(),
        });
    }
    let s = std::f64::consts::SQRT_2 / mean_dist;
    Ok(Matrix3::new(
        s,
        0.0,
        -s * mx,
        0.0,
        s,
        -s * my,
        0.0,
        0.0,
        1.0,
    ))
}

/// The homography `H` (normalised to `H[(2,2)] = 1`) with `dst ~ H src`, least squares in the
/// algebraic sense after normalisation. Needs at least 4 point pairs, not all collinear.
pub fn fit_homography(src: &[(f64, f64)], dst: &[(f64, f64)]) -> Result<Matrix3<f64>, CalibError> {
    if src.len() != dst.len() || src.len() < 4 {
        return Err(CalibError::Degenerate {
            reason: format!(
                "a homography needs at least 4 point pairs, got {} and {}",
                src.len(),
                dst.len()
            ),
        });
    }
    let ts = normalising_transform(src)?;
    let td = normalising_transform(dst)?;
    let n = src.len();
    // At least 9 rows, so the SVD has all 9 singular values and the null vector is a row of
    // V^T even for exactly 4 pairs (8 equations; the padding row is zero).
    let mut a = DMatrix::<f64>::zeros((2 * n).max(9), 9);
    for (i, (s, d)) in src.iter().zip(dst).enumerate() {
        let ps = ts * Vector3::new(s.0, s.1, 1.0);
        let pd = td * Vector3::new(d.0, d.1, 1.0);
        let (x, y) = (ps.x, ps.y);
        let (u, v) = (pd.x, pd.y);
        let r = 2 * i;
        for (c, val) in [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u]
            .into_iter()
            .enumerate()
        {
            a[(r, c)] = val;
        }
        for (c, val) in [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]
            .into_iter()
            .enumerate()
        {
            a[(r + 1, c)] = val;
        }
    }
    let svd = a.svd(false, true);
    let v_t = svd.v_t.ok_or_else(|| CalibError::Degenerate {
        reason: "singular value decomposition failed".to_string(),
    })?;
    let sv = &svd.singular_values;
    let smallest = (0..sv.len())
        .min_by(|&i, &j| sv[i].total_cmp(&sv[j]))
        .ok_or_else(|| CalibError::Degenerate {
            reason: "no singular values".to_string(),
        })?;
    // The null vector is unique only when the second-smallest singular value is clearly larger.
    let mut sorted: Vec<f64> = sv.iter().copied().collect();
    sorted.sort_by(f64::total_cmp);
    if sorted.len() < 9 || sorted[1] < 1e-9 * sorted[8] {
        return Err(CalibError::Degenerate {
            reason: "the points are (nearly) collinear".to_string(),
        });
    }
    let h = v_t.row(smallest);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let td_inv = td.try_inverse().ok_or_else(|| CalibError::Degenerate {
        reason: "normalisation is not invertible".to_string(),
    })?;
    let hm = td_inv * hn * ts;
    let w = hm[(2, 2)];
    if !(w.is_finite() && w.abs() > 1e-15) {
        return Err(CalibError::Degenerate {
            reason: "the homography maps the origin to infinity".to_string(),
        });
    }
    Ok(hm / w)
}

/// `H p` in inhomogeneous coordinates.
pub fn map_point(h: &Matrix3<f64>, p: (f64, f64)) -> (f64, f64) {
    let q = h * Vector3::new(p.0, p.1, 1.0);
    (q.x / q.z, q.y / q.z)
}

/// The Jacobian d(H p)/dp at `p`: columns are the images of unit steps along source x and y.
pub fn jacobian(h: &Matrix3<f64>, p: (f64, f64)) -> Matrix2<f64> {
    let q = h * Vector3::new(p.0, p.1, 1.0);
    let (u, v, w) = (q.x / q.z, q.y / q.z, q.z);
    Matrix2::new(
        (h[(0, 0)] - u * h[(2, 0)]) / w,
        (h[(0, 1)] - u * h[(2, 1)]) / w,
        (h[(1, 0)] - v * h[(2, 0)]) / w,
        (h[(1, 1)] - v * h[(2, 1)]) / w,
    )
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests may panic on failure
    use super::*;

    fn truth() -> Matrix3<f64> {
        Matrix3::new(1.9, -0.6, 320.0, 0.5, 2.1, 180.0, 2e-4, -1e-4, 1.0)
    }

    #[test]
    fn recovers_an_exact_homography() {
        let h = truth();
        let src: Vec<(f64, f64)> = (0..6)
            .flat_map(|j| (0..9).map(move |i| (i as f64 * 25.0, j as f64 * 25.0)))
            .collect();
        let dst: Vec<(f64, f64)> = src.iter().map(|&p| map_point(&h, p)).collect();
        let fit = fit_homography(&src, &dst).unwrap();
        assert!((fit - h).abs().max() < 1e-9 * h.abs().max(), "{fit}");
    }

    #[test]
    fn four_pairs_are_enough() {
        // Four points (the fewest `--plane-point` takes) fix a homography exactly.
        let h = truth();
        let src = [
            (-250.0, -160.0),
            (250.0, -160.0),
            (250.0, 160.0),
            (-250.0, 160.0),
        ];
        let dst: Vec<(f64, f64)> = src.iter().map(|&p| map_point(&h, p)).collect();
        let fit = fit_homography(&src, &dst).unwrap();
        assert!((fit - h).abs().max() < 1e-9 * h.abs().max(), "{fit}");
        // Three of them on a line are still refused.
        let line = [(0.0, 0.0), (1.0, 1.0), (2.0, 2.0), (5.0, 0.0)];
        assert!(fit_homography(&line, &dst).is_err());
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let h = truth();
        let p = (100.0, 60.0);
        let j = jacobian(&h, p);
        let e = 1e-5;
        let a = map_point(&h, (p.0 + e, p.1));
        let b = map_point(&h, (p.0 - e, p.1));
        assert!(((a.0 - b.0) / (2.0 * e) - j[(0, 0)]).abs() < 1e-6);
        assert!(((a.1 - b.1) / (2.0 * e) - j[(1, 0)]).abs() < 1e-6);
    }

    #[test]
    fn collinear_points_are_degenerate() {
        let src: Vec<(f64, f64)> = (0..6).map(|i| (i as f64, 2.0 * i as f64)).collect();
        let e = fit_homography(&src, &src).unwrap_err().to_string();
        assert!(e.contains("collinear"), "{e}");
    }
}
