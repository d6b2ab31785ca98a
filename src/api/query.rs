//! The query strings of the API, parsed and checked without axum, so every message names the
//! parameter, echoes (a bounded prefix of) the value and says what was expected, and so the
//! parsers can be fuzzed (`fuzz/fuzz_targets/query_parse.rs`) and property-tested. They never
//! panic, whatever the input.

use super::auth::percent_decode;

/// Default and largest `max_points` of a history query.
pub const HISTORY_DEFAULT_POINTS: usize = 1000;
pub const HISTORY_MAX_POINTS: usize = 100_000;
/// Smallest `max_points` (one bucket keeps up to four extremes).
pub const HISTORY_MIN_POINTS: usize = 4;
/// Largest `hz` of a stream query, messages/s per target.
pub const STREAM_MAX_HZ: f64 = 1000.0;
/// Smallest `hz` of a stream query (one message per target every 1000 s). Below it the
/// period `1 / hz` is so long that it overflows a `Duration` (`hz` <= about 5e-20 panicked
/// `Duration::from_secs_f64`): such values are refused like `hz=0`.
pub const STREAM_MIN_HZ: f64 = 0.001;

/// Longest prefix of a bad value echoed back in an error, characters.
const ECHO_CHARS: usize = 40;

/// A query parameter that is missing a rule: which one and why.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct QueryError {
    /// The parameter's name as the client spelled it (decoded, bounded).
    pub parameter: String,
    /// The whole message for the client: parameter, value, what was expected.
    pub message: String,
}

fn error(parameter: &str, message: String) -> QueryError {
    QueryError {
        parameter: echo(parameter),
        message,
    }
}

/// `v`, cut to [`ECHO_CHARS`] characters so a huge value is not sent back whole.
fn echo(v: &str) -> String {
    match v.char_indices().nth(ECHO_CHARS) {
        Some((i, _)) => format!("{}...", &v[..i]),
        None => v.to_string(),
    }
}

/// `(key, value)` pairs of a query string, decoded; a key without `=` has an empty value.
fn pairs(query: Option<&str>) -> impl Iterator<Item = (String, String)> + '_ {
    query
        .unwrap_or("")
        .split('&')
        .filter(|kv| !kv.is_empty())
        .map(|kv| {
            let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
            (percent_decode(k), percent_decode(v))
        })
}

fn once<T>(slot: &mut Option<T>, key: &str, v: T) -> Result<(), QueryError> {
    if slot.is_some() {
        return Err(error(
            key,
            format!("{key} is given twice, expected it at most once"),
        ));
    }
    *slot = Some(v);
    Ok(())
}

fn epoch_ms(key: &str, v: &str) -> Result<i64, QueryError> {
    use std::num::IntErrorKind::{NegOverflow, PosOverflow};
    v.trim().parse::<i64>().map_err(|e| {
        let why = if matches!(e.kind(), PosOverflow | NegOverflow) {
            "is out of range"
        } else {
            "is not a whole number"
        };
        error(
            key,
            format!(
                "{key} '{}' {why}, expected ms since the Unix epoch ({} to {})",
                echo(v),
                i64::MIN,
                i64::MAX
            ),
        )
    })
}

/// `?from=&to=&max_points=` of `/targets/{id}/history`, checked.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HistoryParams {
    /// Earliest sample time, ms since the Unix epoch (included); `i64::MIN` when absent.
    pub from_ms: i64,
    /// Latest sample time, ms since the Unix epoch (included); `i64::MAX` when absent.
    pub to_ms: i64,
    /// At most this many points ([`HISTORY_MIN_POINTS`] to [`HISTORY_MAX_POINTS`]).
    pub max_points: usize,
}

