//! The daemon's TOML config: one struct of sections, each owned and checked by the module that
//! reads it (`[source]` capture, `[pipeline]` `[tracker]` `[scale]` `[[target]]` pipeline,
//! `[server]` api, `[storage]` store, `[[alarm]]` `[[webhook]]` `[outbox]` alarm, `[mqtt]`
//! mqtt). This module parses, keeps the spans, and checks only the rules that cross sections
//! (a region fits the frame, target names against MQTT topic levels and the health rules,
//! `_mm` keys need a scale, alarm targets exist).
//!
//! Unknown keys are errors. Every error names the file, the innermost key, its line and what
//! was expected ([`ConfigError`]); `main` turns it into exit code 78. The demo config is
//! embedded ([`Config::demo`]) so `dispwatch demo` needs no file.

pub mod edit;
mod error;

use std::path::Path;

use serde::Deserialize;

pub use crate::alarm::config::{AlarmSettings, OutboxConfig, RuleConfig, WebhookConfig};
pub use crate::api::settings::ServerSection;
pub use crate::capture::settings::{Pace, ReplayConfig, SourceConfig, SyntheticConfig, V4l2Config};
pub use crate::mqtt::MqttSection;
pub use crate::pipeline::settings::{
    DropPolicy, PipelineSection, ReferenceConfig, ScaleSection, Settings, TargetConfig,
    TrackerSection,
};
pub use crate::secret::Secret;
pub use crate::section::Problem;
pub use crate::store::settings::StorageSection;
pub use crate::vibration::settings::VibrationSection;
pub use error::{ConfigError, KeyPath, Seg};

use crate::pipeline::settings::roi_of;
use crate::track::{Roi, TrackParams};

/// The text of `config/demo.toml`, compiled in.
pub const DEMO_TOML: &str = include_str!("../../config/demo.toml");

/// Target names that alarm transitions of the health rules use (`Transition::target`).
const RESERVED_TARGET_NAMES: [&str; 3] = ["source", "reference", "unit"];

/// A whole config file, checked.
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
    /// `[[reference]]` entries: several regions on the static scene (roll, zoom and shift
    /// of the camera are fitted to all of them). Not together with `reference_roi`.
    #[serde(default, rename = "reference")]
    pub references: Vec<ReferenceConfig>,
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
    pub alarms: Vec<RuleConfig>,
    /// `[[webhook]]` receivers of alarm transitions.
    #[serde(default, rename = "webhook")]
    pub webhooks: Vec<WebhookConfig>,
    /// `[outbox]`: bound and retry backoff of undelivered alarm transitions.
    #[serde(default)]
    pub outbox: OutboxConfig,
    /// `[mqtt]`: samples, alarms and status to a broker; absent = no MQTT output.
    #[serde(default)]
    pub mqtt: Option<MqttSection>,
    /// `[vibration]`: live spectra and modes per target (off by default).
    #[serde(default)]
    pub vibration: VibrationSection,
    /// `[distortion]` at the top level, as `dispwatch calibrate --out` writes it: a
    /// calibration file pasted into the config works. Moved into [`ScaleSection::distortion`]
    /// by [`Config::parse`] (so this is always `None` after it).
    #[serde(default, rename = "distortion")]
    top_distortion: Option<crate::calib::Distortion>,
    /// `[plane]` at the top level, likewise moved into [`ScaleSection::plane`].
    #[serde(default, rename = "plane")]
    top_plane: Option<crate::calib::Plane>,
}

/// What the pipeline reads of a checked config.
impl From<&Config> for Settings {
    fn from(c: &Config) -> Self {
        Settings {
            source: c.source.clone(),
            targets: c.targets.clone(),
            reference_roi: c.reference_roi,
            references: c.references.clone(),
            tracker: c.tracker.clone(),
            scale: c.scale.clone(),
            pipeline: c.pipeline.clone(),
        }
    }
}

impl From<Config> for Settings {
    fn from(c: Config) -> Self {
        Settings::from(&c)
    }
}

