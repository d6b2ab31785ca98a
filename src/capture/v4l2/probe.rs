//! What `dispwatch cameras DEVICE` shows of one camera: its pixel formats with their frame
//! sizes and rates, and its controls with their current values, written as the config lines
//! they become (`[source]` and `[source.controls]`), so a user copies them. Pure: the device
//! reads are in `device.rs` ([`super::probe_device`] with the `v4l2` feature).

use std::collections::BTreeMap;
use std::path::Path;

use super::controls::{config_lines, ControlInfo};

/// One frame size of a format and the rates it runs at.
#[derive(Clone, Debug, PartialEq)]
pub struct SizeModes {
    pub width_px: u32,
    pub height_px: u32,
    /// Frames/s (from the driver's frame intervals); empty when it gives none.
    pub fps: Vec<f64>,
    /// A stepwise range rather than one size (`min..max` in `width_px`/`height_px` as the max).
    pub stepwise: Option<String>,
}

/// One pixel format.
#[derive(Clone, Debug, PartialEq)]
pub struct FormatModes {
    pub fourcc: String,
    pub description: String,
    pub sizes: Vec<SizeModes>,
}

/// Everything probed of one device.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Probe {
    pub card: String,
    pub driver: String,
    pub bus: String,
    pub formats: Vec<FormatModes>,
    pub controls: Vec<ControlInfo>,
    /// Current values by control id (missing: unreadable).
    pub values: BTreeMap<u32, i64>,
}

fn fps_list(f: &[f64]) -> String {
    if f.is_empty() {
        return "rate not listed".into();
    }
    let v: Vec<String> = f
        .iter()
        .map(|r| {
            if (r - r.round()).abs() < 1e-6 {
                format!("{}", r.round())
            } else {
                format!("{r:.3}")
            }
        })
        .collect();
    format!("{} fps", v.join(", "))
}

/// The listing of one device, as comments and config lines.
pub fn format_probe(device: &Path, p: &Probe) -> String {
    let mut s = format!(
        "# {}: {} (driver {}, {})\n# pixel formats (pixel_format), frame sizes (width_px x height_px) and rates (fps):\n",
        device.display(),
        p.card,
        p.driver,
        p.bus
    );
    for f in &p.formats {
        s += &format!("#   {} ({}):\n", f.fourcc, f.description);
        for z in &f.sizes {
            match &z.stepwise {
                Some(range) => s += &format!("#     {range}\n"),
                None => {
                    s += &format!(
                        "#     {}x{} @ {}\n",
                        z.width_px,
                        z.height_px,
                        fps_list(&z.fps)
                    )
                }
            }
        }
    }
    // The largest grey-convertible mode as a starting point: the format `auto` would choose.
    let preferred = ["GREY", "Y16 ", "YUYV", "MJPG"];
    let best = preferred.iter().find_map(|want| {
        p.formats.iter().find(|f| f.fourcc == *want).and_then(|f| {
            f.sizes
                .iter()
                .filter(|z| z.stepwise.is_none())
                .max_by_key(|z| u64::from(z.width_px) * u64::from(z.height_px))
        })
    });
    s += "\n[source]\nkind = \"v4l2\"\n";
    s += &format!("device = \"{}\"\n", device.display());
    s += "pixel_format = \"auto\"\n";
    if let Some(z) = best {
        s += &format!("width_px = {}\nheight_px = {}\n", z.width_px, z.height_px);
        if let Some(r) = z.fps.iter().copied().reduce(f64::max) {
            s += &format!("fps = {r:?}\n");
        }
    }
    s += "\n# the camera's controls with their current values; keep the ones to fix, e.g.\n# focus_automatic_continuous = false, focus_absolute = N, auto_exposure = 1 (\"Manual Mode\"),\n# exposure_time_absolute = N for measurement\n";
    s += &config_lines(&p.controls, &mut |id| p.values.get(&id).copied());
    s
}

#[cfg(test)]
mod tests {
    use super::super::controls::ControlKind;
    use super::*;

    #[test]
    fn the_listing_is_config_a_user_can_copy() {
        let p = Probe {
            card: "HD Pro Webcam C920".into(),
            driver: "uvcvideo".into(),
            bus: "usb-0000:00:14.0-1".into(),
            formats: vec![
                FormatModes {
                    fourcc: "YUYV".into(),
                    description: "YUYV 4:2:2".into(),
                    sizes: vec![
                        SizeModes {
                            width_px: 640,
                            height_px: 480,
                            fps: vec![30.0, 15.0],
                            stepwise: None,
                        },
                        SizeModes {
                            width_px: 1920,
                            height_px: 1080,
                            fps: vec![5.0],
                            stepwise: None,
                        },
                    ],
                },
                FormatModes {
                    fourcc: "MJPG".into(),
                    description: "Motion-JPEG".into(),
                    sizes: vec![SizeModes {
                        width_px: 1920,
                        height_px: 1080,
                        fps: vec![30.0, 7.5],
                        stepwise: None,
                    }],
                },
            ],
            controls: vec![ControlInfo {
                id: 0x009a_090c,
                label: "Focus, Automatic Continuous".into(),
                kind: ControlKind::Boolean,
                minimum: 0,
                maximum: 1,
                step: 1,
                default: 1,
                menu: vec![],
                inactive: false,
                read_only: false,
            }],
            values: [(0x009a_090c, 1)].into_iter().collect(),
        };
        let text = format_probe(Path::new("/dev/video0"), &p);
        assert!(
            text.contains("#   YUYV (YUYV 4:2:2):\n#     640x480 @ 30, 15 fps\n"),
            "{text}"
        );
        assert!(text.contains("#     1920x1080 @ 30, 7.500 fps"), "{text}");
        // The parsable part is a [source] section the config takes.
        let cfg: toml::Table = toml::from_str(&text).unwrap();
        let src = cfg["source"].as_table().unwrap();
        assert_eq!(src["kind"].as_str(), Some("v4l2"));
        assert_eq!(src["width_px"].as_integer(), Some(1920));
        assert_eq!(src["fps"].as_float(), Some(5.0));
        assert_eq!(
            src["controls"]["focus_automatic_continuous"].as_bool(),
            Some(true)
        );
        let mut t = src.clone();
        t.remove("kind");
        let parsed: crate::capture::V4l2Config = toml::Value::Table(t).try_into().unwrap();
        assert_eq!(parsed.width_px, 1920);
    }
}