/// Parses the raw query of a history request (`token` is accepted and ignored: auth reads
/// it). Unknown parameters are refused, so a typo does not silently return everything.
pub fn history_params(query: Option<&str>) -> Result<HistoryParams, QueryError> {
    let (mut from, mut to, mut max) = (None, None, None);
    for (k, v) in pairs(query) {
        match k.as_str() {
            "from" => once(&mut from, "from", epoch_ms("from", &v)?)?,
            "to" => once(&mut to, "to", epoch_ms("to", &v)?)?,
            "max_points" => {
                let n = v.trim().parse::<u64>().map_err(|_| {
                    error(
                        "max_points",
                        format!(
                            "max_points '{}' is not valid, expected a whole number from \
                             {HISTORY_MIN_POINTS} to {HISTORY_MAX_POINTS}",
                            echo(&v)
                        ),
                    )
                })?;
                if !(HISTORY_MIN_POINTS as u64..=HISTORY_MAX_POINTS as u64).contains(&n) {
                    return Err(error(
                        "max_points",
                        format!(
                            "max_points {n} is out of range, expected {HISTORY_MIN_POINTS} to \
                             {HISTORY_MAX_POINTS}"
                        ),
                    ));
                }
                once(&mut max, "max_points", n as usize)?
            }
            "token" => {}
            other => {
                return Err(error(
                    other,
                    format!(
                        "unknown query parameter '{}', expected from, to, max_points",
                        echo(other)
                    ),
                ))
            }
        }
    }
    let p = HistoryParams {
        from_ms: from.unwrap_or(i64::MIN),
        to_ms: to.unwrap_or(i64::MAX),
        max_points: max.unwrap_or(HISTORY_DEFAULT_POINTS),
    };
    if p.from_ms > p.to_ms {
        return Err(error(
            "from",
            format!(
                "from ({}) is after to ({}), expected from <= to (ms since the Unix epoch)",
                p.from_ms, p.to_ms
            ),
        ));
    }
    Ok(p)
}

/// `?targets=a,b&hz=` of `/stream`, checked (target names are checked against the config by
/// the handler). Other parameters are ignored, as browsers and proxies add their own.
#[derive(Clone, Debug, PartialEq)]
pub struct StreamParams {
    /// Target names asked for; `None` (absent or empty) = all.
    pub targets: Option<Vec<String>>,
    /// Most messages per second per target, [`STREAM_MIN_HZ`] to [`STREAM_MAX_HZ`];
    /// `None` = every sample.
    pub hz: Option<f64>,
}

impl StreamParams {
    /// The shortest time between two messages of one target (`1 / hz`); `None` = every
    /// sample. Never panics: `hz` was checked to lie in range, and a period that still would
    /// not fit a `Duration` is treated as "every sample" rather than trusted.
    pub fn period(&self) -> Option<std::time::Duration> {
        self.hz
            .and_then(|hz| std::time::Duration::try_from_secs_f64(1.0 / hz).ok())
    }
}

