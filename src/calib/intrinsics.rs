//! Camera calibration from several views of a flat board: Zhang's method for the start, then
//! Levenberg–Marquardt on the reprojection error for the camera matrix, the Brown–Conrady
//! distortion (k1, k2, p1, p2, k3, OpenCV's model, see [`super::distortion`]) and every view's
//! pose together.
//!
//! 1. Per view, the board-to-image homography `H = λ K [r1 r2 t]` (normalised DLT).
//! 2. Zhang (2000): each `H` gives two linear constraints on `B = K⁻ᵀ K⁻¹`
//!    (`h1ᵀ B h2 = 0`, `h1ᵀ B h1 = h2ᵀ B h2`); with zero skew imposed, the null vector of the
//!    stacked constraints gives `K`. With fewer than three views (or when that `B` is not
//!    positive definite, as for near-parallel views) the principal point is fixed at the image
//!    centre and only `fx`, `fy` are solved for, as OpenCV's `initIntrinsicParams2D` does.
//! 3. Each pose from `K⁻¹ H`, orthonormalised (closest rotation by SVD).
//! 4. Levenberg–Marquardt (Marquardt's diagonal scaling) on all pixel residuals, with a
//!    block-sparse numerical Jacobian (a view's pose only moves that view's residuals).
//!
//! Views whose RMS is far above the others' are flagged ([`CameraFit::poor_views`]): a
//! mis-detected board, motion blur, or a board that bent.

use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};

use super::homography::fit_homography;
use super::{CalibError, Distortion};

/// Solver settings of [`calibrate_camera`].
#[derive(Clone, Debug, PartialEq)]
pub struct CameraCalibParams {
    /// Most Levenberg–Marquardt iterations.
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the squared error by less than this fraction.
    pub relative_tolerance: f64,
    /// A view is flagged when its RMS exceeds this multiple of the median view RMS...
    pub poor_view_factor: f64,
    /// ...and this absolute floor, px.
    pub poor_view_floor_px: f64,
}

impl Default for CameraCalibParams {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            relative_tolerance: 1e-12,
            poor_view_factor: 2.5,
            poor_view_floor_px: 0.5,
        }
    }
}

/// Pose of the board in one view: board millimetres -> camera millimetres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewPose {
    /// Rotation vector (axis times angle, rad), OpenCV's `rvec`.
    pub rvec: [f64; 3],
    /// Translation, mm (the units of the board coordinates), OpenCV's `tvec`.
    pub tvec_mm: [f64; 3],
}

/// The result of [`calibrate_camera`].
#[derive(Clone, Debug, PartialEq)]
pub struct CameraFit {
    /// Camera matrix and distortion coefficients.
    pub camera: Distortion,
    /// Root mean square reprojection error over every corner of every view, px.
    pub rms_px: f64,
    /// Reprojection RMS of each view, px (same order as the input).
    pub view_rms_px: Vec<f64>,
    /// Board pose in each view.
    pub poses: Vec<ViewPose>,
    /// Indices of views that do not fit (RMS above both the factor times the median and the
    /// floor of [`CameraCalibParams`]).
    pub poor_views: Vec<usize>,
    /// Levenberg–Marquardt iterations run.
    pub iterations: usize,
    /// Image size the calibration is for, px.
    pub image_size: (usize, usize),
    /// How much of the image the boards covered: the fitted distortion is measured there and
    /// extrapolated elsewhere.
    pub coverage: Coverage,
}

/// The part of the image the calibration views covered (each view counts as the convex hull
/// of its corners). Distortion grows fastest towards the image corners, and a polynomial fitted
/// on the centre alone can be far off there (k2 and k3 trade off freely): the report says
/// where the user should add views.
#[derive(Clone, Debug, PartialEq)]
pub struct Coverage {
    /// Fraction of a 32x24 grid of points over the image that lies inside some view, 0..1.
    pub fraction: f64,
    /// The image corner regions (outer 15 % of width and height) that no view reaches:
    /// `top-left`, `top-right`, `bottom-left`, `bottom-right`.
    pub uncovered_corners: Vec<&'static str>,
}

