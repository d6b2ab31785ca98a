//! Rendered checkerboards of known geometry, for tests, benchmarks and demos.
//!
//! The board is drawn through a homography from board millimetres (inner corner (0, 0) at the
//! origin, board rows along +X) to image pixels, anti-aliased by supersampling, then optionally
//! blurred, lit unevenly and given Gaussian noise. Deterministic for a given seed.

use nalgebra::{Matrix3, Vector3};

use super::checkerboard::{gaussian_blur, BoardSize};
use super::homography::map_point;
use super::Distortion;
use crate::track::rng::SplitMix64;
use crate::track::ImageF32;

/// Everything that defines a render.
#[derive(Clone, Debug, PartialEq)]
pub struct BoardRender {
    /// Image width, px.
    pub width: usize,
    /// Image height, px.
    pub height: usize,
    /// Inner-corner counts; the board has one more square than corners along each side.
    pub size: BoardSize,
    /// Side of one square, mm.
    pub square_mm: f64,
    /// Board millimetres -> image pixels.
    pub board_to_image: Matrix3<f64>,
    /// Grey level of the dark squares (8-bit scale).
    pub dark: f64,
    /// Grey level of the light squares and the board's white margin (8-bit scale).
    pub light: f64,
    /// Grey level around the board (8-bit scale).
    pub background: f64,
    /// White margin around the squares, in squares.
    pub margin_squares: f64,
    /// Supersamples per pixel along each axis (4 gives 16 samples per pixel).
    pub samples_per_axis: usize,
    /// Gaussian blur applied after rendering, px (0 for none).
    pub blur_sigma_px: f64,
    /// Illumination gain at the left edge (x = 0) and right edge, multiplying the grey levels.
    pub gain_left_right: (f64, f64),
    /// Standard deviation of added Gaussian noise, grey levels (0 for none).
    pub noise_std: f64,
    /// Seed of the noise generator.
    pub noise_seed: u64,
    /// Lens distortion the image is seen through (`board_to_image` then gives ideal,
    /// undistorted pixels); `None` for a distortion-free camera.
    pub lens: Option<Distortion>,
}

impl BoardRender {
    /// A clean 4x4-supersampled render of `size` with `square_mm` squares through `h`.
    pub fn new(
        width: usize,
        height: usize,
        size: BoardSize,
        square_mm: f64,
        h: Matrix3<f64>,
    ) -> Self {
        Self {
            width,
            height,
            size,
            square_mm,
            board_to_image: h,
            dark: 35.0,
            light: 215.0,
            background: 110.0,
            margin_squares: 0.6,
            samples_per_axis: 4,
            blur_sigma_px: 0.0,
            gain_left_right: (1.0, 1.0),
            noise_std: 0.0,
            noise_seed: 1,
            lens: None,
        }
    }

    /// The inner corners' true image positions (as observed, through the lens), row-major.
    pub fn true_corners_px(&self) -> Vec<(f64, f64)> {
        let mut v = Vec::with_capacity(self.size.cols * self.size.rows);
        for r in 0..self.size.rows {
            for c in 0..self.size.cols {
                let ideal = map_point(
                    &self.board_to_image,
                    (c as f64 * self.square_mm, r as f64 * self.square_mm),
                );
                v.push(match &self.lens {
                    Some(d) => d.distort_point(ideal),
                    None => ideal,
                });
            }
        }
        v
    }

    /// The board centre in board millimetres.
    pub fn centre_mm(&self) -> (f64, f64) {
        (
            (self.size.cols - 1) as f64 * self.square_mm / 2.0,
            (self.size.rows - 1) as f64 * self.square_mm / 2.0,
        )
    }

