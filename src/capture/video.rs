//! Video files through ffmpeg: one `ffmpeg -i FILE ... -f yuv4mpegpipe -` process whose
//! stream header carries the size and frame rate (no `ffprobe` first), read frame by frame
//! into the caller's buffers.
//!
//! The frames come in the decoder's own planar YUV (or grey) format, so ffmpeg converts
//! nothing for the usual sources; only the luma (Y) plane is kept, the chroma planes are read
//! into a scratch buffer and dropped. Grey levels are those `-pix_fmt gray` gave before:
//! limited-range ("TV", 16-235) luma, which is what a YUV stream is unless it says otherwise,
//! is mapped to 0-255 with the same rounding as ffmpeg's swscale (`round((y - 16) * 255 /
//! 219)`, clamped; checked equal on all 256 levels), full-range luma and grey streams are
//! kept as they are. Sources in another pixel format (RGB, packed YUV, more than 8 bits) are
//! converted by ffmpeg to the nearest planar format first.
//!
//! A separate process keeps a codec crash out of the daemon and needs no libav headers at
//! build time. Errors are the file reader's [`CaptureError`] and name ffmpeg when it is
//! missing or fails.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};

use super::files::CaptureError;
use super::source::{codec_in_ffmpeg_log, Coding};
use crate::track::Frame;

/// ffmpeg's log options: level `info` for the input's stream line (the codec), each line
/// tagged with its level so that only warnings and errors are kept as failure reasons; no
/// banner, no progress lines.
pub const LOG_ARGS: &[&str] = &["-loglevel", "level+info", "-hide_banner", "-nostats"];

/// The codec an ffmpeg child names for its input: filled by [`drain_ffmpeg_log`].
#[derive(Debug, Default)]
pub struct CodecProbe {
    /// `None` while the log has not reached the output's description; then the name, if any.
    state: Mutex<Option<Option<String>>>,
    ready: std::sync::Condvar,
}

impl CodecProbe {
    fn settle(&self, name: Option<String>) {
        if let Ok(mut s) = self.state.lock() {
            if s.is_none() {
                *s = Some(name);
                self.ready.notify_all();
            }
        }
    }

    /// The codec's name, waiting at most `timeout` for ffmpeg's log to say it.
    pub fn wait(&self, timeout: std::time::Duration) -> Option<String> {
        let Ok(guard) = self.state.lock() else {
            return None;
        };
        match self
            .ready
            .wait_timeout_while(guard, timeout, |s| s.is_none())
        {
            Ok((s, _)) => s.clone().flatten(),
            Err(_) => None,
        }
    }

    /// The codec's name if the log has said it by now (no waiting).
    pub fn now(&self) -> Option<String> {
        self.state.lock().ok().and_then(|s| s.clone().flatten())
    }
}

