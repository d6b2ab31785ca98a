//! The alarm sections of the config: `[[alarm]]` rules, `[[webhook]]` receivers and
//! `[outbox]` (capacity and retry backoff). Checked by [`check`], which the config's own
//! check calls; errors are `(key path, message)` like every other config error.
//!
//! Threshold keys carry their unit, and which unit a rule takes depends on its kind:
//!
//! | kind               | value                                         | keys                           |
//! |--------------------|-----------------------------------------------|--------------------------------|
//! | `abs`              | `sqrt(dx² + dy²)`                             | `trigger_mm`/`clear_mm` or `_px` |
//! | `component`        | `dx` or `dy` (signed, see below)              | `trigger_mm`/`clear_mm` or `_px` |
//! | `peak_to_peak`     | max − min over `window_s` (of `component`, else the larger axis) | `_mm` or `_px` |
//! | `rate`             | `|p(now) − p(now − window_s)| / Δt`           | `trigger_mm_s`/`clear_mm_s` or `_px_s` |
//! | `reference_motion` | `|reference displacement|` (the camera moved) | `trigger_px`/`clear_px` or `_mm` |
//! | `frame_drop`       | frames dropped per second over `window_s`     | `trigger_per_s`/`clear_per_s`  |
//! | `source_lost`      | seconds the source has not been up (starting, down or ended) | `trigger_s`     |
//! | `frozen_frame`     | seconds the frame digest has not changed      | `trigger_s`                    |
//! | `target_lost`      | seconds the target's status has been `lost`   | `trigger_s`                    |
//! | `frequency_shift`  | `|f - baseline| / baseline`, % (see [`super::modal`]) | `trigger_percent`/`clear_percent` |
//! | `vibration_amplitude` | RMS in `band_hz` (see [`super::modal`])    | `trigger_mm`/`clear_mm` or `_px` |
//!
//! `_mm` keys need `[scale]` (a config error names the rule otherwise); `_px` keys always work.
//! A `component` rule with a negative `trigger_*` fires when the value goes *below* it and
//! clears above `clear_*` (e.g. a deck sagging: `trigger_mm = -5.0`, `clear_mm = -4.0`).
//! Duration kinds clear when the condition ends (value 0), after `clear_hold_s`.

use std::path::PathBuf;

use serde::Deserialize;

use crate::secret::Secret;
use crate::section::{Checked, Problem};

/// What a rule measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RuleKind {
    Abs,
    Component,
    PeakToPeak,
    Rate,
    ReferenceMotion,
    FrameDrop,
    SourceLost,
    FrozenFrame,
    TargetLost,
    FrequencyShift,
    VibrationAmplitude,
}

impl RuleKind {
    /// The config spelling (also `Transition::kind`).
    pub fn name(self) -> &'static str {
        match self {
            RuleKind::Abs => "abs",
            RuleKind::Component => "component",
            RuleKind::PeakToPeak => "peak_to_peak",
            RuleKind::Rate => "rate",
            RuleKind::ReferenceMotion => "reference_motion",
            RuleKind::FrameDrop => "frame_drop",
            RuleKind::SourceLost => "source_lost",
            RuleKind::FrozenFrame => "frozen_frame",
            RuleKind::TargetLost => "target_lost",
            RuleKind::FrequencyShift => "frequency_shift",
            RuleKind::VibrationAmplitude => "vibration_amplitude",
        }
    }

    /// Whether the rule reads a target's displacement (and so follows the suspect policy).
    pub fn is_displacement(self) -> bool {
        matches!(
            self,
            RuleKind::Abs | RuleKind::Component | RuleKind::PeakToPeak | RuleKind::Rate
        )
    }

    /// Whether the rule needs `target = "..."`.
    pub fn needs_target(self) -> bool {
        self.is_displacement()
            || matches!(
                self,
                RuleKind::TargetLost | RuleKind::FrequencyShift | RuleKind::VibrationAmplitude
            )
    }

    /// The target name of transitions of rules without a target.
    pub fn subject(self) -> &'static str {
        match self {
            RuleKind::SourceLost | RuleKind::FrozenFrame => "source",
            RuleKind::ReferenceMotion => "reference",
            _ => "unit",
        }
    }
}

/// Which axis a `component` (or `peak_to_peak`) rule reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Component {
    /// Horizontal, +x right.
    Dx,
    /// Vertical, +y down.
    Dy,
}

