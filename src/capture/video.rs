//! Video files through ffmpeg: `ffprobe` for the size and frame rate, then
//! `ffmpeg -i FILE -f rawvideo -pix_fmt gray -` read in fixed-size frames.
//!
//! A separate process keeps a codec crash out of the daemon and needs no libav headers at
//! build time. Errors are the file reader's [`CaptureError`] and name ffmpeg when it is
//! missing or fails.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};

use super::files::CaptureError;
use crate::track::Frame;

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

/// Stops the ffmpeg process of a [`VideoFrames`] from another thread (a blocked read then
/// returns the end of the stream).
#[derive(Clone)]
pub struct VideoKiller(Arc<Mutex<Child>>);

impl VideoKiller {
    pub fn kill(&self) {
        if let Ok(mut c) = self.0.lock() {
            let _ = c.kill();
        }
    }
}

/// The frames of a video file, decoded by an ffmpeg child process, as 8-bit grey.
pub struct VideoFrames {
    path: PathBuf,
    info: VideoInfo,
    child: Arc<Mutex<Child>>,
    stdout: ChildStdout,
    stderr: Arc<Mutex<String>>,
    stderr_thread: Option<std::thread::JoinHandle<()>>,
    done: bool,
}

impl VideoFrames {
    /// Probes and starts decoding `path` with the `ffmpeg` and `ffprobe` on PATH.
    pub fn open(path: &Path) -> Result<Self, CaptureError> {
        Self::open_with(path, "ffmpeg", "ffprobe")
    }

    /// As [`VideoFrames::open`] with explicit program names (tests, unusual installs).
    pub fn open_with(path: &Path, ffmpeg: &str, ffprobe: &str) -> Result<Self, CaptureError> {
        let info = probe_with(path, ffprobe)?;
        let mut child = Command::new(ffmpeg)
            .args(["-v", "error", "-nostdin", "-i"])
            .arg(path)
            .args(["-map", "0:v:0", "-f", "rawvideo", "-pix_fmt", "gray", "-"])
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
        // Drained on its own thread so a chatty ffmpeg can never block on a full pipe.
        let stderr_thread = child.stderr.take().map(|mut pipe| {
            let sink = stderr.clone();
            std::thread::spawn(move || {
                let mut chunk = [0u8; 1024];
                while let Ok(n) = pipe.read(&mut chunk) {
                    if n == 0 {
                        break;
                    }
                    if let Ok(mut s) = sink.lock() {
                        s.push_str(&String::from_utf8_lossy(&chunk[..n]));
                        // Keep the tail only: it holds the reason.
                        if s.len() > 4096 {
                            let cut = s.len() - 2048;
                            let cut = (cut..s.len()).find(|&i| s.is_char_boundary(i)).unwrap_or(0);
                            s.drain(..cut);
                        }
                    }
                }
            })
        });
        Ok(Self {
            path: path.to_path_buf(),
            info,
            child: Arc::new(Mutex::new(child)),
            stdout,
            stderr,
            stderr_thread,
            done: false,
        })
    }

    /// Frames per second stated by the file.
    pub fn fps(&self) -> Option<f64> {
        self.info.fps
    }

    /// Size and rate.
    pub fn info(&self) -> VideoInfo {
        self.info
    }

    /// A handle that stops the decoder from another thread.
    pub fn killer(&self) -> VideoKiller {
        VideoKiller(self.child.clone())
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
}

impl VideoFrames {
    /// As [`Iterator::next`], into `buf` (resized to one frame): a caller that hands the
    /// buffers of finished frames back allocates nothing per frame.
    pub fn next_into(&mut self, mut buf: Vec<u8>) -> Option<Result<Frame, CaptureError>> {
        if self.done {
            return None;
        }
        let len = self.info.width * self.info.height;
        buf.resize(len, 0);
        let mut got = 0;
        while got < len {
            match self.stdout.read(&mut buf[got..]) {
                Ok(0) => break,
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => {
                    self.done = true;
                    return Some(Err(unreadable(
                        &self.path,
                        format!("reading ffmpeg output: {e}"),
                    )));
                }
            }
        }
        if got == 0 {
            return self.finish().map(Err);
        }
        if got < len {
            let failed = self.finish();
            return Some(Err(failed.unwrap_or_else(|| {
                unreadable(
                    &self.path,
                    format!("ffmpeg ended inside a frame ({got} of {len} bytes)"),
                )
            })));
        }
        Some(
            Frame::from_u8(self.info.width, self.info.height, buf)
                .map_err(|e| unreadable(&self.path, e.to_string())),
        )
    }
}

impl Iterator for VideoFrames {
    type Item = Result<Frame, CaptureError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_into(Vec::new())
    }
}

impl Drop for VideoFrames {
    fn drop(&mut self) {
        if let Ok(mut c) = self.child.lock() {
            let _ = c.kill();
            let _ = c.wait();
        }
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
    fn missing_file_and_missing_ffmpeg_are_named() {
        let e = VideoFrames::open(Path::new("/nonexistent/x.mp4"))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("no such"), "{e}");
        let f = tempfile::NamedTempFile::new().unwrap();
        let e = VideoFrames::open_with(f.path(), "ffmpeg-missing-x", "ffprobe-missing-x")
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("ffprobe-missing-x") && e.contains("apt-get install ffmpeg"),
            "{e}"
        );
    }
}
