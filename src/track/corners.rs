//! Corner detectors: Harris (Eq. 6–7, k = 0.04) and Shi–Tomasi, with non-maximum suppression,
//! a minimum distance between corners and sub-pixel refinement.
//!
//! Both build the structure tensor `M = [Σ Ix², Σ IxIy; Σ IxIy, Σ Iy²]` over a Gaussian-weighted
//! block around each pixel. Harris scores `det(M) - k trace(M)²`; Shi–Tomasi scores the smaller
//! eigenvalue of `M`, which is the quantity that bounds the LK solve's conditioning.

use super::filter::{gaussian_kernel, gradient, separable};
use super::image::ImageF32;
use super::{FeatureKind, Gradient};

/// Detector settings.
#[derive(Clone, Debug, PartialEq)]
pub struct CornerParams {
    /// Harris k (Eq. 6). Ignored by Shi–Tomasi.
    pub harris_k: f32,
    /// Sigma of the Gaussian block over which the structure tensor is summed, px.
    pub block_sigma_px: f32,
    /// A corner must score at least this share of the strongest corner (0..1).
    pub quality_level: f32,
    /// Minimum distance between two kept corners, px.
    pub min_distance_px: f32,
    /// At most this many corners are returned, strongest first.
    pub max_corners: usize,
    /// Corners closer than this to the image edge are ignored, px.
    pub border_px: usize,
}

impl Default for CornerParams {
    fn default() -> Self {
        Self {
            harris_k: 0.04,
            block_sigma_px: 1.5,
            quality_level: 0.01,
            min_distance_px: 8.0,
            max_corners: 100,
            border_px: 3,
        }
    }
}

/// A detected corner: sub-pixel position in the input image's pixel coordinates and its score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corner {
    pub x: f64,
    pub y: f64,
    pub score: f32,
}

/// The corner response image (Harris or Shi–Tomasi) of `img`.
///
/// # Panics
/// When `kind` is neither `Harris` nor `ShiTomasi`.
pub fn response(img: &ImageF32, kind: FeatureKind, p: &CornerParams, out: &mut ImageF32) {
    let (w, h) = (img.width(), img.height());
    let (mut tmp, mut gx, mut gy) = (
        ImageF32::default(),
        ImageF32::default(),
        ImageF32::default(),
    );
    gradient(img, Gradient::Sobel, &mut tmp, &mut gx, &mut gy);
    let mut xx = ImageF32::new(w, h);
    let mut xy = ImageF32::new(w, h);
    let mut yy = ImageF32::new(w, h);
    for i in 0..w * h {
        let (a, b) = (gx.data()[i], gy.data()[i]);
        xx.data_mut()[i] = a * a;
        xy.data_mut()[i] = a * b;
        yy.data_mut()[i] = b * b;
    }
    let k = gaussian_kernel(p.block_sigma_px);
    let (mut sxx, mut sxy, mut syy) = (
        ImageF32::default(),
        ImageF32::default(),
        ImageF32::default(),
    );
    separable(&xx, &k, &k, &mut tmp, &mut sxx);
    separable(&xy, &k, &k, &mut tmp, &mut sxy);
    separable(&yy, &k, &k, &mut tmp, &mut syy);
    out.resize(w, h);
    for i in 0..w * h {
        let (a, b, c) = (sxx.data()[i], sxy.data()[i], syy.data()[i]);
        out.data_mut()[i] = match kind {
            FeatureKind::Harris => a * c - b * b - p.harris_k * (a + c) * (a + c),
            FeatureKind::ShiTomasi => 0.5 * ((a + c) - ((a - c) * (a - c) + 4.0 * b * b).sqrt()),
            other => panic!("corner response asked for {other}"),
        };
    }
}

