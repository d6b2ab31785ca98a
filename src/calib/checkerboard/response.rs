//! Saddle-point candidates: Gaussian smoothing, the Hessian-determinant corner response and
//! the X-junction test that keeps only checkerboard-like corners.

use crate::track::ImageF32;

/// Separable Gaussian smoothing with replicated borders. `sigma_px <= 0` copies the image.
pub(crate) fn gaussian_blur(img: &ImageF32, sigma_px: f64) -> ImageF32 {
    let (w, h) = (img.width(), img.height());
    if sigma_px <= 0.0 || w == 0 || h == 0 {
        return img.clone();
    }
    let radius = (3.0 * sigma_px).ceil() as i64;
    let mut kernel: Vec<f32> = (-radius..=radius)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma_px * sigma_px)).exp() as f32)
        .collect();
    let sum: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= sum);
    let mut tmp = ImageF32::new(w, h);
    for y in 0..h {
        let src = img.row(y);
        let dst = tmp.row_mut(y);
        for (x, d) in dst.iter_mut().enumerate() {
            let mut acc = 0.0f32;
            for (k, &kv) in kernel.iter().enumerate() {
                let sx = (x as i64 + k as i64 - radius).clamp(0, w as i64 - 1) as usize;
                acc += kv * src[sx];
            }
            *d = acc;
        }
    }
    let mut out = ImageF32::new(w, h);
    for y in 0..h {
        for (k, &kv) in kernel.iter().enumerate() {
            let sy = (y as i64 + k as i64 - radius).clamp(0, h as i64 - 1) as usize;
            // Row-wise accumulation keeps the inner loop contiguous.
            let (src, dst) = (tmp.row(sy), out.row_mut(y));
            for (d, &s) in dst.iter_mut().zip(src) {
                *d += kv * s;
            }
        }
    }
    out
}

/// Bilinear sample at `(x, y)` (pixel-centre coordinates), clamped to the image.
pub(crate) fn sample(img: &ImageF32, x: f64, y: f64) -> f64 {
    let (w, h) = (img.width(), img.height());
    let x = x.clamp(0.0, (w - 1) as f64);
    let y = y.clamp(0.0, (h - 1) as f64);
    let x0 = (x.floor() as usize).min(w.saturating_sub(2));
    let y0 = (y.floor() as usize).min(h.saturating_sub(2));
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    let fx = x - x0 as f64;
    let fy = y - y0 as f64;
    let a = img.get(x0, y0) as f64;
    let b = img.get(x1, y0) as f64;
    let c = img.get(x0, y1) as f64;
    let d = img.get(x1, y1) as f64;
    a + (b - a) * fx + (c - a) * fy + (a - b - c + d) * fx * fy
}

/// Central-difference gradients `(gx, gy)`, zero on the border.
pub(crate) fn gradients(img: &ImageF32) -> (ImageF32, ImageF32) {
    let (w, h) = (img.width(), img.height());
    let mut gx = ImageF32::new(w, h);
    let mut gy = ImageF32::new(w, h);
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            gx.set(x, y, 0.5 * (img.get(x + 1, y) - img.get(x - 1, y)));
            gy.set(x, y, 0.5 * (img.get(x, y + 1) - img.get(x, y - 1)));
        }
    }
    (gx, gy)
}

/// The saddle response `Ixy² - Ixx Iyy = -det(Hessian)` of a smoothed image: large and positive
/// at X-junctions (the two edges through a checkerboard corner), about zero on straight edges
/// and negative on blobs. Rotation invariant; a linear lighting gradient adds nothing.
pub(crate) fn saddle_response(smooth: &ImageF32) -> ImageF32 {
    let (w, h) = (smooth.width(), smooth.height());
    let mut r = ImageF32::new(w, h);
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let c = smooth.get(x, y);
            let ixx = smooth.get(x + 1, y) - 2.0 * c + smooth.get(x - 1, y);
            let iyy = smooth.get(x, y + 1) - 2.0 * c + smooth.get(x, y - 1);
            let ixy = 0.25
                * (smooth.get(x + 1, y + 1) - smooth.get(x + 1, y - 1) - smooth.get(x - 1, y + 1)
                    + smooth.get(x - 1, y - 1));
            r.set(x, y, ixy * ixy - ixx * iyy);
        }
    }
    r
}

/// Local maxima of `response` above `fraction` of its maximum, strongest first, at most `max`,
/// each placed at the vertex of a parabola through its 3x3 neighbourhood. `border_px` keeps
/// candidates that far from the image edge.
pub(crate) fn response_peaks(
    response: &ImageF32,
    fraction: f64,
    nms_radius_px: usize,
    border_px: usize,
    max: usize,
) -> Vec<([f64; 2], f64)> {
    let (w, h) = (response.width(), response.height());
    let peak = response.data().iter().copied().fold(0.0f32, f32::max);
    if peak <= 0.0 || !peak.is_finite() {
        return Vec::new();
    }
    let threshold = (fraction * peak as f64) as f32;
    let b = border_px.max(nms_radius_px).max(1);
    let rad = nms_radius_px as i64;
    let mut out = Vec::new();
    for y in b..h.saturating_sub(b) {
        for x in b..w.saturating_sub(b) {
            let v = response.get(x, y);
            if v <= threshold {
                continue;
            }
            let mut is_max = true;
            'nbh: for dy in -rad..=rad {
                for dx in -rad..=rad {
                    if dx == 0 && dy == 0 {
                        continue;
                    }
                    let u = response.get((x as i64 + dx) as usize, (y as i64 + dy) as usize);
                    // Ties go to the first pixel in scan order, so a plateau gives one peak.
                    if u > v || (u == v && (dy < 0 || (dy == 0 && dx < 0))) {
                        is_max = false;
                        break 'nbh;
                    }
                }
            }
            if !is_max {
                continue;
            }
            let vertex = |a: f32, c: f32, b: f32| -> f64 {
                let den = (a - 2.0 * c + b) as f64;
                if den.abs() < 1e-12 {
                    0.0
                } else {
                    (0.5 * (a - b) as f64 / den).clamp(-0.5, 0.5)
                }
            };
            let ox = vertex(response.get(x - 1, y), v, response.get(x + 1, y));
            let oy = vertex(response.get(x, y - 1), v, response.get(x, y + 1));
            out.push(([x as f64 + ox, y as f64 + oy], v as f64));
        }
    }
    out.sort_by(|a, b| b.1.total_cmp(&a.1));
    out.truncate(max);
    out
}

