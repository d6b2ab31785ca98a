//! The daemon's TOML config: source, targets, tracker parameters, scale, pipeline, server,
//! storage, alarm rules, webhooks and the alarm outbox.
//!
//! Unknown keys are errors. Every error names the file, the key, the line and what was
//! expected ([`ConfigError`]); `main` turns it into exit code 78. The demo config is embedded
//! ([`Config::demo`]) so `dispwatch demo` needs no file.

mod error;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;

pub use crate::capture::settings::{Pace, ReplayConfig, SourceConfig, SyntheticConfig, V4l2Config};
pub use error::{ConfigError, KeyPath, Seg};

use crate::track::{Roi, TrackError, TrackParams};

/// The text of `config/demo.toml`, compiled in.
pub const DEMO_TOML: &str = include_str!("../../config/demo.toml");

/// A whole config file, checked.
/// Target names that alarm transitions of the health rules use (`Transition::target`).
const RESERVED_TARGET_NAMES: [&str; 3] = ["source", "reference", "unit"];

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Name of this unit (camera computer) in alarms, MQTT topics and health; letters,
    /// digits, `-`, `_` and `.` only. Default: the host name.
    #[serde(default)]
    pub unit: Option<String>,
    /// Region whose motion is the camera's (shake compensation), `[x, y, w, h]` px.
    #[serde(default)]
    pub reference_roi: Option<[u32; 4]>,
    pub source: SourceConfig,
    #[serde(default)]
    pub tracker: TrackerSection,
    #[serde(default)]
    pub scale: ScaleSection,
    /// `[[target]]` entries, in order (the sample's `target` index).
    #[serde(default, rename = "target")]
    pub targets: Vec<TargetConfig>,
    #[serde(default)]
    pub pipeline: PipelineSection,
    #[serde(default)]
    pub server: ServerSection,
    #[serde(default)]
    pub storage: StorageSection,
    /// `[[alarm]]` rules (see [`crate::alarm::config`]).
    #[serde(default, rename = "alarm")]
    pub alarms: Vec<crate::alarm::config::RuleConfig>,
    /// `[[webhook]]` receivers of alarm transitions.
    #[serde(default, rename = "webhook")]
    pub webhooks: Vec<crate::alarm::config::WebhookConfig>,
    /// `[outbox]`: bound and retry backoff of undelivered alarm transitions.
    #[serde(default)]
    pub outbox: crate::alarm::config::OutboxConfig,
    /// `[mqtt]`: samples, alarms and status to a broker; absent = no MQTT output.
    #[serde(default)]
    pub mqtt: Option<crate::mqtt::MqttSection>,
}

/// One `[[target]]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetConfig {
    /// Unique, non-empty name (used in samples, logs and the API).
    pub name: String,
    /// Region of interest `[x, y, w, h]`, px in the frame.
    pub roi: [u32; 4],
}

impl TargetConfig {
    /// The region as the tracker's type.
    pub fn roi(&self) -> Roi {
        roi_of(self.roi)
    }
}

fn roi_of(r: [u32; 4]) -> Roi {
    Roi {
        x: r[0],
        y: r[1],
        w: r[2],
        h: r[3],
    }
}

/// `[tracker]`: every key maps onto the [`TrackParams`] field of the same name; missing keys
/// keep the default.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerSection {
    pub method: Option<String>,
    pub gradient: Option<String>,
    pub interp: Option<String>,
    pub features: Option<String>,
    pub smooth_sigma_px: Option<f32>,
    pub window_px: Option<u32>,
    pub max_levels: Option<u32>,
    pub max_points: Option<u32>,
    pub min_distance_px: Option<f32>,
    pub harris_k: Option<f32>,
    pub tolerance_px: Option<f32>,
    pub max_iterations: Option<u32>,
    pub min_zncc: Option<f32>,
    pub ok_zncc: Option<f32>,
    pub inlier_px: Option<f32>,
    pub min_inlier_share: Option<f32>,
    pub fb_max_px: Option<f32>,
    pub search_radius_px: Option<u32>,
    pub crosscheck_px: Option<f32>,
}

