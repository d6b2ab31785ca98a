//! Video files decoded in this process by libavformat/libavcodec (cargo feature `libav`):
//! what `dispwatch analyze` reads a video with, at the decoder's own speed (issue #19).
//!
//! The frames are those of the ffmpeg child process of [`super::video`] (the default build's
//! path), pixel for pixel: the first video stream, decoded with libav's own choice of threads
//! (`threads=auto`, frame and slice threading, as the `ffmpeg` program does), and only its
//! luma plane kept. For planar 8-bit YUV and grey frames (what H.264, HEVC, VP9, MJPEG, FFV1
//! grey decode to) the Y plane is copied row by row (the frame's line size respected) into the
//! caller's recycled buffer, limited-range ("TV", 16-235) luma mapped to 0-255 exactly as the
//! process path's table ([`super::video::limited_to_full`], swscale's own rounding), full
//! range (yuvj formats, or a frame that says so) and grey kept as they are. Nothing is
//! allocated per frame then, and swscale is not involved. Frames in any other format (RGB,
//! packed or more than 8-bit YUV, palettes) are converted by swscale to grey (`GRAY8`), once
//! per frame, into a reused frame.
//!
//! A damaged packet is skipped as the `ffmpeg` program skips it (so the frames around it come
//! out as there), but it is not hidden: once the input has ended, the stream ends with an
//! error naming the file, how many packets failed and libav's reason, since the frames after
//! a lost one are one frame period early. A demuxer error (a truncated or unreadable file)
//! ends the stream the same way after the frames already decoded. Nothing a file contains
//! can panic here: paths libav cannot take (not UTF-8) and rotated videos (which the
//! `ffmpeg` program would turn upright) are refused with [`OpenError::Unsupported`], so that
//! the caller can use the process path instead.
//!
//! Differences from the process path, by design: frames come out once each as decoded (the
//! `ffmpeg` program's constant-rate output duplicates or drops frames of a variable-rate
//! file to fill its stated rate); frames in a format other than planar 8-bit YUV or grey go
//! straight to grey in swscale (the process path goes through the nearest planar 8-bit YUV
//! first), which may differ by one grey level.

use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Once};

use ff::format::Pixel;
use ff::software::scaling;
use ffmpeg_next as ff;

use super::files::CaptureError;
use super::video::VideoInfo;
use crate::track::Frame;

/// Why libav did not open a file.
#[derive(Debug)]
pub enum OpenError {
    /// The file cannot be read (missing, not a video, no decoder, no frame): the same file
    /// would fail through the `ffmpeg` program too.
    Failed(CaptureError),
    /// This reader does not take the file as the `ffmpeg` program would (a path that is not
    /// UTF-8, a rotated video): the process path should read it.
    Unsupported(CaptureError),
}

impl OpenError {
    pub fn into_capture(self) -> CaptureError {
        match self {
            OpenError::Failed(e) | OpenError::Unsupported(e) => e,
        }
    }
}

fn unreadable(path: &Path, reason: String) -> CaptureError {
    CaptureError::Unreadable {
        path: path.to_path_buf(),
        reason,
    }
}

/// libav's global set-up, once: its own log is silenced (every failure comes back as an
/// error naming the file and libav's reason, as the process path keeps ffmpeg's stderr).
fn init() {
    static INIT: Once = Once::new();
    INIT.call_once(|| {
        let _ = ff::init();
        ff::log::set_level(ff::log::Level::Fatal);
    });
}

/// Where the luma plane is kept as decoded: planar (or semi-planar) 8-bit YUV and grey, the
/// formats whose plane 0 is one byte of luma a pixel. `Some(true)` when full range by format.
fn direct_luma(format: Pixel) -> Option<bool> {
    match format {
        Pixel::GRAY8
        | Pixel::YUVJ420P
        | Pixel::YUVJ422P
        | Pixel::YUVJ444P
        | Pixel::YUVJ440P
        | Pixel::YUVJ411P => Some(true),
        Pixel::YUV420P
        | Pixel::YUV422P
        | Pixel::YUV444P
        | Pixel::YUV440P
        | Pixel::YUV411P
        | Pixel::YUV410P
        | Pixel::YUVA420P
        | Pixel::YUVA422P
        | Pixel::YUVA444P
        | Pixel::NV12
        | Pixel::NV21
        | Pixel::NV16
        | Pixel::NV24
        | Pixel::NV42 => Some(false),
        _ => None,
    }
}