/// Drains an ffmpeg child's log (started with [`LOG_ARGS`]) on its own thread, so that a
/// chatty ffmpeg can never block on a full pipe: `[info]` lines up to the output's
/// description go to `codec` (the input's codec), warnings and errors (level tag removed,
/// passed through `clean`) to the tail kept in `tail`, which holds the reason of a failure.
pub fn drain_ffmpeg_log(
    mut pipe: impl Read + Send + 'static,
    tail: Arc<Mutex<String>>,
    codec: Arc<CodecProbe>,
    clean: impl Fn(String) -> String + Send + 'static,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let mut chunk = [0u8; 1024];
        let mut pending: Vec<u8> = Vec::new();
        let mut head = String::new();
        let mut settled = false;
        let take = |line: &str, head: &mut String, settled: &mut bool| {
            if let Some(info) = line.strip_prefix("[info]") {
                if !*settled {
                    head.push_str(info);
                    head.push('\n');
                    let t = info.trim_start();
                    if let Some(n) = codec_in_ffmpeg_log(head) {
                        codec.settle(Some(n));
                        *settled = true;
                    } else if t.starts_with("Output #") || t.starts_with("Stream mapping") {
                        codec.settle(None);
                        *settled = true;
                    }
                    if head.len() > 64 * 1024 {
                        head.clear();
                    }
                }
                return;
            }
            let line = line
                .strip_prefix("[error] ")
                .or_else(|| line.strip_prefix("[warning] "))
                .or_else(|| line.strip_prefix("[fatal] "))
                .or_else(|| line.strip_prefix("[panic] "))
                .unwrap_or(line);
            if let Ok(mut s) = tail.lock() {
                s.push_str(&clean(line.to_string()));
                s.push('\n');
                // Keep the tail only: it holds the reason.
                if s.len() > 4096 {
                    let cut = s.len() - 2048;
                    let cut = (cut..s.len()).find(|&i| s.is_char_boundary(i)).unwrap_or(0);
                    s.drain(..cut);
                }
            }
        };
        while let Ok(n) = pipe.read(&mut chunk) {
            if n == 0 {
                break;
            }
            pending.extend_from_slice(&chunk[..n]);
            while let Some(i) = pending.iter().position(|&b| b == b'\n' || b == b'\r') {
                let line = String::from_utf8_lossy(&pending[..i]).into_owned();
                pending.drain(..=i);
                if !line.trim().is_empty() {
                    take(&line, &mut head, &mut settled);
                }
            }
            if pending.len() > 64 * 1024 {
                let line = String::from_utf8_lossy(&pending).into_owned();
                pending.clear();
                take(&line, &mut head, &mut settled);
            }
        }
        if !pending.is_empty() {
            let line = String::from_utf8_lossy(&pending).into_owned();
            take(&line, &mut head, &mut settled);
        }
        codec.settle(None);
    })
}

/// The codec of the first video stream of `path` by `ffprobe` (`program`): `None` when ffprobe
/// is missing or fails (the caller then says `Unknown`).
pub fn probe_codec_with(path: &Path, program: &str) -> Option<String> {
    let out = Command::new(program)
        .args(["-v", "error", "-select_streams", "v:0"])
        .args(["-show_entries", "stream=codec_name", "-of", "csv=p=0"])
        .arg(path)
        .stdin(Stdio::null())
        .output()
        .ok()?;
    let name = String::from_utf8_lossy(&out.stdout).trim().to_string();
    (out.status.success() && !name.is_empty() && !name.contains(char::is_whitespace))
        .then_some(name)
}

/// Size and rate of a video's first video stream.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VideoInfo {
    pub width: usize,
    pub height: usize,
    /// Frames per second, when the container states one.
    pub fps: Option<f64>,
}

/// True for file endings read as video (everything that is not a frame image is tried as
/// video, so this is only a hint for listings).
pub fn is_video_file(p: &Path) -> bool {
    const EXT: &[&str] = &[
        "mp4", "mkv", "avi", "mov", "webm", "mjpeg", "mpg", "ts", "m4v",
    ];
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| EXT.iter().any(|x| x.eq_ignore_ascii_case(e)))
}

fn unreadable(path: &Path, reason: String) -> CaptureError {
    CaptureError::Unreadable {
        path: path.to_path_buf(),
        reason,
    }
}

fn spawn_error(path: &Path, program: &str, e: std::io::Error) -> CaptureError {
    if e.kind() == std::io::ErrorKind::NotFound {
        unreadable(
            path,
            format!(
                "{program} is not installed or not on PATH (video files are read with ffmpeg: \
                 apt-get install ffmpeg)"
            ),
        )
    } else {
        unreadable(path, format!("cannot run {program}: {e}"))
    }
}

/// Reads the first video stream's size and rate with `ffprobe` (`program`).
pub fn probe_with(path: &Path, program: &str) -> Result<VideoInfo, CaptureError> {
    if !path.exists() {
        return Err(CaptureError::Missing {
            path: path.to_path_buf(),
        });
    }
    let out = Command::new(program)
        .args([
            "-v",
            "error",
            "-select_streams",
            "v:0",
            "-show_entries",
            "stream=width,height,avg_frame_rate,r_frame_rate",
            "-of",
            "default=noprint_wrappers=1",
        ])
        .arg(path)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| spawn_error(path, program, e))?;
    let text = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        return Err(unreadable(
            path,
            format!(
                "{program} failed ({}): {}",
                out.status,
                String::from_utf8_lossy(&out.stderr).trim()
            ),
        ));
    }
    parse_probe(&text).ok_or_else(|| {
        unreadable(
            path,
            format!("{program} found no video stream (it said: {})", text.trim()),
        )
    })
}

