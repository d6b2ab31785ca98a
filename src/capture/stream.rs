//! Network cameras (`kind = "stream"`): an ffmpeg child process opens the URL (RTSP over TCP by
//! default, HTTP MJPEG, anything ffmpeg reads) and writes grey PGM frames to a pipe, which a
//! reader thread parses into frames; [`StreamSource::next_frame`] waits for one at most the
//! poll time and says [`SourceError::Stalled`] otherwise, so the pipeline's stall detection
//! and capped backoff (reconnects) apply as to any source.
//!
//! As for video files (`video.rs`), a separate process keeps a codec crash out of the daemon
//! and needs no libav headers at build time. PGM frames carry their own size, so a camera that
//! changes resolution is followed frame by frame.
//!
//! Frames are stamped with the receive clock (`SourceReport::clock = "receive"`): seconds since
//! the source was built, monotonic across reconnects; the stream's own timestamps are not used.
//!
//! The password never leaves this file in clear: [`StreamUrl::redacted`] is what `describe`,
//! errors, logs, health and metrics see, and every message from ffmpeg has the password
//! replaced by `***` before it is kept.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::settings::{Pace, StreamConfig, Transport};
use super::source::{
    CapturedFrame, Coding, CodingReport, FrameSource, SourceError, SourceInfo, SourceReport,
};
use crate::track::Frame;

/// A stream URL split where the password goes.
#[derive(Clone, PartialEq, Eq)]
pub struct StreamUrl {
    /// `rtsp://`
    scheme: String,
    user: Option<String>,
    password: Option<String>,
    /// `host:port/path?query`
    rest: String,
}

impl std::fmt::Debug for StreamUrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.redacted())
    }
}

/// Percent-encodes what may not stand in a URL's user information.
fn encode_userinfo(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || b"-._~!$&'()*+,;=".contains(&b) {
            out.push(b as char);
        } else {
            out += &format!("%{b:02X}");
        }
    }
    out
}

impl StreamUrl {
    /// `scheme://[user[:password]@]rest`; anything else is not a URL ffmpeg can open here.
    pub fn parse(url: &str) -> Result<Self, String> {
        let url = url.trim();
        let Some((scheme, after)) = url.split_once("://") else {
            return Err("expected a URL such as rtsp://user@host:554/path".into());
        };
        if scheme.is_empty()
            || !scheme
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'+')
        {
            return Err(format!(
                "'{scheme}' is not a URL scheme, expected rtsp, http, https, ..."
            ));
        }
        // The user information ends at the last '@' before the path.
        let authority_end = after.find('/').unwrap_or(after.len());
        let (user, password, rest) = match after[..authority_end].rfind('@') {
            Some(at) => {
                let info = &after[..at];
                let (u, p) = match info.split_once(':') {
                    Some((u, p)) => (u.to_string(), Some(p.to_string())),
                    None => (info.to_string(), None),
                };
                (Some(u), p, after[at + 1..].to_string())
            }
            None => (None, None, after.to_string()),
        };
        if rest.is_empty() || rest.starts_with('/') {
            return Err("the URL has no host".into());
        }
        Ok(Self {
            scheme: scheme.to_ascii_lowercase(),
            user,
            password,
            rest,
        })
    }

    /// True when the URL names a user.
    pub fn has_user(&self) -> bool {
        self.user.as_deref().is_some_and(|u| !u.is_empty())
    }

    /// The URL with `password` (as read from a file) for its user.
    pub fn with_password(mut self, password: &str) -> Self {
        self.password = Some(encode_userinfo(password));
        self
    }

    /// The URL as ffmpeg needs it, password included: only ever passed to ffmpeg.
    fn full(&self) -> String {
        match (&self.user, &self.password) {
            (Some(u), Some(p)) => format!("{}://{u}:{p}@{}", self.scheme, self.rest),
            (Some(u), None) => format!("{}://{u}@{}", self.scheme, self.rest),
            _ => format!("{}://{}", self.scheme, self.rest),
        }
    }

    /// The URL with the password as `***`: what logs, errors, health and metrics show.
    pub fn redacted(&self) -> String {
        match (&self.user, &self.password) {
            (Some(u), Some(_)) => format!("{}://{u}:***@{}", self.scheme, self.rest),
            (Some(u), None) => format!("{}://{u}@{}", self.scheme, self.rest),
            _ => format!("{}://{}", self.scheme, self.rest),
        }
    }

    /// `text` with every form of the password (as written and percent-decoded) as `***`.
    pub fn scrub(&self, text: &str) -> String {
        let Some(p) = self.password.as_deref().filter(|p| !p.is_empty()) else {
            return text.to_string();
        };
        let mut out = text.replace(p, "***");
        let decoded = percent_decode(p);
        if !decoded.is_empty() && decoded != p {
            out = out.replace(&decoded, "***");
        }
        out
    }

    fn is_rtsp(&self) -> bool {
        self.scheme.starts_with("rtsp")
    }
}

fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = |c: u8| (c as char).to_digit(16);
        if b[i] == b'%' && i + 2 < b.len() {
            if let (Some(h), Some(l)) = (hex(b[i + 1]), hex(b[i + 2])) {
                out.push((h * 16 + l) as u8);
                i += 3;
                continue;
            }
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// The first line of a secret file, trimmed; the error names the key and the file, never
/// the content.
fn first_line(key: &str, path: &Path) -> Result<String, String> {
    let text =
        std::fs::read_to_string(path).map_err(|e| format!("{key} {}: {e}", path.display()))?;
    let line = text.lines().next().unwrap_or("").trim().to_string();
    if line.is_empty() {
        return Err(format!("{key} {} is empty", path.display()));
    }
    Ok(line)
}

/// The URL a config asks for: `url` or the first line of `url_file`, with the password of
/// `password_file` when given.
pub fn resolve_url(cfg: &StreamConfig) -> Result<StreamUrl, String> {
    let text = match (&cfg.url, &cfg.url_file) {
        (Some(u), _) => u.expose().to_string(),
        (None, Some(f)) => first_line("source.url_file", f)?,
        (None, None) => return Err("source.url: no URL configured".into()),
    };
    let url = StreamUrl::parse(&text).map_err(|e| format!("source.url: {e}"))?;
    match &cfg.password_file {
        Some(f) => {
            if !url.has_user() {
                return Err(
                    "source.password_file needs a user in the URL (rtsp://user@host/path)".into(),
                );
            }
            let p = first_line("source.password_file", f)?;
            Ok(url.with_password(&p))
        }
        None => Ok(url),
    }
}

/// The ffmpeg arguments for `url`: input options, the URL, grey PGM frames on stdout.
fn ffmpeg_args(url: &StreamUrl, cfg: &StreamConfig) -> Vec<String> {
    // Half a second of probing finds a camera's codec parameters (the default 5 s would
    // delay every (re)connect by seconds); nobuffer hands frames on as they arrive.
    let mut a: Vec<String> = [
        "-loglevel",
        "level+info",
        "-hide_banner",
        "-nostats",
        "-nostdin",
        "-fflags",
        "nobuffer",
        "-analyzeduration",
        "500000",
    ]
    .map(String::from)
    .to_vec();
    let timeout_us = ((cfg.timeout_s * 1e6) as u64).to_string();
    if url.is_rtsp() {
        let t = match cfg.transport {
            Transport::Tcp => "tcp",
            Transport::Udp => "udp",
        };
        a.extend([
            "-rtsp_transport".into(),
            t.into(),
            "-timeout".into(),
            timeout_us,
        ]);
    } else if url.scheme.starts_with("http") {
        a.extend(["-rw_timeout".into(), timeout_us]);
    }
    a.extend(["-i".into(), url.full()]);
    a.extend(
        [
            "-map",
            "0:v:0",
            "-an",
            "-f",
            "image2pipe",
            "-c:v",
            "pgm",
            "-pix_fmt",
            "gray",
            "-",
        ]
        .map(String::from),
    );
    a
}

/// Reads one binary PGM (`P5 W H 255\n` then W*H bytes); `Ok(None)` at a clean end.
pub fn read_pgm(r: &mut impl BufRead) -> Result<Option<Frame>, String> {
    let mut fields = Vec::with_capacity(4);
    let mut token = Vec::new();
    let mut first = true;
    while fields.len() < 4 {
        let mut byte = [0u8; 1];
        match r.read(&mut byte) {
            Ok(0) if first && token.is_empty() => return Ok(None),
            Ok(0) => return Err("the stream ended inside a frame header".into()),
            Ok(_) => {}
            Err(e) => return Err(format!("reading from ffmpeg: {e}")),
        }
        first = false;
        let c = byte[0];
        if c == b'#' && token.is_empty() {
            let mut comment = Vec::new();
            r.read_until(b'\n', &mut comment)
                .map_err(|e| format!("reading from ffmpeg: {e}"))?;
        } else if c.is_ascii_whitespace() {
            if !token.is_empty() {
                fields.push(String::from_utf8_lossy(&token).into_owned());
                token.clear();
            }
        } else {
            token.push(c);
            if token.len() > 16 {
                return Err("ffmpeg's output is not a PGM frame".into());
            }
        }
    }
    if fields[0] != "P5" {
        return Err(format!(
            "ffmpeg's output is not a PGM frame (starts with {:?})",
            fields[0]
        ));
    }
    let num = |i: usize| -> Result<usize, String> {
        fields[i]
            .parse()
            .map_err(|_| format!("bad PGM header field {:?}", fields[i]))
    };
    let (w, h, max) = (num(1)?, num(2)?, num(3)?);
    if w == 0 || h == 0 || w > 16384 || h > 16384 || max != 255 {
        return Err(format!(
            "unexpected PGM frame {w}x{h} max {max}, expected 8-bit grey"
        ));
    }
    let mut data = vec![0u8; w * h];
    r.read_exact(&mut data)
        .map_err(|e| format!("the stream ended inside a frame: {e}"))?;
    Frame::from_u8(w, h, data)
        .map(Some)
        .map_err(|e| e.to_string())
}

/// One running ffmpeg and its reader thread.
struct Decoder {
    child: Arc<Mutex<Child>>,
    frames: Receiver<Result<(Frame, Instant), String>>,
    stderr: Arc<Mutex<String>>,
    /// The stream's codec, from ffmpeg's log (known once it has connected).
    codec: Arc<super::video::CodecProbe>,
}

impl Decoder {
    fn kill(&self) {
        if let Ok(mut c) = self.child.lock() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A network camera through ffmpeg.
pub struct StreamSource {
    cfg: StreamConfig,
    /// Redacted; built at construction (or `stream <url unreadable>`).
    what: String,
    epoch: Instant,
    decoder: Option<Decoder>,
    ffmpeg: String,
}

impl StreamSource {
    pub fn new(cfg: StreamConfig) -> Self {
        Self::with_program(cfg, "ffmpeg")
    }

    /// As [`StreamSource::new`] with another ffmpeg (tests, unusual installs).
    pub fn with_program(cfg: StreamConfig, ffmpeg: &str) -> Self {
        let what = match resolve_url(&cfg) {
            Ok(u) => format!("stream {}", u.redacted()),
            Err(_) => "stream (URL not readable yet)".to_string(),
        };
        Self {
            cfg,
            what,
            epoch: Instant::now(),
            decoder: None,
            ffmpeg: ffmpeg.to_string(),
        }
    }

    fn open_err(&self, reason: String) -> SourceError {
        SourceError::Open {
            what: self.what.clone(),
            reason,
        }
    }

    /// ffmpeg's last words, password scrubbed, or what happened to it.
    fn ffmpeg_reason(&self, d: &Decoder, url: &StreamUrl) -> String {
        // Give the stderr thread a moment to collect the last line.
        let deadline = Instant::now() + Duration::from_millis(300);
        let status = loop {
            let st = d
                .child
                .lock()
                .ok()
                .and_then(|mut c| c.try_wait().ok().flatten());
            if st.is_some() || Instant::now() > deadline {
                break st;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let tail = d
            .stderr
            .lock()
            .map(|s| {
                s.trim()
                    .lines()
                    .rev()
                    .take(3)
                    .collect::<Vec<_>>()
                    .into_iter()
                    .rev()
                    .collect::<Vec<_>>()
                    .join("; ")
            })
            .unwrap_or_default();
        let head = match status {
            Some(s) => format!("ffmpeg exited ({s})"),
            None => "ffmpeg stopped sending frames".to_string(),
        };
        let msg = if tail.is_empty() {
            head
        } else {
            format!("{head}: {tail}")
        };
        url.scrub(&msg)
    }
}

impl StreamSource {
    /// The stream's coding: `source.coding` when given, else from the codec ffmpeg named for
    /// it; `Unknown` until it has (a camera connects after `open` returns: the tracker
    /// treats it as inter-coded).
    pub fn coding(&self) -> Coding {
        if let Ok(Some(c)) = super::settings::coding_override(&self.cfg.coding) {
            return c;
        }
        self.decoder
            .as_ref()
            .and_then(|d| d.codec.now())
            .map_or(Coding::Unknown, |n| Coding::of_codec(&n))
    }
}

impl FrameSource for StreamSource {
    fn describe(&self) -> String {
        self.what.clone()
    }

    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        self.close();
        let url = resolve_url(&self.cfg).map_err(|e| self.open_err(e))?;
        self.what = format!("stream {}", url.redacted());
        let mut child = Command::new(&self.ffmpeg)
            .args(ffmpeg_args(&url, &self.cfg))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| {
                if e.kind() == std::io::ErrorKind::NotFound {
                    self.open_err(format!("{} is not installed or not on PATH (network streams are read with ffmpeg: apt-get install ffmpeg)", self.ffmpeg))
                } else {
                    self.open_err(format!("cannot run {}: {e}", self.ffmpeg))
                }
            })?;
        let stdout = child
            .stdout
            .take()
            .ok_or_else(|| self.open_err("ffmpeg gave no output pipe".into()))?;
        let stderr = Arc::new(Mutex::new(String::new()));
        let codec = Arc::new(super::video::CodecProbe::default());
        if let Some(pipe) = child.stderr.take() {
            let scrub = url.clone();
            super::video::drain_ffmpeg_log(pipe, stderr.clone(), codec.clone(), move |s| {
                scrub.scrub(&s)
            });
        }
        // Two frames of slack: the pipeline's ring does the real buffering, and a full
        // channel makes ffmpeg (and the camera's TCP window) wait rather than grow memory.
        let (tx, rx) = sync_channel(2);
        std::thread::spawn(move || {
            let mut r = BufReader::with_capacity(1 << 20, stdout);
            loop {
                match read_pgm(&mut r) {
                    Ok(Some(f)) => {
                        if tx.send(Ok((f, Instant::now()))).is_err() {
                            break;
                        }
                    }
                    Ok(None) => break,
                    Err(e) => {
                        let _ = tx.send(Err(e));
                        break;
                    }
                }
            }
        });
        self.decoder = Some(Decoder {
            child: Arc::new(Mutex::new(child)),
            frames: rx,
            stderr,
            codec,
        });
        tracing::info!(source = %self.what, transport = ?self.cfg.transport, "stream opened");
        Ok(SourceInfo {
            width: 0,
            height: 0,
            fps: None,
            pace: Pace::Fast,
            coding: self.coding(),
        })
    }

    fn next_frame(&mut self, timeout: Duration) -> Result<Option<CapturedFrame>, SourceError> {
        let Some(d) = self.decoder.as_ref() else {
            return Err(SourceError::Read {
                what: self.what.clone(),
                reason: "not opened".into(),
            });
        };
        match d.frames.recv_timeout(timeout) {
            Ok(Ok((frame, at))) => Ok(Some(CapturedFrame {
                frame: Arc::new(frame),
                source_time_s: at.duration_since(self.epoch).as_secs_f64(),
            })),
            Err(RecvTimeoutError::Timeout) => Err(SourceError::Stalled {
                what: self.what.clone(),
                seconds: timeout.as_secs_f64(),
            }),
            Ok(Err(reason)) => {
                let url = resolve_url(&self.cfg).ok();
                let extra = url.map(|u| self.ffmpeg_reason(d, &u)).unwrap_or_default();
                Err(SourceError::Read {
                    what: self.what.clone(),
                    reason: format!("{reason}; {extra}"),
                })
            }
            Err(RecvTimeoutError::Disconnected) => {
                let reason = match resolve_url(&self.cfg) {
                    Ok(u) => self.ffmpeg_reason(d, &u),
                    Err(e) => e,
                };
                Err(SourceError::Read {
                    what: self.what.clone(),
                    reason,
                })
            }
        }
    }

    fn close(&mut self) {
        if let Some(d) = self.decoder.take() {
            d.kill();
        }
    }

    fn report(&self) -> SourceReport {
        let name = if self.cfg.coding != "auto" {
            Some("config".to_string())
        } else {
            self.decoder.as_ref().and_then(|d| d.codec.now())
        };
        SourceReport {
            clock: Some("receive"),
            coding: Some(CodingReport {
                coding: self.coding(),
                from: name.unwrap_or_else(|| "not known yet".to_string()),
            }),
            ..SourceReport::default()
        }
    }
}

impl Drop for StreamSource {
    fn drop(&mut self) {
        self.close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_split_and_the_password_is_never_shown() {
        let u = StreamUrl::parse("rtsp://admin:s3cr%40t@10.0.0.5:554/Streaming/101").unwrap();
        assert_eq!(u.redacted(), "rtsp://admin:***@10.0.0.5:554/Streaming/101");
        assert_eq!(format!("{u:?}"), u.redacted());
        assert_eq!(u.full(), "rtsp://admin:s3cr%40t@10.0.0.5:554/Streaming/101");
        assert_eq!(
            u.scrub("rtsp://admin:s3cr%40t@host: 401; tried s3cr@t"),
            "rtsp://admin:***@host: 401; tried ***"
        );
        let u = StreamUrl::parse("rtsp://cam@host/x")
            .unwrap()
            .with_password("p@ss:w/rd");
        assert_eq!(u.full(), "rtsp://cam:p%40ss%3Aw%2Frd@host/x");
        assert_eq!(u.redacted(), "rtsp://cam:***@host/x");
        assert_eq!(u.scrub("bad p@ss:w/rd"), "bad ***");
        let u = StreamUrl::parse("http://host:8080/video.mjpg?user=a@b").unwrap();
        assert!(!u.has_user());
        assert_eq!(u.redacted(), "http://host:8080/video.mjpg?user=a@b");
        assert!(StreamUrl::parse("/dev/video0").is_err());
        assert!(StreamUrl::parse("rtsp:///path").is_err());
    }

    #[test]
    fn ffmpeg_gets_tcp_by_default_and_udp_on_request() {
        let mut cfg = StreamConfig {
            url: Some(crate::secret::Secret::new("rtsp://h/x")),
            url_file: None,
            password_file: None,
            transport: Transport::Tcp,
            timeout_s: 2.0,
            coding: "auto".into(),
        };
        let u = resolve_url(&cfg).unwrap();
        let a = ffmpeg_args(&u, &cfg).join(" ");
        assert!(
            a.contains("-rtsp_transport tcp -timeout 2000000 -i rtsp://h/x"),
            "{a}"
        );
        assert!(a.ends_with("-f image2pipe -c:v pgm -pix_fmt gray -"), "{a}");
        cfg.transport = Transport::Udp;
        assert!(ffmpeg_args(&u, &cfg)
            .join(" ")
            .contains("-rtsp_transport udp"));
        cfg.url = Some(crate::secret::Secret::new("http://h/m.mjpg"));
        let u = resolve_url(&cfg).unwrap();
        let a = ffmpeg_args(&u, &cfg).join(" ");
        assert!(
            !a.contains("rtsp_transport") && a.contains("-rw_timeout 2000000"),
            "{a}"
        );
    }

    #[test]
    fn secrets_come_from_files_and_errors_name_the_file_not_the_content() {
        let dir = tempfile::tempdir().unwrap();
        let pw = dir.path().join("pw");
        std::fs::write(&pw, "hunter2\n").unwrap();
        let url = dir.path().join("url");
        std::fs::write(&url, "rtsp://cam@10.1.1.1/live\n").unwrap();
        let cfg = StreamConfig {
            url: None,
            url_file: Some(url),
            password_file: Some(pw),
            transport: Transport::Tcp,
            timeout_s: 10.0,
            coding: "auto".into(),
        };
        let u = resolve_url(&cfg).unwrap();
        assert_eq!(u.full(), "rtsp://cam:hunter2@10.1.1.1/live");
        let s = StreamSource::new(cfg.clone());
        assert_eq!(s.describe(), "stream rtsp://cam:***@10.1.1.1/live");
        let e = resolve_url(&StreamConfig {
            password_file: Some(dir.path().join("missing")),
            ..cfg
        })
        .unwrap_err();
        assert!(
            e.contains("source.password_file") && e.contains("missing"),
            "{e}"
        );
        assert!(!e.contains("hunter2"));
    }

    #[test]
    fn pgm_frames_are_read_with_their_size_and_damage_is_an_error() {
        let mut bytes = b"P5\n3 2\n255\n".to_vec();
        bytes.extend([1, 2, 3, 4, 5, 6]);
        bytes.extend(b"P5\n# comment\n2 1\n255\n\x07\x08");
        let mut r = std::io::Cursor::new(bytes);
        let f = read_pgm(&mut r).unwrap().unwrap();
        assert_eq!((f.width(), f.height(), f.get(2, 1)), (3, 2, 6.0));
        let f = read_pgm(&mut r).unwrap().unwrap();
        assert_eq!((f.width(), f.get(1, 0)), (2, 8.0));
        assert!(read_pgm(&mut r).unwrap().is_none());
        let mut cut = std::io::Cursor::new(b"P5\n4 4\n255\n\x01\x02".to_vec());
        assert!(read_pgm(&mut cut).unwrap_err().contains("inside a frame"));
        let mut wrong = std::io::Cursor::new(b"P6\n1 1\n255\n\x01\x02\x03".to_vec());
        assert!(read_pgm(&mut wrong).unwrap_err().contains("not a PGM"));
    }

    #[test]
    fn a_missing_ffmpeg_is_named() {
        let cfg = StreamConfig {
            url: Some(crate::secret::Secret::new("rtsp://u:pw@h/x")),
            url_file: None,
            password_file: None,
            transport: Transport::Tcp,
            timeout_s: 10.0,
            coding: "auto".into(),
        };
        let mut s = StreamSource::with_program(cfg, "ffmpeg-not-installed-here");
        let e = s.open().unwrap_err().to_string();
        assert!(
            e.contains("ffmpeg-not-installed-here is not installed"),
            "{e}"
        );
        assert!(!e.contains("pw@"), "{e}");
    }
}
