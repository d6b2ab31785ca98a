//! The one trait every frame source implements, and building a source from the config.

use std::sync::Arc;
use std::time::Duration;

use super::settings::{Pace, SourceConfig};
use crate::track::{Frame, Roi};

/// Why a source is down. Every variant but [`SourceError::BadFrame`] marks the source down
/// and is retried by the pipeline; none ends the daemon.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SourceError {
    /// One frame could not be used (a truncated or corrupt file, a wrong size) but the source
    /// is fine: the frame is counted invalid and the next one is read. A source that only
    /// delivers these for longer than the stall timeout is marked down.
    #[error("{what} delivered an unusable frame: {reason}")]
    BadFrame { what: String, reason: String },
    #[error("cannot open {what}: {reason}")]
    Open { what: String, reason: String },
    #[error("reading {what} failed: {reason}")]
    Read { what: String, reason: String },
    #[error("{what} delivered no frame for {seconds:.1} s")]
    Stalled { what: String, seconds: f64 },
    #[error("{what} is not available in this build: {reason}")]
    Unsupported { what: String, reason: String },
}

/// What an opened source delivers.
#[derive(Clone, Debug, PartialEq)]
pub struct SourceInfo {
    /// Frame width, px (0 when only the first frame will tell).
    pub width: usize,
    /// Frame height, px (0 when only the first frame will tell).
    pub height: usize,
    /// Nominal frame rate, frames/s, when known.
    pub fps: Option<f64>,
    /// `Realtime`: the capture thread waits until each frame's `source_time_s` (replays,
    /// synthetic); `Fast`: no waiting. Live cameras are paced by the device and say `Fast`.
    pub pace: Pace,
    /// What the frames went through before they reached us: whether a frame may be a
    /// motion-compensated copy of another (the tracker's sigma then carries the motion
    /// vectors' rounding, `TrackParams::inter_coded`).
    pub coding: Coding,
}

/// How a source's frames were coded, as far as the source can tell.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Coding {
    /// Uncompressed or lossless: PGM/PNG folders, y4m, the synthetic scene, V4L2 YUYV/GREY,
    /// lossless codecs (FFV1, HuffYUV, PNG...).
    Raw,
    /// Each frame coded on its own (MJPEG, JPEG, ProRes...): no motion-compensated copies.
    Intra,
    /// An inter-frame codec (H.264, HEVC, MPEG-4, VP8/VP9, AV1...): a frame may be a
    /// previous picture moved by quantised motion vectors.
    Inter,
    /// Nothing said how (the codec could not be read): counted as [`Coding::Inter`] for the
    /// uncertainty, the safe side.
    #[default]
    Unknown,
}

impl Coding {
    /// True when the tracker must allow for motion-compensated copies (inter or unknown).
    pub fn may_be_inter(self) -> bool {
        matches!(self, Self::Inter | Self::Unknown)
    }

    /// The lowercase name (`raw`, `intra`, `inter`, `unknown`), as in the config and health.
    pub fn name(self) -> &'static str {
        match self {
            Self::Raw => "raw",
            Self::Intra => "intra",
            Self::Inter => "inter",
            Self::Unknown => "unknown",
        }
    }

    /// The coding of a camera's pixel format: MJPEG intra, the uncompressed ones raw.
    pub fn of_pixel_format(f: super::pixel_format::PixelFormat) -> Self {
        use super::pixel_format::PixelFormat;
        match f {
            PixelFormat::Mjpeg => Self::Intra,
            PixelFormat::Grey | PixelFormat::Y16 | PixelFormat::Yuyv => Self::Raw,
        }
    }

    /// The coding of ffmpeg's codec `name` (`h264`, `mjpeg`, `rawvideo`...): lossless and
    /// uncompressed codecs are raw, still-image and intra-only codecs intra, every other
    /// name inter (the safe side for a codec not listed here).
    pub fn of_codec(name: &str) -> Self {
        const RAW: &[&str] = &[
            "rawvideo", "ffv1", "huffyuv", "ffvhuff", "utvideo", "magicyuv", "png", "apng", "bmp",
            "tiff", "pgm", "pgmyuv", "ppm", "pbm", "pam", "qoi", "jpegls", "v210", "v308", "v408",
            "v410", "y41p", "yuv4", "ayuv", "r210", "r10k", "zlib", "lagarith", "qtrle", "targa",
            "sgi", "gif",
        ];
        const INTRA: &[&str] = &[
            "mjpeg", "mjpegb", "jpeg2000", "prores", "dnxhd", "dvvideo", "webp", "cfhd", "hqx",
            "hq_hqa", "avrp", "cllc", "jpegxl", "smvjpeg", "sp5x", "amv",
        ];
        let n = name.trim().to_ascii_lowercase();
        if n.is_empty() {
            Self::Unknown
        } else if RAW.contains(&n.as_str()) {
            Self::Raw
        } else if INTRA.contains(&n.as_str()) {
            Self::Intra
        } else {
            Self::Inter
        }
    }
}

