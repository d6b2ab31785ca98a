//! What a source is asked to do: the `[source]` section of the config, checked here
//! ([`SourceConfig::check`]); `config` parses it and re-exports these types. Kept here so the
//! arrows point one way: config uses capture, capture never uses config.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Deserialize;

use crate::section::{range, Checked, Problem};

/// How fast a replayed or generated source delivers frames.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Pace {
    /// At the recorded (or configured) frame rate, as a camera would.
    #[default]
    Realtime,
    /// As fast as the pipeline takes them (benchmarks, batch replays).
    Fast,
}

/// `[source] kind = "..."` and that kind's keys.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum SourceConfig {
    /// A generated scene: the demo source.
    Synthetic(SyntheticConfig),
    /// A folder of frames or a video file.
    Replay(ReplayConfig),
    /// A V4L2 camera (needs the `v4l2` cargo feature).
    V4l2(V4l2Config),
    /// A network camera or any stream ffmpeg opens (RTSP, HTTP MJPEG).
    Stream(StreamConfig),
}

impl SourceConfig {
    /// `synthetic`, `replay` or `v4l2`.
    pub fn kind(&self) -> &'static str {
        match self {
            SourceConfig::Synthetic(_) => "synthetic",
            SourceConfig::Replay(_) => "replay",
            SourceConfig::V4l2(_) => "v4l2",
            SourceConfig::Stream(_) => "stream",
        }
    }

    /// Frame size when it is known before the first frame.
    pub fn frame_size(&self) -> Option<(u32, u32)> {
        match self {
            SourceConfig::Synthetic(s) => Some((s.width_px, s.height_px)),
            SourceConfig::V4l2(v) => Some((v.width_px, v.height_px)),
            SourceConfig::Replay(_) | SourceConfig::Stream(_) => None,
        }
    }

    /// Every range of `[source]` that needs no other section (`amplitude_mm` needs `[scale]`:
    /// `config` checks it).
    pub fn check(&self) -> Checked {
        match self {
            SourceConfig::Synthetic(s) => {
                range("source.width_px", s.width_px as f64, 16.0, 8192.0, " px")?;
                range("source.height_px", s.height_px as f64, 16.0, 8192.0, " px")?;
                range("source.fps", s.fps, 0.1, 10000.0, " frames/s")?;
                range("source.amplitude_px", s.amplitude_px, 0.0, 100.0, " px")?;
                range(
                    "source.frequency_hz",
                    s.frequency_hz,
                    0.0,
                    s.fps / 2.0,
                    " Hz (0 to fps/2)",
                )?;
                range(
                    "source.second_frequency_hz",
                    s.second_frequency_hz,
                    0.0,
                    s.fps / 2.0,
                    " Hz (0 to fps/2)",
                )?;
                range(
                    "source.second_amplitude_px",
                    s.second_amplitude_px,
                    0.0,
                    100.0,
                    " px",
                )?;
                range(
                    "source.direction_deg",
                    s.direction_deg,
                    -360.0,
                    360.0,
                    " degrees",
                )?;
                range(
                    "source.phase_step_deg",
                    s.phase_step_deg,
                    -360.0,
                    360.0,
                    " degrees",
                )?;
                range("source.shake_px", s.shake_px, 0.0, 50.0, " px")?;
                range(
                    "source.noise_sigma",
                    s.noise_sigma,
                    0.0,
                    64.0,
                    " grey levels",
                )
            }
            SourceConfig::Replay(r) => {
                if r.path.as_os_str().is_empty() {
                    return Err(Problem::new(
                        "source.path",
                        "expected a folder or video file",
                    ));
                }
                coding_override(&r.coding).map_err(|e| Problem::new("source.coding", e))?;
                match r.fps {
                    Some(f) => range("source.fps", f, 0.1, 10000.0, " frames/s"),
                    None => Ok(()),
                }
            }
            SourceConfig::V4l2(v) => {
                range("source.width_px", v.width_px as f64, 16.0, 8192.0, " px")?;
                range("source.height_px", v.height_px as f64, 16.0, 8192.0, " px")?;
                range("source.fps", v.fps, 0.1, 1000.0, " frames/s")?;
                range("source.buffers", v.buffers as f64, 2.0, 32.0, "")?;
                crate::capture::pixel_format::FormatChoice::parse(&v.pixel_format)
                    .map(|_| ())
                    .map_err(|e| Problem::new("source.pixel_format", e))?;
                crate::capture::v4l2::controls::check(&v.controls)
            }
            SourceConfig::Stream(st) => st.check(),
        }
    }
}

