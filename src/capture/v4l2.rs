//! V4L2 cameras. The device code (memory-mapped streaming through the `v4l` crate, driver
//! timestamps) needs the `v4l2` cargo feature, because `v4l` runs bindgen and needs libclang
//! at build time. Format choice and conversion live in [`super::pixel_format`] and are always
//! compiled and tested; without the feature the source reports itself down with the reason.

use std::time::Duration;

use super::settings::V4l2Config;
use super::source::{CapturedFrame, FrameSource, SourceError, SourceInfo};

pub mod controls;
#[cfg(feature = "v4l2")]
mod device;
pub mod probe;
// The device's decisions, behind a seam: compiled and tested in every build.
#[cfg_attr(not(feature = "v4l2"), allow(dead_code))]
mod driver;

#[cfg(feature = "v4l2")]
pub use device::{probe_device, V4l2Source};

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

/// Device nodes `/dev/video*` present on this machine, in number order.
pub fn video_devices() -> Vec<std::path::PathBuf> {
    video_devices_in(std::path::Path::new("/dev"))
}

/// The `video<N>` entries of `dir`, in number order (`video2` before `video10`); other
/// names (`vbi0`, `media0`, `video`, `videodev`) are left out. An unreadable `dir` has none.
fn video_devices_in(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let number = |p: &std::path::Path| -> Option<u32> {
        let digits = p.file_name()?.to_str()?.strip_prefix("video")?;
        // `parse` alone would take "+1".
        if digits.bytes().all(|b| b.is_ascii_digit()) {
            digits.parse().ok()
        } else {
            None
        }
    };
    let mut v: Vec<(u32, std::path::PathBuf)> = std::fs::read_dir(dir)
        .map(|d| {
            d.filter_map(|e| e.ok().map(|e| e.path()))
                .filter_map(|p| number(&p).map(|n| (n, p)))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v.into_iter().map(|(_, p)| p).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_listing_names_only_video_nodes_in_number_order() {
        let dir = tempfile::tempdir().unwrap();
        for n in [
            "video10", "video2", "video0", "vbi0", "media0", "video", "videodev", "video+1",
        ] {
            std::fs::write(dir.path().join(n), "").unwrap();
        }
        let got = video_devices_in(dir.path());
        let want: Vec<_> = ["video0", "video2", "video10"]
            .map(|n| dir.path().join(n))
            .into();
        assert_eq!(got, want);
        assert!(video_devices_in(&dir.path().join("missing")).is_empty());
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