/// One frame as a source delivers it.
#[derive(Clone, Debug)]
pub struct CapturedFrame {
    /// Shared so an in-memory replay does not copy, and the ring never copies.
    pub frame: Arc<Frame>,
    /// Source clock, s: driver timestamp for cameras, `index / fps` for replays and the
    /// synthetic scene. Monotonic within one open; replays continue it across loops.
    pub source_time_s: f64,
}

/// What a source says about itself beside its frames, for health (`sources[]`): the camera
/// controls as set and read back, warnings (an automatic focus or exposure left on, a
/// refused control value), and which clock stamps its frames.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct SourceReport {
    /// `[source.controls]`, requested vs actual (V4L2 only).
    pub controls: Vec<super::v4l2::controls::ControlReadback>,
    /// Things the operator should fix, each with how.
    pub warnings: Vec<String>,
    /// What `source_time_s` is: `driver` (V4L2 buffer timestamps), `stream` (the stream's own
    /// presentation timestamps), `receive` (the time each frame was received, since open), or
    /// `frame-index` (replays and the synthetic scene: index / fps). `None` when unknown.
    pub clock: Option<&'static str>,
    /// How the frames were coded (`raw`, `intra`, `inter`, `unknown`; `inter` and `unknown`
    /// put the motion vectors' rounding into every sample's sigma), and from what: the
    /// codec's name (`h264`), the pixel format (`MJPG`), or `config` for an override.
    /// `None` when the source does not say (then [`SourceInfo::coding`] decides).
    pub coding: Option<CodingReport>,
}

/// [`SourceReport::coding`].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct CodingReport {
    pub coding: Coding,
    /// What it was learnt from: a codec name, a pixel format, `config`, or `not found`.
    pub from: String,
}

/// A source of grey frames, driven from one dedicated thread (blocking calls are fine).
pub trait FrameSource: Send {
    /// A short human description (`v4l2 /dev/video0`, `replay /data/run3`).
    fn describe(&self) -> String;

    /// Opens (or reopens after a failure) the source.
    fn open(&mut self) -> Result<SourceInfo, SourceError>;

    /// Blocks for the next frame, at most about `timeout`; `Ok(None)` is the end of the input
    /// (a non-looping replay). A source that cannot honour the timeout returns
    /// [`SourceError::Stalled`] when it is exceeded.
    fn next_frame(&mut self, timeout: Duration) -> Result<Option<CapturedFrame>, SourceError>;

    /// Releases the device or file; the next call is `open`.
    fn close(&mut self);

    /// The source's report after the latest `open` (read by the capture thread after each).
    fn report(&self) -> SourceReport {
        SourceReport::default()
    }
}

/// Builds the source `cfg` describes (not opened yet). The synthetic scene draws its targets
/// at `targets` and its fixed reference at `reference`; `scale` (mm/px) converts its
/// `amplitude_mm`.
pub fn open_source(
    cfg: &SourceConfig,
    targets: &[Roi],
    reference: Option<Roi>,
    scale: Option<(f64, f64)>,
) -> Box<dyn FrameSource> {
    match cfg {
        SourceConfig::Synthetic(s) => Box::new(super::synthetic::SyntheticSource::new(
            s, targets, reference, scale,
        )),
        SourceConfig::Replay(r) => Box::new(super::replay::ReplaySource::new(r.clone())),
        SourceConfig::V4l2(v) => super::v4l2::source(v.clone()),
        SourceConfig::Stream(st) => Box::new(super::stream::StreamSource::new(st.clone())),
    }
}

/// A folder of JPEG files is intra-coded, any other folder (PGM, PNG...) raw.
pub fn folder_coding(path: &std::path::Path) -> Coding {
    let jpeg = super::files::list_frame_files(path)
        .ok()
        .and_then(|f| f.first().cloned())
        .is_some_and(|f| {
            f.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| e.eq_ignore_ascii_case("jpg") || e.eq_ignore_ascii_case("jpeg"))
        });
    if jpeg {
        Coding::Intra
    } else {
        Coding::Raw
    }
}

