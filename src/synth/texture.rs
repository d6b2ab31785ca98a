//! Textures for synthetic scenes: a DIC-like speckle, a periodic brick wall, and two shipped
//! photographs. Procedural textures are periodic on their canvas (blobs and bricks wrap), so a
//! Fourier shift of them has no seam; photographs are cropped and their border blended into
//! their mean ([`crop_tapered`]) for the same reason.

use super::rng::SplitMix64;
use super::SynthError;
use crate::track::ImageF32;

/// Shape and grey levels of a speckle pattern.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpeckleStyle {
    /// Smallest blob radius, px.
    pub min_radius_px: f64,
    /// Largest blob radius, px.
    pub max_radius_px: f64,
    /// Blob count as a fraction of the canvas area covered by non-overlapping blobs (about 0.5
    /// to 1.5).
    pub fill: f64,
    /// Grey level where no blob is.
    pub mean: f64,
    /// Largest departure from `mean` (the texture stays within `mean ± half_range`).
    pub half_range: f64,
}

impl SpeckleStyle {
    /// Fine DIC-like speckle: blobs of radius 2-4 px, grey levels within 40..190, so a 30 %
    /// brightness gain (190 x 1.3 = 247) does not saturate 8 bits.
    pub const FINE: Self = Self {
        min_radius_px: 2.0,
        max_radius_px: 4.0,
        fill: 1.0,
        mean: 115.0,
        half_range: 75.0,
    };

    /// Coarse, lower-contrast blobs (radius 5-9 px, 65..165) for backgrounds, so a target and
    /// the scene behind it look different.
    pub const COARSE: Self = Self {
        min_radius_px: 5.0,
        max_radius_px: 9.0,
        fill: 0.9,
        mean: 115.0,
        half_range: 50.0,
    };
}

impl Default for SpeckleStyle {
    /// [`SpeckleStyle::FINE`].
    fn default() -> Self {
        Self::FINE
    }
}

/// A `width` x `height` speckle pattern, periodic on the canvas, fully determined by `seed`.
///
/// Blobs have a flat top and a smooth edge (`exp(-(r/R)^4)`), random radius and random sign
/// (dark or bright); their sum is compressed with `tanh` into `mean ± half_range`.
pub fn speckle(width: usize, height: usize, seed: u64, style: &SpeckleStyle) -> ImageF32 {
    let mut acc = vec![0.0f64; width * height];
    let mut g = SplitMix64::new(seed);
    let r_mean = 0.5 * (style.min_radius_px + style.max_radius_px);
    let count = (style.fill * (width * height) as f64 / (std::f64::consts::PI * r_mean * r_mean))
        .ceil() as usize;
    let (wi, hi) = (width as i64, height as i64);
    for _ in 0..count {
        let cx = g.uniform(0.0, width as f64);
        let cy = g.uniform(0.0, height as f64);
        let r = g.uniform(style.min_radius_px, style.max_radius_px);
        let amp = if g.next_f64() < 0.5 { -1.0 } else { 1.0 } * g.uniform(0.6, 1.0);
        // exp(-(r/R)^4) is below 1e-7 beyond 2R.
        let reach = (2.0 * r).ceil() as i64;
        let (ix, iy) = (cx.floor() as i64, cy.floor() as i64);
        for y in iy - reach..=iy + reach {
            let dy = y as f64 - cy;
            let yw = y.rem_euclid(hi) as usize;
            for x in ix - reach..=ix + reach {
                let dx = x as f64 - cx;
                let q = (dx * dx + dy * dy) / (r * r);
                let xw = x.rem_euclid(wi) as usize;
                acc[yw * width + xw] += amp * (-(q * q)).exp();
            }
        }
    }
    let data = acc
        .iter()
        .map(|&a| (style.mean + style.half_range * (1.3 * a).tanh()) as f32)
        .collect();
    // Length matches by construction.
    ImageF32::from_vec(width, height, data).unwrap_or_default()
}