fn parse_probe(text: &str) -> Option<VideoInfo> {
    let mut width = None;
    let mut height = None;
    let mut avg = None;
    let mut r = None;
    let rate = |v: &str| -> Option<f64> {
        let (n, d) = v.split_once('/').unwrap_or((v, "1"));
        let (n, d): (f64, f64) = (n.trim().parse().ok()?, d.trim().parse().ok()?);
        (d > 0.0 && n > 0.0).then(|| n / d)
    };
    for line in text.lines() {
        let Some((k, v)) = line.split_once('=') else {
            continue;
        };
        match k.trim() {
            "width" => width = v.trim().parse().ok(),
            "height" => height = v.trim().parse().ok(),
            "avg_frame_rate" => avg = rate(v),
            "r_frame_rate" => r = rate(v),
            _ => {}
        }
    }
    Some(VideoInfo {
        width: width.filter(|&w| w > 0)?,
        height: height.filter(|&h| h > 0)?,
        fps: avg.or(r),
    })
}

/// Stops the decoder of a [`VideoFrames`] from another thread (a blocked read of the ffmpeg
/// process then returns the end of the stream; libav stops before its next frame).
#[derive(Clone)]
pub struct VideoKiller(Kill);

#[derive(Clone)]
enum Kill {
    Process(Arc<Mutex<Child>>),
    #[cfg(feature = "libav")]
    Flag(Arc<std::sync::atomic::AtomicBool>),
}

impl VideoKiller {
    pub fn kill(&self) {
        match &self.0 {
            Kill::Process(child) => {
                if let Ok(mut c) = child.lock() {
                    let _ = c.kill();
                }
            }
            #[cfg(feature = "libav")]
            Kill::Flag(stop) => stop.store(true, std::sync::atomic::Ordering::Relaxed),
        }
    }
}

/// The pixel formats ffmpeg is asked for: what it can hand over without converting (the usual
/// decoder outputs) and the YUV4MPEG muxer accepts. Anything else is converted to one of them.
const PIX_FMTS: &str = "format=pix_fmts=gray|yuv420p|yuvj420p|yuv422p|yuvj422p|yuv444p|yuvj444p";

/// ffmpeg's arguments after `-i FILE`: the first video stream, nothing else, in one of
/// [`PIX_FMTS`], as a YUV4MPEG stream on stdout. (Public for `bench e2e`, which times this
/// pipe alone.)
pub const OUTPUT_ARGS: &[&str] = &[
    "-map",
    "0:v:0",
    "-an",
    "-sn",
    "-dn",
    "-vf",
    PIX_FMTS,
    "-f",
    "yuv4mpegpipe",
    "-",
];

/// Longest stream or frame header line accepted from ffmpeg, bytes.
const MAX_HEADER: usize = 1024;

/// Luma range of a YUV4MPEG stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Range {
    /// 0-255: kept as is.
    Full,
    /// 16-235: mapped to 0-255.
    Limited,
}

/// What the YUV4MPEG stream header says.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Y4mHeader {
    info: VideoInfo,
    /// Bytes of chroma after each frame's luma plane.
    chroma_bytes: usize,
    range: Range,
}

