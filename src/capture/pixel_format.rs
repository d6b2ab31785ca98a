//! Camera pixel formats and their conversion to grey frames (pure, always compiled and
//! tested; the V4L2 device code uses it).

use crate::track::Frame;

/// A pixel format the daemon can turn into luma.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PixelFormat {
    /// 8-bit grey (`GREY`): taken as is.
    Grey,
    /// 16-bit little-endian grey (`Y16 `): kept at 16 bits.
    Y16,
    /// Packed 4:2:2 `Y0 U Y1 V` (`YUYV`): the Y bytes are the luma.
    Yuyv,
    /// Motion JPEG (`MJPG`): decoded, then luma.
    Mjpeg,
}

impl PixelFormat {
    /// Preference of `auto`: no conversion first, a decode last.
    pub const PREFERENCE: [PixelFormat; 4] = [
        PixelFormat::Grey,
        PixelFormat::Y16,
        PixelFormat::Yuyv,
        PixelFormat::Mjpeg,
    ];

    /// The V4L2 four-character code.
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            PixelFormat::Grey => *b"GREY",
            PixelFormat::Y16 => *b"Y16 ",
            PixelFormat::Yuyv => *b"YUYV",
            PixelFormat::Mjpeg => *b"MJPG",
        }
    }

    /// The format of a four-character code, if supported.
    pub fn from_fourcc(code: [u8; 4]) -> Option<Self> {
        Self::PREFERENCE.into_iter().find(|f| f.fourcc() == code)
    }

    /// Bytes per pixel of the packed formats (None for compressed ones).
    pub fn bytes_per_pixel(self) -> Option<usize> {
        match self {
            PixelFormat::Grey => Some(1),
            PixelFormat::Y16 | PixelFormat::Yuyv => Some(2),
            PixelFormat::Mjpeg => None,
        }
    }
}

impl std::fmt::Display for PixelFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(String::from_utf8_lossy(&self.fourcc()).trim_end())
    }
}

/// The config's `pixel_format`: `auto` or one format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FormatChoice {
    Auto,
    Fixed(PixelFormat),
}

impl FormatChoice {
    /// Parses `auto`, `GREY`, `Y16`, `YUYV` or `MJPG` (also `MJPEG`), case-insensitive.
    pub fn parse(s: &str) -> Result<Self, String> {
        let t = s.trim().to_ascii_uppercase();
        Ok(match t.as_str() {
            "AUTO" => FormatChoice::Auto,
            "GREY" | "GRAY" => FormatChoice::Fixed(PixelFormat::Grey),
            "Y16" => FormatChoice::Fixed(PixelFormat::Y16),
            "YUYV" => FormatChoice::Fixed(PixelFormat::Yuyv),
            "MJPG" | "MJPEG" => FormatChoice::Fixed(PixelFormat::Mjpeg),
            _ => {
                return Err(format!(
                    "'{s}' is not a supported pixel format, expected auto, GREY, Y16, YUYV or MJPG"
                ))
            }
        })
    }

