//! What the pipeline is asked to do: the `[pipeline]` section (ring, drop policy, retries,
//! shutdown deadline, thread priority) and the sections it tracks with (`[[target]]`,
//! `reference_roi` or `[[reference]]`, `[tracker]`, `[scale]`), each checking itself. [`Settings`] gathers
//! exactly what the pipeline reads, so it never sees the whole config (`config` builds one
//! from a checked file).

use std::path::PathBuf;

use serde::Deserialize;

use super::priority::MAX_REALTIME_PRIORITY;
use crate::calib::{Calibration, Distortion, Plane, Scale};
use crate::capture::settings::SourceConfig;
use crate::section::{range, Checked, Problem};
use crate::track::{Roi, TrackError, TrackParams};

/// What the ring buffer does when the tracker falls behind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DropPolicy {
    /// Evict the oldest waiting frame (a live camera: stay current, count the drop).
    #[default]
    DropOldest,
    /// Make the source wait (replays that must track every frame).
    Block,
}

impl DropPolicy {
    /// The config spelling.
    pub fn name(self) -> &'static str {
        match self {
            DropPolicy::DropOldest => "drop-oldest",
            DropPolicy::Block => "block",
        }
    }
}

/// `[pipeline]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineSection {
    /// Frames the ring buffer holds between capture and tracker (1 to 1024).
    pub ring_capacity: usize,
    /// `drop-oldest` or `block`.
    pub drop_policy: DropPolicy,
    /// Sample batches the broadcast keeps for slow subscribers (1 to 65536).
    pub broadcast_capacity: usize,
    /// A source that delivers no frame for this long is marked down and reopened, s.
    pub stall_timeout_s: f64,
    /// First retry delay after a source failure, s (doubles each failure).
    pub retry_initial_s: f64,
    /// Cap of the retry delay, s.
    pub retry_max_s: f64,
    /// Choose feature points again when a target has been lost this many frames in a row
    /// (0 = never). The displacement carries on from the target's last good value.
    pub reselect_after_lost_frames: u32,
    /// How long shutdown waits for the threads, s, before the process exits anyway. The
    /// daemon uses it as the deadline of its whole shutdown.
    pub shutdown_deadline_s: f64,
    /// `SCHED_FIFO` priority of the capture and tracker threads, 1 to 99, or 0 for the
    /// default scheduler. Keeps the latency tail short on a busy unit; needs CAP_SYS_NICE
    /// or `LimitRTPRIO=` (see `systemd/dispwatch.service`).
    pub realtime_priority: u8,
}

impl Default for PipelineSection {
    fn default() -> Self {
        Self {
            ring_capacity: 8,
            drop_policy: DropPolicy::DropOldest,
            broadcast_capacity: 1024,
            stall_timeout_s: 5.0,
            retry_initial_s: 0.5,
            retry_max_s: 30.0,
            reselect_after_lost_frames: 0,
            shutdown_deadline_s: 5.0,
            realtime_priority: 0,
        }
    }
}

impl PipelineSection {
    /// Every range of `[pipeline]`.
    pub fn check(&self) -> Checked {
        range(
            "pipeline.ring_capacity",
            self.ring_capacity as f64,
            1.0,
            1024.0,
            " frames",
        )?;
        range(
            "pipeline.broadcast_capacity",
            self.broadcast_capacity as f64,
            1.0,
            65536.0,
            " batches",
        )?;
        range(
            "pipeline.realtime_priority",
            f64::from(self.realtime_priority),
            0.0,
            f64::from(MAX_REALTIME_PRIORITY),
            " (0 = default scheduler)",
        )?;
        range(
            "pipeline.stall_timeout_s",
            self.stall_timeout_s,
            0.01,
            3600.0,
            " s",
        )?;
        range(
            "pipeline.retry_initial_s",
            self.retry_initial_s,
            0.001,
            3600.0,
            " s",
        )?;
        range(
            "pipeline.retry_max_s",
            self.retry_max_s,
            self.retry_initial_s,
            3600.0,
            " s",
        )?;
        range(
            "pipeline.shutdown_deadline_s",
            self.shutdown_deadline_s,
            0.1,
            300.0,
            " s",
        )
    }
}

