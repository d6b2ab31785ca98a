//! One alarm transition: a rule's level started firing or resolved.

use serde::{Deserialize, Serialize};

/// Severity of a rule's level.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Level {
    Warning,
    Alarm,
}

impl Level {
    pub fn name(self) -> &'static str {
        match self {
            Level::Warning => "warning",
            Level::Alarm => "alarm",
        }
    }
}

/// Which way a transition goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    /// The condition held for the rule's hold time: the level fires.
    Firing,
    /// The value stayed past the clear threshold for the clear hold time.
    Resolved,
}

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Phase::Firing => "firing",
            Phase::Resolved => "resolved",
        }
    }
}

/// What every delivery channel sends, serialised as JSON as is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// Target name, or `"source"` / `"reference"` / `"unit"` for health rules.
    pub target: String,
    /// Rule id from the config (unique per target).
    pub rule: String,
    /// Rule kind, e.g. `abs`, `component`, `peak_to_peak`, `rate`, `source_lost`.
    pub kind: String,
    pub level: Level,
    pub phase: Phase,
    /// The value that made the transition (mm, mm/s, s, frames/s: see `unit`).
    pub value: f64,
    /// The threshold crossed: the trigger threshold when firing, the clear one when resolved.
    pub threshold: f64,
    pub unit: String,
    /// When the condition started (ms since the Unix epoch).
    pub since_ms: i64,
    /// When the transition happened (ms since the Unix epoch).
    pub at_ms: i64,
    /// Stable over time for (target, rule, level): receivers group by it.
    pub fingerprint: String,
    /// Unique per transition: receivers drop duplicates by it (delivery is at-least-once).
    pub idempotency_key: String,
    /// Unit (camera computer) name from the config, for sites with many units.
    pub unit_name: String,
}