/// Parses a YUV4MPEG2 stream header line (without its newline).
fn parse_y4m_header(line: &str) -> Result<Y4mHeader, String> {
    let mut tokens = line.split(' ');
    if tokens.next() != Some("YUV4MPEG2") {
        return Err(format!(
            "expected a YUV4MPEG2 stream header, got {:?}",
            line.chars().take(40).collect::<String>()
        ));
    }
    let (mut w, mut h, mut fps) = (None, None, None);
    // The format's default colour space.
    let mut colour = "420jpeg";
    let mut range = None;
    for t in tokens.filter(|t| !t.is_empty()) {
        // The tag is one character (not necessarily ASCII in a corrupt header).
        let Some(tag) = t.chars().next() else {
            continue;
        };
        let v = &t[tag.len_utf8()..];
        match tag {
            'W' => w = v.parse::<usize>().ok().filter(|&w| w > 0),
            'H' => h = v.parse::<usize>().ok().filter(|&h| h > 0),
            'F' => {
                fps = v.split_once(':').and_then(|(n, d)| {
                    let (n, d): (f64, f64) = (n.parse().ok()?, d.parse().ok()?);
                    (n > 0.0 && d > 0.0).then(|| n / d)
                })
            }
            'C' => colour = v,
            'X' => match v {
                "COLORRANGE=FULL" => range = Some(Range::Full),
                "COLORRANGE=LIMITED" => range = Some(Range::Limited),
                _ => {}
            },
            _ => {}
        }
    }
    let (Some(width), Some(height)) = (w, h) else {
        return Err(format!("no frame size in the stream header {line:?}"));
    };
    // Frames this large would not fit in memory; refuse before allocating.
    if width.checked_mul(height).is_none_or(|n| n > 1 << 30) {
        return Err(format!("frame size {width}x{height} is too large"));
    }
    let (cw, ch) = (width.div_ceil(2), height.div_ceil(2));
    let (chroma_bytes, default_range) = if colour == "mono" {
        // A grey stream was passed through as is before (no conversion to grey), whatever
        // range it states: so it still is.
        range = None;
        (0, Range::Full)
    } else if colour.starts_with("420") {
        (2 * cw * ch, Range::Limited)
    } else if colour == "422" {
        (2 * cw * height, Range::Limited)
    } else if colour == "444" {
        (2 * width * height, Range::Limited)
    } else {
        return Err(format!(
            "unexpected colour space C{colour} (expected mono, 420, 422 or 444)"
        ));
    };
    Ok(Y4mHeader {
        info: VideoInfo { width, height, fps },
        chroma_bytes,
        range: range.unwrap_or(default_range),
    })
}

/// Limited-range luma to 0-255, as swscale maps it for `-pix_fmt gray`.
pub(super) fn limited_to_full() -> [u8; 256] {
    let mut lut = [0u8; 256];
    for (y, v) in lut.iter_mut().enumerate() {
        *v = ((y as f64 - 16.0) * 255.0 / 219.0)
            .round()
            .clamp(0.0, 255.0) as u8;
    }
    lut
}

/// Reads one line (up to `\n`, not kept) of at most `max` bytes into `out`. `Ok(false)` at
/// the end of the stream before any byte.
fn read_line_bounded(r: &mut impl BufRead, out: &mut Vec<u8>, max: usize) -> std::io::Result<bool> {
    out.clear();
    loop {
        let buf = match r.fill_buf() {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        if buf.is_empty() {
            if out.is_empty() {
                return Ok(false);
            }
            return Err(std::io::Error::new(
                std::io::ErrorKind::UnexpectedEof,
                format!(
                    "the stream ended inside a header line ({} bytes)",
                    out.len()
                ),
            ));
        }
        let (take, done) = match buf.iter().position(|&b| b == b'\n') {
            Some(i) => (i + 1, true),
            None => (buf.len(), false),
        };
        out.extend_from_slice(&buf[..take]);
        r.consume(take);
        if done {
            out.pop();
            return Ok(true);
        }
        if out.len() > max {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("a header line longer than {max} bytes"),
            ));
        }
    }
}

/// Reads until `buf` is full or the stream ends; the number of bytes read.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// The frames of a video file, decoded by an ffmpeg child process, as 8-bit grey.
pub struct ProcessFrames {
    path: PathBuf,
    header: Y4mHeader,
    child: Arc<Mutex<Child>>,
    stdout: BufReader<ChildStdout>,
    stderr: Arc<Mutex<String>>,
    stderr_thread: Option<std::thread::JoinHandle<()>>,
    /// The input's codec, from ffmpeg's log.
    codec: Arc<CodecProbe>,
    /// The frame header line and the dropped chroma planes, reused.
    line: Vec<u8>,
    chroma: Vec<u8>,
    lut: Option<Box<[u8; 256]>>,
    done: bool,
}

impl ProcessFrames {
    /// Starts decoding `path` with the `ffmpeg` on PATH; returns once ffmpeg has sent the
    /// stream header (size and rate), i.e. once it has decoded the first frame.
    pub fn open(path: &Path) -> Result<Self, CaptureError> {
        Self::open_with(path, "ffmpeg")
    }