/// The synthetic scene: textured targets at the configured regions move with a sine; the
/// reference region (if any) is fixed to the scene; the whole frame may shake.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SyntheticConfig {
    /// Frame width, px (16 to 8192).
    pub width_px: u32,
    /// Frame height, px (16 to 8192).
    pub height_px: u32,
    /// Frame rate, frames/s (0.1 to 10000); also sets the source clock.
    pub fps: f64,
    /// `realtime` or `fast`.
    pub pace: Pace,
    /// Sine amplitude of the targets, px (ignored when `amplitude_mm` is given).
    pub amplitude_px: f64,
    /// Sine amplitude in mm, converted with `[scale]`.
    pub amplitude_mm: Option<f64>,
    /// Sine frequency, Hz.
    pub frequency_hz: f64,
    /// Frequency of a second sine added to the first (a second mode), Hz; 0 = none.
    pub second_frequency_hz: f64,
    /// Amplitude of the second sine, px (same direction and phase step as the first).
    pub second_amplitude_px: f64,
    /// Direction of the motion, degrees from +x towards +y (90 = straight down).
    pub direction_deg: f64,
    /// Phase added per target, degrees (target i moves with phase i * phase_step_deg).
    pub phase_step_deg: f64,
    /// Whole-frame jitter amplitude, px (0 = none): the camera shakes, the reference removes it.
    pub shake_px: f64,
    /// Additive noise standard deviation, grey levels (0 = none).
    pub noise_sigma: f64,
    /// Seed of the texture and noise, so runs are repeatable.
    pub seed: u64,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        Self {
            width_px: 1280,
            height_px: 720,
            fps: 30.0,
            pace: Pace::Realtime,
            amplitude_px: 2.0,
            amplitude_mm: None,
            frequency_hz: 0.5,
            second_frequency_hz: 0.0,
            second_amplitude_px: 0.0,
            direction_deg: 90.0,
            phase_step_deg: 45.0,
            shake_px: 0.0,
            noise_sigma: 0.0,
            seed: 1,
        }
    }
}

/// Replay of recorded frames.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayConfig {
    /// A folder of frame images (sorted by name) or a video file (read through ffmpeg).
    pub path: PathBuf,
    /// Frame rate, frames/s: required pacing for folders (default 30); overrides a video's own.
    #[serde(default)]
    pub fps: Option<f64>,
    /// `realtime` (at the frame rate) or `fast`.
    #[serde(default)]
    pub pace: Pace,
    /// Start again at the first frame after the last one.
    #[serde(default, rename = "loop")]
    pub looping: bool,
    /// How the frames were coded: `auto` (from the files or the video's codec), or `raw`,
    /// `intra`, `inter` for a pipeline that hides it (a re-encoded H.264 in a lossless
    /// container). `inter` puts the motion vectors' rounding into every sample's sigma.
    #[serde(default = "auto_coding")]
    pub coding: String,
}

fn auto_coding() -> String {
    "auto".to_string()
}

/// `source.coding`: `None` for `auto`, else the coding given; the error names the values.
pub fn coding_override(value: &str) -> Result<Option<super::source::Coding>, String> {
    use super::source::Coding;
    match value {
        "auto" => Ok(None),
        "raw" => Ok(Some(Coding::Raw)),
        "intra" => Ok(Some(Coding::Intra)),
        "inter" => Ok(Some(Coding::Inter)),
        other => Err(format!(
            "\"{other}\" is not a coding, expected auto, raw, intra or inter"
        )),
    }
}

/// A V4L2 camera.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct V4l2Config {
    /// Device node, e.g. `/dev/video0`.
    pub device: PathBuf,
    /// Requested width, px (the driver may pick the nearest it supports; the log says so).
    pub width_px: u32,
    /// Requested height, px.
    pub height_px: u32,
    /// Requested frame rate, frames/s.
    pub fps: f64,
    /// `auto`, `GREY`, `Y16`, `YUYV` or `MJPG` (`auto` prefers the first the camera offers
    /// in that order: grey formats avoid a conversion, MJPEG costs a decode).
    pub pixel_format: String,
    /// Memory-mapped buffers queued with the driver (2 to 32).
    pub buffers: u32,
    /// `[source.controls]`: camera controls by the names `v4l2-ctl --list-ctrls` (or
    /// `dispwatch cameras DEVICE`) prints, set at every open, automatic modes first; menus
    /// by item number or name. See [`crate::capture::v4l2::controls`].
    pub controls: BTreeMap<String, ControlSetting>,
}

/// One value of `[source.controls]`: `false`, `250`, or a menu item's name.
#[derive(Clone, Debug, PartialEq, Eq, Deserialize)]
#[serde(untagged)]
pub enum ControlSetting {
    Bool(bool),
    Int(i64),
    Name(String),
}

impl std::fmt::Display for ControlSetting {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ControlSetting::Bool(b) => write!(f, "{b}"),
            ControlSetting::Int(i) => write!(f, "{i}"),
            ControlSetting::Name(n) => write!(f, "\"{n}\""),
        }
    }
}

impl Default for V4l2Config {
    fn default() -> Self {
        Self {
            device: PathBuf::from("/dev/video0"),
            width_px: 1920,
            height_px: 1080,
            fps: 30.0,
            pixel_format: "auto".to_string(),
            buffers: 4,
            controls: BTreeMap::new(),
        }
    }
}