impl Coverage {
    /// Coverage of `views` (image points, px) over an image of `size` px.
    pub fn of(views: &[Vec<(f64, f64)>], size: (usize, usize)) -> Coverage {
        let hulls: Vec<Vec<(f64, f64)>> = views.iter().map(|v| convex_hull(v)).collect();
        let inside = |p: (f64, f64)| hulls.iter().any(|h| hull_contains(h, p));
        let (w, h) = (size.0 as f64, size.1 as f64);
        let (nx, ny) = (32usize, 24usize);
        let grid = |i: usize, n: usize, len: f64| (i as f64 + 0.5) / n as f64 * len;
        let mut hit = 0usize;
        for j in 0..ny {
            for i in 0..nx {
                hit += usize::from(inside((grid(i, nx, w), grid(j, ny, h))));
            }
        }
        let corner = |fx: [f64; 2], fy: [f64; 2]| {
            // A corner region is reached when any of its 4x4 sample points is inside a view.
            (0..4).any(|j| {
                (0..4).any(|i| {
                    let u = w * (fx[0] + (fx[1] - fx[0]) * (i as f64 + 0.5) / 4.0);
                    let v = h * (fy[0] + (fy[1] - fy[0]) * (j as f64 + 0.5) / 4.0);
                    inside((u, v))
                })
            })
        };
        let (lo, hi) = ([0.0, 0.15], [0.85, 1.0]);
        let uncovered_corners = [
            ("top-left", lo, lo),
            ("top-right", hi, lo),
            ("bottom-left", lo, hi),
            ("bottom-right", hi, hi),
        ]
        .into_iter()
        .filter(|(_, fx, fy)| !corner(*fx, *fy))
        .map(|(name, _, _)| name)
        .collect();
        Coverage {
            fraction: hit as f64 / (nx * ny) as f64,
            uncovered_corners,
        }
    }
}

/// Convex hull (counter-clockwise in image coordinates' y-down sense: the sign convention of
/// [`hull_contains`]) by Andrew's monotone chain; non-finite points are left out.
fn convex_hull(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut p: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|q| q.0.is_finite() && q.1.is_finite())
        .collect();
    p.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: (f64, f64), a: (f64, f64), b: (f64, f64)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut hull: Vec<(f64, f64)> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &(f64, f64)>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for &q in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop();
    }
    hull
}

/// Whether `p` lies inside (or on) the convex polygon `hull` from [`convex_hull`].
fn hull_contains(hull: &[(f64, f64)], p: (f64, f64)) -> bool {
    if hull.len() < 3 {
        return false;
    }
    (0..hull.len()).all(|i| {
        let a = hull[i];
        let b = hull[(i + 1) % hull.len()];
        (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0) >= 0.0
    })
}

/// Number of intrinsic parameters: fx, fy, cx, cy, k1, k2, p1, p2, k3.
const N_INTR: usize = 9;

/// Projects board point `(X, Y, 0)` mm with intrinsics `k` and pose `(rvec, t)`.
fn project(k: &[f64], rot: &Matrix3<f64>, t: &Vector3<f64>, obj: (f64, f64)) -> Option<[f64; 2]> {
    let pc = rot * Vector3::new(obj.0, obj.1, 0.0) + t;
    if pc.z.partial_cmp(&1e-9) != Some(std::cmp::Ordering::Greater) {
        return None;
    }
    let (x, y) = (pc.x / pc.z, pc.y / pc.z);
    let (fx, fy, cx, cy, k1, k2, p1, p2, k3) =
        (k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7], k[8]);
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
    let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
    Some([fx * xd + cx, fy * yd + cy])
}

/// Residuals (projected minus observed, px) of one view; a point behind the camera gets a
/// large residual so the solver backs off.
fn view_residuals(
    k: &[f64],
    pose: &[f64],
    object_mm: &[(f64, f64)],
    image_px: &[(f64, f64)],
    out: &mut [f64],
) {
    let rot = Rotation3::from_scaled_axis(Vector3::new(pose[0], pose[1], pose[2])).into_inner();
    let t = Vector3::new(pose[3], pose[4], pose[5]);
    for (i, (o, p)) in object_mm.iter().zip(image_px).enumerate() {
        match project(k, &rot, &t, *o) {
            Some(q) => {
                out[2 * i] = q[0] - p.0;
                out[2 * i + 1] = q[1] - p.1;
            }
            None => {
                out[2 * i] = 1e6;
                out[2 * i + 1] = 1e6;
            }
        }
    }
}

fn all_residuals(x: &[f64], object_mm: &[(f64, f64)], views: &[Vec<(f64, f64)>]) -> Vec<f64> {
    let m = object_mm.len();
    let mut r = vec![0.0; 2 * m * views.len()];
    for (v, img) in views.iter().enumerate() {
        let pose = &x[N_INTR + 6 * v..N_INTR + 6 * v + 6];
        view_residuals(
            &x[..N_INTR],
            pose,
            object_mm,
            img,
            &mut r[2 * m * v..2 * m * (v + 1)],
        );
    }
    r
}