    /// As [`ProcessFrames::open`] with an explicit program name (tests, unusual installs).
    pub fn open_with(path: &Path, ffmpeg: &str) -> Result<Self, CaptureError> {
        if !path.exists() {
            return Err(CaptureError::Missing {
                path: path.to_path_buf(),
            });
        }
        let mut child = Command::new(ffmpeg)
            .args(LOG_ARGS)
            .args(["-nostdin", "-i"])
            .arg(path)
            .args(OUTPUT_ARGS)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| spawn_error(path, ffmpeg, e))?;
        let stdout = child
            .stdout
            .take()
            .ok_or_else(|| unreadable(path, "ffmpeg gave no output pipe".into()))?;
        let stderr = Arc::new(Mutex::new(String::new()));
        let codec = Arc::new(CodecProbe::default());
        let stderr_thread = child
            .stderr
            .take()
            .map(|pipe| drain_ffmpeg_log(pipe, stderr.clone(), codec.clone(), |s| s));
        let mut v = Self {
            path: path.to_path_buf(),
            header: Y4mHeader {
                info: VideoInfo {
                    width: 0,
                    height: 0,
                    fps: None,
                },
                chroma_bytes: 0,
                range: Range::Full,
            },
            child: Arc::new(Mutex::new(child)),
            stdout: BufReader::with_capacity(64 * 1024, stdout),
            stderr,
            stderr_thread,
            codec,
            line: Vec::new(),
            chroma: Vec::new(),
            lut: None,
            done: false,
        };
        let mut line = std::mem::take(&mut v.line);
        let header = match read_line_bounded(&mut v.stdout, &mut line, MAX_HEADER) {
            Ok(true) => parse_y4m_header(&String::from_utf8_lossy(&line))
                .map_err(|e| unreadable(path, format!("reading ffmpeg output: {e}"))),
            Ok(false) => Err(v
                .finish()
                .unwrap_or_else(|| unreadable(path, "ffmpeg found no video frame in it".into()))),
            Err(e) => Err(v
                .finish()
                .unwrap_or_else(|| unreadable(path, format!("reading ffmpeg output: {e}")))),
        }?;
        v.line = line;
        v.header = header;
        v.lut = (header.range == Range::Limited).then(|| Box::new(limited_to_full()));
        v.chroma.resize(header.chroma_bytes, 0);
        Ok(v)
    }

    /// How the file's video was coded, from the codec ffmpeg names for it (`Unknown` when
    /// its log did not say within a second of the first frame).
    pub fn coding(&self) -> Coding {
        self.codec_name()
            .map_or(Coding::Unknown, |n| Coding::of_codec(&n))
    }

    /// The codec ffmpeg names for the first video stream (`h264`, `mjpeg`...), when it did.
    pub fn codec_name(&self) -> Option<String> {
        self.codec.wait(std::time::Duration::from_secs(1))
    }

    /// Frames per second stated by the stream.
    pub fn fps(&self) -> Option<f64> {
        self.header.info.fps
    }

    /// Size and rate.
    pub fn info(&self) -> VideoInfo {
        self.header.info
    }

    /// A handle that stops the decoder from another thread.
    pub fn killer(&self) -> VideoKiller {
        VideoKiller(Kill::Process(self.child.clone()))
    }

    fn finish(&mut self) -> Option<CaptureError> {
        self.done = true;
        let status = self.child.lock().ok().and_then(|mut c| c.wait().ok());
        if let Some(t) = self.stderr_thread.take() {
            let _ = t.join();
        }
        match status {
            Some(s) if !s.success() => {
                let tail = self
                    .stderr
                    .lock()
                    .map(|s| s.trim().to_string())
                    .unwrap_or_default();
                Some(unreadable(
                    &self.path,
                    format!("ffmpeg stopped with {s}: {tail}"),
                ))
            }
            _ => None,
        }
    }

    /// An error that ends the stream: ffmpeg's own reason if it failed, else `what`.
    fn fail(&mut self, what: String) -> CaptureError {
        let failed = self.finish();
        failed.unwrap_or_else(|| unreadable(&self.path, what))
    }
}