/// The rotation of a display matrix (9 native-endian `i32`, 16.16 and 2.30 fixed point), in
/// degrees as the `ffmpeg` program rounds it, folded into [0, 360); `None` when the matrix
/// is degenerate (the program then applies none). As `av_display_rotation_get`.
fn display_rotation_deg(matrix: &[u8]) -> Option<f64> {
    if matrix.len() < 36 {
        return None;
    }
    let m = |i: usize| -> f64 {
        let b = [
            matrix[4 * i],
            matrix[4 * i + 1],
            matrix[4 * i + 2],
            matrix[4 * i + 3],
        ];
        f64::from(i32::from_ne_bytes(b)) / 65536.0
    };
    let (scale0, scale1) = (m(0).hypot(m(3)), m(1).hypot(m(4)));
    if scale0 == 0.0 || scale1 == 0.0 {
        return None;
    }
    let theta = -(-(m(1) / scale1).atan2(m(0) / scale0).to_degrees()).round();
    Some(theta.rem_euclid(360.0))
}

/// The frame rate the `ffmpeg` program states for a stream (`av_guess_frame_rate` without
/// the codec's field rate): the stream's base rate, or its average when the base rate is a
/// timebase-like artefact.
fn guess_fps(r: ff::Rational, avg: ff::Rational) -> Option<f64> {
    let q = |x: ff::Rational| -> Option<f64> {
        (x.numerator() > 0 && x.denominator() > 0)
            .then(|| f64::from(x.numerator()) / f64::from(x.denominator()))
    };
    match (q(r), q(avg)) {
        (Some(r), Some(a)) if a < 70.0 && r > 210.0 => Some(a),
        (Some(r), _) => Some(r),
        (None, a) => a,
    }
}

/// Limited-range luma to 0-255 as [`super::video::limited_to_full`]'s table maps it (equal on all 256
/// levels: `limited_luma_arithmetic_equals_the_table`), in 16-bit arithmetic the compiler
/// vectorises: `t + round(12 t / 73)` for `t = y - 16` (255 / 219 = 1 + 12 / 73), the rounded
/// quotient as a high multiply, `floor((24 t + 73) * 57457 / 2^23)`. Twice as fast as the
/// table's byte-by-byte lookups (0.24 vs 0.43-0.50 ms a 1080p frame, memcpy 0.20), which were
/// the reader's largest cost.
#[inline(always)]
fn limited_to_full_px(y: u8) -> u8 {
    let t = u16::from(y.saturating_sub(16));
    let rounded = ((u32::from(24 * t + 73) * 57457) >> 23) as u16;
    (t + rounded).min(255) as u8
}

/// Copies a `w` x `h` plane of line size `stride` from `src` into `dst`, limited-range luma
/// mapped to 0-255 when `limited`.
fn copy_plane(dst: &mut [u8], src: &[u8], stride: usize, w: usize, limited: bool) {
    for (d, s) in dst.chunks_exact_mut(w).zip(src.chunks(stride)) {
        let s = &s[..w];
        if limited {
            d.iter_mut()
                .zip(s)
                .for_each(|(d, &s)| *d = limited_to_full_px(s));
        } else {
            d.copy_from_slice(s);
        }
    }
}

thread_local! {
    /// The swscale context of the last non-planar format converted on this thread (a
    /// context cannot move between threads; a reader that does is given a new one).
    static SCALER: RefCell<Option<scaling::Context>> = const { RefCell::new(None) };
}

/// Decoder errors in a row, without a frame, after which the stream ends.
const MAX_FAILING: usize = 1000;