    /// Renders the image.
    pub fn render(&self) -> ImageF32 {
        let inv = self
            .board_to_image
            .try_inverse()
            .unwrap_or_else(Matrix3::identity);
        let n = self.samples_per_axis.max(1);
        let sq = self.square_mm;
        let (cols, rows) = (self.size.cols as f64, self.size.rows as f64);
        let m = self.margin_squares * sq;
        let mut img = ImageF32::new(self.width, self.height);
        for y in 0..self.height {
            for x in 0..self.width {
                let mut acc = 0.0;
                for k in 0..n * n {
                    let mut sx = x as f64 - 0.5 + ((k % n) as f64 + 0.5) / n as f64;
                    let mut sy = y as f64 - 0.5 + ((k / n) as f64 + 0.5) / n as f64;
                    if let Some(d) = &self.lens {
                        // Where the model has no inverse nothing is imaged: background.
                        (sx, sy) = d.undistort_point((sx, sy)).unwrap_or((f64::NAN, f64::NAN));
                    }
                    let q = inv * Vector3::new(sx, sy, 1.0);
                    let (bx, by) = (q.x / q.z, q.y / q.z);
                    let in_squares =
                        q.z > 0.0 && bx >= -sq && by >= -sq && bx < cols * sq && by < rows * sq;
                    let on_paper = q.z > 0.0
                        && bx >= -sq - m
                        && by >= -sq - m
                        && bx < cols * sq + m
                        && by < rows * sq + m;
                    acc += if in_squares {
                        let parity = ((bx / sq).floor() as i64 + (by / sq).floor() as i64) & 1;
                        if parity == 0 {
                            self.dark
                        } else {
                            self.light
                        }
                    } else if on_paper {
                        self.light
                    } else {
                        self.background
                    };
                }
                img.set(x, y, (acc / (n * n) as f64) as f32);
            }
        }
        if self.blur_sigma_px > 0.0 {
            img = gaussian_blur(&img, self.blur_sigma_px);
        }
        let (g0, g1) = self.gain_left_right;
        let mut rng = SplitMix64::new(self.noise_seed);
        for y in 0..self.height {
            for x in 0..self.width {
                let gain = g0 + (g1 - g0) * x as f64 / self.width.max(1) as f64;
                let mut v = img.get(x, y) as f64 * gain;
                if self.noise_std > 0.0 {
                    v += self.noise_std * rng.normal_pair().0;
                }
                img.set(x, y, v.clamp(0.0, 255.0) as f32);
            }
        }
        img
    }
}

/// Board mm -> image px: `px_per_mm` at the board centre, rotated by `angle_deg` (clockwise on
/// screen, as y points down), board centre at `centre_px`, and perspective `tilt_per_mm`
/// (the homography's bottom row about the board centre: the local scale changes by a factor
/// `1 / (1 + tx X + ty Y)` at `(X, Y)` mm from the centre, while it stays exactly `px_per_mm`
/// at the centre).
pub fn board_homography(
    size: BoardSize,
    square_mm: f64,
    px_per_mm: f64,
    angle_deg: f64,
    centre_px: (f64, f64),
    tilt_per_mm: (f64, f64),
) -> Matrix3<f64> {
    let (s, c) = angle_deg.to_radians().sin_cos();
    let (xc, yc) = (
        (size.cols - 1) as f64 * square_mm / 2.0,
        (size.rows - 1) as f64 * square_mm / 2.0,
    );
    let to_centre = Matrix3::new(1.0, 0.0, -xc, 0.0, 1.0, -yc, 0.0, 0.0, 1.0);
    let proj = Matrix3::new(
        px_per_mm * c,
        -px_per_mm * s,
        0.0,
        px_per_mm * s,
        px_per_mm * c,
        0.0,
        tilt_per_mm.0,
        tilt_per_mm.1,
        1.0,
    );
    let to_image = Matrix3::new(1.0, 0.0, centre_px.0, 0.0, 1.0, centre_px.1, 0.0, 0.0, 1.0);
    to_image * proj * to_centre
}

/// An image of pure Gaussian noise around mid grey (for negative tests).
pub fn noise_image(width: usize, height: usize, std: f64, seed: u64) -> ImageF32 {
    let mut rng = SplitMix64::new(seed);
    let mut img = ImageF32::new(width, height);
    for v in img.data_mut() {
        *v = (128.0 + std * rng.normal_pair().0).clamp(0.0, 255.0) as f32;
    }
    img
}
