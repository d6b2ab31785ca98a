//! No input a user can write panics the config loader or the query parsers (issue #8): the
//! property-test counterpart of the cargo-fuzz targets in `fuzz/` (which need nightly), run in
//! CI. Inputs are arbitrary text, and near-valid configs: the example configs with random
//! lines replaced, removed or spliced in from keys the loader knows and values that sit at
//! or beyond their edges.

#![allow(clippy::unwrap_used)]

use dispwatch::api::query::{history_params, stream_params};
use dispwatch::config::Config;
use proptest::prelude::*;

const EXAMPLES: &[&str] = &[
    include_str!("../config/demo.toml"),
    include_str!("../config/replay.toml"),
    include_str!("../config/v4l2-camera.toml"),
];

/// Keys of every section (also misplaced: a key in the wrong section must be an error).
const KEYS: &[&str] = &[
    "kind",
    "width_px",
    "height_px",
    "fps",
    "pace",
    "amplitude_px",
    "amplitude_mm",
    "frequency_hz",
    "direction_deg",
    "phase_step_deg",
    "shake_px",
    "noise_sigma",
    "seed",
    "path",
    "loop",
    "device",
    "pixel_format",
    "mm_per_px",
    "name",
    "roi",
    "reference_roi",
    "unit",
    "method",
    "interp",
    "window_px",
    "ring_capacity",
    "drop_policy",
    "broadcast_capacity",
    "stall_timeout_s",
    "retry_initial_s",
    "retry_max_s",
    "reselect_after_lost_frames",
    "shutdown_deadline_s",
    "realtime_priority",
    "listen",
    "token",
    "token_file",
    "max_connections",
    "max_ws_clients",
    "request_timeout_s",
    "header_read_timeout_s",
    "ws_max_behind_s",
    "send_buffer_bytes",
    "cors_origins",
];

const VALUES: &[&str] = &[
    "0",
    "-1",
    "1",
    "-0.0",
    "1e400",
    "-1e400",
    "nan",
    "inf",
    "-inf",
    "18446744073709551616",
    "9223372036854775807",
    "-9223372036854775808",
    "4294967296",
    "0.000001",
    "\"\"",
    "\"x\"",
    "\"../../etc/passwd\"",
    "\"\u{1F600}\"",
    "\"127.0.0.1:0\"",
    "\"[::1]:99999\"",
    "[]",
    "[0, 0, 0, 0]",
    "[4294967295, 4294967295, 4294967295, 4294967295]",
    "[-1, 2, 3, 4]",
    "[1, 2]",
    "{}",
    "{ a = 1 }",
    "true",
    "false",
    "1979-05-27T07:32:00Z",
    "\"drop-oldest\"",
    "\"block\"",
    "\"fast\"",
    "\"synthetic\"",
    "\"replay\"",
    "\"v4l2\"",
];

const HEADERS: &[&str] = &[
    "[source]",
    "[scale]",
    "[[target]]",
    "[tracker]",
    "[pipeline]",
    "[server]",
    "[alarms]",
    "[storage]",
    "[mqtt]",
    "[source.extra]",
    "[[source]]",
    "[target]",
];

#[derive(Clone, Debug)]
enum Edit {
    Replace(usize, String),
    Remove(usize),
    Insert(usize, String),
}

fn line() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => (proptest::sample::select(KEYS), proptest::sample::select(VALUES))
            .prop_map(|(k, v)| format!("{k} = {v}")),
        1 => proptest::sample::select(HEADERS).prop_map(str::to_string),
        1 => ".{0,40}",
    ]
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (0usize..200, line()).prop_map(|(i, l)| Edit::Replace(i, l)),
        (0usize..200).prop_map(Edit::Remove),
        (0usize..200, line()).prop_map(|(i, l)| Edit::Insert(i, l)),
    ]
}

fn apply(base: &str, edits: &[Edit]) -> String {
    let mut lines: Vec<String> = base.lines().map(str::to_string).collect();
    for e in edits {
        let n = lines.len().max(1);
        match e {
            Edit::Replace(i, l) if !lines.is_empty() => lines[i % n] = l.clone(),
            Edit::Remove(i) if !lines.is_empty() => {
                lines.remove(i % n);
            }
            Edit::Insert(i, l) => lines.insert(i % (lines.len() + 1), l.clone()),
            _ => {}
        }
    }
    lines.join("\n")
}

fn check(text: &str) {
    if let Err(e) = Config::parse(text, "prop") {
        // Every error says something (key, line or the TOML problem).
        assert!(!e.to_string().trim().is_empty());
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_text_never_panics_the_config_loader(text in "\\PC{0,400}") {
        check(&text);
    }

    #[test]
    fn arbitrary_bytes_as_lossy_utf8_never_panic_the_config_loader(
        bytes in proptest::collection::vec(any::<u8>(), 0..400)
    ) {
        check(&String::from_utf8_lossy(&bytes));
    }

    #[test]
    fn near_valid_configs_never_panic_the_config_loader(
        base in proptest::sample::select(EXAMPLES),
        edits in proptest::collection::vec(edit(), 1..6),
    ) {
        check(&apply(base, &edits));
    }

    #[test]
    fn arbitrary_query_strings_never_panic_the_parsers(q in "\\PC{0,300}") {
        let _ = history_params(Some(&q));
        let _ = stream_params(Some(&q));
    }

    #[test]
    fn structured_query_strings_never_panic_and_errors_name_a_parameter(
        pairs in proptest::collection::vec(
            (
                proptest::sample::select(&["from", "to", "max_points", "hz", "targets", "token", "x", "%66rom", ""][..]),
                proptest::sample::select(&["", "0", "-1", "4", "100000", "100001", "1e3", "nan", "inf",
                    "99999999999999999999", "-9223372036854775808", "%", "%zz", "%41", "+", "a,b,,", "\u{e9}"][..]),
            ),
            0..6,
        )
    ) {
        let q = pairs.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>().join("&");
        if let Err(e) = history_params(Some(&q)) {
            prop_assert!(e.message.contains(&e.parameter), "{}", e.message);
        }
        if let Err(e) = stream_params(Some(&q)) {
            prop_assert!(e.message.contains(&e.parameter), "{}", e.message);
        }
    }
}

#[test]
fn the_unedited_examples_parse() {
    for text in EXAMPLES {
        Config::parse(text, "example").unwrap();
    }
}