/// What the alarm service reads of a checked config.
impl From<&Config> for AlarmSettings {
    fn from(c: &Config) -> Self {
        AlarmSettings {
            alarms: c.alarms.clone(),
            webhooks: c.webhooks.clone(),
            outbox: c.outbox.clone(),
            scale: c.scale.factors(),
            unit: c.unit_name(),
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
        let mut cfg: Config = toml::from_str(text).map_err(|e| from_toml(text, origin, &e))?;
        cfg.fold_calibration_tables()
            .map_err(|p| ConfigError::from_problem(p, text, origin))?;
        cfg.check()
            .map_err(|p| ConfigError::from_problem(p, text, origin))?;
        Ok(cfg)
    }

    /// Moves a top-level `[distortion]` / `[plane]` (a pasted `calibrate --out` file) into
    /// `[scale]`, where the daemon reads them; refuses them beside `calibration_file` or a
    /// `[scale.distortion]` / `[scale.plane]` of their own, and without the mm/px factors.
    fn fold_calibration_tables(&mut self) -> Result<(), Problem> {
        let pasted = self.top_distortion.is_some() || self.top_plane.is_some();
        if !pasted {
            return Ok(());
        }
        let name = if self.top_distortion.is_some() {
            "distortion"
        } else {
            "plane"
        };
        if let Some(path) = &self.scale.calibration_file {
            return Err(Problem::new(
                name,
                format!(
                    "[{name}] is given together with [scale] calibration_file = \"{}\": expected one or the other",
                    path.display()
                ),
            ));
        }
        if let Some(d) = self.top_distortion.take() {
            if self.scale.distortion.is_some() {
                return Err(Problem::new(
                    "distortion",
                    "given both as [distortion] and as [scale.distortion]: keep one",
                ));
            }
            self.scale.distortion = Some(d);
        }
        if let Some(p) = self.top_plane.take() {
            if self.scale.plane.is_some() {
                return Err(Problem::new(
                    "plane",
                    "given both as [plane] and as [scale.plane]: keep one",
                ));
            }
            self.scale.plane = Some(p);
        }
        if self.scale.factors().is_none() {
            return Err(Problem::new(
                name,
                format!("[{name}] needs [scale] mm_per_px (or mm_per_px_x and mm_per_px_y), as calibrate writes them"),
            ));
        }
        Ok(())
    }

    /// What the pipeline reads of this config.
    pub fn pipeline_settings(&self) -> Settings {
        Settings::from(self)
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

    /// The first reference region, if any (`reference_roi` or the first `[[reference]]`).
    pub fn reference(&self) -> Option<Roi> {
        self.reference_roi
            .or_else(|| self.references.first().map(|r| r.roi))
            .map(roi_of)
    }

    /// The keys of sections outside the pipeline that differ between `self` and `new`: a
    /// reload (SIGHUP) cannot apply them, they take effect at the next start.
    pub fn restart_only_changes(&self, new: &Config) -> Vec<&'static str> {
        let mut keys = Vec::new();
        if self.server != new.server {
            keys.push("server");
        }
        if self.storage != new.storage {
            keys.push("storage");
        }
        if self.mqtt != new.mqtt {
            keys.push("mqtt");
        }
        if self.alarms != new.alarms || self.webhooks != new.webhooks || self.outbox != new.outbox {
            keys.push("alarm");
        }
        if self.vibration != new.vibration {
            keys.push("vibration");
        }
        keys
    }

    /// Each section's own check first (so an error names the innermost key, e.g.
    /// `source.width_px` rather than a region that no longer fits), then the rules that
    /// cross sections.
    fn check(&self) -> Result<(), Problem> {
        if let Some(u) = &self.unit {
            if let Some(why) = unit_name_problem(u) {
                return Err(Problem::new("unit", why));
            }
        }
        self.source.check()?;
        self.tracker.check()?;
        self.scale.check()?;
        self.pipeline.check()?;
        self.server.check()?;
        self.storage.check()?;
        if let Some(m) = &self.mqtt {
            m.check()?;
        }
        self.vibration.check()?;
        self.check_targets()?;
        self.check_source_scale()?;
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
            self.reference().is_some(),
        )?;
        crate::alarm::modal::check_against(&self.alarms, &self.vibration)
    }

