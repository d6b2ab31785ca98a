//! `dispwatch cameras [DEVICE]`: the V4L2 devices of this machine, or for one device its pixel
//! formats, frame sizes, rates and controls, printed as the `[source]` and
//! `[source.controls]` lines the config takes.

use std::path::PathBuf;

/// Options of `dispwatch cameras`.
#[derive(Debug, Clone, clap::Args)]
pub struct CamerasArgs {
    /// A device node (`/dev/video0`): list its formats and controls. Without it: list the
    /// devices.
    pub device: Option<PathBuf>,
}

/// What can go wrong in `cameras`.
#[derive(Debug, thiserror::Error)]
pub enum CamerasError {
    #[error("this dispwatch was built without the `v4l2` cargo feature, so it cannot read cameras; rebuild with `cargo build --release --features v4l2` (needs libclang: apt-get install libclang-dev)")]
    Unsupported,
    #[error("{path} does not exist; the video devices here are: {present}")]
    NoDevice { path: PathBuf, present: String },
    #[error("cannot read {path}: {reason}")]
    Device { path: PathBuf, reason: String },
}

impl CamerasError {
    /// True when the argument (a missing device) is at fault rather than the system.
    pub fn is_input_error(&self) -> bool {
        matches!(self, CamerasError::NoDevice { .. })
    }
}

fn present() -> String {
    let v: Vec<String> = crate::capture::v4l2::video_devices()
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    if v.is_empty() {
        "none".into()
    } else {
        v.join(", ")
    }
}

/// The listing, or why there is none.
pub fn run(args: &CamerasArgs) -> Result<String, CamerasError> {
    match &args.device {
        None => list(),
        Some(path) => {
            if !path.exists() {
                return Err(CamerasError::NoDevice {
                    path: path.clone(),
                    present: present(),
                });
            }
            one(path)
        }
    }
}

#[cfg(feature = "v4l2")]
fn list() -> Result<String, CamerasError> {
    let devices = crate::capture::v4l2::video_devices();
    if devices.is_empty() {
        return Ok("# no V4L2 devices (/dev/video*) on this machine\n".into());
    }
    let mut s = String::from(
        "# V4L2 devices; `dispwatch cameras DEVICE` lists one's formats and controls\n",
    );
    for d in devices {
        match crate::capture::v4l2::probe_device(&d) {
            Ok(p) => {
                let formats: Vec<&str> = p.formats.iter().map(|f| f.fourcc.as_str()).collect();
                let what = if formats.is_empty() {
                    "no capture formats (a metadata node)".to_string()
                } else {
                    format!("formats {}", formats.join(", "))
                };
                s += &format!("{}  # {} ({}), {what}\n", d.display(), p.card, p.driver);
            }
            Err(e) => s += &format!("{}  # cannot read: {e}\n", d.display()),
        }
    }
    Ok(s)
}

#[cfg(feature = "v4l2")]
fn one(path: &std::path::Path) -> Result<String, CamerasError> {
    let p = crate::capture::v4l2::probe_device(path).map_err(|reason| CamerasError::Device {
        path: path.to_path_buf(),
        reason,
    })?;
    Ok(crate::capture::v4l2::probe::format_probe(path, &p))
}

#[cfg(not(feature = "v4l2"))]
fn list() -> Result<String, CamerasError> {
    Err(CamerasError::Unsupported)
}

#[cfg(not(feature = "v4l2"))]
fn one(_path: &std::path::Path) -> Result<String, CamerasError> {
    Err(CamerasError::Unsupported)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_device_names_the_ones_present() {
        let e = run(&CamerasArgs {
            device: Some(PathBuf::from("/dev/video-does-not-exist")),
        })
        .unwrap_err();
        assert!(e.is_input_error());
        assert!(
            e.to_string()
                .contains("/dev/video-does-not-exist does not exist"),
            "{e}"
        );
    }

    #[cfg(not(feature = "v4l2"))]
    #[test]
    fn without_the_feature_it_says_how_to_build_with_it() {
        let e = run(&CamerasArgs { device: None }).unwrap_err();
        assert!(!e.is_input_error());
        assert!(e.to_string().contains("--features v4l2"), "{e}");
    }
}
