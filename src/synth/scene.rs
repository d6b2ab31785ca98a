//! Layered scenes: textured or flat layers, each with an optional soft rectangular alpha mask
//! and its own per-frame displacement, composited back to front.
//!
//! Masks are Gaussian-feathered boxes evaluated analytically at the layer's exact (sub-pixel)
//! position, so a mask moves exactly as far as its texture, which is shifted by the Fourier
//! shift theorem. A textured layer is shifted by its integer part (placement) plus a sub-pixel
//! Fourier shift of its canvas, so small object patches can travel hundreds of pixels cheaply.

use super::spectrum::Spectrum;
use crate::track::ImageF32;

/// `erf(x)` to about 1.2e-7 (Numerical Recipes `erfc` Chebyshev fit), enough for alpha masks.
pub fn erf(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let erfc = t * poly.exp();
    if x >= 0.0 {
        1.0 - erfc
    } else {
        erfc - 1.0
    }
}

/// A box convolved with a Gaussian: alpha 1 well inside, 0 well outside, an `erf` ramp of
/// standard deviation `sigma_px` across each edge. Edges are continuous coordinates: a box of
/// whole pixels `a..=b` has edges `a - 0.5` and `b + 0.5`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SoftBox {
    /// Left edge, px.
    pub x0: f64,
    /// Top edge, px.
    pub y0: f64,
    /// Right edge, px.
    pub x1: f64,
    /// Bottom edge, px.
    pub y1: f64,
    /// Feather (Gaussian standard deviation), px. Must be > 0.
    pub sigma_px: f64,
}

impl SoftBox {
    /// The box covering whole pixels `x..x + w`, `y..y + h`.
    pub fn pixels(x: i64, y: i64, w: usize, h: usize, sigma_px: f64) -> Self {
        Self {
            x0: x as f64 - 0.5,
            y0: y as f64 - 0.5,
            x1: (x + w as i64) as f64 - 0.5,
            y1: (y + h as i64) as f64 - 0.5,
            sigma_px,
        }
    }

    fn ramp(t: f64, a: f64, b: f64, sigma: f64) -> f64 {
        let k = 1.0 / (sigma * std::f64::consts::SQRT_2);
        0.5 * (erf((t - a) * k) - erf((t - b) * k))
    }

    /// Alpha along x at coordinate `x` when the box is displaced by `dx`.
    pub fn alpha_x(&self, x: f64, dx: f64) -> f64 {
        Self::ramp(x - dx, self.x0, self.x1, self.sigma_px)
    }

    /// Alpha along y at coordinate `y` when the box is displaced by `dy`.
    pub fn alpha_y(&self, y: f64, dy: f64) -> f64 {
        Self::ramp(y - dy, self.y0, self.y1, self.sigma_px)
    }

    /// Integer pixel bounds (inclusive start, exclusive end) outside which alpha is below 1e-9
    /// when displaced by `(dx, dy)`.
    fn support(&self, dx: f64, dy: f64) -> (i64, i64, i64, i64) {
        let reach = 6.5 * self.sigma_px + 1.0;
        (
            (self.x0 + dx - reach).floor() as i64,
            (self.y0 + dy - reach).floor() as i64,
            (self.x1 + dx + reach).ceil() as i64,
            (self.y1 + dy + reach).ceil() as i64,
        )
    }
}

/// What a layer shows.
#[derive(Clone, Debug)]
pub enum Content {
    /// A canvas shifted with the Fourier shift theorem. Canvas pixel `(0, 0)` sits at frame
    /// pixel `origin_px` at zero displacement; reads outside the canvas wrap around it.
    Texture {
        /// The canvas spectrum.
        spectrum: Spectrum,
        /// Frame position of canvas pixel `(0, 0)` at zero displacement, px.
        origin_px: (i64, i64),
    },
    /// An image the size of the frame that never moves (its layer's path is ignored).
    Still(ImageF32),
    /// One grey level everywhere.
    Flat(f32),
}

/// One layer of a scene.
#[derive(Clone, Debug)]
pub struct Layer {
    /// What the layer shows.
    pub content: Content,
    /// Where it is opaque, in frame coordinates at zero displacement; `None` = everywhere.
    pub mask: Option<SoftBox>,
    /// Displacement of the whole layer (content and mask) at each frame, px.
    pub path_px: Vec<(f64, f64)>,
    /// Motion blur: per frame, the displacement of the layer during the exposure, px. The
    /// exposure is centred on `path_px[k]` (it runs from `path - blur / 2` to `path + blur / 2`),
    /// so the blurred layer stays centred on its truth. Empty = no blur.
    pub blur_px: Vec<(f64, f64)>,
}

impl Layer {
    /// Composites this layer at frame `k` over `out` (the frame, `f32` grey levels).
    ///
    /// # Panics
    /// When `k` is past the end of the layer's path.
    pub fn draw(&self, k: usize, out: &mut ImageF32) {
        self.draw_at(self.path_px[k], (0, 0), out);
    }

    /// The blur displacement at frame `k` (zero without blur).
    pub fn blur_at(&self, k: usize) -> (f64, f64) {
        self.blur_px.get(k).copied().unwrap_or((0.0, 0.0))
    }