/// One `[[target]]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetConfig {
    /// Unique, non-empty name (used in samples, logs and the API).
    pub name: String,
    /// Region of interest `[x, y, w, h]`, px in the frame.
    pub roi: [u32; 4],
}

impl TargetConfig {
    /// The region as the tracker's type.
    pub fn roi(&self) -> Roi {
        roi_of(self.roi)
    }
}

/// One `[[reference]]`: a region on the static scene whose motion is the camera's. The
/// camera's roll, zoom and shift are fitted to the points of all of them together.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceConfig {
    /// Optional label (logs, the API); need not be unique.
    #[serde(default)]
    pub name: Option<String>,
    /// Region `[x, y, w, h]`, px in the frame.
    pub roi: [u32; 4],
}

impl ReferenceConfig {
    /// The region as the tracker's type.
    pub fn roi(&self) -> Roi {
        roi_of(self.roi)
    }
}

/// `[x, y, w, h]` as the tracker's type.
pub fn roi_of(r: [u32; 4]) -> Roi {
    Roi {
        x: r[0],
        y: r[1],
        w: r[2],
        h: r[3],
    }
}

/// `[tracker]`: every key maps onto the [`TrackParams`] field of the same name; missing keys
/// keep the default.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerSection {
    pub method: Option<String>,
    pub gradient: Option<String>,
    pub interp: Option<String>,
    pub features: Option<String>,
    pub smooth_sigma_px: Option<f32>,
    pub window_px: Option<u32>,
    pub max_levels: Option<u32>,
    pub max_points: Option<u32>,
    pub min_distance_px: Option<f32>,
    pub harris_k: Option<f32>,
    pub tolerance_px: Option<f32>,
    pub max_iterations: Option<u32>,
    pub min_zncc: Option<f32>,
    pub ok_zncc: Option<f32>,
    pub inlier_px: Option<f32>,
    pub min_inlier_share: Option<f32>,
    pub fb_max_px: Option<f32>,
    pub search_radius_px: Option<u32>,
    pub crosscheck_px: Option<f32>,
    pub ok_error_px: Option<f32>,
}

impl TrackerSection {
    /// The parameters, or the key that is wrong and why.
    pub fn params(&self) -> Result<TrackParams, Problem> {
        fn named<T: std::str::FromStr<Err = String>>(
            v: &Option<String>,
            key: &str,
            slot: &mut T,
        ) -> Checked {
            if let Some(s) = v {
                *slot = s
                    .parse()
                    .map_err(|e: String| Problem::new(format!("tracker.{key}"), e))?;
            }
            Ok(())
        }
        let mut p = TrackParams::default();
        named(&self.method, "method", &mut p.method)?;
        named(&self.gradient, "gradient", &mut p.gradient)?;
        named(&self.interp, "interp", &mut p.interp)?;
        named(&self.features, "features", &mut p.features)?;
        macro_rules! copy {
            ($($f:ident),+) => { $(if let Some(v) = self.$f { p.$f = v; })+ };
        }
        copy!(
            smooth_sigma_px,
            window_px,
            max_levels,
            max_points,
            min_distance_px,
            harris_k,
            tolerance_px,
            max_iterations,
            min_zncc,
            ok_zncc,
            inlier_px,
            min_inlier_share,
            fb_max_px,
            search_radius_px,
            crosscheck_px,
            ok_error_px
        );
        p.validate().map_err(|e| match e {
            TrackError::BadParam {
                name,
                value,
                expected,
            } => Problem::new(
                format!("tracker.{name}"),
                format!("{value} is out of range, expected {expected}"),
            ),
            other => Problem::new("tracker", other.to_string()),
        })?;
        Ok(p)
    }

