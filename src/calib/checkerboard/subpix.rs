//! Sub-pixel corner refinement, two ways.
//!
//! [`refine_saddle`] fits a quadratic surface to the smoothed grey levels and takes its saddle
//! point; it is the precise one (a few hundredths of a pixel also on small, blurred squares).
//!
//! [`refine_corner`] is gradient orthogonality (the classic `cornerSubPix`): at the
//! true corner `c`, every gradient `g(q)` in the window is orthogonal to `q - c` (flat areas
//! have `g = 0`, edge pixels have `g` across an edge that passes through `c`), so `c` solves
//! `Σ w g gᵀ c = Σ w g gᵀ q`.
//!
//! For an X-junction the pattern is point symmetric about `c` (also under perspective and
//! blur), so the estimate is unbiased as long as the window holds no edge that misses `c`: its
//! radius must stay below the distance to the next parallel grid line.

use crate::track::ImageF32;

/// Largest number of iterations.
const MAX_ITERATIONS: usize = 50;
/// The iteration stops when the estimate moves less than this, px.
const STEP_TOL_PX: f64 = 1e-4;

/// Refines `start` with a circular window of `radius_px`. `None` when the system is singular
/// (no two edge directions in the window) or the estimate leaves the window.
pub(crate) fn refine_corner(
    gx: &ImageF32,
    gy: &ImageF32,
    start: [f64; 2],
    radius_px: f64,
) -> Option<[f64; 2]> {
    let r = radius_px.max(1.0);
    let (w, h) = (gx.width() as i64, gx.height() as i64);
    let mut p = start;
    for _ in 0..MAX_ITERATIONS {
        let (mut a11, mut a12, mut a22, mut b1, mut b2) = (0.0, 0.0, 0.0, 0.0, 0.0);
        // Gradients are taken at pixel centres, never interpolated: interpolating them biases
        // the estimate towards the pixel grid by a few hundredths of a pixel. The biweight
        // window falls smoothly to zero at `r`, so the estimate moves continuously with `p`.
        let (x0, x1) = ((p[0] - r).ceil() as i64, (p[0] + r).floor() as i64);
        let (y0, y1) = ((p[1] - r).ceil() as i64, (p[1] + r).floor() as i64);
        if x0 < 1 || y0 < 1 || x1 >= w - 1 || y1 >= h - 1 {
            return None;
        }
        for qy in y0..=y1 {
            for qx in x0..=x1 {
                let (dx, dy) = (qx as f64 - p[0], qy as f64 - p[1]);
                let t = (dx * dx + dy * dy) / (r * r);
                if t >= 1.0 {
                    continue;
                }
                let g0 = gx.get(qx as usize, qy as usize) as f64;
                let g1 = gy.get(qx as usize, qy as usize) as f64;
                let wgt = (1.0 - t) * (1.0 - t);
                let (xx, xy, yy) = (wgt * g0 * g0, wgt * g0 * g1, wgt * g1 * g1);
                let (fx, fy) = (qx as f64, qy as f64);
                a11 += xx;
                a12 += xy;
                a22 += yy;
                b1 += xx * fx + xy * fy;
                b2 += xy * fx + yy * fy;
            }
        }
        let det = a11 * a22 - a12 * a12;
        let trace = a11 + a22;
        if !(det.is_finite() && det > 1e-6 * trace * trace && trace > 0.0) {
            return None;
        }
        let next = [(a22 * b1 - a12 * b2) / det, (a11 * b2 - a12 * b1) / det];
        let step = (next[0] - p[0]).hypot(next[1] - p[1]);
        p = next;
        if (p[0] - start[0]).hypot(p[1] - start[1]) > r {
            return None;
        }
        if step < STEP_TOL_PX {
            break;
        }
    }
    Some(p)
}