/// Signed grey-level difference across the segment `a -> b`, see [`super::grid::EdgeFn`].
pub(crate) fn edge_contrast(smooth: &ImageF32, a: [f64; 2], b: [f64; 2]) -> f64 {
    let d = [b[0] - a[0], b[1] - a[1]];
    let m = [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])];
    let n = [-0.25 * d[1], 0.25 * d[0]];
    sample(smooth, m[0] + n[0], m[1] + n[1]) - sample(smooth, m[0] - n[0], m[1] - n[1])
}

/// Number of samples on the test circle.
const CIRCLE_SAMPLES: usize = 48;

/// True when the neighbourhood of `p` looks like a checkerboard corner on a circle of
/// `radius_px`: at least `min_contrast` grey levels between dark and bright, exactly four
/// dark/bright transitions around the circle, and point symmetry (the samples at θ and θ + π
/// agree, as they do for any two lines crossing at `p`, under any perspective).
pub(crate) fn is_x_junction(
    smooth: &ImageF32,
    p: [f64; 2],
    radius_px: f64,
    min_contrast: f64,
) -> bool {
    let mut v = [0.0f64; CIRCLE_SAMPLES];
    for (k, s) in v.iter_mut().enumerate() {
        let a = k as f64 * std::f64::consts::TAU / CIRCLE_SAMPLES as f64;
        *s = sample(
            smooth,
            p[0] + radius_px * a.cos(),
            p[1] + radius_px * a.sin(),
        );
    }
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let range = hi - lo;
    if range.is_nan() || range < min_contrast {
        return false;
    }
    let half = CIRCLE_SAMPLES / 2;
    let asym: f64 = (0..half).map(|k| (v[k] - v[k + half]).abs()).sum::<f64>() / half as f64;
    if asym > 0.25 * range {
        return false;
    }
    let mid = 0.5 * (lo + hi);
    let band = 0.15 * range;
    let states: Vec<i8> = v
        .iter()
        .filter_map(|&s| {
            if s > mid + band {
                Some(1)
            } else if s < mid - band {
                Some(-1)
            } else {
                None
            }
        })
        .collect();
    let Some(&last) = states.last() else {
        return false;
    };
    let mut prev = last;
    let mut transitions = 0;
    for &s in &states {
        if s != prev {
            transitions += 1;
            prev = s;
        }
    }
    transitions == 4
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests may panic on failure
    use super::*;

    fn quadrants(size: usize, centre: f64) -> ImageF32 {
        let mut img = ImageF32::new(size, size);
        for y in 0..size {
            for x in 0..size {
                let dark = (x as f64 > centre) ^ (y as f64 > centre);
                img.set(x, y, if dark { 30.0 } else { 220.0 });
            }
        }
        img
    }

    #[test]
    fn blur_preserves_mean_and_constant() {
        let img = ImageF32::from_vec(5, 1, vec![0.0, 0.0, 10.0, 0.0, 0.0]).unwrap();
        let b = gaussian_blur(&img, 1.0);
        let sum: f32 = b.data().iter().sum();
        assert!((sum - 10.0).abs() < 0.5, "{sum}");
        let c = gaussian_blur(&ImageF32::from_vec(3, 3, vec![7.0; 9]).unwrap(), 2.0);
        assert!(c.data().iter().all(|&v| (v - 7.0).abs() < 1e-4));
    }

    #[test]
    fn saddle_peaks_at_the_junction_and_passes_the_x_test() {
        let img = gaussian_blur(&quadrants(41, 20.5), 1.5);
        let r = saddle_response(&img);
        let peaks = response_peaks(&r, 0.1, 2, 3, 10);
        assert_eq!(peaks.len(), 1, "{peaks:?}");
        let p = peaks[0].0;
        assert!(
            (p[0] - 20.5).abs() < 0.3 && (p[1] - 20.5).abs() < 0.3,
            "{p:?}"
        );
        assert!(is_x_junction(&img, p, 4.0, 10.0));
    }

    #[test]
    fn edges_and_flat_areas_fail_the_x_test() {
        let mut edge = ImageF32::new(30, 30);
        for y in 0..30 {
            for x in 0..30 {
                edge.set(x, y, if x < 15 { 20.0 } else { 200.0 });
            }
        }
        assert!(!is_x_junction(&edge, [14.5, 15.0], 4.0, 10.0));
        assert!(!is_x_junction(
            &ImageF32::new(30, 30),
            [15.0, 15.0],
            4.0,
            10.0
        ));
    }
}