    /// Every key of `[tracker]` and their combination.
    pub fn check(&self) -> Checked {
        self.params().map(|_| ())
    }
}

/// `[scale]`: pixels to millimetres. Either the factors (SF = Z/f = D/d) with, optionally, the
/// lens model and the structure's plane exactly as `dispwatch calibrate --out` writes them (its
/// `[distortion]` and `[plane]` tables become `[scale.distortion]` and `[scale.plane]`), or
/// `calibration_file = "camera.toml"`, that file itself. Either way the daemon converts a
/// target's displacement as `analyze --calibration` does: at the centre of the target's
/// region, undistorted, then scaled (or mapped onto the plane).
///
/// The file is read when the config is parsed (so `check-config` reports a missing or wrong
/// file with the `scale` line, and a reload reads it again); a relative path is taken from the
/// daemon's working directory.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(try_from = "RawScaleSection")]
pub struct ScaleSection {
    /// Both axes, mm/px (when the per-axis keys are not given).
    pub mm_per_px: Option<f64>,
    /// Horizontal, mm/px.
    pub mm_per_px_x: Option<f64>,
    /// Vertical, mm/px.
    pub mm_per_px_y: Option<f64>,
    /// Lens model (OpenCV Brown–Conrady), applied to tracked points before the scale.
    pub distortion: Option<Distortion>,
    /// The structure's plane: displacements are measured on it at each target's place.
    pub plane: Option<Plane>,
    /// Where the calibration came from, when `calibration_file` was given.
    pub calibration_file: Option<PathBuf>,
    /// The parsed `calibration_file` (set by parsing; the inline keys are then absent).
    pub file_calibration: Option<Calibration>,
}

/// `[scale]` as written; [`ScaleSection`] is it checked for combinations and with
/// `calibration_file` read.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScaleSection {
    mm_per_px: Option<f64>,
    mm_per_px_x: Option<f64>,
    mm_per_px_y: Option<f64>,
    distortion: Option<Distortion>,
    plane: Option<Plane>,
    calibration_file: Option<PathBuf>,
}

impl TryFrom<RawScaleSection> for ScaleSection {
    type Error = String;
    fn try_from(r: RawScaleSection) -> Result<Self, String> {
        let inline = r.mm_per_px.is_some()
            || r.mm_per_px_x.is_some()
            || r.mm_per_px_y.is_some()
            || r.distortion.is_some()
            || r.plane.is_some();
        let mut section = ScaleSection {
            mm_per_px: r.mm_per_px,
            mm_per_px_x: r.mm_per_px_x,
            mm_per_px_y: r.mm_per_px_y,
            distortion: r.distortion,
            plane: r.plane,
            calibration_file: None,
            file_calibration: None,
        };
        if let Some(path) = r.calibration_file {
            if inline {
                return Err(format!(
                    "calibration_file = \"{}\" is given together with inline keys (mm_per_px*, distortion, plane), expected one or the other",
                    path.display()
                ));
            }
            let c = Calibration::load_toml(&path).map_err(|e| format!("calibration_file: {e}"))?;
            section.calibration_file = Some(path);
            section.file_calibration = Some(c);
        } else if (section.distortion.is_some() || section.plane.is_some())
            && section.factors().is_none()
        {
            return Err(
                "[scale.distortion] or [scale.plane] needs the factors too: mm_per_px (or mm_per_px_x and mm_per_px_y), as calibrate writes them"
                    .to_string(),
            );
        }
        Ok(section)
    }
}

impl ScaleSection {
    /// `(x, y)` mm/px, or `None` when no scale is configured (samples then carry px only).
    /// With a `[scale.plane]` this is the local scale where the board was.
    pub fn factors(&self) -> Option<(f64, f64)> {
        if let Some(c) = &self.file_calibration {
            return Some((c.scale.mm_per_px_x, c.scale.mm_per_px_y));
        }
        let x = self.mm_per_px_x.or(self.mm_per_px)?;
        let y = self.mm_per_px_y.or(self.mm_per_px)?;
        Some((x, y))
    }