/// Where the decoder is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum State {
    /// Packets are read and sent.
    Reading,
    /// The input has ended: the decoder gives out what it holds.
    Draining,
    /// Everything was given out.
    Done,
}

/// The frames of a video file's first video stream, decoded by libav in this process, as
/// 8-bit grey.
pub struct LibavFrames {
    path: PathBuf,
    input: ff::format::context::Input,
    stream: usize,
    decoder: ff::decoder::Video,
    codec: &'static str,
    info: VideoInfo,
    /// The decoded frame, reused; `pending` while it holds the first frame, decoded by
    /// `open` for the size, not yet given out.
    frame: ff::frame::Video,
    pending: bool,
    /// swscale's grey output for other formats, reused.
    grey: ff::frame::Video,
    state: State,
    /// Packets of the stream libav could not decode, and its last reason.
    bad_packets: usize,
    last_bad: Option<String>,
    /// A demuxer error that ended the input, reported once the decoder is drained.
    read_error: Option<String>,
    /// Decoder errors in a row without a frame (bounded: a decoder that only fails ends).
    failing: usize,
    stop: Arc<AtomicBool>,
}

impl LibavFrames {
    /// Opens `path` and decodes its first frame (for the size, as the process path waits for
    /// ffmpeg's stream header).
    pub fn open(path: &Path) -> Result<Self, OpenError> {
        init();
        if !path.exists() {
            return Err(OpenError::Failed(CaptureError::Missing {
                path: path.to_path_buf(),
            }));
        }
        if path.to_str().is_none() {
            return Err(OpenError::Unsupported(unreadable(
                path,
                "libav takes UTF-8 paths only".into(),
            )));
        }
        let fail = |what: &str, e: ff::Error| {
            OpenError::Failed(unreadable(path, format!("libav: {what}: {e}")))
        };
        let input = ff::format::input(path).map_err(|e| fail("cannot open it", e))?;
        let (stream, params, fps, rotation) = {
            let Some(st) = input
                .streams()
                .find(|s| s.parameters().medium() == ff::media::Type::Video)
            else {
                return Err(OpenError::Failed(unreadable(
                    path,
                    "libav found no video stream in it".into(),
                )));
            };
            let rotation = st
                .side_data()
                .find(|d| d.kind() == ff::codec::packet::side_data::Type::DisplayMatrix)
                .and_then(|d| display_rotation_deg(d.data()));
            (
                st.index(),
                st.parameters(),
                guess_fps(st.rate(), st.avg_frame_rate()),
                rotation,
            )
        };
        // The ffmpeg program turns a rotated video upright (its autorotate); the frames here
        // would not be those.
        if let Some(deg) = rotation.filter(|&d| d.min(360.0 - d) >= 1.0) {
            return Err(OpenError::Unsupported(unreadable(
                path,
                format!(
                    "the video is displayed rotated by {deg} degrees (libav reads it unrotated)"
                ),
            )));
        }
        let codec_id = params.id();
        let Some(codec) = ff::decoder::find(codec_id) else {
            return Err(OpenError::Failed(unreadable(
                path,
                format!(
                    "libav has no decoder for its video codec {}",
                    codec_id.name()
                ),
            )));
        };
        let ctx = ff::codec::context::Context::from_parameters(params)
            .map_err(|e| fail("reading the stream's codec parameters", e))?;
        let mut opts = ff::Dictionary::new();
        opts.set("threads", "auto");
        let mut dec = ctx.decoder();
        if let Some(st) = input.stream(stream) {
            dec.set_packet_time_base(st.time_base());
        }
        let decoder = dec
            .open_as_with(codec, opts)
            .and_then(|o| o.video())
            .map_err(|e| fail("cannot open the decoder", e))?;
        let threading = decoder.threading();
        tracing::debug!(
            "libav: {} decoder for {}: {} thread(s), {:?} threading",
            codec_id.name(),
            path.display(),
            threading.count,
            threading.kind
        );
        let mut v = Self {
            path: path.to_path_buf(),
            input,
            stream,
            decoder,
            codec: codec_id.name(),
            info: VideoInfo {
                width: 0,
                height: 0,
                fps,
            },
            frame: ff::frame::Video::empty(),
            pending: false,
            grey: ff::frame::Video::empty(),
            state: State::Reading,
            bad_packets: 0,
            last_bad: None,
            read_error: None,
            failing: 0,
            stop: Arc::new(AtomicBool::new(false)),
        };
        match v.decode_next() {
            Ok(true) => {}
            Ok(false) => {
                let why = v.end_error().map(|e| format!(": {e}")).unwrap_or_default();
                return Err(OpenError::Failed(unreadable(
                    path,
                    format!("libav decoded no video frame from it{why}"),
                )));
            }
            Err(e) => return Err(OpenError::Failed(e)),
        }
        let (w, h) = (v.frame.width() as usize, v.frame.height() as usize);
        if w == 0 || h == 0 || w.checked_mul(h).is_none_or(|n| n > 1 << 30) {
            return Err(OpenError::Failed(unreadable(
                path,
                format!("frame size {w}x{h} is out of range (1 to 2^30 pixels)"),
            )));
        }
        v.info.width = w;
        v.info.height = h;
        v.pending = true;
        Ok(v)
    }