impl TrackerSection {
    /// The parameters, or the key that is wrong and why.
    pub fn params(&self) -> Result<TrackParams, (String, String)> {
        fn named<T: std::str::FromStr<Err = String>>(
            v: &Option<String>,
            key: &str,
            slot: &mut T,
        ) -> Result<(), (String, String)> {
            if let Some(s) = v {
                *slot = s
                    .parse()
                    .map_err(|e: String| (format!("tracker.{key}"), e))?;
            }
            Ok(())
        }
        let mut p = TrackParams::default();
        named(&self.method, "method", &mut p.method)?;
        named(&self.gradient, "gradient", &mut p.gradient)?;
        named(&self.interp, "interp", &mut p.interp)?;
        named(&self.features, "features", &mut p.features)?;
        macro_rules! copy {
            ($($f:ident),+) => { $(if let Some(v) = self.$f { p.$f = v; })+ };
        }
        copy!(
            smooth_sigma_px,
            window_px,
            max_levels,
            max_points,
            min_distance_px,
            harris_k,
            tolerance_px,
            max_iterations,
            min_zncc,
            ok_zncc,
            inlier_px,
            min_inlier_share,
            fb_max_px,
            search_radius_px,
            crosscheck_px
        );
        p.validate().map_err(|e| match e {
            TrackError::BadParam {
                name,
                value,
                expected,
            } => (
                format!("tracker.{name}"),
                format!("{value} is out of range, expected {expected}"),
            ),
            other => ("tracker".to_string(), other.to_string()),
        })?;
        Ok(p)
    }
}

/// `[scale]`: pixel to millimetre factors (SF = Z/f = D/d, from the calibration).
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScaleSection {
    /// Both axes, mm/px (when the per-axis keys are not given).
    pub mm_per_px: Option<f64>,
    /// Horizontal, mm/px.
    pub mm_per_px_x: Option<f64>,
    /// Vertical, mm/px.
    pub mm_per_px_y: Option<f64>,
}

impl ScaleSection {
    /// `(x, y)` mm/px, or `None` when no scale is configured (samples then carry px only).
    pub fn factors(&self) -> Option<(f64, f64)> {
        let x = self.mm_per_px_x.or(self.mm_per_px)?;
        let y = self.mm_per_px_y.or(self.mm_per_px)?;
        Some((x, y))
    }
}

/// What the ring buffer does when the tracker falls behind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DropPolicy {
    /// Evict the oldest waiting frame (a live camera: stay current, count the drop).
    #[default]
    DropOldest,
    /// Make the source wait (replays that must track every frame).
    Block,
}

impl DropPolicy {
    /// The config spelling.
    pub fn name(self) -> &'static str {
        match self {
            DropPolicy::DropOldest => "drop-oldest",
            DropPolicy::Block => "block",
        }
    }
}

/// `[pipeline]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineSection {
    /// Frames the ring buffer holds between capture and tracker (1 to 1024).
    pub ring_capacity: usize,
    /// `drop-oldest` or `block`.
    pub drop_policy: DropPolicy,
    /// Sample batches the broadcast keeps for slow subscribers (1 to 65536).
    pub broadcast_capacity: usize,
    /// A source that delivers no frame for this long is marked down and reopened, s.
    pub stall_timeout_s: f64,
    /// First retry delay after a source failure, s (doubles each failure).
    pub retry_initial_s: f64,
    /// Cap of the retry delay, s.
    pub retry_max_s: f64,
    /// Choose feature points again when a target has been lost this many frames in a row
    /// (0 = never). The displacement carries on from the target's last good value.
    pub reselect_after_lost_frames: u32,
    /// How long shutdown waits for the threads, s, before the process exits anyway.
    pub shutdown_deadline_s: f64,
    /// `SCHED_FIFO` priority of the capture and tracker threads, 1 to 99, or 0 for the
    /// default scheduler. Keeps the latency tail short on a busy unit; needs CAP_SYS_NICE
    /// or `LimitRTPRIO=` (see `systemd/dispwatch.service`).
    pub realtime_priority: u8,
}

impl Default for PipelineSection {
    fn default() -> Self {
        Self {
            ring_capacity: 8,
            drop_policy: DropPolicy::DropOldest,
            broadcast_capacity: 1024,
            stall_timeout_s: 5.0,
            retry_initial_s: 0.5,
            retry_max_s: 30.0,
            reselect_after_lost_frames: 0,
            shutdown_deadline_s: 5.0,
            realtime_priority: 0,
        }
    }
}

/// A secret from the config (the API token). Its `Debug` never shows the value, so logging
/// a config does not leak it.
#[derive(Clone, PartialEq, Eq, Deserialize)]
#[serde(transparent)]
pub struct Secret(String);