    /// Picks the format among those the device `offered` (four-character codes).
    pub fn choose(self, offered: &[[u8; 4]]) -> Result<PixelFormat, String> {
        let names = || {
            offered
                .iter()
                .map(|c| String::from_utf8_lossy(c).trim_end().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        };
        match self {
            FormatChoice::Fixed(f) if offered.contains(&f.fourcc()) => Ok(f),
            FormatChoice::Fixed(f) => Err(format!(
                "the camera does not offer {f}; it offers: {}",
                names()
            )),
            FormatChoice::Auto => PixelFormat::PREFERENCE
                .into_iter()
                .find(|f| offered.contains(&f.fourcc()))
                .ok_or_else(|| {
                    format!(
                        "the camera offers none of GREY, Y16, YUYV, MJPG; it offers: {}",
                        names()
                    )
                }),
        }
    }
}

/// Converts one driver buffer to a grey frame. `stride` is the driver's bytes per line (0 =
/// packed); `data` is the used part of the buffer. Errors say what did not fit.
pub fn to_frame(
    format: PixelFormat,
    width: usize,
    height: usize,
    stride: usize,
    data: &[u8],
) -> Result<Frame, String> {
    if width == 0 || height == 0 {
        return Err(format!("frame size {width}x{height} is empty"));
    }
    let Some(bpp) = format.bytes_per_pixel() else {
        let frame = super::files::decode_frame(data).map_err(|e| format!("MJPEG frame: {e}"))?;
        if (frame.width(), frame.height()) != (width, height) {
            return Err(format!(
                "MJPEG frame is {}x{} but the negotiated size is {width}x{height}",
                frame.width(),
                frame.height()
            ));
        }
        return Ok(frame);
    };
    let line = width * bpp;
    let stride = if stride == 0 { line } else { stride };
    if stride < line {
        return Err(format!(
            "{format} stride {stride} bytes is shorter than a {width} px line ({line} bytes)"
        ));
    }
    let need = stride * (height - 1) + line;
    if data.len() < need {
        return Err(format!(
            "{format} buffer holds {} bytes, a {width}x{height} frame needs {need}",
            data.len()
        ));
    }
    let rows = (0..height).map(|y| &data[y * stride..y * stride + line]);
    let frame = match format {
        PixelFormat::Grey => {
            let mut v = Vec::with_capacity(width * height);
            rows.for_each(|r| v.extend_from_slice(r));
            Frame::from_u8(width, height, v)
        }
        PixelFormat::Yuyv => {
            let mut v = Vec::with_capacity(width * height);
            rows.for_each(|r| v.extend(r.iter().step_by(2)));
            Frame::from_u8(width, height, v)
        }
        PixelFormat::Y16 => {
            let mut v = Vec::with_capacity(width * height);
            rows.for_each(|r| {
                v.extend(r.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])))
            });
            Frame::from_u16(width, height, v)
        }
        PixelFormat::Mjpeg => unreachable!("compressed formats return above"),
    };
    frame.map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::FramePixels;

    #[test]
    fn choice_prefers_grey_and_explains_refusals() {
        let offered = [*b"MJPG", *b"YUYV"];
        assert_eq!(FormatChoice::Auto.choose(&offered), Ok(PixelFormat::Yuyv));
        let e = FormatChoice::parse("GREY")
            .unwrap()
            .choose(&offered)
            .unwrap_err();
        assert!(e.contains("GREY") && e.contains("MJPG, YUYV"), "{e}");
        assert!(FormatChoice::Auto.choose(&[*b"RGB3"]).is_err());
        assert!(FormatChoice::parse("h264").is_err());
        assert_eq!(PixelFormat::from_fourcc(*b"Y16 "), Some(PixelFormat::Y16));
    }

    #[test]
    fn grey_with_stride_drops_padding() {
        // 3x2, stride 4: the fourth byte of each line is padding.
        let data = [1, 2, 3, 99, 4, 5, 6];
        let f = to_frame(PixelFormat::Grey, 3, 2, 4, &data).unwrap();
        assert_eq!(f.pixels(), &FramePixels::U8(vec![1, 2, 3, 4, 5, 6]));
    }

    #[test]
    fn yuyv_takes_the_y_bytes() {
        // 2x2: Y0 U Y1 V per pair, stride 6 (2 bytes padding).
        let data = [10, 128, 20, 128, 0, 0, 30, 1, 40, 2];
        let f = to_frame(PixelFormat::Yuyv, 2, 2, 6, &data).unwrap();
        assert_eq!(f.pixels(), &FramePixels::U8(vec![10, 20, 30, 40]));
    }

    #[test]
    fn y16_is_little_endian_and_stays_16_bit() {
        let data = [0x34, 0x12, 0xff, 0xff];
        let f = to_frame(PixelFormat::Y16, 2, 1, 0, &data).unwrap();
        assert_eq!(f.pixels(), &FramePixels::U16(vec![0x1234, 0xffff]));
    }

    #[test]
    fn short_buffers_and_strides_are_errors() {
        let e = to_frame(PixelFormat::Grey, 4, 4, 0, &[0; 15]).unwrap_err();
        assert!(e.contains("15 bytes") && e.contains("16"), "{e}");
        let e = to_frame(PixelFormat::Yuyv, 4, 1, 6, &[0; 8]).unwrap_err();
        assert!(e.contains("stride"), "{e}");
    }

    #[test]
    fn mjpeg_decodes_to_luma_and_checks_size() {
        let img = image::GrayImage::from_fn(16, 8, |x, _| image::Luma([(x * 16) as u8]));
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
            .encode_image(&img)
            .unwrap();
        let f = to_frame(PixelFormat::Mjpeg, 16, 8, 0, &jpeg).unwrap();
        assert!((f.get(15, 4) - 240.0).abs() < 8.0, "{}", f.get(15, 4));
        assert!(to_frame(PixelFormat::Mjpeg, 32, 8, 0, &jpeg).is_err());
        assert!(to_frame(PixelFormat::Mjpeg, 16, 8, 0, b"garbage").is_err());
    }
}