    /// Size and rate.
    pub fn info(&self) -> VideoInfo {
        self.info
    }

    /// Frames per second stated by the stream.
    pub fn fps(&self) -> Option<f64> {
        self.info.fps
    }

    /// The stream's codec as libav names it ("h264", "hevc", "mjpeg", "ffv1", "rawvideo"...).
    pub fn codec_name(&self) -> &'static str {
        self.codec
    }

    /// Set to stop: the next read returns the end of the stream.
    pub fn stopper(&self) -> Arc<AtomicBool> {
        self.stop.clone()
    }

    /// The error the stream ends with, if any: damaged packets or a demuxer error.
    fn end_error(&mut self) -> Option<String> {
        let mut parts = Vec::new();
        if let Some(e) = self.read_error.take() {
            parts.push(format!("reading the file failed: {e}"));
        }
        if self.bad_packets > 0 {
            parts.push(format!(
                "{} packet(s) of the video stream could not be decoded and were skipped \
                 (libav: {}): each frame after a skipped one comes a frame period early",
                self.bad_packets,
                self.last_bad.take().unwrap_or_default()
            ));
            self.bad_packets = 0;
        }
        (!parts.is_empty()).then(|| format!("libav: {}", parts.join("; ")))
    }

    /// Sends the stream's next packet to the decoder, or the end of input.
    fn feed(&mut self) {
        loop {
            let mut packet = ff::Packet::empty();
            match packet.read(&mut self.input) {
                Ok(()) if packet.stream() != self.stream => {}
                Ok(()) => match self.decoder.send_packet(&packet) {
                    Ok(()) => return,
                    Err(e) => {
                        // As the ffmpeg program: counted, skipped, decoding goes on.
                        self.bad_packets += 1;
                        self.last_bad = Some(e.to_string());
                    }
                },
                Err(e) => {
                    if e != ff::Error::Eof {
                        self.read_error = Some(e.to_string());
                    }
                    // A decoder already draining says so again: nothing to do.
                    let _ = self.decoder.send_eof();
                    self.state = State::Draining;
                    return;
                }
            }
        }
    }

    /// Decodes into `self.frame`; `Ok(false)` once the decoder holds nothing more.
    fn decode_next(&mut self) -> Result<bool, CaptureError> {
        loop {
            match self.decoder.receive_frame(&mut self.frame) {
                Ok(()) => {
                    self.failing = 0;
                    return Ok(true);
                }
                Err(ff::Error::Other {
                    errno: ff::error::EAGAIN,
                }) if self.state == State::Reading => self.feed(),
                Err(ff::Error::Other {
                    errno: ff::error::EAGAIN,
                })
                | Err(ff::Error::Eof) => {
                    self.state = State::Done;
                    return Ok(false);
                }
                Err(e) => {
                    // A frame that failed in a decoding thread: as a bad packet.
                    self.bad_packets += 1;
                    self.last_bad = Some(e.to_string());
                    self.failing += 1;
                    if self.failing > MAX_FAILING {
                        self.state = State::Done;
                        return Err(unreadable(
                            &self.path,
                            format!(
                                "libav: the decoder failed {MAX_FAILING} times in a row \
                                 (last: {e})"
                            ),
                        ));
                    }
                }
            }
        }
    }

    /// The decoded frame's luma as 0-255 grey into `buf`.
    fn grey_into(&mut self, mut buf: Vec<u8>) -> Result<Frame, CaptureError> {
        let (w, h) = (self.info.width, self.info.height);
        let (fw, fh) = (self.frame.width() as usize, self.frame.height() as usize);
        if (fw, fh) != (w, h) {
            return Err(unreadable(
                &self.path,
                format!("the frame size changed from {w}x{h} to {fw}x{fh} inside the video"),
            ));
        }
        let format = self.frame.format();
        let (src, full) = match direct_luma(format) {
            Some(full_by_format) => {
                let full = full_by_format || self.frame.color_range() == ff::color::Range::JPEG;
                (&self.frame, full)
            }
            None => {
                let frame = &self.frame;
                let grey = &mut self.grey;
                SCALER
                    .with(|cell| -> Result<(), String> {
                        let mut cell = cell.borrow_mut();
                        let fits = cell.as_ref().is_some_and(|s| {
                            let i = s.input();
                            (i.format, i.width as usize, i.height as usize) == (format, w, h)
                        });
                        if !fits {
                            *cell = None;
                            let s = scaling::Context::get(
                                format,
                                w as u32,
                                h as u32,
                                Pixel::GRAY8,
                                w as u32,
                                h as u32,
                                scaling::Flags::BICUBIC,
                            )
                            .map_err(|e| {
                                format!("swscale cannot convert {format:?} to grey: {e}")
                            })?;
                            *cell = Some(s);
                        }
                        match cell.as_mut() {
                            Some(s) => s.run(frame, grey).map_err(|e| {
                                format!("swscale failed converting {format:?} to grey: {e}")
                            }),
                            None => Err("no swscale context".into()),
                        }
                    })
                    .map_err(|e| unreadable(&self.path, format!("libav: {e}")))?;
                (&self.grey, true)
            }
        };
        // Line sizes come from libav as C ints: a negative (bottom-up) or absurd one is
        // refused before it shapes a slice.
        let stride = if src.planes() > 0 { src.stride(0) } else { 0 };
        if stride < w || stride > (1 << 24) || src.height() as usize != h {
            return Err(unreadable(
                &self.path,
                format!("libav gave a {format:?} frame with line size {stride} for width {w}"),
            ));
        }
        let data = src.data(0);
        if data.len() < stride * (h - 1) + w {
            return Err(unreadable(
                &self.path,
                format!("libav gave a {format:?} frame shorter than {w}x{h}"),
            ));
        }
        buf.resize(w * h, 0);
        copy_plane(&mut buf, data, stride, w, !full);
        Frame::from_u8(w, h, buf).map_err(|e| unreadable(&self.path, e.to_string()))
    }

    /// As [`Iterator::next`], into `buf` (resized to one frame): a caller that hands the
    /// buffers of finished frames back allocates nothing per frame.
    pub fn next_into(&mut self, buf: Vec<u8>) -> Option<Result<Frame, CaptureError>> {
        if self.stop.load(Ordering::Relaxed) {
            self.state = State::Done;
            self.pending = false;
            return None;
        }
        if !std::mem::take(&mut self.pending) {
            match self.decode_next() {
                Ok(true) => {}
                Ok(false) => return self.end_error().map(|e| Err(unreadable(&self.path, e))),
                Err(e) => return Some(Err(e)),
            }
        }
        Some(self.grey_into(buf))
    }
}