impl Secret {
    /// Wraps a value (tests, and tokens read from a file).
    pub fn new(value: impl Into<String>) -> Self {
        Self(value.into())
    }

    /// The value itself; compare it in constant time and never log it.
    pub fn expose(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Secret(***)")
    }
}

/// `[server]`: the HTTP API.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerSection {
    /// Address of the HTTP API (127.0.0.1 by default; binding elsewhere is a choice).
    pub listen: SocketAddr,
    /// Bearer token every endpoint but health requires; none = no authentication.
    pub token: Option<Secret>,
    /// File holding the token (first line, trimmed), e.g. a systemd credential
    /// (`$CREDENTIALS_DIRECTORY/dispwatch-token`). Not together with `token`.
    pub token_file: Option<PathBuf>,
    /// Open HTTP connections at most (1 to 65536); more wait to be accepted.
    pub max_connections: usize,
    /// WebSocket stream clients at most (1 to 4096); more get 503.
    pub max_ws_clients: usize,
    /// Time a request may take before it gets 503, s (WebSocket streams are not bound by it).
    pub request_timeout_s: f64,
    /// Time a client has to send a request's whole head (request line and headers), s; a
    /// client that trickles or sends nothing is disconnected then (0.1 to 3600).
    pub header_read_timeout_s: f64,
    /// A stream client behind (lagging) longer than this is closed, s.
    pub ws_max_behind_s: f64,
    /// Kernel send buffer per connection, bytes (4096 to 16777216): what a client that stops
    /// reading can hide before it counts as behind.
    pub send_buffer_bytes: u32,
    /// Origins allowed by CORS (`https://host:port`, or `*`); empty = CORS off.
    pub cors_origins: Vec<String>,
    // ---- issue #21 (branch rel2): bounds and checks owned by src/api -----------------
    /// Samples kept per target in the API's in-memory history window (100 to 10_000_000;
    /// about 56 bytes each): 36000 is 20 min at 30 fps.
    pub history_samples: usize,
}

impl Default for ServerSection {
    fn default() -> Self {
        Self {
            listen: SocketAddr::from(([127, 0, 0, 1], 8080)),
            token: None,
            token_file: None,
            max_connections: 256,
            max_ws_clients: 32,
            request_timeout_s: 10.0,
            header_read_timeout_s: 10.0,
            ws_max_behind_s: 5.0,
            send_buffer_bytes: 128 * 1024,
            cors_origins: Vec::new(),
            history_samples: 36_000,
        }
    }
}

impl ServerSection {
    /// The token in effect: `token`, or the first line of `token_file`; `None` without either.
    pub fn load_token(&self) -> Result<Option<Secret>, ConfigError> {
        if let Some(t) = &self.token {
            return Ok(Some(t.clone()));
        }
        let Some(path) = &self.token_file else {
            return Ok(None);
        };
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Unreadable {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        let token = text.lines().next().unwrap_or("").trim();
        if token.is_empty() {
            return Err(ConfigError::Unreadable {
                path: path.clone(),
                reason: "the token file is empty".into(),
            });
        }
        Ok(Some(Secret::new(token)))
    }
}

/// `[storage]`: the history on disk (`history.sqlite` in `path`).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StorageSection {
    /// Folder for history and state. Default: `$STATE_DIRECTORY` (set by systemd's
    /// StateDirectory=), else `/var/lib/dispwatch`. A leading `$TMPDIR` is the system temp
    /// folder (the demo uses `$TMPDIR/dispwatch-demo`).
    pub path: Option<PathBuf>,
    /// Keep samples on disk; `false` keeps only the in-memory window of the API.
    pub enabled: bool,
    /// Raw samples are kept this long, days (then only their minute rollups).
    pub raw_retention_days: f64,
    /// Minute rollups and alarm transitions are kept this long, days.
    pub rollup_retention_days: f64,
    /// Samples are committed at least this often, ms: a killed process loses at most this
    /// much (or `batch_max_samples`).
    pub batch_ms: u64,
    /// Samples are committed as soon as this many wait.
    pub batch_max_samples: usize,
    /// Sample batches (frames) queued between the stream and the writer; more are dropped
    /// and counted.
    pub channel_capacity: usize,
    /// Samples kept in memory while the disk is full or failing (about 200 bytes each);
    /// beyond, the oldest are dropped and counted.
    pub backlog_max_samples: usize,
    /// A failing disk is tried again this often, s.
    pub retry_s: f64,
    // ---- issue #21 (branch rel2): memory bound owned by src/store ----------------------
    /// SQLite page cache per connection (writer, reader), KiB (64 to 1048576). The cache
    /// fills as the file grows and stays full: this is resident memory.
    pub cache_kib: u32,
}

