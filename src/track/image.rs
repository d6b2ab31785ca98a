//! Grey images: the frames that come in (8- or 16-bit) and the `f32` working images the
//! numeric core computes on.
//!
//! Invariant: `data.len() == width * height`, row-major, no padding. Coordinates are pixel
//! centres: pixel `(x, y)` covers `[x - 0.5, x + 0.5]`, so a feature at `(x0, y0)` moved by
//! `(dx, dy)` is at `(x0 + dx, y0 + dy)`.

use super::TrackError;

/// A row-major single-channel image.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Image<T> {
    width: usize,
    height: usize,
    data: Vec<T>,
}

/// The working image type of the numeric core: grey levels as `f32`, 8-bit scale (0..255).
pub type ImageF32 = Image<f32>;

impl<T: Copy + Default> Image<T> {
    /// A `width` x `height` image filled with `T::default()`.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![T::default(); width * height],
        }
    }

    /// Wraps `data` (row-major). Errors when the length does not match.
    pub fn from_vec(width: usize, height: usize, data: Vec<T>) -> Result<Self, TrackError> {
        if data.len() != width * height {
            return Err(TrackError::BadImageBuffer {
                width,
                height,
                len: data.len(),
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Resizes in place, reusing the allocation when it is large enough. Contents are
    /// unspecified afterwards (callers overwrite every pixel).
    pub fn resize(&mut self, width: usize, height: usize) {
        self.width = width;
        self.height = height;
        self.data.resize(width * height, T::default());
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn data(&self) -> &[T] {
        &self.data
    }
    pub fn data_mut(&mut self) -> &mut [T] {
        &mut self.data
    }
    pub fn into_vec(self) -> Vec<T> {
        self.data
    }

    /// Bytes held on the heap (the allocation's capacity, not just the pixels in use).
    pub fn heap_bytes(&self) -> usize {
        self.data.capacity() * std::mem::size_of::<T>()
    }

    /// Pixel at `(x, y)`.
    ///
    /// # Panics
    /// When `(x, y)` is outside the image.
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> T {
        self.data[y * self.width + x]
    }

    /// Sets pixel `(x, y)`.
    ///
    /// # Panics
    /// When `(x, y)` is outside the image.
    #[inline]
    pub fn set(&mut self, x: usize, y: usize, v: T) {
        self.data[y * self.width + x] = v;
    }

    /// Row `y`.
    ///
    /// # Panics
    /// When `y >= height`.
    #[inline]
    pub fn row(&self, y: usize) -> &[T] {
        &self.data[y * self.width..(y + 1) * self.width]
    }

    /// Row `y`, mutable.
    ///
    /// # Panics
    /// When `y >= height`.
    #[inline]
    pub fn row_mut(&mut self, y: usize) -> &mut [T] {
        &mut self.data[y * self.width..(y + 1) * self.width]
    }
}

/// Pixels of an incoming frame, in the depth they arrived.
#[derive(Clone, Debug, PartialEq)]
pub enum FramePixels {
    /// 8-bit grey.
    U8(Vec<u8>),
    /// 16-bit grey (full 0..65535 range; scaled by 1/257 to the 8-bit scale when read).
    U16(Vec<u16>),
}

/// One grey frame as delivered by a source. The tracker never converts a whole frame: it reads
/// only the regions around its targets ([`Frame::read_region`]), so the cost per frame does not
/// grow with the frame size.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    width: usize,
    height: usize,
    pixels: FramePixels,
}

impl Frame {
    /// An 8-bit frame. Errors when `data.len() != width * height` or a side is zero.
    pub fn from_u8(width: usize, height: usize, data: Vec<u8>) -> Result<Self, TrackError> {
        Self::check(width, height, data.len())?;
        Ok(Self {
            width,
            height,
            pixels: FramePixels::U8(data),
        })
    }

    /// A 16-bit frame. Errors when `data.len() != width * height` or a side is zero.
    pub fn from_u16(width: usize, height: usize, data: Vec<u16>) -> Result<Self, TrackError> {
        Self::check(width, height, data.len())?;
        Ok(Self {
            width,
            height,
            pixels: FramePixels::U16(data),
        })
    }

    /// Quantises an `f32` image (8-bit scale) to an 8-bit frame, rounding and clamping.
    pub fn from_f32_u8(img: &ImageF32) -> Self {
        let data = img
            .data()
            .iter()
            .map(|&v| v.round().clamp(0.0, 255.0) as u8)
            .collect();
        Self {
            width: img.width(),
            height: img.height(),
            pixels: FramePixels::U8(data),
        }
    }

    /// The pixels, given back (a reader reuses the buffer for its next frame).
    pub fn into_pixels(self) -> FramePixels {
        self.pixels
    }

    fn check(width: usize, height: usize, len: usize) -> Result<(), TrackError> {
        if width == 0 || height == 0 || len != width * height {
            return Err(TrackError::BadImageBuffer { width, height, len });
        }
        Ok(())
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn pixels(&self) -> &FramePixels {
        &self.pixels
    }

    /// Grey level at `(x, y)` on the 8-bit scale.
    ///
    /// # Panics
    /// When `(x, y)` is outside the frame.
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> f32 {
        let i = y * self.width + x;
        match &self.pixels {
            FramePixels::U8(d) => d[i] as f32,
            FramePixels::U16(d) => d[i] as f32 * (1.0 / 257.0),
        }
    }

    /// Copies the region with top-left `(x0, y0)` (may be negative or past the edge) and size
    /// `w` x `h` into `out` as `f32` on the 8-bit scale. Pixels outside the frame repeat the
    /// nearest edge pixel, so a target near the border still gets a full window.
    pub fn read_region(&self, x0: i64, y0: i64, w: usize, h: usize, out: &mut ImageF32) {
        out.resize(w, h);
        let fw = self.width as i64;
        let fh = self.height as i64;
        let xs_inside = (x0.max(0), (x0 + w as i64).min(fw));
        for r in 0..h {
            let sy = (y0 + r as i64).clamp(0, fh - 1) as usize;
            let row_off = sy * self.width;
            let dst = out.row_mut(r);
            let fill = |dst: &mut [f32], src: &dyn Fn(usize) -> f32| {
                for (c, d) in dst.iter_mut().enumerate() {
                    let sx = (x0 + c as i64).clamp(0, fw - 1) as usize;
                    *d = src(sx);
                }
            };
            // Fast path for the part of the row inside the frame; edges replicate.
            if xs_inside.0 < xs_inside.1 && x0 >= 0 && x0 + w as i64 <= fw {
                let a = x0 as usize + row_off;
                match &self.pixels {
                    FramePixels::U8(d) => {
                        for (o, &s) in dst.iter_mut().zip(&d[a..a + w]) {
                            *o = s as f32;
                        }
                    }
                    FramePixels::U16(d) => {
                        for (o, &s) in dst.iter_mut().zip(&d[a..a + w]) {
                            *o = s as f32 * (1.0 / 257.0);
                        }
                    }
                }
            } else {
                match &self.pixels {
                    FramePixels::U8(d) => fill(dst, &|sx| d[row_off + sx] as f32),
                    FramePixels::U16(d) => fill(dst, &|sx| d[row_off + sx] as f32 * (1.0 / 257.0)),
                }
            }
        }
    }

    /// The whole frame as an `f32` image (used off the hot path: calibration, overlays).
    pub fn to_f32(&self) -> ImageF32 {
        let mut out = ImageF32::new(self.width, self.height);
        self.read_region(0, 0, self.width, self.height, &mut out);
        out
    }

    /// True when every pixel has the same value (a dead or covered camera).
    pub fn is_constant(&self) -> bool {
        match &self.pixels {
            FramePixels::U8(d) => d.iter().all(|&v| v == d[0]),
            FramePixels::U16(d) => d.iter().all(|&v| v == d[0]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn region_inside_and_replicated_edges() {
        let f = Frame::from_u8(4, 3, (0..12).collect()).unwrap();
        let mut out = ImageF32::default();
        f.read_region(1, 1, 2, 2, &mut out);
        assert_eq!(out.data(), &[5.0, 6.0, 9.0, 10.0]);
        f.read_region(-1, -1, 2, 2, &mut out);
        assert_eq!(out.data(), &[0.0, 0.0, 0.0, 0.0]);
        f.read_region(3, 2, 2, 2, &mut out);
        assert_eq!(out.data(), &[11.0, 11.0, 11.0, 11.0]);
    }

    #[test]
    fn u16_is_scaled_to_8_bit_range() {
        let f = Frame::from_u16(1, 1, vec![65535]).unwrap();
        assert!((f.get(0, 0) - 255.0).abs() < 1e-3);
    }

    #[test]
    fn bad_buffer_is_an_error() {
        assert!(Frame::from_u8(3, 3, vec![0; 8]).is_err());
        assert!(Frame::from_u8(0, 3, vec![]).is_err());
    }
}