/// One level (`warning` or `alarm`) of a rule: give the pair of keys of the rule kind's unit.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LevelConfig {
    /// Fire at or beyond this displacement, mm.
    pub trigger_mm: Option<f64>,
    /// Resolve at or within this displacement, mm (nearer to zero than `trigger_mm`).
    pub clear_mm: Option<f64>,
    /// As `trigger_mm`, px.
    pub trigger_px: Option<f64>,
    /// As `clear_mm`, px.
    pub clear_px: Option<f64>,
    /// Fire at or above this rate, mm/s.
    pub trigger_mm_s: Option<f64>,
    /// Resolve at or below this rate, mm/s.
    pub clear_mm_s: Option<f64>,
    /// As `trigger_mm_s`, px/s.
    pub trigger_px_s: Option<f64>,
    /// As `clear_mm_s`, px/s.
    pub clear_px_s: Option<f64>,
    /// Fire at or above this many dropped frames per second.
    pub trigger_per_s: Option<f64>,
    /// Resolve at or below this many dropped frames per second.
    pub clear_per_s: Option<f64>,
    /// Fire once the condition (source down, frozen, target lost) has lasted this long, s.
    pub trigger_s: Option<f64>,
    /// Fire at or beyond this shift from the baseline frequency, % (`frequency_shift`).
    pub trigger_percent: Option<f64>,
    /// Resolve at or within this shift, % (below `trigger_percent`).
    pub clear_percent: Option<f64>,
}

/// One `[[alarm]]` rule.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RuleConfig {
    /// Rule id, unique per target (letters, digits, `-`, `_`, `.`).
    pub id: String,
    pub kind: RuleKind,
    /// Target name, for displacement kinds and `target_lost`.
    #[serde(default)]
    pub target: Option<String>,
    /// `dx` or `dy`: required for `component`, optional for `peak_to_peak`.
    #[serde(default)]
    pub component: Option<Component>,
    /// Sliding window, s: `peak_to_peak` (required), `rate` (default 1), `frame_drop`
    /// (default 10).
    #[serde(default)]
    pub window_s: Option<f64>,
    #[serde(default)]
    pub warning: Option<LevelConfig>,
    #[serde(default)]
    pub alarm: Option<LevelConfig>,
    /// How long the trigger condition must hold before the level fires, s.
    #[serde(default)]
    pub fire_hold_s: f64,
    /// How long the clear condition must hold before the level resolves, s.
    #[serde(default)]
    pub clear_hold_s: f64,
    /// `frequency_shift`: the mode's known frequency, Hz (or learn it with `baseline_s`).
    #[serde(default)]
    pub baseline_hz: Option<f64>,
    /// `frequency_shift`: learn the baseline as the median over the first this many seconds.
    #[serde(default)]
    pub baseline_s: Option<f64>,
    /// `frequency_shift`: the mode is the one nearest the baseline within this much of it, %
    /// (default 10).
    #[serde(default)]
    pub search_percent: Option<f64>,
    /// `vibration_amplitude` (required): the band, `[lo, hi]` Hz; `frequency_shift`: where
    /// the mode is looked for.
    #[serde(default)]
    pub band_hz: Option<[f64; 2]>,
}

/// One `[[webhook]]` receiver; each has its own queue in the outbox.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WebhookConfig {
    /// Queue name (`webhook:<name>` in the outbox); unique; letters, digits, `-`, `_`, `.`.
    pub name: String,
    /// `http://` or `https://` URL the transitions are POSTed to.
    pub url: String,
    /// Time one POST may take before it counts as failed (and is retried), s.
    #[serde(default = "default_timeout_s")]
    pub timeout_s: f64,
    /// HMAC-SHA256 key for the `X-Dispwatch-Signature` header.
    #[serde(default)]
    pub secret: Option<Secret>,
    /// File holding the secret (first line, trimmed); not together with `secret`.
    #[serde(default)]
    pub secret_file: Option<PathBuf>,
    /// Transitions of this many seconds go in one POST (0 = one transition per POST).
    #[serde(default)]
    pub group_window_s: f64,
}

fn default_timeout_s() -> f64 {
    5.0
}

/// `[outbox]`: the persistent queue of undelivered transitions.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutboxConfig {
    /// Entries kept per sink queue (1 to 1000000); when full the oldest resolved entry is
    /// dropped first, then the oldest.
    pub capacity: usize,
    /// First retry delay, s (doubled per failure, with jitter).
    pub initial_s: f64,
    /// Cap of the retry delay, s.
    pub max_s: f64,
}

impl Default for OutboxConfig {
    fn default() -> Self {
        Self {
            capacity: 10_000,
            initial_s: 1.0,
            max_s: 300.0,
        }
    }
}