impl Default for StorageSection {
    fn default() -> Self {
        Self {
            path: None,
            enabled: true,
            raw_retention_days: 7.0,
            rollup_retention_days: 3650.0,
            batch_ms: 100,
            batch_max_samples: 1000,
            channel_capacity: 4096,
            backlog_max_samples: 500_000,
            retry_s: 5.0,
            cache_kib: 2048,
        }
    }
}

impl StorageSection {
    /// The folder in effect (see `path`).
    pub fn dir(&self) -> PathBuf {
        match &self.path {
            Some(p) => match p.strip_prefix("$TMPDIR") {
                Ok(rest) => std::env::temp_dir().join(rest),
                Err(_) => p.clone(),
            },
            None => std::env::var_os("STATE_DIRECTORY")
                .filter(|v| !v.is_empty())
                // systemd passes a colon-separated list when there are several.
                .and_then(|v| {
                    v.to_str()
                        .and_then(|s| s.split(':').next())
                        .map(PathBuf::from)
                })
                .unwrap_or_else(|| PathBuf::from("/var/lib/dispwatch")),
        }
    }
}

/// Why `name` cannot be a unit name (it goes into MQTT topics and file names), if it cannot.
fn unit_name_problem(name: &str) -> Option<String> {
    if name.is_empty() || name.len() > 64 {
        return Some(format!(
            "'{name}' has {} characters, expected 1 to 64",
            name.len()
        ));
    }
    if let Some(c) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')))
    {
        return Some(format!(
            "'{name}' contains {c:?}, expected only letters, digits, '-', '_' and '.'"
        ));
    }
    None
}

impl Config {
    /// Reads and checks a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Unreadable {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// The embedded demo config (synthetic source).
    pub fn demo() -> Result<Self, ConfigError> {
        Self::parse(DEMO_TOML, "<embedded demo config>")
    }

