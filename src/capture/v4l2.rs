//! V4L2 cameras. The device code (memory-mapped streaming through the `v4l` crate, driver
//! timestamps) needs the `v4l2` cargo feature, because `v4l` runs bindgen and needs libclang
//! at build time. Format choice and conversion live in [`super::pixel_format`] and are always
//! compiled and tested; without the feature the source reports itself down with the reason.

use std::time::Duration;

use super::settings::V4l2Config;
use super::source::{CapturedFrame, FrameSource, SourceError, SourceInfo};

#[cfg(feature = "v4l2")]
mod device;

#[cfg(feature = "v4l2")]
pub use device::V4l2Source;

/// The camera source of this build: the real one with the `v4l2` feature, else one that is
/// always down and says how to get the real one.
pub fn source(cfg: V4l2Config) -> Box<dyn FrameSource> {
    #[cfg(feature = "v4l2")]
    {
        Box::new(device::V4l2Source::new(cfg))
    }
    #[cfg(not(feature = "v4l2"))]
    {
        Box::new(Unavailable(cfg))
    }
}

/// A V4L2 source in a build without the `v4l2` feature.
pub struct Unavailable(pub V4l2Config);

impl FrameSource for Unavailable {
    fn describe(&self) -> String {
        format!("v4l2 {}", self.0.device.display())
    }

    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        Err(SourceError::Unsupported {
            what: self.describe(),
            reason: "dispwatch was built without the `v4l2` cargo feature; rebuild with \
                     `cargo build --release --features v4l2` (needs libclang)"
                .into(),
        })
    }

    fn next_frame(&mut self, _timeout: Duration) -> Result<Option<CapturedFrame>, SourceError> {
        self.open().map(|_| None)
    }

    fn close(&mut self) {}
}

/// Device nodes `/dev/video*` present on this machine, sorted.
pub fn video_devices() -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir("/dev")
        .map(|d| {
            d.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.file_name()
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| n.starts_with("video"))
                })
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_listing_only_names_video_nodes() {
        assert!(video_devices()
            .iter()
            .all(|p| p.to_string_lossy().starts_with("/dev/video")));
    }

    #[test]
    #[cfg(not(feature = "v4l2"))]
    fn without_the_feature_the_camera_is_down_with_the_reason() {
        let mut s = source(V4l2Config::default());
        let e = s.open().unwrap_err().to_string();
        assert!(
            e.contains("--features v4l2") && e.contains("/dev/video0"),
            "{e}"
        );
    }
}