/// Geometry and grey levels of a running-bond brick wall.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BrickStyle {
    /// Brick pitch along x (brick plus one mortar joint), px.
    pub brick_w_px: usize,
    /// Brick pitch along y, px. Rows are offset by half a brick, so the pattern repeats every
    /// `brick_w_px` in x and `2 * brick_h_px` in y (and along `(brick_w_px / 2, brick_h_px)`).
    pub brick_h_px: usize,
    /// Mortar joint width, px.
    pub mortar_px: f64,
    /// Mean brick grey level.
    pub brick_level: f64,
    /// Per-brick random shading: each brick is `brick_level ± shading`.
    pub shading: f64,
    /// Mortar grey level.
    pub mortar_level: f64,
}

impl Default for BrickStyle {
    fn default() -> Self {
        Self {
            brick_w_px: 32,
            brick_h_px: 16,
            mortar_px: 3.0,
            brick_level: 150.0,
            shading: 10.0,
            mortar_level: 70.0,
        }
    }
}

/// A `width` x `height` brick wall. Seamless on the canvas when `width` is a multiple of
/// `brick_w_px` and `height` a multiple of `2 * brick_h_px`. Edges are anti-aliased by 4x4
/// supersampling; the shading of each brick comes from `seed`.
pub fn bricks(width: usize, height: usize, seed: u64, style: &BrickStyle) -> ImageF32 {
    let bw = style.brick_w_px.max(2) as f64;
    let bh = style.brick_h_px.max(2) as f64;
    let cols = (width as f64 / bw).ceil().max(1.0) as i64;
    let rows = (height as f64 / bh).ceil().max(1.0) as i64;
    let shade = |row: i64, col: i64| -> f64 {
        let id = (row.rem_euclid(rows) * cols + col.rem_euclid(cols)) as u64;
        let mut g = SplitMix64::for_item(seed, id);
        g.uniform(-1.0, 1.0) * style.shading
    };
    // Coverage of the mortar along one axis at coordinate `u` within a pitch `p`: the joint is
    // centred on the pitch boundary, `mortar_px` wide.
    let half = 0.5 * style.mortar_px;
    supersampled(width, height, |fx, fy| {
        let row = (fy / bh).floor() as i64;
        let v = fy - row as f64 * bh;
        let off = if row.rem_euclid(2) == 1 {
            0.5 * bw
        } else {
            0.0
        };
        let fx = fx + off;
        let col = (fx / bw).floor() as i64;
        let u = fx - col as f64 * bw;
        let in_mortar = u.min(bw - u) < half || v.min(bh - v) < half;
        if in_mortar {
            style.mortar_level
        } else {
            style.brick_level + shade(row, col)
        }
    })
}

/// A `width` x `height` checkerboard of `square_px` squares, `dark` and `light` grey levels,
/// with a corner of four squares at the image centre (the printed marker a monitoring crew
/// sticks on a girder), anti-aliased by 4x4 supersampling.
pub fn checkerboard(
    width: usize,
    height: usize,
    square_px: f64,
    dark: f64,
    light: f64,
) -> ImageF32 {
    let (cx, cy) = (width as f64 / 2.0, height as f64 / 2.0);
    let sq = square_px.max(1.0);
    supersampled(width, height, |fx, fy| {
        let parity = ((fx - cx) / sq).floor() as i64 + ((fy - cy) / sq).floor() as i64;
        if parity.rem_euclid(2) == 0 {
            dark
        } else {
            light
        }
    })
}

/// A `width` x `height` image of `value(x, y)` averaged over 4x4 samples per pixel (pixel
/// `(x, y)` covers `x - 0.5 .. x + 0.5`), which anti-aliases hard edges.
fn supersampled(width: usize, height: usize, value: impl Fn(f64, f64) -> f64) -> ImageF32 {
    const SS: usize = 4;
    let mut data = Vec::with_capacity(width * height);
    for y in 0..height {
        for x in 0..width {
            let mut sum = 0.0;
            for sy in 0..SS {
                let fy = y as f64 - 0.5 + (sy as f64 + 0.5) / SS as f64;
                for sx in 0..SS {
                    let fx = x as f64 - 0.5 + (sx as f64 + 0.5) / SS as f64;
                    sum += value(fx, fy);
                }
            }
            data.push((sum / (SS * SS) as f64) as f32);
        }
    }
    // Length matches by construction.
    ImageF32::from_vec(width, height, data).unwrap_or_default()
}