impl ProcessFrames {
    /// As [`Iterator::next`], into `buf` (resized to one frame): a caller that hands the
    /// buffers of finished frames back allocates nothing per frame.
    pub fn next_into(&mut self, mut buf: Vec<u8>) -> Option<Result<Frame, CaptureError>> {
        if self.done {
            return None;
        }
        let mut line = std::mem::take(&mut self.line);
        let started = read_line_bounded(&mut self.stdout, &mut line, MAX_HEADER);
        let is_frame = line.starts_with(b"FRAME");
        self.line = line;
        match started {
            Ok(false) => return self.finish().map(Err),
            Err(e) => return Some(Err(self.fail(format!("reading ffmpeg output: {e}")))),
            Ok(true) if !is_frame => {
                return Some(Err(
                    self.fail("reading ffmpeg output: expected a FRAME header".to_string())
                ))
            }
            Ok(true) => {}
        }
        let info = self.header.info;
        let len = info.width * info.height;
        buf.resize(len, 0);
        let mut chroma = std::mem::take(&mut self.chroma);
        let got = read_full(&mut self.stdout, &mut buf)
            .and_then(|y| Ok(y + read_full(&mut self.stdout, &mut chroma)?));
        self.chroma = chroma;
        let want = len + self.header.chroma_bytes;
        match got {
            Err(e) => return Some(Err(self.fail(format!("reading ffmpeg output: {e}")))),
            Ok(n) if n < want => {
                return Some(Err(
                    self.fail(format!("ffmpeg ended inside a frame ({n} of {want} bytes)"))
                ))
            }
            Ok(_) => {}
        }
        if let Some(lut) = &self.lut {
            for v in buf.iter_mut() {
                *v = lut[*v as usize];
            }
        }
        Some(
            Frame::from_u8(info.width, info.height, buf)
                .map_err(|e| unreadable(&self.path, e.to_string())),
        )
    }
}

impl Iterator for ProcessFrames {
    type Item = Result<Frame, CaptureError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_into(Vec::new())
    }
}

