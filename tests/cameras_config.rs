//! The camera examples in config/: the commented `[source.controls]` block of
//! `v4l2-camera.toml` is valid once uncommented, and `rtsp-camera.toml` is a stream source.
#![allow(clippy::unwrap_used)]

use dispwatch::config::{Config, SourceConfig};

fn example(name: &str) -> String {
    std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config")
            .join(name),
    )
    .unwrap()
}

#[test]
fn the_commented_controls_block_is_valid_config() {
    let text = example("v4l2-camera.toml");
    let mut inside = false;
    let mut lines = 0;
    let uncommented: String = text
        .lines()
        .map(|l| {
            if l == "# [source.controls]" {
                inside = true;
            } else if !l.starts_with("# ") {
                inside = false;
            }
            if inside {
                lines += 1;
                format!("{}\n", &l[2..])
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    assert!(lines >= 6, "{lines} lines in the block");
    let cfg = Config::parse(&uncommented, "v4l2-camera.toml uncommented").unwrap();
    let SourceConfig::V4l2(v) = &cfg.source else {
        panic!("not a v4l2 source")
    };
    for k in [
        "focus_automatic_continuous",
        "focus_absolute",
        "auto_exposure",
        "exposure_time_absolute",
    ] {
        assert!(v.controls.contains_key(k), "{k} missing: {:?}", v.controls);
    }
}

#[test]
fn the_rtsp_example_is_a_stream_with_its_password_in_a_file() {
    let cfg = Config::parse(&example("rtsp-camera.toml"), "rtsp-camera.toml").unwrap();
    let SourceConfig::Stream(s) = &cfg.source else {
        panic!("not a stream source")
    };
    assert!(s.password_file.is_some());
    assert!(
        !format!("{cfg:?}").contains("rtsp://"),
        "the URL is a secret in Debug"
    );
}