/// Zhang's closed form with zero skew; `None` when `B` is not positive definite.
fn zhang_full(hs: &[Matrix3<f64>]) -> Option<Matrix3<f64>> {
    let v_ij = |h: &Matrix3<f64>, i: usize, j: usize| -> [f64; 6] {
        let (a, b) = (h.column(i), h.column(j));
        [
            a[0] * b[0],
            a[0] * b[1] + a[1] * b[0],
            a[1] * b[1],
            a[2] * b[0] + a[0] * b[2],
            a[2] * b[1] + a[1] * b[2],
            a[2] * b[2],
        ]
    };
    let mut rows: Vec<[f64; 6]> = Vec::new();
    for h in hs {
        let v12 = v_ij(h, 0, 1);
        let v11 = v_ij(h, 0, 0);
        let v22 = v_ij(h, 1, 1);
        rows.push(v12);
        rows.push(std::array::from_fn(|k| v11[k] - v22[k]));
    }
    // Zero skew: B12 = 0, weighted like the other rows.
    rows.push([0.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
    let n = rows.len();
    let mut a = DMatrix::<f64>::zeros(n, 6);
    for (i, r) in rows.iter().enumerate() {
        let norm = r.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-300);
        for (j, v) in r.iter().enumerate() {
            a[(i, j)] = v / norm;
        }
    }
    let svd = (a.transpose() * &a).symmetric_eigen();
    let (imin, _) = svd
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))?;
    let b = svd.eigenvectors.column(imin);
    let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
    let den = b11 * b22 - b12 * b12;
    if den.abs() < 1e-300 || b11.abs() < 1e-300 {
        return None;
    }
    let v0 = (b12 * b13 - b11 * b23) / den;
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    let fx2 = lambda / b11;
    let fy2 = lambda * b11 / den;
    if !(fx2 > 0.0 && fy2 > 0.0) {
        return None;
    }
    let (fx, fy) = (fx2.sqrt(), fy2.sqrt());
    let u0 = -b13 * fx2 / lambda;
    Some(Matrix3::new(fx, 0.0, u0, 0.0, fy, v0, 0.0, 0.0, 1.0))
}

/// The principal point fixed at `(cx, cy)`: `h1ᵀ B h2 = 0` and `h1ᵀ B h1 = h2ᵀ B h2` are
/// linear in `1/fx²`, `1/fy²`.
fn zhang_centred(hs: &[Matrix3<f64>], cx: f64, cy: f64) -> Option<Matrix3<f64>> {
    let t_inv = Matrix3::new(1.0, 0.0, -cx, 0.0, 1.0, -cy, 0.0, 0.0, 1.0);
    let mut a = DMatrix::<f64>::zeros(2 * hs.len(), 2);
    let mut rhs = DVector::<f64>::zeros(2 * hs.len());
    for (i, h) in hs.iter().enumerate() {
        let h = t_inv * h;
        let h = h / h.norm();
        let (h1, h2) = (h.column(0), h.column(1));
        a[(2 * i, 0)] = h1[0] * h2[0];
        a[(2 * i, 1)] = h1[1] * h2[1];
        rhs[2 * i] = -h1[2] * h2[2];
        a[(2 * i + 1, 0)] = h1[0] * h1[0] - h2[0] * h2[0];
        a[(2 * i + 1, 1)] = h1[1] * h1[1] - h2[1] * h2[1];
        rhs[2 * i + 1] = -(h1[2] * h1[2] - h2[2] * h2[2]);
    }
    let sol = a.svd(true, true).solve(&rhs, 1e-18).ok()?;
    if !(sol[0] > 0.0 && sol[1] > 0.0) {
        return None;
    }
    let (fx, fy) = (1.0 / sol[0].sqrt(), 1.0 / sol[1].sqrt());
    Some(Matrix3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0))
}

/// The pose of the board from `H ~ K [r1 r2 t]`, with the board in front of the camera.
fn pose_from_homography(k: &Matrix3<f64>, h: &Matrix3<f64>) -> Option<[f64; 6]> {
    let kinv = k.try_inverse()?;
    let m = kinv * h;
    let (c1, c2, c3) = (m.column(0), m.column(1), m.column(2));
    let mut lambda = 2.0 / (c1.norm() + c2.norm());
    if c3[2] * lambda < 0.0 {
        lambda = -lambda;
    }
    let r1 = c1 * lambda;
    let r2 = c2 * lambda;
    let r3 = r1.cross(&r2);
    let t = c3 * lambda;
    let q = Matrix3::from_columns(&[r1, r2, r3]);
    let svd = q.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut r = u * vt;
    if r.determinant() < 0.0 {
        r = -r;
    }
    let rv = Rotation3::from_matrix_unchecked(r).scaled_axis();
    Some([rv.x, rv.y, rv.z, t.x, t.y, t.z])
}