    /// Composites this layer displaced by `(dx, dy)` over `out`, whose pixel `(0, 0)` is frame
    /// pixel `origin` (so `out` may be larger than the frame, or a part of it).
    pub fn draw_at(&self, d: (f64, f64), origin: (i64, i64), out: &mut ImageF32) {
        let (dx, dy) = d;
        let (fx0, fy0) = origin;
        let (fw, fh) = (fx0 + out.width() as i64, fy0 + out.height() as i64);
        let (x_lo, y_lo, x_hi, y_hi) = match &self.mask {
            Some(m) => {
                let (a, b, c, d) = m.support(dx, dy);
                (a.max(fx0), b.max(fy0), c.min(fw), d.min(fh))
            }
            None => (fx0, fy0, fw, fh),
        };
        if x_lo >= x_hi || y_lo >= y_hi {
            return;
        }
        let ax: Vec<f64> = (x_lo..x_hi)
            .map(|x| self.mask.map_or(1.0, |m| m.alpha_x(x as f64, dx)))
            .collect();
        let ay: Vec<f64> = (y_lo..y_hi)
            .map(|y| self.mask.map_or(1.0, |m| m.alpha_y(y as f64, dy)))
            .collect();

        // The canvas to read (shifted by the sub-pixel part) and the frame position of its
        // pixel (0, 0) after the integer part of the displacement.
        let shifted;
        let (canvas, origin): (Option<&ImageF32>, (i64, i64)) = match &self.content {
            Content::Texture {
                spectrum,
                origin_px,
            } => {
                let px = origin_px.0 as f64 + dx;
                let py = origin_px.1 as f64 + dy;
                let (nx, ny) = (px.round(), py.round());
                let mut img = ImageF32::default();
                spectrum.shifted(px - nx, py - ny, &mut img);
                shifted = img;
                (Some(&shifted), (nx as i64, ny as i64))
            }
            Content::Still(img) => (Some(img), (0, 0)),
            Content::Flat(_) => (None, (0, 0)),
        };
        let flat = match &self.content {
            Content::Flat(v) => *v,
            _ => 0.0,
        };

        for (j, y) in (y_lo..y_hi).enumerate() {
            let row_alpha = ay[j];
            if row_alpha < 1e-9 {
                continue;
            }
            let src_row = canvas.map(|c| {
                let cy = (y - origin.1).rem_euclid(c.height() as i64) as usize;
                c.row(cy)
            });
            let dst = out.row_mut((y - fy0) as usize);
            for (i, x) in (x_lo..x_hi).enumerate() {
                let a = (row_alpha * ax[i]) as f32;
                if a < 1e-9 {
                    continue;
                }
                let v = match src_row {
                    Some(r) => r[(x - origin.0).rem_euclid(r.len() as i64) as usize],
                    None => flat,
                };
                let d = &mut dst[(x - fx0) as usize];
                *d += a * (v - *d);
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may panic on failure.
mod tests {
    use super::*;

    #[test]
    fn erf_matches_known_values() {
        for (x, want) in [
            (0.0, 0.0),
            (0.5, 0.520_499_877_8),
            (1.0, 0.842_700_792_9),
            (2.0, 0.995_322_265_0),
            (-1.0, -0.842_700_792_9),
        ] {
            assert!((erf(x) - want).abs() < 2e-7, "erf({x}) = {}", erf(x));
        }
    }

    #[test]
    fn soft_box_is_opaque_inside_half_at_edges_and_moves() {
        let b = SoftBox::pixels(10, 20, 30, 40, 1.5);
        assert!((b.alpha_x(25.0, 0.0) - 1.0).abs() < 1e-9);
        assert!((b.alpha_x(9.5, 0.0) - 0.5).abs() < 1e-6);
        assert!(b.alpha_x(0.0, 0.0) < 1e-9);
        // Displaced by 2.25 px, the edge moves by 2.25 px.
        assert!((b.alpha_x(11.75, 2.25) - 0.5).abs() < 1e-6);
        assert!((b.alpha_y(59.5, 0.0) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn flat_layer_composites_with_its_mask() {
        let mut out = ImageF32::from_vec(20, 10, vec![100.0; 200]).unwrap();
        let layer = Layer {
            content: Content::Flat(0.0),
            mask: Some(SoftBox::pixels(5, 0, 10, 10, 0.5)),
            path_px: vec![(0.0, 0.0), (3.0, 0.0)],
            blur_px: Vec::new(),
        };
        layer.draw(1, &mut out);
        assert!(out.get(12, 5) < 1e-3, "inside is the flat level");
        assert!((out.get(2, 5) - 100.0).abs() < 1e-3, "outside untouched");
        // The left edge moved from 4.5 to 7.5: pixels 7 and 8 straddle it, each 0.5 px away,
        // so alpha is Phi(-1) and Phi(1) of the 0.5 px feather.
        assert!((out.get(7, 5) - 100.0 * (1.0 - 0.158_655)).abs() < 1e-2);
        assert!((out.get(8, 5) - 100.0 * 0.158_655).abs() < 1e-2);
    }
}
