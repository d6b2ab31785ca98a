//! Reading frames from files: a folder of images, sorted by file name.

use std::path::{Path, PathBuf};

use crate::track::Frame;

/// What can go wrong reading frames.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error("input {path}: no such file or folder")]
    Missing { path: PathBuf },
    #[error("input folder {path} holds no frame files (expected .png, .tif, .tiff, .jpg, .jpeg, .bmp, .pgm, .ppm, .pnm)")]
    EmptyFolder { path: PathBuf },
    #[error("cannot read {path}: {reason}")]
    Unreadable { path: PathBuf, reason: String },
    #[error("frame {path} is {width}x{height} but the first frame is {ref_width}x{ref_height}")]
    SizeMismatch {
        path: PathBuf,
        width: usize,
        height: usize,
        ref_width: usize,
        ref_height: usize,
    },
}

/// File endings read as frames (case-insensitive).
pub const FRAME_EXTENSIONS: &[&str] = &[
    "png", "tif", "tiff", "jpg", "jpeg", "bmp", "pgm", "ppm", "pnm",
];

/// The frame files of `dir`, sorted by file name. Errors when the folder is missing,
/// unreadable or holds no frame file.
pub fn list_frame_files(dir: &Path) -> Result<Vec<PathBuf>, CaptureError> {
    let entries = std::fs::read_dir(dir).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => CaptureError::Missing {
            path: dir.to_path_buf(),
        },
        _ => CaptureError::Unreadable {
            path: dir.to_path_buf(),
            reason: e.to_string(),
        },
    })?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && is_frame_file(p))
        .collect();
    if files.is_empty() {
        return Err(CaptureError::EmptyFolder {
            path: dir.to_path_buf(),
        });
    }
    files.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
    Ok(files)
}

/// True when the path ends in one of [`FRAME_EXTENSIONS`].
pub fn is_frame_file(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .map(|e| FRAME_EXTENSIONS.iter().any(|x| x.eq_ignore_ascii_case(e)))
        .unwrap_or(false)
}

/// Decodes one image file into a grey frame: 8-bit stays 8-bit, 16-bit stays 16-bit, colour is
/// converted to luma (Rec. 601 weights, as the `image` crate does).
pub fn load_frame(path: &Path) -> Result<Frame, CaptureError> {
    let unreadable = |reason: String| CaptureError::Unreadable {
        path: path.to_path_buf(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| unreadable(e.to_string()))?;
    decode_frame(&bytes).map_err(unreadable)
}

/// Decodes an encoded image (any format the `image` crate was built with) into a grey frame.
pub fn decode_frame(bytes: &[u8]) -> Result<Frame, String> {
    let img = image::load_from_memory(bytes).map_err(|e| e.to_string())?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let sixteen = matches!(
        img.color(),
        image::ColorType::L16
            | image::ColorType::La16
            | image::ColorType::Rgb16
            | image::ColorType::Rgba16
            | image::ColorType::Rgb32F
            | image::ColorType::Rgba32F
    );
    let frame = if sixteen {
        Frame::from_u16(w, h, img.into_luma16().into_raw())
    } else {
        Frame::from_u8(w, h, img.into_luma8().into_raw())
    };
    frame.map_err(|e| e.to_string())
}

/// Most header bytes read before the pixels of a binary PGM; a longer header (long comments)
/// is decoded the ordinary way.
const PGM_HEADER_MAX: usize = 512;

/// The header of a binary 8-bit PGM (`P5`, maxval 255): width, height and the offset of the
/// first pixel byte. `None` for anything else (other formats, 16-bit or rescaled samples, a
/// header longer than `head`), which is decoded the ordinary way.
fn pgm_header(head: &[u8]) -> Option<(usize, usize, usize)> {
    if !head.starts_with(b"P5") {
        return None;
    }
    let mut pos = 2;
    let mut fields = [0usize; 3];
    for field in &mut fields {
        // Whitespace and comments (from '#' to the end of the line) separate the fields.
        loop {
            match *head.get(pos)? {
                b' ' | b'\t' | b'\n' | b'\r' | 0x0b | 0x0c => pos += 1,
                b'#' => {
                    while *head.get(pos)? != b'\n' {
                        pos += 1;
                    }
                }
                _ => break,
            }
        }
        let start = pos;
        while head.get(pos)?.is_ascii_digit() {
            pos += 1;
        }
        if pos == start || pos - start > 9 {
            return None;
        }
        *field = std::str::from_utf8(&head[start..pos]).ok()?.parse().ok()?;
    }
    // Exactly one whitespace byte ends the header.
    if !head.get(pos)?.is_ascii_whitespace() {
        return None;
    }
    let [w, h, maxval] = fields;
    (maxval == 255 && w > 0 && h > 0).then_some((w, h, pos + 1))
}

/// Reads a binary 8-bit PGM straight into `buf` (resized to the frame; no decoding, no
/// allocation when it is already that big). `Ok(None)` when the file is another kind of
/// image.
fn read_raw_pgm(path: &Path, buf: &mut Vec<u8>) -> Result<Option<(usize, usize)>, String> {
    use std::io::Read;
    let mut file = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let mut head = [0u8; PGM_HEADER_MAX];
    let mut n = 0;
    while n < head.len() {
        match file.read(&mut head[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e.to_string()),
        }
    }
    let Some((w, h, offset)) = pgm_header(&head[..n]) else {
        return Ok(None);
    };
    let len = w
        .checked_mul(h)
        .ok_or_else(|| format!("PGM header says {w}x{h}: too large"))?;
    buf.resize(len, 0);
    let in_head = (n - offset).min(len);
    buf[..in_head].copy_from_slice(&head[offset..offset + in_head]);
    file.read_exact(&mut buf[in_head..]).map_err(|e| {
        format!("PGM header says {w}x{h} ({len} pixel bytes) but the file ends early: {e}")
    })?;
    Ok(Some((w, h)))
}

/// A folder of frames read in file-name order, each checked against the first one's size.
pub struct FolderFrames {
    files: Vec<PathBuf>,
    next: usize,
    size: Option<(usize, usize)>,
}

impl FolderFrames {
    /// Lists the folder; frames are decoded one at a time by [`Iterator::next`].
    pub fn open(dir: &Path) -> Result<Self, CaptureError> {
        Ok(Self {
            files: list_frame_files(dir)?,
            next: 0,
            size: None,
        })
    }

    /// Number of frame files.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// True when there is no frame (never, after a successful `open`).
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }

    /// The frame files, in order.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }
}