/// Detects up to `max_corners` corners of `kind` (`Harris` or `ShiTomasi`; any other kind is
/// treated as Shi–Tomasi), strongest first, each a strict 3x3 local maximum at least
/// `min_distance_px` from every stronger kept corner, refined to sub-pixel by a quadratic fit.
pub fn detect(img: &ImageF32, kind: FeatureKind, p: &CornerParams) -> Vec<Corner> {
    let kind = match kind {
        FeatureKind::Harris => FeatureKind::Harris,
        _ => FeatureKind::ShiTomasi,
    };
    let (w, h) = (img.width(), img.height());
    let b = p.border_px.max(1);
    if w <= 2 * b || h <= 2 * b {
        return Vec::new();
    }
    let mut r = ImageF32::default();
    response(img, kind, p, &mut r);
    let max = r.data().iter().cloned().fold(f32::MIN, f32::max);
    if max <= 0.0 || !max.is_finite() {
        return Vec::new();
    }
    let thresh = max * p.quality_level.max(1e-6);
    let mut cands: Vec<(f32, usize, usize)> = Vec::new();
    for y in b..h - b {
        for x in b..w - b {
            let v = r.get(x, y);
            if v < thresh {
                continue;
            }
            let mut is_max = true;
            'n: for dy in -1i32..=1 {
                for dx in -1i32..=1 {
                    if dx == 0 && dy == 0 {
                        continue;
                    }
                    let n = r.get((x as i32 + dx) as usize, (y as i32 + dy) as usize);
                    // Ties broken towards the top-left so a plateau yields one maximum.
                    if n > v || (n == v && (dy < 0 || (dy == 0 && dx < 0))) {
                        is_max = false;
                        break 'n;
                    }
                }
            }
            if is_max {
                cands.push((v, x, y));
            }
        }
    }
    cands.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.2.cmp(&b.2)).then(a.1.cmp(&b.1)));
    let md2 = (p.min_distance_px as f64).powi(2);
    let mut out: Vec<Corner> = Vec::new();
    for (v, x, y) in cands {
        if out.len() >= p.max_corners {
            break;
        }
        let (sx, sy) = refine(&r, x, y);
        if out
            .iter()
            .all(|c| (c.x - sx).powi(2) + (c.y - sy).powi(2) >= md2)
        {
            out.push(Corner {
                x: sx,
                y: sy,
                score: v,
            });
        }
    }
    out
}

/// Sub-pixel peak of the response by a separable parabola through the 3x3 neighbourhood.
fn refine(r: &ImageF32, x: usize, y: usize) -> (f64, f64) {
    let c = r.get(x, y) as f64;
    let fit = |m: f64, p: f64| {
        let den = m - 2.0 * c + p;
        if den.abs() < 1e-12 {
            0.0
        } else {
            (0.5 * (m - p) / den).clamp(-0.5, 0.5)
        }
    };
    let dx = fit(r.get(x - 1, y) as f64, r.get(x + 1, y) as f64);
    let dy = fit(r.get(x, y - 1) as f64, r.get(x, y + 1) as f64);
    (x as f64 + dx, y as f64 + dy)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bright square on a dark background, corners at (10, 10) .. (29, 29) (pixel edges at
    /// 9.5 and 29.5).
    fn square() -> ImageF32 {
        let mut im = ImageF32::new(40, 40);
        for y in 10..30 {
            for x in 10..30 {
                im.set(x, y, 200.0);
            }
        }
        im
    }

    #[test]
    fn finds_the_four_corners_of_a_square() {
        for kind in [FeatureKind::Harris, FeatureKind::ShiTomasi] {
            let c = detect(&square(), kind, &CornerParams::default());
            assert_eq!(c.len(), 4, "{kind}: {c:?}");
            for corner in &c {
                let near = |v: f64| (v - 9.5).abs() < 1.5 || (v - 29.5).abs() < 1.5;
                assert!(near(corner.x) && near(corner.y), "{kind}: {corner:?}");
            }
        }
    }

    #[test]
    fn flat_image_has_no_corner_and_edges_are_not_corners() {
        let flat = ImageF32::new(30, 30);
        assert!(detect(&flat, FeatureKind::Harris, &CornerParams::default()).is_empty());
        let mut edge = ImageF32::new(30, 30);
        for y in 0..30 {
            for x in 15..30 {
                edge.set(x, y, 100.0);
            }
        }
        let c = detect(&edge, FeatureKind::Harris, &CornerParams::default());
        assert!(c.is_empty(), "{c:?}");
    }

    #[test]
    fn min_distance_and_max_corners_hold() {
        let mut im = ImageF32::new(64, 64);
        for y in 0..64 {
            for x in 0..64 {
                let v = if ((x / 4) + (y / 4)) % 2 == 0 {
                    0.0
                } else {
                    255.0
                };
                im.set(x, y, v);
            }
        }
        let p = CornerParams {
            min_distance_px: 10.0,
            max_corners: 7,
            ..Default::default()
        };
        let c = detect(&im, FeatureKind::ShiTomasi, &p);
        assert!(c.len() <= 7 && !c.is_empty());
        for (i, a) in c.iter().enumerate() {
            for b in &c[i + 1..] {
                assert!(((a.x - b.x).powi(2) + (a.y - b.y).powi(2)).sqrt() >= 10.0);
            }
        }
    }
}