/// Refines `start` to the saddle point of a quadratic surface fitted (weighted least squares,
/// biweight window of `radius_px` centred on the current estimate) to the smoothed image.
///
/// The grey levels around a checkerboard corner are point symmetric about it (two lines
/// crossing, under any perspective and blur), so a window centred on the corner sees no odd
/// part: the fitted linear terms vanish and the saddle is the window centre. The corner is
/// therefore a fixed point of this iteration whatever the fit's model error, and a smoothed
/// image (well sampled) keeps the pixel grid from biasing it.
pub(crate) fn refine_saddle(
    smooth: &ImageF32,
    start: [f64; 2],
    radius_px: f64,
) -> Option<[f64; 2]> {
    let r = radius_px.max(1.5);
    let (w, h) = (smooth.width() as i64, smooth.height() as i64);
    let mut p = start;
    for _ in 0..MAX_ITERATIONS {
        let (x0, x1) = ((p[0] - r).ceil() as i64, (p[0] + r).floor() as i64);
        let (y0, y1) = ((p[1] - r).ceil() as i64, (p[1] + r).floor() as i64);
        if x0 < 0 || y0 < 0 || x1 >= w || y1 >= h {
            return None;
        }
        // Normal equations of I ≈ a x² + b xy + c y² + d x + e y + f, coordinates relative
        // to the pixel nearest to p (small numbers keep the 6x6 system well conditioned).
        let (ox, oy) = (p[0].round(), p[1].round());
        let mut ata = nalgebra::Matrix6::<f64>::zeros();
        let mut atb = nalgebra::Vector6::<f64>::zeros();
        for qy in y0..=y1 {
            for qx in x0..=x1 {
                let (dx, dy) = (qx as f64 - p[0], qy as f64 - p[1]);
                let t = (dx * dx + dy * dy) / (r * r);
                if t >= 1.0 {
                    continue;
                }
                let wgt = (1.0 - t) * (1.0 - t);
                let (u, v) = (qx as f64 - ox, qy as f64 - oy);
                let basis = nalgebra::Vector6::new(u * u, u * v, v * v, u, v, 1.0);
                ata += wgt * basis * basis.transpose();
                atb += wgt * smooth.get(qx as usize, qy as usize) as f64 * basis;
            }
        }
        let k = ata.cholesky()?.solve(&atb);
        let (a, b, c, d, e) = (k[0], k[1], k[2], k[3], k[4]);
        // Saddle: gradient zero, Hessian [2a b; b 2c] indefinite.
        let det = 4.0 * a * c - b * b;
        if !(det.is_finite() && det < 0.0) {
            return None;
        }
        let u = (-2.0 * c * d + b * e) / det;
        let v = (b * d - 2.0 * a * e) / det;
        let next = [ox + u, oy + v];
        let step = (next[0] - p[0]).hypot(next[1] - p[1]);
        p = next;
        if (p[0] - start[0]).hypot(p[1] - start[1]) > r {
            return None;
        }
        if step < STEP_TOL_PX {
            break;
        }
    }
    Some(p)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests may panic on failure
    use super::super::response::{gaussian_blur, gradients};
    use super::*;

    fn junction(cx: f64, cy: f64, angle_deg: f64) -> ImageF32 {
        let a = angle_deg.to_radians();
        let (c, s) = (a.cos(), a.sin());
        let mut img = ImageF32::new(41, 41);
        for y in 0..41 {
            for x in 0..41 {
                let mut acc = 0.0;
                for k in 0..64 {
                    let px = x as f64 - 0.5 + ((k % 8) as f64 + 0.5) / 8.0 - cx;
                    let py = y as f64 - 0.5 + ((k / 8) as f64 + 0.5) / 8.0 - cy;
                    let dark = (px * c + py * s > 0.0) ^ (-px * s + py * c > 0.0);
                    acc += if dark { 30.0 } else { 220.0 };
                }
                img.set(x, y, acc as f32 / 64.0);
            }
        }
        img
    }

    #[test]
    fn saddle_fit_finds_a_blurred_rotated_junction() {
        let img = gaussian_blur(&junction(20.3, 19.6, 25.0), 1.5);
        let smooth = gaussian_blur(&img, 1.0);
        let p = refine_saddle(&smooth, [20.9, 19.1], 3.0).unwrap();
        assert!((p[0] - 20.3).hypot(p[1] - 19.6) < 0.02, "{p:?}");
        // A flat image has no saddle.
        assert!(refine_saddle(&ImageF32::new(41, 41), [20.0, 20.0], 3.0).is_none());
    }

    #[test]
    fn converges_to_a_rotated_junction() {
        // Two lines through (20.3, 19.6) at 25° and 115°, rendered with 8x8 supersampling.
        let (cx, cy) = (20.3, 19.6);
        let img = junction(cx, cy, 25.0);
        let (gx, gy) = gradients(&gaussian_blur(&img, 1.0));
        let p = refine_corner(&gx, &gy, [21.0, 19.0], 6.0).unwrap();
        assert!((p[0] - cx).hypot(p[1] - cy) < 0.03, "{p:?}");
    }
}