/// What a level's thresholds resolve to for its rule kind.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Thresholds {
    pub trigger: f64,
    pub clear: f64,
    /// Unit of value and thresholds (`mm`, `px`, `mm/s`, `px/s`, `frames/s`, `s`).
    pub unit: &'static str,
    /// The threshold is in px while the value family also has mm (no conversion needed).
    pub in_px: bool,
}

impl LevelConfig {
    /// The keys that are set, with their values.
    fn set(&self) -> Vec<(&'static str, f64)> {
        [
            ("trigger_mm", self.trigger_mm),
            ("clear_mm", self.clear_mm),
            ("trigger_px", self.trigger_px),
            ("clear_px", self.clear_px),
            ("trigger_mm_s", self.trigger_mm_s),
            ("clear_mm_s", self.clear_mm_s),
            ("trigger_px_s", self.trigger_px_s),
            ("clear_px_s", self.clear_px_s),
            ("trigger_per_s", self.trigger_per_s),
            ("clear_per_s", self.clear_per_s),
            ("trigger_s", self.trigger_s),
            ("trigger_percent", self.trigger_percent),
            ("clear_percent", self.clear_percent),
        ]
        .into_iter()
        .filter_map(|(k, v)| v.map(|v| (k, v)))
        .collect()
    }

    /// The thresholds for `kind`, or the problem (its key relative to the level).
    pub fn thresholds(&self, kind: RuleKind, scaled: bool) -> Result<Thresholds, Problem> {
        let families: &[(&str, &str, &'static str, bool)] = match kind {
            RuleKind::Abs
            | RuleKind::Component
            | RuleKind::PeakToPeak
            | RuleKind::VibrationAmplitude => &[
                ("trigger_mm", "clear_mm", "mm", false),
                ("trigger_px", "clear_px", "px", true),
            ],
            RuleKind::Rate => &[
                ("trigger_mm_s", "clear_mm_s", "mm/s", false),
                ("trigger_px_s", "clear_px_s", "px/s", true),
            ],
            RuleKind::ReferenceMotion => &[
                ("trigger_px", "clear_px", "px", true),
                ("trigger_mm", "clear_mm", "mm", false),
            ],
            RuleKind::FrameDrop => &[("trigger_per_s", "clear_per_s", "frames/s", false)],
            RuleKind::FrequencyShift => &[("trigger_percent", "clear_percent", "%", false)],
            RuleKind::SourceLost | RuleKind::FrozenFrame | RuleKind::TargetLost => {
                &[("trigger_s", "", "s", false)]
            }
        };
        let set = self.set();
        let allowed: Vec<&str> = families
            .iter()
            .flat_map(|f| [f.0, f.1])
            .filter(|k| !k.is_empty())
            .collect();
        if let Some((k, _)) = set.iter().find(|(k, _)| !allowed.contains(k)) {
            return Err(Problem::new(
                (*k).to_string(),
                format!(
                    "not a key of a {} rule, expected {}",
                    kind.name(),
                    allowed.join(" / ")
                ),
            ));
        }
        let get = |k: &str| set.iter().find(|(n, _)| *n == k).map(|(_, v)| *v);
        let Some(&(tk, ck, unit, in_px)) = families.iter().find(|f| get(f.0).is_some()) else {
            return Err(Problem::new(
                families[0].0.to_string(),
                format!(
                    "missing, expected {} (for a {} rule)",
                    families
                        .iter()
                        .map(|f| f.0)
                        .collect::<Vec<_>>()
                        .join(" or "),
                    kind.name()
                ),
            ));
        };
        if unit.starts_with("mm") && !scaled {
            return Err(Problem::new(
                tk.to_string(),
                "needs [scale] mm_per_px (or _x and _y) to compare mm, or use the _px key"
                    .to_string(),
            ));
        }
        let trigger = get(tk).unwrap_or(0.0);
        if !trigger.is_finite() || trigger.abs() > 1e9 {
            return Err(Problem::new(
                tk.to_string(),
                format!("{trigger} is not a finite threshold"),
            ));
        }
        let signed = kind == RuleKind::Component;
        if !signed && trigger <= 0.0 {
            return Err(Problem::new(
                tk.to_string(),
                format!("{trigger} is out of range, expected a value above 0 {unit}"),
            ));
        }
        if signed && trigger == 0.0 {
            return Err(Problem::new(
                tk.to_string(),
                "0 is out of range, expected a value above or below 0 (the sign gives the direction)"
                    .to_string(),
            ));
        }
        let clear = if ck.is_empty() {
            0.0
        } else {
            let Some(c) = get(ck) else {
                return Err(Problem::new(
                    ck.to_string(),
                    format!("missing, expected a clear threshold beside {tk}"),
                ));
            };
            c
        };
        if !ck.is_empty() {
            // Clear lies between zero and the trigger (hysteresis); for a negative trigger
            // of a component rule, between the trigger and zero.
            let ok = if trigger > 0.0 {
                clear.is_finite() && (0.0..trigger).contains(&clear)
            } else {
                clear.is_finite() && clear > trigger && clear <= 0.0
            };
            if !ok {
                let range = if trigger > 0.0 {
                    format!("0 to below {trigger} {unit} ({tk})")
                } else {
                    format!("above {trigger} to 0 {unit} ({tk})")
                };
                return Err(Problem::new(
                    ck.to_string(),
                    format!("{clear} is out of range, expected {range}"),
                ));
            }
        }
        Ok(Thresholds {
            trigger,
            clear,
            unit,
            in_px,
        })
    }
}

fn name_problem(name: &str) -> Option<String> {
    if name.is_empty() || name.len() > 64 {
        return Some(format!(
            "'{name}' has {} characters, expected 1 to 64",
            name.len()
        ));
    }
    name.chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')))
        .map(|c| {
            format!("'{name}' contains {c:?}, expected only letters, digits, '-', '_' and '.'")
        })
}

fn range(key: String, v: f64, lo: f64, hi: f64, unit: &str) -> Checked {
    crate::section::range(&key, v, lo, hi, unit)
}

/// What the alarm service reads: its own sections plus the scale and the unit's name
/// (`config` builds it from a checked file).
#[derive(Clone, Debug, PartialEq)]
pub struct AlarmSettings {
    /// `[[alarm]]` rules.
    pub alarms: Vec<RuleConfig>,
    /// `[[webhook]]` receivers.
    pub webhooks: Vec<WebhookConfig>,
    /// `[outbox]`.
    pub outbox: OutboxConfig,
    /// `[scale]` factors `(x, y)` mm/px, when configured.
    pub scale: Option<(f64, f64)>,
    /// This unit's name (in every transition).
    pub unit: String,
}

/// Checks every rule, webhook and the outbox against the targets and the scale.
pub fn check(
    rules: &[RuleConfig],
    webhooks: &[WebhookConfig],
    outbox: &OutboxConfig,
    targets: &[String],
    scaled: bool,
    has_reference: bool,
) -> Checked {
    for (i, r) in rules.iter().enumerate() {
        let at = |k: &str| format!("alarm[{i}].{k}");
        if let Some(why) = name_problem(&r.id) {
            return Err(Problem::new(at("id"), why));
        }
        match (&r.target, r.kind.needs_target()) {
            (None, true) => {
                return Err(Problem::new(
                    at("target"),
                    format!(
                        "missing, a {} rule needs target = \"<name>\"",
                        r.kind.name()
                    ),
                ))
            }
            (Some(_), false) => {
                return Err(Problem::new(
                    at("target"),
                    format!(
                        "a {} rule watches the {}, expected no target",
                        r.kind.name(),
                        r.kind.subject()
                    ),
                ))
            }
            (Some(t), true) if !targets.contains(t) => {
                return Err(Problem::new(
                    at("target"),
                    format!("no [[target]] is named '{t}', expected one of {targets:?}"),
                ))
            }
            _ => {}
        }
        let subject = |r: &RuleConfig| r.target.clone().unwrap_or_else(|| r.kind.subject().into());
        if rules[..i]
            .iter()
            .any(|o| o.id == r.id && subject(o) == subject(r))
        {
            return Err(Problem::new(
                at("id"),
                format!(
                    "id '{}' is used twice for '{}', expected unique ids",
                    r.id,
                    subject(r)
                ),
            ));
        }
        if r.kind == RuleKind::ReferenceMotion && !has_reference {
            return Err(Problem::new(
                at("kind"),
                "reference_motion needs reference_roi = [x, y, w, h] at the top of the config",
            ));
        }
        match (r.kind, r.component) {
            (RuleKind::Component, None) => {
                return Err(Problem::new(
                    at("component"),
                    "missing, expected \"dx\" or \"dy\"",
                ))
            }
            (RuleKind::Component | RuleKind::PeakToPeak, _) | (_, None) => {}
            (k, Some(_)) => {
                return Err(Problem::new(
                    at("component"),
                    format!("a {} rule has no component, expected none", k.name()),
                ))
            }
        }
        match (r.kind, r.window_s) {
            (RuleKind::PeakToPeak, None) => {
                return Err(Problem::new(
                    at("window_s"),
                    "missing, expected 0.1 to 3600 s",
                ))
            }
            (RuleKind::PeakToPeak | RuleKind::Rate | RuleKind::FrameDrop, Some(w)) => {
                range(at("window_s"), w, 0.1, 3600.0, " s")?
            }
            (_, None) => {}
            (k, Some(_)) => {
                return Err(Problem::new(
                    at("window_s"),
                    format!("a {} rule has no window, expected none", k.name()),
                ))
            }
        }
        super::modal::check_rule(i, r)?;
        range(at("fire_hold_s"), r.fire_hold_s, 0.0, 86_400.0, " s")?;
        range(at("clear_hold_s"), r.clear_hold_s, 0.0, 86_400.0, " s")?;
        if r.warning.is_none() && r.alarm.is_none() {
            return Err(Problem::new(
                at("alarm"),
                "missing, expected a warning and/or an alarm level, e.g. alarm = { trigger_mm = 5.0, clear_mm = 4.0 }",
            ));
        }
        let mut found = Vec::new();
        for (name, lvl) in [("warning", &r.warning), ("alarm", &r.alarm)] {
            if let Some(l) = lvl {
                let t = l
                    .thresholds(r.kind, scaled)
                    .map_err(|p| Problem::new(at(&format!("{name}.{}", p.key)), p.message))?;
                found.push(t);
            }
        }
        if let [w, a] = found[..] {
            if w.unit != a.unit || w.trigger.signum() != a.trigger.signum() {
                return Err(Problem::new(
                    at("alarm"),
                    "warning and alarm must use the same unit and direction",
                ));
            }
            if w.trigger.abs() > a.trigger.abs() {
                return Err(Problem::new(
                    at("warning"),
                    format!(
                        "warning triggers at {} {}, beyond the alarm's {}: expected warning nearer to zero",
                        w.trigger, w.unit, a.trigger
                    ),
                ));
            }
        }
    }
    for (i, w) in webhooks.iter().enumerate() {
        let at = |k: &str| format!("webhook[{i}].{k}");
        if let Some(why) = name_problem(&w.name) {
            return Err(Problem::new(at("name"), why));
        }
        if webhooks[..i].iter().any(|o| o.name == w.name) {
            return Err(Problem::new(
                at("name"),
                format!("name '{}' is used twice, expected unique names", w.name),
            ));
        }
        let scheme_ok = w.url.starts_with("http://") || w.url.starts_with("https://");
        if !scheme_ok || w.url.len() < 10 {
            return Err(Problem::new(
                at("url"),
                format!("'{}' is not an http:// or https:// URL", w.url),
            ));
        }
        range(at("timeout_s"), w.timeout_s, 0.05, 600.0, " s")?;
        range(at("group_window_s"), w.group_window_s, 0.0, 3600.0, " s")?;
        if w.secret.is_some() && w.secret_file.is_some() {
            return Err(Problem::new(
                at("secret_file"),
                "give either secret or secret_file, not both",
            ));
        }
        if w.secret.as_ref().is_some_and(|s| s.expose().is_empty()) {
            return Err(Problem::new(at("secret"), "expected a non-empty secret"));
        }
    }
    range(
        "outbox.capacity".into(),
        outbox.capacity as f64,
        1.0,
        1_000_000.0,
        " entries",
    )?;
    range(
        "outbox.initial_s".into(),
        outbox.initial_s,
        0.001,
        3600.0,
        " s",
    )?;
    range(
        "outbox.max_s".into(),
        outbox.max_s,
        outbox.initial_s,
        86_400.0,
        " s (at least initial_s)",
    )?;
    Ok(())
}

impl WebhookConfig {
    /// The secret in effect: `secret`, or the first line of `secret_file`.
    pub fn load_secret(&self) -> Result<Option<Secret>, std::io::Error> {
        if let Some(s) = &self.secret {
            return Ok(Some(s.clone()));
        }
        let Some(path) = &self.secret_file else {
            return Ok(None);
        };
        let text = std::fs::read_to_string(path)?;
        let s = text.lines().next().unwrap_or("").trim();
        if s.is_empty() {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{}: the secret file is empty", path.display()),
            ));
        }
        Ok(Some(Secret::new(s)))
    }
}

#[cfg(test)]
#[path = "config_tests.rs"]
mod tests;
