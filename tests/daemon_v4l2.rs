//! A real V4L2 camera, when there is one: skipped, with a `SKIPPED:` line, when /dev/video* is
//! absent (as on CI and these build machines; a camera is hardware, so CI does not fail on
//! it). `.ci/run` runs this file with `--features v4l2`. The format conversion, negotiation,
//! buffer and reconnect decisions are tested without a device in `capture::pixel_format` and
//! `capture::v4l2::driver` (through its `FormatControl` and `BufferQueue` seams).

#![cfg(feature = "v4l2")]
#![allow(clippy::unwrap_used)]

mod child;

use std::time::Duration;

use dispwatch::capture::v4l2::{video_devices, V4l2Source};
use dispwatch::capture::FrameSource;
use dispwatch::config::V4l2Config;

#[test]
fn a_real_camera_delivers_grey_frames_with_driver_timestamps() {
    let Some(dev) = video_devices().into_iter().next() else {
        child::skipped("needs a /dev/video* camera");
        return;
    };
    let mut src = V4l2Source::new(V4l2Config {
        device: dev.clone(),
        width_px: 640,
        height_px: 480,
        ..Default::default()
    });
    let info = match src.open() {
        Ok(i) => i,
        Err(e) => {
            child::skipped(&format!(
                "needs a camera: {} cannot be opened as a capture device: {e}",
                dev.display()
            ));
            return;
        }
    };
    let a = src.next_frame(Duration::from_secs(5)).unwrap().unwrap();
    let b = src.next_frame(Duration::from_secs(5)).unwrap().unwrap();
    assert_eq!(
        (a.frame.width(), a.frame.height()),
        (info.width, info.height)
    );
    assert!(
        b.source_time_s > a.source_time_s,
        "driver timestamps increase"
    );
    src.close();
}

#[test]
fn a_missing_device_is_an_open_error_naming_it() {
    let mut src = V4l2Source::new(V4l2Config {
        device: "/dev/video-dispwatch-missing".into(),
        ..Default::default()
    });
    let e = src.open().unwrap_err().to_string();
    assert!(
        e.contains("/dev/video-dispwatch-missing") && e.contains("no such device"),
        "{e}"
    );
}