    /// The whole conversion (scale, lens, plane), or `None` without a scale. `None` also for
    /// factors that [`ScaleSection::check`] refuses.
    pub fn calibration(&self) -> Option<Calibration> {
        if let Some(c) = self.file_calibration {
            return Some(c);
        }
        let (x, y) = self.factors()?;
        let scale = Scale::new(x, y).ok()?;
        Some(Calibration {
            scale,
            distortion: self.distortion,
            plane: self.plane,
        })
    }

    /// Every factor given is a positive, finite mm/px.
    pub fn check(&self) -> Checked {
        for (key, v) in [
            ("scale.mm_per_px", self.mm_per_px),
            ("scale.mm_per_px_x", self.mm_per_px_x),
            ("scale.mm_per_px_y", self.mm_per_px_y),
        ] {
            if let Some(v) = v {
                if !(v.is_finite() && v > 0.0 && v <= 1e6) {
                    return Err(Problem::new(
                        key,
                        format!("{v} is out of range, expected a positive mm/px factor"),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Everything the pipeline reads: where frames come from, what to track in them and how, and
/// its own section. Built from a checked config (`From<&Config>` in `config`), so the pipeline
/// assumes the checks passed.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    /// `[source]`.
    pub source: SourceConfig,
    /// `[[target]]` entries, in order (the sample's `target` index).
    pub targets: Vec<TargetConfig>,
    /// Region whose motion is the camera's (shake compensation), `[x, y, w, h]` px.
    pub reference_roi: Option<[u32; 4]>,
    /// `[[reference]]` entries (never together with `reference_roi`: the config refuses it).
    pub references: Vec<ReferenceConfig>,
    /// `[tracker]`, checked.
    pub tracker: TrackerSection,
    /// `[scale]`.
    pub scale: ScaleSection,
    /// `[pipeline]`.
    pub pipeline: PipelineSection,
}

impl Settings {
    /// The tracker parameters (defaults if `[tracker]` was not checked and is wrong).
    pub fn track_params(&self) -> TrackParams {
        self.tracker.params().unwrap_or_default()
    }

    /// The first reference region, if any (`reference_roi` or the first `[[reference]]`).
    pub fn reference(&self) -> Option<Roi> {
        self.reference_rois().first().copied()
    }

    /// Every reference region, in order: `reference_roi`, then the `[[reference]]` entries.
    pub fn reference_rois(&self) -> Vec<Roi> {
        self.reference_roi
            .map(roi_of)
            .into_iter()
            .chain(self.references.iter().map(ReferenceConfig::roi))
            .collect()
    }

    /// The target names, in order.
    pub fn target_names(&self) -> Vec<String> {
        self.targets.iter().map(|t| t.name.clone()).collect()
    }
}

impl From<&Settings> for Settings {
    fn from(s: &Settings) -> Self {
        s.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sections_check_their_own_ranges() {
        assert!(PipelineSection::default().check().is_ok());
        let p = PipelineSection {
            retry_initial_s: 2.0,
            retry_max_s: 1.0,
            ..Default::default()
        };
        assert_eq!(p.check().unwrap_err().key, "pipeline.retry_max_s");
        let s = ScaleSection {
            mm_per_px_y: Some(-1.0),
            ..Default::default()
        };
        assert_eq!(s.check().unwrap_err().key, "scale.mm_per_px_y");
        let t = TrackerSection {
            window_px: Some(3),
            ..Default::default()
        };
        let e = t.check().unwrap_err();
        assert_eq!(e.key, "tracker.window_px");
        assert!(e.message.contains("5 to 101"), "{e}");
        let t = TrackerSection {
            ok_error_px: Some(0.0),
            ..Default::default()
        };
        let e = t.check().unwrap_err();
        assert_eq!(e.key, "tracker.ok_error_px");
        assert!(e.message.contains("0.01 to 10 px"), "{e}");
    }
}