impl FolderFrames {
    /// As [`Iterator::next`], reading binary 8-bit PGM files straight into `buf` (no decoding;
    /// a caller that hands the buffers of finished frames back allocates nothing per frame).
    /// Other files are decoded as by [`load_frame`].
    pub fn next_into(&mut self, mut buf: Vec<u8>) -> Option<Result<Frame, CaptureError>> {
        let path = self.files.get(self.next)?.clone();
        self.next += 1;
        let unreadable = |reason: String| CaptureError::Unreadable {
            path: path.clone(),
            reason,
        };
        let read = match read_raw_pgm(&path, &mut buf) {
            Ok(Some((w, h))) => Frame::from_u8(w, h, buf).map_err(|e| unreadable(e.to_string())),
            Ok(None) => load_frame(&path),
            Err(reason) => Err(unreadable(reason)),
        };
        let frame = match read {
            Ok(f) => f,
            Err(e) => return Some(Err(e)),
        };
        let (w, h) = (frame.width(), frame.height());
        match self.size {
            None => self.size = Some((w, h)),
            Some((rw, rh)) if (rw, rh) != (w, h) => {
                return Some(Err(CaptureError::SizeMismatch {
                    path,
                    width: w,
                    height: h,
                    ref_width: rw,
                    ref_height: rh,
                }))
            }
            _ => {}
        }
        Some(Ok(frame))
    }
}

impl Iterator for FolderFrames {
    type Item = Result<Frame, CaptureError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_into(Vec::new())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_png(path: &Path, w: u32, h: u32, v: u8) {
        image::GrayImage::from_pixel(w, h, image::Luma([v]))
            .save(path)
            .unwrap();
    }

    #[test]
    fn folder_is_sorted_and_sizes_checked() {
        let dir = tempfile::tempdir().unwrap();
        write_png(&dir.path().join("b.png"), 4, 4, 2);
        write_png(&dir.path().join("a.png"), 4, 4, 1);
        write_png(&dir.path().join("c.png"), 5, 4, 3);
        std::fs::write(dir.path().join("notes.txt"), "x").unwrap();
        let mut it = FolderFrames::open(dir.path()).unwrap();
        assert_eq!(it.len(), 3);
        assert_eq!(it.next().unwrap().unwrap().get(0, 0), 1.0);
        assert_eq!(it.next().unwrap().unwrap().get(0, 0), 2.0);
        let e = it.next().unwrap().unwrap_err().to_string();
        assert!(e.contains("c.png") && e.contains("5x4"), "{e}");
    }

    #[test]
    fn missing_empty_and_corrupt_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let e = FolderFrames::open(&dir.path().join("nope"))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("nope") && e.contains("no such"), "{e}");
        let e = FolderFrames::open(dir.path()).err().unwrap().to_string();
        assert!(e.contains("holds no frame"), "{e}");
        std::fs::write(dir.path().join("x.png"), b"not a png").unwrap();
        let mut it = FolderFrames::open(dir.path()).unwrap();
        let e = it.next().unwrap().unwrap_err().to_string();
        assert!(e.contains("x.png"), "{e}");
    }

    #[test]
    fn sixteen_bit_and_colour_decode_to_grey() {
        let dir = tempfile::tempdir().unwrap();
        let p16 = dir.path().join("a.png");
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(2, 2, image::Luma([65535]))
            .save(&p16)
            .unwrap();
        let f = load_frame(&p16).unwrap();
        assert!(matches!(f.pixels(), crate::track::FramePixels::U16(_)));
        let pc = dir.path().join("c.bmp");
        image::RgbImage::from_pixel(2, 2, image::Rgb([255, 255, 255]))
            .save(&pc)
            .unwrap();
        assert_eq!(load_frame(&pc).unwrap().get(1, 1), 255.0);
    }
}