    /// Parses and checks config text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| from_toml(text, origin, &e))?;
        cfg.check().map_err(|(key, message)| {
            let path = KeyPath::parse(&key);
            let line = error::locate(text, &path).map(|s| error::line_of(text, s.start));
            ConfigError::Invalid {
                origin: origin.to_string(),
                key,
                line,
                message,
            }
        })?;
        Ok(cfg)
    }

    /// The tracker parameters (checked by [`Config::parse`]).
    pub fn track_params(&self) -> TrackParams {
        self.tracker.params().unwrap_or_default()
    }

    /// This unit's name: `unit` from the config, else the host name, else `dispwatch`.
    pub fn unit_name(&self) -> String {
        if let Some(u) = &self.unit {
            return u.clone();
        }
        std::fs::read_to_string("/etc/hostname")
            .ok()
            .map(|h| h.trim().to_string())
            .filter(|h| unit_name_problem(h).is_none())
            .unwrap_or_else(|| "dispwatch".to_string())
    }

    /// The reference region, if any.
    pub fn reference(&self) -> Option<Roi> {
        self.reference_roi.map(roi_of)
    }

    /// Every range and cross-field rule; the error is `(key path, message)`.
    fn check(&self) -> Result<(), (String, String)> {
        fn range(key: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), (String, String)> {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err((
                    key.to_string(),
                    format!("{v} is out of range, expected {lo} to {hi}{unit}"),
                ))
            }
        }
        self.tracker.params()?;
        if let Some(m) = &self.mqtt {
            m.check()?;
        }
        if let Some(u) = &self.unit {
            if let Some(why) = unit_name_problem(u) {
                return Err(("unit".into(), why));
            }
        }
        for (key, v) in [
            ("scale.mm_per_px", self.scale.mm_per_px),
            ("scale.mm_per_px_x", self.scale.mm_per_px_x),
            ("scale.mm_per_px_y", self.scale.mm_per_px_y),
        ] {
            if let Some(v) = v {
                if !(v.is_finite() && v > 0.0 && v <= 1e6) {
                    return Err((
                        key.into(),
                        format!("{v} is out of range, expected a positive mm/px factor"),
                    ));
                }
            }
        }
        if self.targets.is_empty() {
            return Err((
                "target".into(),
                "no [[target]] given, expected at least one (name = \"...\", roi = [x, y, w, h])"
                    .into(),
            ));
        }
        if self.targets.len() > 256 {
            return Err(("target".into(), "more than 256 targets".into()));
        }
        let size = self.source.frame_size();
        let check_roi = |key: String, r: [u32; 4]| -> Result<(), (String, String)> {
            if r[2] < 8 || r[3] < 8 {
                return Err((
                    key,
                    format!(
                        "region {:?} is too small, expected width and height of at least 8 px",
                        r
                    ),
                ));
            }
            if let Some((w, h)) = size {
                if !roi_of(r).fits(w as usize, h as usize) {
                    return Err((
                        key,
                        format!("region {r:?} does not fit in the {w}x{h} frame of [source]"),
                    ));
                }
            }
            Ok(())
        };
        for (i, t) in self.targets.iter().enumerate() {
            if t.name.trim().is_empty() {
                return Err((
                    format!("target[{i}].name"),
                    "expected a non-empty name".into(),
                ));
            }
            if self.targets[..i].iter().any(|o| o.name == t.name) {
                return Err((
                    format!("target[{i}].name"),
                    format!("name '{}' is used twice, expected unique names", t.name),
                ));
            }
            if RESERVED_TARGET_NAMES.contains(&t.name.as_str()) {
                return Err((
                    format!("target[{i}].name"),
                    format!(
                        "'{}' names the health rules' transitions (source, reference, unit), expected another name",
                        t.name
                    ),
                ));
            }
            if self.mqtt.is_some() {
                let level = crate::mqtt::topics::level(&t.name);
                if let Some(o) = self.targets[..i]
                    .iter()
                    .find(|o| crate::mqtt::topics::level(&o.name) == level)
                {
                    return Err((
                        format!("target[{i}].name"),
                        format!(
                            "'{}' and '{}' share the MQTT topic level '{level}' ('/', '+', '#' become '_'), expected names that differ there",
                            o.name, t.name
                        ),
                    ));
                }
            }
            check_roi(format!("target[{i}].roi"), t.roi)?;
        }
        if let Some(r) = self.reference_roi {
            check_roi("reference_roi".into(), r)?;
        }
        crate::alarm::config::check(
            &self.alarms,
            &self.webhooks,
            &self.outbox,
            &self
                .targets
                .iter()
                .map(|t| t.name.clone())
                .collect::<Vec<_>>(),
            self.scale.factors().is_some(),
            self.reference_roi.is_some(),
        )?;
        let p = &self.pipeline;
        range(
            "pipeline.ring_capacity",
            p.ring_capacity as f64,
            1.0,
            1024.0,
            " frames",
        )?;
        range(
            "pipeline.broadcast_capacity",
            p.broadcast_capacity as f64,
            1.0,
            65536.0,
            " batches",
        )?;
        range(
            "pipeline.realtime_priority",
            p.realtime_priority as f64,
            0.0,
            crate::pipeline::priority::MAX_REALTIME_PRIORITY as f64,
            " (0 = default scheduler)",
        )?;
        range(
            "pipeline.stall_timeout_s",
            p.stall_timeout_s,
            0.01,
            3600.0,
            " s",
        )?;
        range(
            "pipeline.retry_initial_s",
            p.retry_initial_s,
            0.001,
            3600.0,
            " s",
        )?;
        range(
            "pipeline.retry_max_s",
            p.retry_max_s,
            p.retry_initial_s,
            3600.0,
            " s",
        )?;
        range(
            "pipeline.shutdown_deadline_s",
            p.shutdown_deadline_s,
            0.1,
            300.0,
            " s",
        )?;
        let srv = &self.server;
        if srv.token.is_some() && srv.token_file.is_some() {
            return Err((
                "server.token_file".into(),
                "give either token or token_file, not both".into(),
            ));
        }
        if srv
            .token
            .as_ref()
            .is_some_and(|t| t.expose().trim().is_empty())
        {
            return Err(("server.token".into(), "expected a non-empty token".into()));
        }
        range(
            "server.max_connections",
            srv.max_connections as f64,
            1.0,
            65536.0,
            " connections",
        )?;
        range(
            "server.max_ws_clients",
            srv.max_ws_clients as f64,
            1.0,
            4096.0,
            " clients",
        )?;
        range(
            "server.request_timeout_s",
            srv.request_timeout_s,
            0.1,
            3600.0,
            " s",
        )?;
        range(
            "server.header_read_timeout_s",
            srv.header_read_timeout_s,
            0.1,
            3600.0,
            " s",
        )?;
        range(
            "server.send_buffer_bytes",
            f64::from(srv.send_buffer_bytes),
            4096.0,
            16_777_216.0,
            " bytes",
        )?;
        range(
            "server.ws_max_behind_s",
            srv.ws_max_behind_s,
            0.1,
            3600.0,
            " s",
        )?;
        range(
            "server.history_samples",
            srv.history_samples as f64,
            100.0,
            10_000_000.0,
            " samples per target",
        )?;
        let st = &self.storage;
        if st.path.as_ref().is_some_and(|p| p.as_os_str().is_empty()) {
            return Err((
                "storage.path".into(),
                "expected a folder, got an empty path".into(),
            ));
        }
        range(
            "storage.raw_retention_days",
            st.raw_retention_days,
            0.001,
            36500.0,
            " days",
        )?;
        range(
            "storage.rollup_retention_days",
            st.rollup_retention_days,
            st.raw_retention_days,
            36500.0,
            " days (at least raw_retention_days)",
        )?;
        range("storage.batch_ms", st.batch_ms as f64, 1.0, 10_000.0, " ms")?;
        range(
            "storage.batch_max_samples",
            st.batch_max_samples as f64,
            1.0,
            1_000_000.0,
            " samples",
        )?;
        range(
            "storage.channel_capacity",
            st.channel_capacity as f64,
            1.0,
            1_048_576.0,
            " batches",
        )?;
        range(
            "storage.backlog_max_samples",
            st.backlog_max_samples as f64,
            1000.0,
            100_000_000.0,
            " samples",
        )?;
        range("storage.retry_s", st.retry_s, 0.01, 3600.0, " s")?;
        range(
            "storage.cache_kib",
            f64::from(st.cache_kib),
            64.0,
            1_048_576.0,
            " KiB",
        )?;
        match &self.source {
            SourceConfig::Synthetic(s) => {
                range("source.width_px", s.width_px as f64, 16.0, 8192.0, " px")?;
                range("source.height_px", s.height_px as f64, 16.0, 8192.0, " px")?;
                range("source.fps", s.fps, 0.1, 10000.0, " frames/s")?;
                range("source.amplitude_px", s.amplitude_px, 0.0, 100.0, " px")?;
                if let Some(a) = s.amplitude_mm {
                    let Some((sx, sy)) = self.scale.factors() else {
                        return Err((
                            "source.amplitude_mm".into(),
                            "needs [scale] mm_per_px (or _x and _y), or use amplitude_px".into(),
                        ));
                    };
                    range(
                        "source.amplitude_mm",
                        a / sx.min(sy),
                        0.0,
                        100.0,
                        " px after scaling",
                    )?;
                }
                range(
                    "source.frequency_hz",
                    s.frequency_hz,
                    0.0,
                    s.fps / 2.0,
                    " Hz (0 to fps/2)",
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
                )?;
            }
            SourceConfig::Replay(r) => {
                if r.path.as_os_str().is_empty() {
                    return Err((
                        "source.path".into(),
                        "expected a folder or video file".into(),
                    ));
                }
                if let Some(f) = r.fps {
                    range("source.fps", f, 0.1, 10000.0, " frames/s")?;
                }
            }
            SourceConfig::V4l2(v) => {
                range("source.width_px", v.width_px as f64, 16.0, 8192.0, " px")?;
                range("source.height_px", v.height_px as f64, 16.0, 8192.0, " px")?;
                range("source.fps", v.fps, 0.1, 1000.0, " frames/s")?;
                range("source.buffers", v.buffers as f64, 2.0, 32.0, "")?;
                crate::capture::pixel_format::FormatChoice::parse(&v.pixel_format)
                    .map_err(|e| ("source.pixel_format".to_string(), e))?;
            }
        }
        Ok(())
    }
}