/// What `cfg`'s source is expected to deliver, before it is opened (what the daemon's tracker
/// is built for): `source.coding` when given (replays, streams), else the synthetic scene raw, a folder's frames raw (JPEG files intra), a video
/// file from `ffprobe`'s codec name (`Unknown` without ffprobe), a V4L2 camera's formats raw
/// or MJPEG (intra), a network stream `Unknown` (its codec is only known once connected:
/// inter-coded for the tracker, the safe side).
pub fn expected_coding(cfg: &SourceConfig) -> Coding {
    use super::pixel_format::{FormatChoice, PixelFormat};
    use super::settings::coding_override;
    let given = match cfg {
        SourceConfig::Replay(r) => coding_override(&r.coding).ok().flatten(),
        SourceConfig::Stream(st) => coding_override(&st.coding).ok().flatten(),
        _ => None,
    };
    if let Some(c) = given {
        return c;
    }
    match cfg {
        SourceConfig::Synthetic(_) => Coding::Raw,
        SourceConfig::Replay(r) if r.path.is_dir() => folder_coding(&r.path),
        SourceConfig::Replay(r) => super::video::probe_codec_with(&r.path, "ffprobe")
            .map_or(Coding::Unknown, |n| Coding::of_codec(&n)),
        SourceConfig::V4l2(v) => match FormatChoice::parse(&v.pixel_format) {
            Ok(FormatChoice::Fixed(f)) => Coding::of_pixel_format(f),
            // `auto` negotiates an uncompressed format or MJPEG: never inter-coded.
            _ => Coding::of_pixel_format(PixelFormat::Mjpeg),
        },
        SourceConfig::Stream(_) => Coding::Unknown,
    }
}

/// The codec of the first input video stream in ffmpeg's log at level `info`: the name after
/// `Video:` on the first `Stream #0:N...: Video: NAME ...` line before the output's
/// (`Output #`, `Stream mapping:`). `None` when the text holds no such line.
pub fn codec_in_ffmpeg_log(text: &str) -> Option<String> {
    for line in text.lines() {
        let line = line.trim_start_matches("[info]").trim();
        if line.starts_with("Output #") || line.starts_with("Stream mapping") {
            return None;
        }
        if !line.starts_with("Stream #") {
            continue;
        }
        let Some((_, rest)) = line.split_once(": Video: ") else {
            continue;
        };
        let name: String = rest
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == '-')
            .collect();
        return (!name.is_empty()).then_some(name);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codec_names_map_to_codings() {
        for (n, c) in [
            ("h264", Coding::Inter),
            ("hevc", Coding::Inter),
            ("vp9", Coding::Inter),
            ("av1", Coding::Inter),
            ("mpeg4", Coding::Inter),
            ("some-future-codec", Coding::Inter),
            ("mjpeg", Coding::Intra),
            ("MJPEG", Coding::Intra),
            ("prores", Coding::Intra),
            ("rawvideo", Coding::Raw),
            ("ffv1", Coding::Raw),
            ("png", Coding::Raw),
            ("", Coding::Unknown),
        ] {
            assert_eq!(Coding::of_codec(n), c, "{n}");
        }
        assert!(Coding::Unknown.may_be_inter() && Coding::Inter.may_be_inter());
        assert!(!Coding::Raw.may_be_inter() && !Coding::Intra.may_be_inter());
        use super::super::pixel_format::PixelFormat;
        assert_eq!(Coding::of_pixel_format(PixelFormat::Mjpeg), Coding::Intra);
        assert_eq!(Coding::of_pixel_format(PixelFormat::Yuyv), Coding::Raw);
    }

    #[test]
    fn ffmpeg_stream_lines_give_the_input_codec() {
        let log = "[info] Input #0, mov,mp4,m4a,3gp,3g2,mj2, from 'x.mp4':\n\
            [info]   Duration: 00:00:01.00, start: 0.000000, bitrate: 23 kb/s\n\
            [info]   Stream #0:0[0x1](und): Video: h264 (High) (avc1 / 0x31637661), \
            yuv420p(progressive), 64x48, 15 kb/s, 10 fps (default)\n\
            [info] Stream mapping:\n\
            [info]   Stream #0:0 -> #0:0 (h264 (native) -> wrapped_avframe (native))\n\
            [info]   Stream #0:0(und): Video: wrapped_avframe, gray(pc), 64x48\n";
        assert_eq!(codec_in_ffmpeg_log(log).as_deref(), Some("h264"));
        // An audio stream first, then the video (no level prefix).
        let log = "Input #0, rtsp, from 'rtsp://cam/1':\n  \
            Stream #0:0: Audio: pcm_mulaw, 8000 Hz, mono\n  \
            Stream #0:1: Video: hevc (Main), yuvj420p(pc), 1920x1080, 25 fps\n";
        assert_eq!(codec_in_ffmpeg_log(log).as_deref(), Some("hevc"));
        let log = "Input #0, mpjpeg, from 'http://cam/video':\n  \
            Stream #0:0: Video: mjpeg (Baseline), yuvj422p(pc), 640x480\n";
        assert_eq!(
            Coding::of_codec(&codec_in_ffmpeg_log(log).unwrap()),
            Coding::Intra
        );
        // Only the output's stream, or nothing: not found.
        assert_eq!(
            codec_in_ffmpeg_log(
                "Output #0, yuv4mpegpipe:\n  Stream #0:0: Video: wrapped_avframe\n"
            ),
            None
        );
        assert_eq!(codec_in_ffmpeg_log(""), None);
        assert_eq!(codec_in_ffmpeg_log("Stream #0:0: Video: \n"), None);
    }
}