/// Calibrates a camera from several views of a flat board: `object_mm` holds the board points
/// `(X, Y)` on its plane (Z = 0), mm; `views[i][j]` is where point `j` was seen in view `i`, px.
/// `image_size` is `(width, height)`, px (the principal point starts at its centre when needed).
///
/// Needs at least two views of at least 6 points each, not all from the same pose.
pub fn calibrate_camera(
    object_mm: &[(f64, f64)],
    views: &[Vec<(f64, f64)>],
    image_size: (usize, usize),
    params: &CameraCalibParams,
) -> Result<CameraFit, CalibError> {
    let degenerate = |reason: String| CalibError::Degenerate { reason };
    if views.len() < 2 {
        return Err(degenerate(format!(
            "a camera calibration needs at least 2 views of the board, got {}",
            views.len()
        )));
    }
    if object_mm.len() < 6 {
        return Err(degenerate(format!(
            "a camera calibration needs at least 6 board points per view, got {}",
            object_mm.len()
        )));
    }
    for (i, v) in views.iter().enumerate() {
        if v.len() != object_mm.len() {
            return Err(degenerate(format!(
                "view {} has {} points, the board has {}",
                i + 1,
                v.len(),
                object_mm.len()
            )));
        }
        if v.iter().any(|p| !(p.0.is_finite() && p.1.is_finite())) {
            return Err(degenerate(format!("view {} has a non-finite point", i + 1)));
        }
    }
    let hs: Vec<Matrix3<f64>> = views
        .iter()
        .map(|v| fit_homography(object_mm, v))
        .collect::<Result<_, _>>()?;
    let (cx0, cy0) = (
        0.5 * (image_size.0 as f64 - 1.0),
        0.5 * (image_size.1 as f64 - 1.0),
    );
    let plausible = |k: &Matrix3<f64>| {
        let (w, h) = (image_size.0 as f64, image_size.1 as f64);
        k[(0, 2)] > 0.0
            && k[(0, 2)] < w
            && k[(1, 2)] > 0.0
            && k[(1, 2)] < h
            && (k[(0, 0)] / k[(1, 1)]).ln().abs() < 0.5
    };
    // Zhang's system is solved in normalised image coordinates (centre at 0, size about 2),
    // which keeps the entries of B of similar magnitude; isotropic scaling keeps zero skew.
    let s = 2.0 / (image_size.0 + image_size.1).max(1) as f64;
    let norm = Matrix3::new(s, 0.0, -s * cx0, 0.0, s, -s * cy0, 0.0, 0.0, 1.0);
    let denorm = Matrix3::new(1.0 / s, 0.0, cx0, 0.0, 1.0 / s, cy0, 0.0, 0.0, 1.0);
    let hs_n: Vec<Matrix3<f64>> = hs
        .iter()
        .map(|h| {
            let m = norm * h;
            m / m.norm()
        })
        .collect();
    let k0 = (views.len() >= 3)
        .then(|| zhang_full(&hs_n))
        .flatten()
        .map(|k| denorm * k)
        .filter(plausible)
        .or_else(|| zhang_centred(&hs, cx0, cy0))
        .ok_or_else(|| {
            degenerate(
                "the views do not constrain the focal length (are all boards seen face on, or \
                 all from the same pose? tilt the board differently in each view)"
                    .to_string(),
            )
        })?;
    let mut x = vec![0.0; N_INTR + 6 * views.len()];
    x[0] = k0[(0, 0)];
    x[1] = k0[(1, 1)];
    x[2] = k0[(0, 2)];
    x[3] = k0[(1, 2)];
    for (v, h) in hs.iter().enumerate() {
        let pose = pose_from_homography(&k0, h)
            .ok_or_else(|| degenerate(format!("view {}: no board pose", v + 1)))?;
        x[N_INTR + 6 * v..N_INTR + 6 * v + 6].copy_from_slice(&pose);
    }
    let iterations = levenberg_marquardt(&mut x, object_mm, views, params);
    let r = all_residuals(&x, object_mm, views);
    let m = object_mm.len();
    let view_rms_px: Vec<f64> = (0..views.len())
        .map(|v| {
            let s: f64 = r[2 * m * v..2 * m * (v + 1)].iter().map(|e| e * e).sum();
            (s / m as f64).sqrt()
        })
        .collect();
    let total: f64 = r.iter().map(|e| e * e).sum();
    let rms_px = (total / (m * views.len()) as f64).sqrt();
    let mut sorted = view_rms_px.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let limit = (params.poor_view_factor * median).max(params.poor_view_floor_px);
    let poor_views = (0..views.len())
        .filter(|&v| view_rms_px[v] > limit)
        .collect();
    let camera = Distortion::new(
        [[x[0], 0.0, x[2]], [0.0, x[1], x[3]], [0.0, 0.0, 1.0]],
        &x[4..9],
    )
    .map_err(|e| degenerate(format!("the fit diverged: {e}")))?;
    if !rms_px.is_finite() {
        return Err(degenerate(
            "the fit diverged (non-finite error)".to_string(),
        ));
    }
    let poses = (0..views.len())
        .map(|v| {
            let p = &x[N_INTR + 6 * v..N_INTR + 6 * v + 6];
            ViewPose {
                rvec: [p[0], p[1], p[2]],
                tvec_mm: [p[3], p[4], p[5]],
            }
        })
        .collect();
    Ok(CameraFit {
        camera,
        rms_px,
        view_rms_px,
        poses,
        poor_views,
        iterations,
        image_size,
        coverage: Coverage::of(views, image_size),
    })
}