/// How RTSP carries the stream.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    /// RTP interleaved in the RTSP TCP connection: no loss, passes NAT and firewalls.
    #[default]
    Tcp,
    /// RTP over UDP: lower latency on a clean network, but a lost packet damages a frame.
    Udp,
}

/// A network camera: `url` (or `url_file`), decoded by ffmpeg to grey frames.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StreamConfig {
    /// `rtsp://[user@]host[:port]/path`, `http(s)://...` (MJPEG) or anything ffmpeg opens.
    /// Kept as a secret: it may hold a password (better: `password_file`).
    #[serde(default)]
    pub url: Option<crate::secret::Secret>,
    /// A file whose first line is the URL (e.g. a systemd credential), instead of `url`.
    #[serde(default)]
    pub url_file: Option<PathBuf>,
    /// A file whose first line is the password for the URL's user (`rtsp://user@host/...`).
    #[serde(default)]
    pub password_file: Option<PathBuf>,
    /// RTSP transport: `tcp` (default) or `udp`.
    #[serde(default)]
    pub transport: Transport,
    /// How long ffmpeg waits for the camera to connect or send, s (1 to 300). A stream that
    /// delivers nothing for `[pipeline] stall_timeout_s` is marked down and reopened anyway.
    #[serde(default = "default_stream_timeout_s")]
    pub timeout_s: f64,
    /// How the stream was coded: `auto` (the codec ffmpeg names once connected; unknown
    /// until then, which counts as inter-coded), or `raw`, `intra`, `inter`.
    #[serde(default = "auto_coding")]
    pub coding: String,
}

fn default_stream_timeout_s() -> f64 {
    10.0
}

impl StreamConfig {
    /// One of `url` or `url_file`, the password only for a URL with a user, the timeout's range.
    pub fn check(&self) -> Checked {
        match (&self.url, &self.url_file) {
            (Some(_), Some(_)) => {
                return Err(Problem::new(
                    "source.url_file",
                    "give either url or url_file, not both",
                ))
            }
            (None, None) => {
                return Err(Problem::new(
                    "source.url",
                    "expected the stream's URL (url = \"rtsp://user@host/path\") or url_file",
                ))
            }
            (Some(u), None) => {
                if let Err(why) = super::stream::StreamUrl::parse(u.expose()) {
                    return Err(Problem::new("source.url", why));
                }
                if self.password_file.is_some()
                    && !super::stream::StreamUrl::parse(u.expose()).is_ok_and(|p| p.has_user())
                {
                    return Err(Problem::new(
                        "source.password_file",
                        "needs a user in the URL (rtsp://user@host/path), the password goes with it",
                    ));
                }
            }
            (None, Some(_)) => {}
        }
        coding_override(&self.coding).map_err(|e| Problem::new("source.coding", e))?;
        range("source.timeout_s", self.timeout_s, 1.0, 300.0, " s")
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may panic on failure.
mod tests {
    use super::*;
    use crate::capture::Coding;

    fn source(text: &str) -> SourceConfig {
        toml::from_str(text).unwrap()
    }

    #[test]
    fn the_coding_override_is_checked_and_names_the_values() {
        assert_eq!(coding_override("auto"), Ok(None));
        assert_eq!(coding_override("inter"), Ok(Some(Coding::Inter)));
        assert_eq!(coding_override("raw"), Ok(Some(Coding::Raw)));
        assert_eq!(coding_override("intra"), Ok(Some(Coding::Intra)));
        let r = source("kind = \"replay\"\npath = \"x.mp4\"\n");
        let SourceConfig::Replay(rc) = &r else {
            panic!("{r:?}")
        };
        assert_eq!(rc.coding, "auto");
        r.check().unwrap();
        for text in [
            "kind = \"replay\"\npath = \"x.mp4\"\ncoding = \"h264\"\n",
            "kind = \"stream\"\nurl = \"rtsp://cam/1\"\ncoding = \"Inter\"\n",
        ] {
            let p = source(text).check().unwrap_err();
            assert_eq!(p.key, "source.coding", "{text}");
            assert!(
                p.message.contains("auto, raw, intra or inter"),
                "{}",
                p.message
            );
        }
        let st = source("kind = \"stream\"\nurl = \"rtsp://cam/1\"\ncoding = \"inter\"\n");
        st.check().unwrap();
        assert_eq!(crate::capture::source::expected_coding(&st), Coding::Inter);
        let st = source("kind = \"stream\"\nurl = \"rtsp://cam/1\"\n");
        assert_eq!(
            crate::capture::source::expected_coding(&st),
            Coding::Unknown
        );
        let r = source("kind = \"replay\"\npath = \"/nonexistent.mp4\"\ncoding = \"raw\"\n");
        assert_eq!(crate::capture::source::expected_coding(&r), Coding::Raw);
    }
}