impl Iterator for LibavFrames {
    type Item = Result<Frame, CaptureError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_into(Vec::new())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn matrix(m: [i32; 9]) -> Vec<u8> {
        m.iter().flat_map(|v| v.to_ne_bytes()).collect()
    }

    #[test]
    fn display_matrices_give_the_rotation_ffmpeg_applies() {
        let one = 1 << 16;
        let id = matrix([one, 0, 0, 0, one, 0, 0, 0, 1 << 30]);
        assert_eq!(display_rotation_deg(&id), Some(0.0));
        // What `ffmpeg -display_rotation 90` writes (counter-clockwise 90: the program turns
        // it clockwise) and its opposite, and 180.
        let ccw = matrix([0, -one, 0, one, 0, 0, 0, 0, 1 << 30]);
        let cw = matrix([0, one, 0, -one, 0, 0, 0, 0, 1 << 30]);
        let half = matrix([-one, 0, 0, 0, -one, 0, 0, 0, 1 << 30]);
        let mut got = [ccw, cw, half].map(|m| display_rotation_deg(&m).unwrap());
        got.sort_by(f64::total_cmp);
        assert_eq!(got, [90.0, 180.0, 270.0]);
        assert_eq!(display_rotation_deg(&matrix([0; 9])), None);
        assert_eq!(display_rotation_deg(&id[..20]), None);
    }