/// Turns a toml/serde error into one that names the key and the line.
fn from_toml(text: &str, origin: &str, e: &toml::de::Error) -> ConfigError {
    let message = e.message().trim().to_string();
    let (mut key, mut line) = match e.span() {
        Some(span) => (
            error::key_at(text, span.clone()).to_string(),
            Some(error::line_of(text, span.start)),
        ),
        None => (String::new(), None),
    };
    // serde names unknown and missing fields but toml may only give the enclosing table's
    // span (internally tagged `[source]`): point at the field itself when it exists.
    for marker in ["unknown field `", "missing field `"] {
        if let Some(rest) = message.split(marker).nth(1) {
            if let Some(field) = rest.split('`').next() {
                let full = if key.is_empty() {
                    field.to_string()
                } else if key.ends_with(field) {
                    key.clone()
                } else {
                    format!("{key}.{field}")
                };
                if let Some(s) = error::locate(text, &KeyPath::parse(&full)) {
                    if !KeyPath::parse(&full).0.is_empty() {
                        line = Some(error::line_of(text, s.start));
                    }
                }
                key = full;
            }
        }
    }
    ConfigError::Invalid {
        origin: origin.to_string(),
        key,
        line,
        message,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = r#"
[source]
kind = "synthetic"
width_px = 640
height_px = 480

[[target]]
name = "a"
roi = [100, 100, 64, 64]
"#;

    fn err(text: &str) -> ConfigError {
        Config::parse(text, "t.toml").unwrap_err()
    }

    #[test]
    fn minimal_config_takes_defaults() {
        let c = Config::parse(BASE, "t.toml").unwrap();
        assert_eq!(c.targets.len(), 1);
        assert_eq!(c.track_params(), TrackParams::default());
        assert_eq!(c.pipeline.ring_capacity, 8);
        assert!(c.scale.factors().is_none());
    }

    #[test]
    fn unit_name_is_checked_for_topic_safety() {
        let c = Config::parse(&format!("unit = \"pier-3.cam_1\"\n{BASE}"), "t").unwrap();
        assert_eq!(c.unit_name(), "pier-3.cam_1");
        let e = err(&format!("unit = \"a/b\"\n{BASE}"));
        assert_eq!(e.key(), Some("unit"), "{e}");
        assert_eq!(e.line(), Some(1), "{e}");
        assert!(e.to_string().contains("'/'"), "{e}");
        assert!(!Config::parse(BASE, "t").unwrap().unit_name().is_empty());
    }

    #[test]
    fn target_names_that_would_collide_are_refused() {
        let second = |name: &str| {
            format!("{BASE}\n[[target]]\nname = \"{name}\"\nroi = [300, 300, 64, 64]\n")
        };
        let e = err(&second("source"));
        assert_eq!(e.key(), Some("target[1].name"), "{e}");
        assert!(e.to_string().contains("health rules"), "{e}");
        // 'a/b' and 'a_b' are one MQTT topic level, which matters only with [mqtt].
        let two = format!(
            "{BASE}\n[[target]]\nname = \"a/b\"\nroi = [300, 300, 64, 64]\n[[target]]\nname = \"a_b\"\nroi = [400, 300, 64, 64]\n"
        );
        assert!(Config::parse(&two, "t").is_ok());
        let e = err(&format!("{two}\n[mqtt]\nurl = \"mqtt://127.0.0.1:1883\"\n"));
        assert_eq!(e.key(), Some("target[2].name"), "{e}");
        assert!(e.to_string().contains("'a_b'"), "{e}");
    }

    #[test]
    fn tracker_keys_map_onto_params() {
        let c = Config::parse(
            &format!(
                "{BASE}\n[tracker]\nmethod = \"warp\"\nwindow_px = 31\ninterp = \"bicubic\"\n"
            ),
            "t",
        )
        .unwrap();
        let p = c.track_params();
        assert_eq!(p.method, crate::track::Method::Warp);
        assert_eq!(p.window_px, 31);
        assert_eq!(p.interp, crate::track::Interp::Bicubic);
    }

    #[test]
    fn unknown_key_is_named_with_line() {
        let e = err(&format!(
            "{BASE}\n[pipeline]\nring_capacity = 4\nring_size = 3\n"
        ));
        assert_eq!(e.key(), Some("pipeline.ring_size"), "{e}");
        assert_eq!(e.line(), Some(13), "{e}");
        assert!(e.to_string().contains("unknown field"), "{e}");
    }

    #[test]
    fn unknown_source_key_is_named_with_line() {
        let e = err(&BASE.replace("height_px = 480", "height_px = 480\nexposure = 3"));
        assert_eq!(e.key(), Some("source.exposure"), "{e}");
        assert_eq!(e.line(), Some(6), "{e}");
    }

    #[test]
    fn out_of_range_names_key_line_and_range() {
        let e = err(&format!("{BASE}\n[tracker]\nwindow_px = 3\n"));
        assert_eq!(e.key(), Some("tracker.window_px"));
        assert_eq!(e.line(), Some(12));
        assert!(e.to_string().contains("5 to 101"), "{e}");
        let e = err(&BASE.replace("[100, 100, 64, 64]", "[600, 100, 64, 64]"));
        assert_eq!(e.key(), Some("target[0].roi"));
        assert_eq!(e.line(), Some(9));
        assert!(e.to_string().contains("640x480"), "{e}");
    }

    #[test]
    fn wrong_type_and_bad_names_are_explained() {
        let e = err(&format!("{BASE}\n[pipeline]\nring_capacity = \"big\"\n"));
        assert_eq!(e.key(), Some("pipeline.ring_capacity"), "{e}");
        assert_eq!(e.line(), Some(12));
        let e = err(&format!("{BASE}\n[tracker]\nmethod = \"fast\"\n"));
        assert_eq!(e.key(), Some("tracker.method"));
        assert!(e.to_string().contains("pyramid-warp"), "{e}");
        let e = err(&BASE.replace("synthetic", "webcam"));
        assert!(e.to_string().contains("v4l2"), "{e}");
        assert_eq!(e.line(), Some(3), "{e}");
        let e = err(&format!("{BASE}\n[pipeline]\ndrop_policy = \"newest\"\n"));
        assert!(e.to_string().contains("drop-oldest"), "{e}");
    }

    #[test]
    fn targets_are_required_and_unique() {
        let e = err("[source]\nkind = \"synthetic\"\n");
        assert_eq!(e.key(), Some("target"));
        let e = err(&format!(
            "{BASE}\n[[target]]\nname = \"a\"\nroi = [0, 0, 16, 16]\n"
        ));
        assert_eq!(e.key(), Some("target[1].name"));
        assert_eq!(e.line(), Some(12));
    }

    #[test]
    fn demo_config_is_valid() {
        let c = Config::demo().unwrap();
        assert_eq!(c.source.kind(), "synthetic");
        assert!(c.targets.len() >= 2);
    }

    #[test]
    fn storage_keys_default_and_are_checked() {
        let c = Config::parse(BASE, "t").unwrap();
        assert!(c.storage.enabled);
        assert_eq!(c.storage.batch_ms, 100);
        let c = Config::parse(
            &format!("{BASE}\n[storage]\npath = \"$TMPDIR/dw\"\nraw_retention_days = 2\n"),
            "t",
        )
        .unwrap();
        assert_eq!(c.storage.dir(), std::env::temp_dir().join("dw"));
        assert_eq!(c.storage.raw_retention_days, 2.0);
        let e = err(&format!("{BASE}\n[storage]\nbatch_ms = 0\n"));
        assert_eq!(e.key(), Some("storage.batch_ms"), "{e}");
        assert_eq!(e.line(), Some(12), "{e}");
        assert!(e.to_string().contains("1 to 10000 ms"), "{e}");
        let e = err(&format!(
            "{BASE}\n[storage]\nraw_retention_days = 30\nrollup_retention_days = 10\n"
        ));
        assert_eq!(e.key(), Some("storage.rollup_retention_days"), "{e}");
        assert_eq!(e.line(), Some(13), "{e}");
    }

    #[test]
    fn server_keys_token_and_limits() {
        let c = Config::parse(
            &format!("{BASE}\n[server]\ntoken = \"s3cret\"\nmax_ws_clients = 4\ncors_origins = [\"http://a\"]\n"),
            "t",
        )
        .unwrap();
        assert_eq!(c.server.max_ws_clients, 4);
        assert_eq!(c.server.load_token().unwrap().unwrap().expose(), "s3cret");
        assert!(
            !format!("{c:?}").contains("s3cret"),
            "Debug must hide the token"
        );
        let e = err(&format!(
            "{BASE}\n[server]\ntoken = \"a\"\ntoken_file = \"/x\"\n"
        ));
        assert_eq!(e.key(), Some("server.token_file"), "{e}");
        let e = err(&format!("{BASE}\n[server]\nmax_connections = 0\n"));
        assert_eq!(e.key(), Some("server.max_connections"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("tok");
        std::fs::write(&f, "  from-file  \nignored\n").unwrap();
        let s = ServerSection {
            token_file: Some(f),
            ..Default::default()
        };
        assert_eq!(s.load_token().unwrap().unwrap().expose(), "from-file");
        assert!(ServerSection::default().load_token().unwrap().is_none());
    }
}