/// Geometry and grey levels of a railing or truss seen face-on: vertical bars every
/// `period_x_px` and horizontal rails every `period_y_px`, dark on a light background.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GratingStyle {
    /// Bar pitch along x, px.
    pub period_x_px: usize,
    /// Bar width, px.
    pub bar_px: f64,
    /// Rail pitch along y, px.
    pub period_y_px: usize,
    /// Rail height, px.
    pub rail_px: f64,
    /// Grey level of bars and rails.
    pub bar_level: f64,
    /// Grey level between them.
    pub gap_level: f64,
}

impl Default for GratingStyle {
    fn default() -> Self {
        Self {
            period_x_px: 16,
            bar_px: 6.0,
            period_y_px: 48,
            rail_px: 8.0,
            bar_level: 60.0,
            gap_level: 170.0,
        }
    }
}

/// A `width` x `height` railing (see [`GratingStyle`]), anti-aliased by 4x4 supersampling.
/// Exactly periodic: seamless on the canvas when `width` is a multiple of `period_x_px` and
/// `height` of `period_y_px`.
pub fn grating(width: usize, height: usize, style: &GratingStyle) -> ImageF32 {
    let px = style.period_x_px.max(2) as f64;
    let py = style.period_y_px.max(2) as f64;
    supersampled(width, height, |fx, fy| {
        let on_rail = fy.rem_euclid(py) < style.rail_px;
        if on_rail || fx.rem_euclid(px) < style.bar_px {
            style.bar_level
        } else {
            style.gap_level
        }
    })
}

/// The astronaut photograph (NASA, public domain), 512x512, 8-bit grey scale.
pub fn astronaut() -> Result<ImageF32, SynthError> {
    decode_grey(
        "astronaut-grey.png",
        include_bytes!("../../assets/astronaut-grey.png"),
    )
}

/// The brick-wall photograph (CC0), 512x512, 8-bit grey scale: a real periodic texture.
pub fn brick_photo() -> Result<ImageF32, SynthError> {
    decode_grey(
        "brick-grey.png",
        include_bytes!("../../assets/brick-grey.png"),
    )
}

fn decode_grey(name: &'static str, bytes: &[u8]) -> Result<ImageF32, SynthError> {
    let img = image::load_from_memory(bytes)
        .map_err(|e| SynthError::Asset {
            name,
            reason: e.to_string(),
        })?
        .into_luma8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let data = img.into_raw().into_iter().map(f32::from).collect();
    ImageF32::from_vec(w, h, data).map_err(|e| SynthError::Asset {
        name,
        reason: e.to_string(),
    })
}