/// Minimises the squared reprojection error over `x` (intrinsics, then 6 pose values per view).
/// Returns the number of iterations.
fn levenberg_marquardt(
    x: &mut [f64],
    object_mm: &[(f64, f64)],
    views: &[Vec<(f64, f64)>],
    params: &CameraCalibParams,
) -> usize {
    let n = x.len();
    let m = object_mm.len();
    let n_res = 2 * m * views.len();
    let mut r = all_residuals(x, object_mm, views);
    let mut cost: f64 = r.iter().map(|e| e * e).sum();
    let mut lambda = 1e-3;
    let mut it = 0;
    let mut jac = DMatrix::<f64>::zeros(n_res, n);
    let mut buf = vec![0.0; 2 * m];
    while it < params.max_iterations {
        it += 1;
        jac.fill(0.0);
        // Intrinsics move every residual; a pose moves only its view's.
        for j in 0..N_INTR {
            let h = 1e-6 * x[j].abs().max(if j < 4 { 1.0 } else { 1e-2 });
            let keep = x[j];
            x[j] = keep + h;
            let rp = all_residuals(x, object_mm, views);
            x[j] = keep - h;
            let rm = all_residuals(x, object_mm, views);
            x[j] = keep;
            for i in 0..n_res {
                jac[(i, j)] = (rp[i] - rm[i]) / (2.0 * h);
            }
        }
        for (v, img) in views.iter().enumerate() {
            let base = N_INTR + 6 * v;
            for d in 0..6 {
                let j = base + d;
                let h = 1e-6 * x[j].abs().max(1e-2);
                let keep = x[j];
                x[j] = keep + h;
                view_residuals(&x[..N_INTR], &x[base..base + 6], object_mm, img, &mut buf);
                let rp = buf.clone();
                x[j] = keep - h;
                view_residuals(&x[..N_INTR], &x[base..base + 6], object_mm, img, &mut buf);
                x[j] = keep;
                for i in 0..2 * m {
                    jac[(2 * m * v + i, j)] = (rp[i] - buf[i]) / (2.0 * h);
                }
            }
        }
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * DVector::from_column_slice(&r);
        let mut improved = false;
        for _ in 0..20 {
            let mut a = jtj.clone();
            for d in 0..n {
                a[(d, d)] += lambda * jtj[(d, d)].max(1e-12);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-&jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let trial: Vec<f64> = x.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
            let rt = all_residuals(&trial, object_mm, views);
            let ct: f64 = rt.iter().map(|e| e * e).sum();
            if ct.is_finite() && ct < cost {
                let gain = (cost - ct) / cost.max(1e-300);
                x.copy_from_slice(&trial);
                r = rt;
                cost = ct;
                lambda = (lambda * 0.3).max(1e-12);
                improved = true;
                if gain < params.relative_tolerance {
                    return it;
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    it
}

/// The board's inner-corner coordinates on its plane, mm, row-major like
/// [`super::Checkerboard::corners_px`]: corner `(col, row)` at `(col * square_mm, row * square_mm)`.
pub fn board_points_mm(cols: usize, rows: usize, square_mm: f64) -> Vec<(f64, f64)> {
    (0..rows)
        .flat_map(|r| (0..cols).map(move |c| (c as f64 * square_mm, r as f64 * square_mm)))
        .collect()
}

impl CameraFit {
    /// OpenCV's `FileStorage` YAML (what `calibrateCamera` samples write), which
    /// [`super::camera_file::load_camera_file`] and OpenCV's `FileStorage` both read.
    pub fn to_opencv_yaml(&self, board: (usize, usize), square_mm: f64) -> String {
        let d = &self.camera;
        let mut s = String::from("%YAML:1.0\n---\n");
        s += &format!("nframes: {}\n", self.view_rms_px.len());
        s += &format!(
            "image_width: {}\nimage_height: {}\n",
            self.image_size.0, self.image_size.1
        );
        s += &format!("board_width: {}\nboard_height: {}\n", board.0, board.1);
        s += &format!("square_size: {square_mm:?}\n");
        s += "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n";
        s += &format!(
            "   data: [ {:e}, 0., {:e}, 0., {:e}, {:e}, 0., 0., 1. ]\n",
            d.fx, d.cx, d.fy, d.cy
        );
        s += "distortion_coefficients: !!opencv-matrix\n   rows: 5\n   cols: 1\n   dt: d\n";
        s += &format!(
            "   data: [ {:e}, {:e}, {:e}, {:e}, {:e} ]\n",
            d.k1, d.k2, d.p1, d.p2, d.k3
        );
        s += &format!("avg_reprojection_error: {:e}\n", self.rms_px);
        s += &format!(
            "per_view_reprojection_errors: !!opencv-matrix\n   rows: {}\n   cols: 1\n   dt: d\n   data: [ {} ]\n",
            self.view_rms_px.len(),
            self.view_rms_px
                .iter()
                .map(|v| format!("{v:e}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
        s
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests may panic on failure
    use super::*;

    fn truth() -> [f64; 9] {
        [
            820.0, 815.0, 331.0, 242.0, -0.28, 0.09, 0.0012, -0.0008, -0.02,
        ]
    }

    fn views_of(k: &[f64], poses: &[[f64; 6]], obj: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
        poses
            .iter()
            .map(|p| {
                let rot = Rotation3::from_scaled_axis(Vector3::new(p[0], p[1], p[2])).into_inner();
                let t = Vector3::new(p[3], p[4], p[5]);
                obj.iter()
                    .map(|o| {
                        let q = project(k, &rot, &t, *o).unwrap();
                        (q[0], q[1])
                    })
                    .collect()
            })
            .collect()
    }

    fn poses() -> Vec<[f64; 6]> {
        vec![
            [0.35, 0.1, 0.05, -100.0, -60.0, 450.0],
            [-0.3, 0.25, -0.1, -90.0, -70.0, 420.0],
            [0.1, -0.45, 0.2, -120.0, -50.0, 500.0],
            [-0.2, -0.3, 1.4, -20.0, -120.0, 480.0],
            [0.5, 0.4, -0.3, -110.0, -40.0, 430.0],
            [0.05, 0.6, 0.0, -60.0, -65.0, 520.0],
        ]
    }

    /// Poses that put the board near each image corner, tilted, as a careful user takes them.
    fn corner_poses() -> Vec<[f64; 6]> {
        vec![
            [0.2, -0.2, 0.0, -260.0, -185.0, 620.0],
            [0.2, 0.2, 0.0, 30.0, -180.0, 620.0],
            [-0.2, -0.2, -0.05, -255.0, 55.0, 620.0],
            [-0.2, 0.2, 0.0, 20.0, 45.0, 620.0],
        ]
    }

    /// Deterministic ±0.05 px "noise" keeps the problem honest without a random source.
    fn jitter(views: &mut [Vec<(f64, f64)>]) {
        for (v, view) in views.iter_mut().enumerate() {
            for (i, p) in view.iter_mut().enumerate() {
                let s = ((v * 131 + i * 17) % 11) as f64 / 10.0 - 0.5;
                let c = ((v * 71 + i * 29) % 13) as f64 / 12.0 - 0.5;
                p.0 += 0.1 * s;
                p.1 += 0.1 * c;
            }
        }
    }

    /// How far apart, px, the truth's and the fit's undistorted images of `points` are, once the
    /// homography between the two is taken out: a different camera matrix with a slightly
    /// turned pose describes the same rays (it is such a homography), and so does a plane
    /// calibration on top; what is left is a real difference in the distortion. The
    /// homography is fitted on `fit_points` (the part of the image under test).
    fn distortion_errors_px(
        k: &[f64],
        d: &Distortion,
        fit_points: &[(f64, f64)],
        points: &[(f64, f64)],
    ) -> Vec<f64> {
        let t = Distortion::new(
            [[k[0], 0.0, k[2]], [0.0, k[1], k[3]], [0.0, 0.0, 1.0]],
            &k[4..],
        )
        .unwrap();
        let und = |m: &Distortion, ps: &[(f64, f64)]| -> Vec<(f64, f64)> {
            ps.iter().map(|&p| m.undistort_point(p).unwrap()).collect()
        };
        let h = super::super::homography::fit_homography(&und(d, fit_points), &und(&t, fit_points))
            .unwrap();
        und(d, points)
            .iter()
            .zip(und(&t, points))
            .map(|(&b, a)| {
                let m = super::super::homography::map_point(&h, b);
                (m.0 - a.0).hypot(m.1 - a.1)
            })
            .collect()
    }

    /// A grid of points over `[x0, x1] x [y0, y1]`, px.
    fn grid(x0: f64, x1: f64, y0: f64, y1: f64) -> Vec<(f64, f64)> {
        (0..13)
            .flat_map(|j| {
                (0..17).map(move |i| {
                    (
                        x0 + (x1 - x0) * i as f64 / 16.0,
                        y0 + (y1 - y0) * j as f64 / 12.0,
                    )
                })
            })
            .collect()
    }

    fn check_intrinsics(fit: &CameraFit, k: &[f64]) {
        let d = &fit.camera;
        assert!((d.fx / k[0] - 1.0).abs() < 0.005, "{d:?}");
        assert!((d.fy / k[1] - 1.0).abs() < 0.005, "{d:?}");
        assert!((d.cx - k[2]).abs() < 2.0, "{d:?}");
        assert!((d.cy - k[3]).abs() < 2.0, "{d:?}");
        assert!((d.k1 - k[4]).abs() < 0.02, "{d:?}");
        assert!(
            (d.p1 - k[6]).abs() < 5e-4 && (d.p2 - k[7]).abs() < 5e-4,
            "{d:?}"
        );
        assert!(fit.rms_px < 0.05, "{}", fit.rms_px);
        assert!(fit.poor_views.is_empty());
    }

    #[test]
    fn recovers_known_intrinsics_and_distortion_over_the_covered_image() {
        let obj = board_points_mm(9, 6, 25.0);
        let k = truth();
        let mut all = poses();
        all.extend(corner_poses());
        let mut views = views_of(&k, &all, &obj);
        jitter(&mut views);
        let fit =
            calibrate_camera(&obj, &views, (640, 480), &CameraCalibParams::default()).unwrap();
        check_intrinsics(&fit, &k);
        assert!(
            fit.coverage.uncovered_corners.is_empty(),
            "{:?}",
            fit.coverage
        );
        // With views in the corners, the distortion the fit describes matches the truth over
        // everything they cover, the image's corner regions included, to 0.1 px.
        let hulls: Vec<_> = views.iter().map(|w| convex_hull(w)).collect();
        let covered: Vec<(f64, f64)> = grid(0.0, 639.0, 0.0, 479.0)
            .into_iter()
            .filter(|&p| hulls.iter().any(|h| hull_contains(h, p)))
            .collect();
        let near_corner =
            |&(u, v): &(f64, f64)| !(64.0..=575.0).contains(&u) && !(48.0..=431.0).contains(&v);
        assert!(
            covered.iter().filter(|p| near_corner(p)).count() >= 4,
            "{covered:?}"
        );
        let errs = distortion_errors_px(&k, &fit.camera, &covered, &covered);
        let (worst, at) =
            errs.iter().zip(&covered).fold(
                (0.0, (0.0, 0.0)),
                |m, (&e, &p)| if e > m.0 { (e, p) } else { m },
            );
        assert!(worst < 0.1, "{worst:.3} px at {at:?}, fit {:?}", fit.camera);
    }

    #[test]
    fn views_in_the_centre_fit_the_centre_and_say_which_corners_are_extrapolated() {
        let obj = board_points_mm(9, 6, 25.0);
        let k = truth();
        let mut views = views_of(&k, &poses(), &obj);
        jitter(&mut views);
        let fit =
            calibrate_camera(&obj, &views, (640, 480), &CameraCalibParams::default()).unwrap();
        check_intrinsics(&fit, &k);
        // Inside the views the distortion is right; the image corners they miss are named.
        let hulls: Vec<_> = views.iter().map(|w| convex_hull(w)).collect();
        let covered: Vec<(f64, f64)> = grid(0.0, 639.0, 0.0, 479.0)
            .into_iter()
            .filter(|&p| hulls.iter().any(|h| hull_contains(h, p)))
            .collect();
        assert!(covered.len() > 60, "{}", covered.len());
        let errs = distortion_errors_px(&k, &fit.camera, &covered, &covered);
        let worst = errs.iter().copied().fold(0.0, f64::max);
        assert!(
            worst < 0.1,
            "{worst:.3} px inside the views, fit {:?}",
            fit.camera
        );
        assert!(
            !fit.coverage.uncovered_corners.is_empty() && fit.coverage.fraction < 0.9,
            "{:?}",
            fit.coverage
        );
    }

    #[test]
    fn coverage_counts_the_grid_inside_the_views_and_names_missed_corners() {
        // One view: the left half of a 640x480 image.
        let left = vec![
            (0.0, 0.0),
            (320.0, 0.0),
            (320.0, 480.0),
            (0.0, 480.0),
            (100.0, 100.0),
        ];
        let c = Coverage::of(std::slice::from_ref(&left), (640, 480));
        assert!((c.fraction - 0.5).abs() < 1e-9, "{c:?}");
        assert_eq!(c.uncovered_corners, vec!["top-right", "bottom-right"]);
        let right: Vec<(f64, f64)> = left.iter().map(|p| (p.0 + 320.0, p.1)).collect();
        let c = Coverage::of(&[left, right], (640, 480));
        assert!((c.fraction - 1.0).abs() < 1e-9, "{c:?}");
        assert!(c.uncovered_corners.is_empty(), "{c:?}");
        // Degenerate views (fewer than 3 distinct points, NaN) cover nothing and do not panic.
        let c = Coverage::of(&[vec![(1.0, 1.0), (f64::NAN, 2.0)]], (640, 480));
        assert_eq!(c.fraction, 0.0);
        assert_eq!(c.uncovered_corners.len(), 4);
    }

    #[test]
    fn exact_views_fit_to_nothing_and_a_bad_view_is_flagged() {
        let obj = board_points_mm(9, 6, 25.0);
        let k = truth();
        let mut views = views_of(&k, &poses(), &obj);
        let exact =
            calibrate_camera(&obj, &views, (640, 480), &CameraCalibParams::default()).unwrap();
        assert!(exact.rms_px < 1e-6, "{}", exact.rms_px);
        assert!((exact.camera.fx - k[0]).abs() < 1e-3, "{:?}", exact.camera);
        assert!((exact.camera.k1 - k[4]).abs() < 1e-5, "{:?}", exact.camera);
        // Swap two corners of view 3: a mis-ordered detection.
        views[2].swap(10, 11);
        let fit =
            calibrate_camera(&obj, &views, (640, 480), &CameraCalibParams::default()).unwrap();
        assert_eq!(fit.poor_views, vec![2], "{:?}", fit.view_rms_px);
    }

    #[test]
    fn too_few_views_or_points_are_errors() {
        let obj = board_points_mm(9, 6, 25.0);
        let views = views_of(&truth(), &poses()[..1], &obj);
        let e = calibrate_camera(&obj, &views, (640, 480), &CameraCalibParams::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("at least 2 views"), "{e}");
        let views = views_of(&truth(), &poses()[..2], &obj);
        let short: Vec<Vec<(f64, f64)>> = vec![views[0].clone(), views[1][..50].to_vec()];
        let e = calibrate_camera(&obj, &short, (640, 480), &CameraCalibParams::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("view 2 has 50 points"), "{e}");
    }

    #[test]
    fn yaml_round_trips_through_the_camera_file_loader() {
        let obj = board_points_mm(9, 6, 25.0);
        let views = views_of(&truth(), &poses(), &obj);
        let fit =
            calibrate_camera(&obj, &views, (640, 480), &CameraCalibParams::default()).unwrap();
        let yaml = fit.to_opencv_yaml((9, 6), 25.0);
        let d = super::super::camera_file::parse_camera_yaml(&yaml, std::path::Path::new("c.yml"))
            .unwrap();
        assert!((d.fx - fit.camera.fx).abs() < 1e-9 * d.fx, "{d:?}");
        assert!((d.k3 - fit.camera.k3).abs() < 1e-12, "{d:?}");
    }
}