    /// Targets against each other, the health rules' names, MQTT topic levels and the frame.
    fn check_targets(&self) -> Result<(), Problem> {
        if self.targets.is_empty() {
            return Err(Problem::new(
                "target",
                "no [[target]] given, expected at least one (name = \"...\", roi = [x, y, w, h])",
            ));
        }
        if self.targets.len() > 256 {
            return Err(Problem::new("target", "more than 256 targets"));
        }
        for (i, t) in self.targets.iter().enumerate() {
            let key = format!("target[{i}].name");
            if t.name.trim().is_empty() {
                return Err(Problem::new(key, "expected a non-empty name"));
            }
            if self.targets[..i].iter().any(|o| o.name == t.name) {
                return Err(Problem::new(
                    key,
                    format!("name '{}' is used twice, expected unique names", t.name),
                ));
            }
            if RESERVED_TARGET_NAMES.contains(&t.name.as_str()) {
                return Err(Problem::new(
                    key,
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
                    return Err(Problem::new(
                        key,
                        format!(
                            "'{}' and '{}' share the MQTT topic level '{level}' ('/', '+', '#' become '_'), expected names that differ there",
                            o.name, t.name
                        ),
                    ));
                }
            }
            self.check_roi(format!("target[{i}].roi"), t.roi)?;
        }
        if let Some(r) = self.reference_roi {
            self.check_roi("reference_roi".into(), r)?;
        }
        self.check_references()
    }

    /// `[[reference]]` entries: not beside `reference_roi`, at most 16, each region like a
    /// target's (large enough, inside the frame), names non-empty when given.
    fn check_references(&self) -> Result<(), Problem> {
        if self.reference_roi.is_some() && !self.references.is_empty() {
            return Err(Problem::new(
                "reference",
                "both reference_roi and [[reference]] are given, expected one or the other (move reference_roi into a [[reference]] roi = [x, y, w, h])",
            ));
        }
        if self.references.len() > 16 {
            return Err(Problem::new(
                "reference",
                format!(
                    "{} [[reference]] entries, expected at most 16",
                    self.references.len()
                ),
            ));
        }
        for (i, r) in self.references.iter().enumerate() {
            if let Some(n) = &r.name {
                if n.trim().is_empty() {
                    return Err(Problem::new(
                        format!("reference[{i}].name"),
                        "expected a non-empty name (or no name key)",
                    ));
                }
            }
            self.check_roi(format!("reference[{i}].roi"), r.roi)?;
        }
        Ok(())
    }

    /// A region is large enough to track and fits the frame `[source]` gives.
    fn check_roi(&self, key: String, r: [u32; 4]) -> Result<(), Problem> {
        if r[2] < 8 || r[3] < 8 {
            return Err(Problem::new(
                key,
                format!("region {r:?} is too small, expected width and height of at least 8 px"),
            ));
        }
        if let Some((w, h)) = self.source.frame_size() {
            if !roi_of(r).fits(w as usize, h as usize) {
                return Err(Problem::new(
                    key,
                    format!("region {r:?} does not fit in the {w}x{h} frame of [source]"),
                ));
            }
        }
        Ok(())
    }

    /// A synthetic amplitude in mm needs `[scale]`, and is bounded in px after scaling.
    fn check_source_scale(&self) -> Result<(), Problem> {
        let SourceConfig::Synthetic(s) = &self.source else {
            return Ok(());
        };
        let Some(a) = s.amplitude_mm else {
            return Ok(());
        };
        let Some((sx, sy)) = self.scale.factors() else {
            return Err(Problem::new(
                "source.amplitude_mm",
                "needs [scale] mm_per_px (or _x and _y), or use amplitude_px",
            ));
        };
        crate::section::range(
            "source.amplitude_mm",
            a / sx.min(sy),
            0.0,
            100.0,
            " px after scaling",
        )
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
    // A bad value inside an internally tagged table (`[source]`) comes with the table's span
    // only: name the entry that holds the value serde complains about.
    for marker in ["invalid type: ", "invalid value: "] {
        let Some(rest) = message.strip_prefix(marker) else {
            continue;
        };
        let unexpected = rest.split(", expected").next().unwrap_or(rest);
        let table = KeyPath::parse(&key);
        if let Some((entry, span)) = error::entry_with_value(text, &table, unexpected) {
            key = if key.is_empty() {
                entry
            } else {
                format!("{key}.{entry}")
            };
            line = Some(error::line_of(text, span.start));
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

    /// What `dispwatch calibrate --out` writes, pasted whole into a daemon config.
    const PASTED: &str = r#"
[scale]
mm_per_px_x = 0.73
mm_per_px_y = 0.71

[distortion]
fx = 543.9
fy = 544.9
cx = 342.1
cy = 234.3
k1 = -0.31
k2 = 0.147
p1 = 0.0024
p2 = 0.0013
k3 = -0.07
"#;

    #[test]
    fn a_pasted_calibration_file_is_read_as_scale_tables() {
        let c = Config::parse(&format!("{BASE}{PASTED}"), "t.toml").unwrap();
        let d = c.scale.distortion.as_ref().unwrap();
        assert_eq!((d.fx, d.k1), (543.9, -0.31));
        assert!(c.top_distortion.is_none());
        let cal = c.scale.calibration().unwrap();
        assert!(cal.distortion.is_some());
        // Both forms at once, or no factors: refused, naming the table and its line.
        let inline = PASTED.replace("[distortion]", "[scale.distortion]");
        let both = format!(
            "{BASE}{inline}{}",
            &PASTED[PASTED.find("[distortion]").unwrap()..]
        );
        let e = err(&both);
        assert!(e.to_string().contains("keep one"), "{e}");
        assert!(Config::parse(&format!("{BASE}{inline}"), "t").is_ok());
        let bare = format!(
            "{BASE}{}",
            PASTED.replace("[scale]\nmm_per_px_x = 0.73\nmm_per_px_y = 0.71\n", "")
        );
        let e = err(&bare);
        assert_eq!(e.key(), Some("distortion"), "{e}");
        assert!(e.line().is_some(), "{e}");
        assert!(e.to_string().contains("needs [scale] mm_per_px"), "{e}");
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

    /// Issue #21 item 7: every error names the innermost key and its own line.
    #[test]
    fn a_bad_source_value_is_reported_at_its_own_key_and_line() {
        let e = err(&BASE.replace("height_px = 480", "height_px = 480\nfps = \"thirty\""));
        assert_eq!(e.key(), Some("source.fps"), "{e}");
        assert_eq!(e.line(), Some(6), "{e}");
        assert!(e.to_string().contains("\"thirty\""), "{e}");
        // The same in an array of tables and for a number of the wrong sign.
        let e = err(&BASE.replace("name = \"a\"", "name = -1"));
        assert_eq!(e.line(), Some(8), "{e}");
        assert_eq!(e.key(), Some("target[0].name"), "{e}");
    }

    #[test]
    fn a_frame_size_out_of_range_names_the_size_not_a_region() {
        let e = err(&BASE.replace("width_px = 640", "width_px = 0"));
        assert_eq!(e.key(), Some("source.width_px"), "{e}");
        assert_eq!(e.line(), Some(4), "{e}");
        assert!(e.to_string().contains("16 to 8192 px"), "{e}");
        let e = err(&BASE.replace("height_px = 480", "height_px = 9000"));
        assert_eq!(e.key(), Some("source.height_px"), "{e}");
        assert_eq!(e.line(), Some(5), "{e}");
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