    #[test]
    fn frame_rates_are_guessed_as_ffmpeg_does() {
        let r = ff::Rational::new;
        assert_eq!(guess_fps(r(30, 1), r(30, 1)), Some(30.0));
        assert_eq!(guess_fps(r(0, 0), r(25, 1)), Some(25.0));
        assert_eq!(guess_fps(r(90000, 1), r(30, 1)), Some(30.0));
        assert_eq!(guess_fps(r(0, 1), r(0, 0)), None);
        assert!((guess_fps(r(30000, 1001), r(0, 0)).unwrap() - 29.97).abs() < 0.01);
    }

    #[test]
    fn planes_are_copied_by_line_size_through_the_table() {
        // 3x2 pixels in lines of 5 bytes.
        let src = [16, 17, 235, 9, 9, 0, 255, 126, 9];
        let mut dst = [0u8; 6];
        copy_plane(&mut dst, &src, 5, 3, false);
        assert_eq!(dst, [16, 17, 235, 0, 255, 126]);
        copy_plane(&mut dst, &src, 5, 3, true);
        assert_eq!(dst, [0, 1, 255, 0, 255, 128]);
    }

    #[test]
    fn limited_luma_arithmetic_equals_the_table() {
        let lut = super::super::video::limited_to_full();
        for y in 0..=255u8 {
            assert_eq!(limited_to_full_px(y), lut[y as usize], "level {y}");
        }
    }

    #[test]
    fn planar_8_bit_formats_are_read_directly_and_others_are_not() {
        assert_eq!(direct_luma(Pixel::YUV420P), Some(false));
        assert_eq!(direct_luma(Pixel::YUVJ420P), Some(true));
        assert_eq!(direct_luma(Pixel::GRAY8), Some(true));
        assert_eq!(direct_luma(Pixel::NV12), Some(false));
        for other in [
            Pixel::RGB24,
            Pixel::YUYV422,
            Pixel::YUV420P10LE,
            Pixel::PAL8,
            Pixel::GRAY16LE,
        ] {
            assert_eq!(direct_luma(other), None, "{other:?}");
        }
    }

    #[test]
    fn missing_and_non_video_files_are_errors_naming_them() {
        let e = LibavFrames::open(Path::new("/nonexistent/x.mp4"))
            .err()
            .unwrap();
        assert!(matches!(e, OpenError::Failed(_)));
        assert!(e.into_capture().to_string().contains("no such"));
        let dir = tempfile::tempdir().unwrap();
        let junk = dir.path().join("junk.mp4");
        std::fs::write(&junk, b"not a video at all, just some bytes").unwrap();
        let e = LibavFrames::open(&junk).err().unwrap();
        assert!(matches!(e, OpenError::Failed(_)));
        let e = e.into_capture().to_string();
        assert!(e.contains("junk.mp4") && e.contains("libav"), "{e}");
    }
}
