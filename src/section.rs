//! What every config section's own `check()` returns: a [`Problem`] naming the key and what is
//! wrong. A leaf, so each module can own and check its section (`capture::settings`,
//! `pipeline::settings`, `api::settings`, `store::settings`, `alarm::config`, `mqtt::config`)
//! while `config` only parses, keeps the spans and turns a problem into an error with a line.

use std::ops::Range;

/// One thing wrong in a config section.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("key `{key}`: {message}")]
pub struct Problem {
    /// Full dotted key path from the top of the file, e.g. `server.max_connections` or
    /// `alarm[2].target`: the innermost key to edit.
    pub key: String,
    /// What is wrong and what was expected.
    pub message: String,
    /// Byte range in the config text when the check knows it; `None` lets `config` locate
    /// `key` in the text (the usual case: sections see values, not text).
    pub span: Option<Range<usize>>,
}

impl Problem {
    /// A problem at `key`.
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            message: message.into(),
            span: None,
        }
    }

    /// The same problem with `prefix.` in front of its key (keys relative to a sub-table).
    pub fn within(mut self, prefix: &str) -> Self {
        self.key = if self.key.is_empty() {
            prefix.to_string()
        } else {
            format!("{prefix}.{}", self.key)
        };
        self
    }
}

/// What a section's `check()` returns.
pub type Checked = Result<(), Problem>;

/// `v` must be finite and within `lo..=hi`; the message names the range and `unit` (with its
/// leading space, e.g. `" s"`).
pub fn range(key: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Checked {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(Problem::new(
            key,
            format!("{v} is out of range, expected {lo} to {hi}{unit}"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_names_key_value_and_bounds() {
        assert!(range("a.b", 2.0, 1.0, 3.0, " s").is_ok());
        let p = range("a.b", 0.0, 1.0, 3.0, " s").unwrap_err();
        assert_eq!(p.key, "a.b");
        assert_eq!(p.message, "0 is out of range, expected 1 to 3 s");
        assert!(range("a.b", f64::NAN, 1.0, 3.0, "").is_err());
        assert_eq!(Problem::new("x", "m").within("t").key, "t.x");
    }
}