/// Crops `width` x `height` at `(x0, y0)` from `src` and blends the outer `taper_px` into the
/// crop's mean with a raised cosine, so the crop tiles without a jump at its borders.
///
/// Errors when the crop does not fit in `src`.
pub fn crop_tapered(
    src: &ImageF32,
    x0: usize,
    y0: usize,
    width: usize,
    height: usize,
    taper_px: usize,
) -> Result<ImageF32, SynthError> {
    if width == 0 || height == 0 || x0 + width > src.width() || y0 + height > src.height() {
        return Err(SynthError::CropOutside {
            x0,
            y0,
            width,
            height,
            src_width: src.width(),
            src_height: src.height(),
        });
    }
    let mut out = ImageF32::new(width, height);
    let mut sum = 0.0f64;
    for y in 0..height {
        let src_row = &src.row(y0 + y)[x0..x0 + width];
        out.row_mut(y).copy_from_slice(src_row);
        sum += src_row.iter().map(|&v| v as f64).sum::<f64>();
    }
    let mean = sum / (width * height) as f64;
    // Weight 1 inside, falling to 0 at the outermost pixel.
    let ramp = |i: usize, n: usize| -> f64 {
        let d = i.min(n - 1 - i);
        if taper_px == 0 || d >= taper_px {
            1.0
        } else {
            0.5 - 0.5 * (std::f64::consts::PI * d as f64 / taper_px as f64).cos()
        }
    };
    for y in 0..height {
        let wy = ramp(y, height);
        for (x, v) in out.row_mut(y).iter_mut().enumerate() {
            let wgt = wy * ramp(x, width);
            *v = (mean + wgt * (*v as f64 - mean)) as f32;
        }
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may panic on failure.
mod tests {
    use super::*;

    fn range(img: &ImageF32) -> (f32, f32) {
        img.data()
            .iter()
            .fold((f32::MAX, f32::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)))
    }

    fn std_dev(img: &ImageF32) -> f64 {
        let n = img.data().len() as f64;
        let m = img.data().iter().map(|&v| v as f64).sum::<f64>() / n;
        (img.data()
            .iter()
            .map(|&v| (v as f64 - m).powi(2))
            .sum::<f64>()
            / n)
            .sqrt()
    }

    #[test]
    fn speckle_is_deterministic_textured_and_in_range() {
        let a = speckle(64, 48, 9, &SpeckleStyle::FINE);
        let b = speckle(64, 48, 9, &SpeckleStyle::FINE);
        let c = speckle(64, 48, 10, &SpeckleStyle::FINE);
        assert_eq!(a, b);
        assert_ne!(a, c);
        let (lo, hi) = range(&a);
        assert!(lo >= 40.0 && hi <= 190.0, "range {lo}..{hi}");
        assert!(hi - lo > 100.0, "too little contrast: {lo}..{hi}");
        assert!(std_dev(&a) > 25.0);
    }

    #[test]
    fn speckle_wraps_seamlessly() {
        // The jump across the wrap seam is no larger than typical neighbour differences.
        let s = speckle(64, 64, 5, &SpeckleStyle::FINE);
        let seam: f32 = (0..64).map(|y| (s.get(63, y) - s.get(0, y)).abs()).sum();
        let inner: f32 = (0..64).map(|y| (s.get(31, y) - s.get(32, y)).abs()).sum();
        assert!(seam < 3.0 * inner + 1.0, "seam {seam} vs inner {inner}");
    }

    #[test]
    fn bricks_are_periodic_with_mortar() {
        let style = BrickStyle {
            shading: 0.0,
            ..BrickStyle::default()
        };
        let b = bricks(64, 64, 1, &style);
        // Without shading the wall repeats exactly every brick pitch in x.
        for y in 0..64 {
            for x in 0..32 {
                assert!((b.get(x, y) - b.get(x + 32, y)).abs() < 1e-4);
            }
        }
        let (lo, hi) = range(&b);
        assert!(
            (lo - 70.0).abs() < 1.0 && (hi - 150.0).abs() < 1.0,
            "{lo}..{hi}"
        );
        // Shading makes bricks differ.
        let shaded = bricks(64, 64, 1, &BrickStyle::default());
        assert_ne!(shaded.get(8, 8), shaded.get(40, 8));
    }

    #[test]
    fn grating_is_exactly_periodic() {
        let st = GratingStyle::default();
        let g = grating(64, 96, &st);
        for y in 0..48 {
            for x in 0..48 {
                assert!((g.get(x, y) - g.get(x + 16, y + 48)).abs() < 1e-4);
            }
        }
        let (lo, hi) = range(&g);
        assert!(
            (lo - 60.0).abs() < 1.0 && (hi - 170.0).abs() < 1.0,
            "{lo}..{hi}"
        );
    }

    #[test]
    fn photos_decode_as_512_grey() {
        for img in [astronaut().unwrap(), brick_photo().unwrap()] {
            assert_eq!((img.width(), img.height()), (512, 512));
            assert!(std_dev(&img) > 20.0);
        }
    }

    #[test]
    fn tapered_crop_fades_to_mean_and_rejects_outside() {
        let src = astronaut().unwrap();
        let c = crop_tapered(&src, 100, 50, 64, 40, 8).unwrap();
        assert_eq!((c.width(), c.height()), (64, 40));
        // Centre untouched, corners equal (the mean).
        assert_eq!(c.get(32, 20), src.get(132, 70));
        assert!((c.get(0, 0) - c.get(63, 39)).abs() < 1e-3);
        assert!(crop_tapered(&src, 500, 0, 64, 40, 8).is_err());
    }
}