impl Drop for ProcessFrames {
    fn drop(&mut self) {
        if let Ok(mut c) = self.child.lock() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Which decoder reads a video file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum VideoDecoder {
    /// libav in this process when the build has it (cargo feature `libav`), else the
    /// `ffmpeg` program; also the `ffmpeg` program for files libav does not take as it does
    /// (rotated videos, paths that are not UTF-8).
    #[default]
    Auto,
    /// An `ffmpeg` child process: a crashing codec stays out of this process.
    Process,
    /// libav in this process (cargo feature `libav`; an error in a build without it).
    Libav,
}

impl VideoDecoder {
    /// True when this build can decode in-process.
    pub const LIBAV_BUILT: bool = cfg!(feature = "libav");
}

enum Backend {
    Process(ProcessFrames),
    #[cfg(feature = "libav")]
    Libav(super::libav::LibavFrames),
}

/// The frames of a video file as 8-bit grey, decoded by an `ffmpeg` child process
/// ([`ProcessFrames`]) or in this process by libav ([`super::libav::LibavFrames`], feature
/// `libav`): the same frames, pixel for pixel (tests/video_pipe.rs).
pub struct VideoFrames(Backend);

impl VideoFrames {
    /// Decoding by an `ffmpeg` child process (the daemon's replay: a codec crash stays out
    /// of the daemon); see [`VideoFrames::open_decoder`].
    pub fn open(path: &Path) -> Result<Self, CaptureError> {
        ProcessFrames::open(path).map(|p| Self(Backend::Process(p)))
    }

    /// As [`VideoFrames::open`] with an explicit ffmpeg program name (tests, unusual
    /// installs).
    pub fn open_with(path: &Path, ffmpeg: &str) -> Result<Self, CaptureError> {
        ProcessFrames::open_with(path, ffmpeg).map(|p| Self(Backend::Process(p)))
    }

    /// Opens `path` with the chosen decoder.
    pub fn open_decoder(path: &Path, decoder: VideoDecoder) -> Result<Self, CaptureError> {
        match decoder {
            VideoDecoder::Process => Self::open(path),
            #[cfg(feature = "libav")]
            VideoDecoder::Auto | VideoDecoder::Libav => {
                use super::libav::{LibavFrames, OpenError};
                match LibavFrames::open(path) {
                    Ok(l) => Ok(Self(Backend::Libav(l))),
                    Err(OpenError::Unsupported(e)) if decoder == VideoDecoder::Auto => {
                        tracing::info!("{e}: reading it with the ffmpeg program");
                        Self::open(path)
                    }
                    Err(e) => Err(e.into_capture()),
                }
            }
            #[cfg(not(feature = "libav"))]
            VideoDecoder::Auto => Self::open(path),
            #[cfg(not(feature = "libav"))]
            VideoDecoder::Libav => Err(CaptureError::Unreadable {
                path: path.to_path_buf(),
                reason: "this dispwatch was built without in-process decoding (cargo feature \
                         `libav`); use the ffmpeg program (decoder `process` or `auto`)"
                    .into(),
            }),
        }
    }

    /// True when libav decodes in this process (else an `ffmpeg` child process).
    pub fn in_process(&self) -> bool {
        !matches!(self.0, Backend::Process(_))
    }

    /// The stream's codec ("h264", "mjpeg"...): as libav names it in-process, from ffmpeg's
    /// log for the process (`None` when its log did not say within a second of the first
    /// frame).
    pub fn codec_name(&self) -> Option<String> {
        match &self.0 {
            Backend::Process(p) => p.codec_name(),
            #[cfg(feature = "libav")]
            Backend::Libav(l) => Some(l.codec_name().to_string()),
        }
    }

    /// How the file's video was coded, from its codec (`Unknown` when it is not known).
    pub fn coding(&self) -> Coding {
        self.codec_name()
            .map_or(Coding::Unknown, |n| Coding::of_codec(&n))
    }

    /// Frames per second stated by the stream.
    pub fn fps(&self) -> Option<f64> {
        match &self.0 {
            Backend::Process(p) => p.fps(),
            #[cfg(feature = "libav")]
            Backend::Libav(l) => l.fps(),
        }
    }

    /// Size and rate.
    pub fn info(&self) -> VideoInfo {
        match &self.0 {
            Backend::Process(p) => p.info(),
            #[cfg(feature = "libav")]
            Backend::Libav(l) => l.info(),
        }
    }

    /// A handle that stops the decoder from another thread.
    pub fn killer(&self) -> VideoKiller {
        match &self.0 {
            Backend::Process(p) => p.killer(),
            #[cfg(feature = "libav")]
            Backend::Libav(l) => VideoKiller(Kill::Flag(l.stopper())),
        }
    }

    /// As [`Iterator::next`], into `buf` (resized to one frame): a caller that hands the
    /// buffers of finished frames back allocates nothing per frame.
    pub fn next_into(&mut self, buf: Vec<u8>) -> Option<Result<Frame, CaptureError>> {
        match &mut self.0 {
            Backend::Process(p) => p.next_into(buf),
            #[cfg(feature = "libav")]
            Backend::Libav(l) => l.next_into(buf),
        }
    }
}

impl Iterator for VideoFrames {
    type Item = Result<Frame, CaptureError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_into(Vec::new())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn probe_output_is_parsed() {
        let i = parse_probe("width=64\nheight=48\nr_frame_rate=25/1\navg_frame_rate=30000/1001\n")
            .unwrap();
        assert_eq!((i.width, i.height), (64, 48));
        assert!((i.fps.unwrap() - 29.97).abs() < 0.01);
        let i = parse_probe("width=8\nheight=8\nr_frame_rate=0/0\navg_frame_rate=0/0").unwrap();
        assert_eq!(i.fps, None);
        assert!(parse_probe("").is_none());
    }

    #[test]
    fn y4m_headers_give_size_rate_chroma_and_range() {
        let h =
            parse_y4m_header("YUV4MPEG2 W1920 H1080 F30000:1001 Ip A1:1 C420mpeg2 XYSCSS=420MPEG2")
                .unwrap();
        assert_eq!((h.info.width, h.info.height), (1920, 1080));
        assert!((h.info.fps.unwrap() - 29.97).abs() < 0.01);
        assert_eq!(h.chroma_bytes, 2 * 960 * 540);
        assert_eq!(h.range, Range::Limited);
        let h = parse_y4m_header("YUV4MPEG2 W65 H49 F0:0 C420jpeg XCOLORRANGE=FULL").unwrap();
        assert_eq!(
            (h.chroma_bytes, h.range, h.info.fps),
            (2 * 33 * 25, Range::Full, None)
        );
        let h = parse_y4m_header("YUV4MPEG2 W64 H48 F5:1 Cmono").unwrap();
        assert_eq!((h.chroma_bytes, h.range), (0, Range::Full));
        let h = parse_y4m_header("YUV4MPEG2 W64 H48 F5:1 Cmono XCOLORRANGE=LIMITED").unwrap();
        assert_eq!(h.range, Range::Full);
        assert!(parse_y4m_header("YUV4MPEG2 W4 H4 \u{e9}x").is_ok());
        let h = parse_y4m_header("YUV4MPEG2 W64 H48 C422").unwrap();
        assert_eq!(h.chroma_bytes, 2 * 32 * 48);
        let h = parse_y4m_header("YUV4MPEG2 W64 H48 C444 XCOLORRANGE=LIMITED").unwrap();
        assert_eq!(h.chroma_bytes, 2 * 64 * 48);
        // No colour space: the format's default, 4:2:0.
        assert_eq!(parse_y4m_header("YUV4MPEG2 W4 H4").unwrap().chroma_bytes, 8);
        for bad in [
            "",
            "YUV4MPEG W4 H4",
            "YUV4MPEG2 W0 H4",
            "YUV4MPEG2 W4",
            "YUV4MPEG2 Wx H4",
            "YUV4MPEG2 W4 H4 C411",
            "YUV4MPEG2 W4000000 H4000000",
        ] {
            assert!(parse_y4m_header(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn limited_luma_maps_as_swscale_does() {
        let lut = limited_to_full();
        assert_eq!((lut[0], lut[16], lut[17], lut[18]), (0, 0, 1, 2));
        assert_eq!(
            (lut[126], lut[235], lut[236], lut[255]),
            (128, 255, 255, 255)
        );
        assert!(lut.windows(2).all(|w| w[0] <= w[1]));
    }

    #[test]
    fn header_lines_are_bounded() {
        let mut r = BufReader::with_capacity(4, &b"FRAME\nab"[..]);
        let mut line = Vec::new();
        assert!(read_line_bounded(&mut r, &mut line, 16).unwrap());
        assert_eq!(line, b"FRAME");
        // The stream ends inside a line.
        assert!(read_line_bounded(&mut r, &mut line, 16).is_err());
        let mut r = BufReader::with_capacity(4, &b""[..]);
        assert!(!read_line_bounded(&mut r, &mut line, 16).unwrap());
        let long = [b'x'; 100];
        let mut r = BufReader::with_capacity(8, &long[..]);
        assert!(read_line_bounded(&mut r, &mut line, 16).is_err());
    }

    #[test]
    fn missing_file_and_missing_ffmpeg_are_named() {
        let e = VideoFrames::open(Path::new("/nonexistent/x.mp4"))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("no such"), "{e}");
        let f = tempfile::NamedTempFile::new().unwrap();
        let e = VideoFrames::open_with(f.path(), "ffmpeg-missing-x")
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("ffmpeg-missing-x") && e.contains("apt-get install ffmpeg"),
            "{e}"
        );
    }

    #[test]
    fn every_decoder_names_a_missing_file_and_libav_needs_its_feature() {
        let path = Path::new("/nonexistent/x.mp4");
        for d in [
            VideoDecoder::Auto,
            VideoDecoder::Process,
            VideoDecoder::Libav,
        ] {
            let e = VideoFrames::open_decoder(path, d)
                .err()
                .unwrap()
                .to_string();
            if d == VideoDecoder::Libav && !VideoDecoder::LIBAV_BUILT {
                assert!(e.contains("x.mp4") && e.contains("`libav`"), "{e}");
            } else {
                assert!(e.contains("x.mp4") && e.contains("no such"), "{e}");
            }
        }
    }
}