pub fn stream_params(query: Option<&str>) -> Result<StreamParams, QueryError> {
    let (mut targets, mut hz) = (None, None);
    for (k, v) in pairs(query) {
        match k.as_str() {
            "targets" => {
                let list: Vec<String> = v
                    .split(',')
                    .map(|s| s.trim().to_string())
                    .filter(|s| !s.is_empty())
                    .collect();
                once(&mut targets, "targets", list)?
            }
            "hz" => {
                let bad = || {
                    error(
                        "hz",
                        format!(
                            "hz '{}' is out of range, expected a number \
                             {STREAM_MIN_HZ} <= hz <= {STREAM_MAX_HZ}",
                            echo(&v)
                        ),
                    )
                };
                let x = v.trim().parse::<f64>().map_err(|_| bad())?;
                // Written as a positive range check, so NaN fails it too.
                if !(STREAM_MIN_HZ..=STREAM_MAX_HZ).contains(&x) {
                    return Err(bad());
                }
                once(&mut hz, "hz", x)?
            }
            _ => {}
        }
    }
    Ok(StreamParams {
        targets: targets.filter(|t: &Vec<String>| !t.is_empty()),
        hz,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn herr(q: &str) -> QueryError {
        history_params(Some(q)).unwrap_err()
    }

    #[test]
    fn history_defaults_and_values() {
        let p = history_params(None).unwrap();
        assert_eq!(
            (p.from_ms, p.to_ms, p.max_points),
            (i64::MIN, i64::MAX, 1000)
        );
        let p = history_params(Some("from=-5&to=%31%30&max_points=4&token=x")).unwrap();
        assert_eq!((p.from_ms, p.to_ms, p.max_points), (-5, 10, 4));
    }

    #[test]
    fn history_errors_name_parameter_value_and_expectation() {
        let e = herr("from=abc");
        assert_eq!(e.parameter, "from");
        assert!(
            e.message.contains("'abc'") && e.message.contains("ms since"),
            "{e}"
        );
        let e = herr("max_points=-1");
        assert_eq!(e.parameter, "max_points");
        assert!(
            e.message.contains("'-1'") && e.message.contains("4 to 100000"),
            "{e}"
        );
        let e = herr("max_points=99999999999999999999999");
        assert!(e.message.contains("4 to 100000"), "{e}");
        let e = herr("max_points=100001");
        assert!(e.message.contains("out of range"), "{e}");
        let e = herr("to=99999999999999999999");
        assert!(e.message.contains("out of range"), "{e}");
        let e = herr("from=1&from=2");
        assert!(e.message.contains("twice"), "{e}");
        let e = herr("colour=red");
        assert_eq!(e.parameter, "colour");
        let e = herr(&format!("from={}", "9".repeat(500)));
        assert!(e.message.len() < 200, "the value is not echoed whole: {e}");
        let e = herr("from=10&to=5");
        assert!(e.message.contains("after"), "{e}");
    }

    #[test]
    fn stream_values_and_errors() {
        let p = stream_params(Some("targets=a,%20b&hz=2.5&_=123")).unwrap();
        assert_eq!(p.targets, Some(vec!["a".to_string(), "b".to_string()]));
        assert_eq!(p.hz, Some(2.5));
        assert_eq!(stream_params(Some("targets=")).unwrap().targets, None);
        for bad in [
            "hz=0",
            "hz=-1",
            "hz=nan",
            "hz=inf",
            "hz=1001",
            "hz=x",
            "hz=",
            "hz=1e-300",
            "hz=5e-20",
            "hz=4.9e-324",
            "hz=-0",
            "hz=0.0009",
        ] {
            let e = stream_params(Some(bad)).unwrap_err();
            assert_eq!(e.parameter, "hz", "{bad}");
            assert!(e.message.contains("0.001 <= hz <= 1000"), "{bad}: {e}");
        }
        let p = stream_params(Some("hz=0.001")).unwrap();
        assert_eq!(p.period(), Some(std::time::Duration::from_secs(1000)));
    }

    /// Extreme floats: subnormals, the ends of the f64 range, NaN and infinities, in every
    /// spelling `str::parse::<f64>` accepts.
    fn extreme_float() -> impl proptest::strategy::Strategy<Value = String> {
        use proptest::prelude::*;
        prop_oneof![
            Just("4.9e-324".to_string()),
            Just("2.2250738585072014e-308".to_string()),
            Just("1e-300".to_string()),
            Just("-1e-300".to_string()),
            Just("1e308".to_string()),
            Just("-1e308".to_string()),
            Just("1.7976931348623157e308".to_string()),
            Just("1e309".to_string()),
            Just("NaN".to_string()),
            Just("-nan".to_string()),
            Just("inf".to_string()),
            Just("-infinity".to_string()),
            Just("-0".to_string()),
            proptest::num::f64::ANY.prop_map(|x| format!("{x:e}")),
            proptest::num::f64::ANY.prop_map(|x| format!("{x}")),
            (proptest::num::f64::POSITIVE | proptest::num::f64::SUBNORMAL)
                .prop_map(|x| format!("{x:e}")),
        ]
    }

    proptest::proptest! {
        #[test]
        fn parsers_never_panic(q in ".{0,200}") {
            let _ = history_params(Some(&q));
            let _ = stream_params(Some(&q));
        }

        /// Every `hz` is either refused or gives a period that fits a `Duration` (the
        /// handler turned `1 / hz` into one with `from_secs_f64`, which panicked).
        #[test]
        fn stream_hz_extreme_floats_never_panic(v in extreme_float()) {
            match stream_params(Some(&format!("hz={v}"))) {
                Ok(p) => {
                    let hz = p.hz.unwrap();
                    proptest::prop_assert!((STREAM_MIN_HZ..=STREAM_MAX_HZ).contains(&hz), "{v}");
                    let period = p.period().unwrap();
                    proptest::prop_assert!(period >= std::time::Duration::from_millis(1), "{v}");
                }
                Err(e) => proptest::prop_assert_eq!(e.parameter, "hz"),
            }
        }

        /// `from`/`to`/`max_points` with extreme floats: refused with a message, never a
        /// panic or a silently truncated integer.
        #[test]
        fn history_extreme_floats_are_refused(v in extreme_float()) {
            for key in ["from", "to", "max_points"] {
                let r = history_params(Some(&format!("{key}={v}")));
                if let Ok(p) = r {
                    // Only integral spellings parse ("-0", "1e308" does not).
                    proptest::prop_assert!(v.parse::<i64>().is_ok(), "{key}={v} -> {p:?}");
                }
            }
        }
    }
}
