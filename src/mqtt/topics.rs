//! Topic names: `<prefix>/<unit>/<target>/sample|latest|alarm` and `<prefix>/<unit>/status`.
//!
//! The unit name is checked by the config (letters, digits, `-`, `_`, `.`); target names are
//! free text, so the characters MQTT gives a meaning in topic names (`/` separates levels,
//! `+` and `#` are wildcards, NUL is forbidden) become `_` in the target's topic level.
//! Subscribers can then rely on `<prefix>/+/+/sample` matching every sample topic.

use std::borrow::Cow;

/// Why `prefix` cannot be the first topic level(s), if it cannot.
pub fn check_prefix(prefix: &str) -> Result<(), String> {
    if prefix.is_empty() || prefix.len() > 200 {
        return Err(format!(
            "'{prefix}' has {} characters, expected 1 to 200",
            prefix.len()
        ));
    }
    if let Some(c) = prefix.chars().find(|c| matches!(c, '+' | '#' | '\0')) {
        return Err(format!(
            "'{prefix}' contains {c:?}, expected no MQTT wildcard ('+', '#') or NUL"
        ));
    }
    if prefix.starts_with('$') {
        return Err(format!(
            "'{prefix}' starts with '$', which brokers reserve for their own topics"
        ));
    }
    if prefix.split('/').any(str::is_empty) {
        return Err(format!(
            "'{prefix}' has an empty level, expected levels like 'site/bridge-7' (no leading, trailing or double '/')"
        ));
    }
    Ok(())
}

/// One topic level from a free-text name: `/`, `+`, `#` and NUL become `_`.
pub fn level(name: &str) -> Cow<'_, str> {
    if name.contains(['/', '+', '#', '\0']) {
        Cow::Owned(name.replace(['/', '+', '#', '\0'], "_"))
    } else {
        Cow::Borrowed(name)
    }
}

/// The topics of one unit.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Topics {
    /// `<prefix>/<unit>`.
    base: String,
}

impl Topics {
    /// `prefix` as checked by [`check_prefix`], `unit` as checked by the config.
    pub fn new(prefix: &str, unit: &str) -> Self {
        Self {
            base: format!("{prefix}/{}", level(unit)),
        }
    }

    /// Every sample of the target (decimated to `sample_rate_hz`).
    pub fn sample(&self, target: &str) -> String {
        format!("{}/{}/sample", self.base, level(target))
    }

    /// The target's newest sample, retained (at `latest_rate_hz`).
    pub fn latest(&self, target: &str) -> String {
        format!("{}/{}/latest", self.base, level(target))
    }

    /// Alarm transitions of the target (or of `source`, `reference`, `unit` for health rules).
    pub fn alarm(&self, target: &str) -> String {
        format!("{}/{}/alarm", self.base, level(target))
    }

    /// The target's vibration modes after each update, retained.
    pub fn modes(&self, target: &str) -> String {
        format!("{}/{}/modes", self.base, level(target))
    }

    /// The unit's health, retained; the last will sets it offline.
    pub fn status(&self) -> String {
        format!("{}/status", self.base)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_follow_the_documented_layout() {
        let t = Topics::new("site/bridge-7", "pier3-east");
        assert_eq!(
            t.sample("midspan"),
            "site/bridge-7/pier3-east/midspan/sample"
        );
        assert_eq!(
            t.latest("midspan"),
            "site/bridge-7/pier3-east/midspan/latest"
        );
        assert_eq!(t.alarm("source"), "site/bridge-7/pier3-east/source/alarm");
        assert_eq!(t.status(), "site/bridge-7/pier3-east/status");
    }

    #[test]
    fn target_names_cannot_add_levels_or_wildcards() {
        let t = Topics::new("dispwatch", "u");
        assert_eq!(t.sample("a/b+c#d"), "dispwatch/u/a_b_c_d/sample");
        assert!(matches!(level("plain"), Cow::Borrowed("plain")));
    }

    #[test]
    fn prefixes_are_checked() {
        assert!(check_prefix("dispwatch").is_ok());
        assert!(check_prefix("site/bridge-7").is_ok());
        assert!(check_prefix("a/#").unwrap_err().contains("'#'"));
        assert!(check_prefix("a/+/b").unwrap_err().contains("'+'"));
        assert!(check_prefix("$SYS").unwrap_err().contains("'$'"));
        assert!(check_prefix("/a").unwrap_err().contains("empty level"));
        assert!(check_prefix("a//b").unwrap_err().contains("empty level"));
        assert!(check_prefix("a/").unwrap_err().contains("empty level"));
        assert!(check_prefix("").is_err());
    }
}
