//! What the pipeline publishes: one sample per target per frame, grouped in batches.

use std::sync::Arc;
use std::time::Instant;

use serde::{Serialize, Serializer};

use crate::track::{Quality, Status};

/// One frame's result for one target.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Sample {
    /// Index of the frame since the daemon started (continues across source restarts).
    pub frame_index: u64,
    /// Source clock, s (driver timestamp for cameras, `index / fps` for replays).
    pub source_time_s: f64,
    /// Wall clock when the frame arrived, ms since the Unix epoch.
    pub wall_time_ms: i64,
    /// Index of the target in the config's `[[target]]` list.
    pub target: usize,
    /// The target's name.
    #[serde(serialize_with = "ser_str")]
    pub name: Arc<str>,
    /// Displacement from the first frame, reference motion removed, px (+x right).
    pub dx_px: f64,
    /// Same, px (+y down).
    pub dy_px: f64,
    /// `dx_px` times `[scale] mm_per_px_x`, mm; `None` without a scale.
    pub dx_mm: Option<f64>,
    /// `dy_px` times `[scale] mm_per_px_y`, mm; `None` without a scale.
    pub dy_mm: Option<f64>,
    /// `ok`, `suspect` or `lost`.
    #[serde(serialize_with = "ser_status")]
    pub status: Status,
    pub quality: SampleQuality,
}

/// The tracker's quality figures (see [`crate::track::Quality`]); NaN serialises as null.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize)]
pub struct SampleQuality {
    pub inliers: u32,
    pub points: u32,
    pub zncc: f32,
    pub residual: f32,
    pub min_eig: f32,
    pub fb_error_px: f32,
    pub crosscheck_px: f32,
    pub spread_px: f32,
    pub reacquired: bool,
    /// Standard error of the displacement (camera motion at the target included), 1 sigma,
    /// radial, px; ok means three of these within 0.1 px.
    pub sigma_px: f32,
    /// `sigma_px` times the scale at the target's centre, mm; `None` (null) without a scale.
    pub sigma_mm: Option<f32>,
    /// Rotation of the target about its region's centre, degrees (camera roll removed).
    pub rot_deg: f32,
    /// Why the sample is not ok (`["period", "imprecise"]`; `[]` when ok): the target's own
    /// doubts, the camera's and `imprecise` when three `sigma_px` exceed the ok limit.
    pub doubts: crate::track::Doubts,
}

impl From<Quality> for SampleQuality {
    fn from(q: Quality) -> Self {
        Self {
            inliers: q.inliers,
            points: q.points,
            zncc: q.zncc,
            residual: q.residual,
            min_eig: q.min_eig,
            fb_error_px: q.fb_error_px,
            crosscheck_px: q.crosscheck_px,
            spread_px: q.spread_px,
            reacquired: q.reacquired,
            sigma_px: q.sigma_px,
            sigma_mm: None,
            rot_deg: q.rot_deg,
            doubts: q.doubts,
        }
    }
}

/// The camera's motion in one frame, fitted to the reference regions' points (see
/// [`crate::track::CameraMotion`]): what was removed from every target of the frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CameraSample {
    /// Roll, degrees (+ turns +x towards +y); 0 when not significant.
    pub roll_deg: f64,
    /// Scale factor (1 = none); 1 when not significant.
    pub zoom: f64,
    /// Shift at the centre of the reference points, px (+x right).
    pub dx_px: f64,
    /// Same, px (+y down).
    pub dy_px: f64,
}

impl From<&crate::track::CameraMotion> for CameraSample {
    fn from(c: &crate::track::CameraMotion) -> Self {
        Self {
            roll_deg: c.roll_deg,
            zoom: c.zoom,
            dx_px: c.shift_px.0,
            dy_px: c.shift_px.1,
        }
    }
}

/// Every target's sample of one frame.
#[derive(Clone, Debug, Serialize)]
pub struct SampleBatch {
    pub frame_index: u64,
    pub source_time_s: f64,
    pub wall_time_ms: i64,
    /// The frame's time on the alarms' clock, ms since the Unix epoch: `wall_time_ms`,
    /// except in a fast replay, where it follows the recording's own clock from the first
    /// frame's wall time (so holds and rates keep their meaning; not serialised).
    #[serde(skip)]
    pub event_time_ms: i64,
    /// When the frame left the source (for latency figures; not serialised).
    #[serde(skip)]
    pub arrived: Instant,
    /// When the tracker took the frame from the ring (`dequeued - arrived` is the wait in
    /// the ring; not serialised).
    #[serde(skip)]
    pub dequeued: Instant,
    /// When the batch went onto the broadcast (`published - arrived` is the pipeline's
    /// latency; not serialised).
    #[serde(skip)]
    pub published: Instant,
    /// One per target, in target order.
    pub samples: Vec<Sample>,
    /// The camera's motion in this frame; `None` (null) without a reference region or when
    /// its fit failed.
    pub camera: Option<CameraSample>,
    /// Cheap digest of the frame (a sparse grid of pixels in the target and reference
    /// regions): identical frames give identical digests, for the `frozen_frame` alarm.
    #[serde(skip)]
    pub frame_digest: u64,
    /// The reference region's own displacement (the camera's motion), px; `None` without a
    /// reference region or when it is lost. For the `reference_motion` alarm.
    #[serde(skip)]
    pub reference_px: Option<(f64, f64)>,
}

impl SampleBatch {
    /// A batch built outside the tracker (tests, benchmarks, imports): every instant is now,
    /// no frame digest, no reference motion.
    pub fn new(
        frame_index: u64,
        source_time_s: f64,
        wall_time_ms: i64,
        samples: Vec<Sample>,
    ) -> Self {
        let now = Instant::now();
        Self {
            frame_index,
            source_time_s,
            wall_time_ms,
            event_time_ms: wall_time_ms,
            arrived: now,
            dequeued: now,
            published: now,
            samples,
            camera: None,
            frame_digest: 0,
            reference_px: None,
        }
    }
}

fn ser_str<S: Serializer>(v: &Arc<str>, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(v)
}

fn ser_status<S: Serializer>(v: &Status, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(v.name())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_serialises_with_names_and_nulls() {
        let s = Sample {
            frame_index: 3,
            source_time_s: 0.1,
            wall_time_ms: 1_700_000_000_000,
            target: 0,
            name: "north".into(),
            dx_px: 1.5,
            dy_px: -0.5,
            dx_mm: None,
            dy_mm: Some(-0.25),
            status: Status::Suspect,
            quality: SampleQuality {
                fb_error_px: f32::NAN,
                doubts: crate::track::Doubts::CAMERA | crate::track::Doubts::FEW_POINTS,
                ..Default::default()
            },
        };
        let j = serde_json::to_value(&s).unwrap();
        assert_eq!(
            j["quality"]["doubts"],
            serde_json::json!(["few_points", "camera"])
        );
        assert_eq!(j["name"], "north");
        assert_eq!(j["status"], "suspect");
        assert!(j["dx_mm"].is_null());
        assert!(j["quality"]["fb_error_px"].is_null());
        assert!(j["quality"]["sigma_mm"].is_null());
        assert!(j["quality"]["sigma_px"].is_number());
        // An ok sample has none: an empty list, never null.
        let ok = Sample {
            status: Status::Ok,
            quality: SampleQuality::default(),
            ..s
        };
        let j = serde_json::to_value(&ok).unwrap();
        assert_eq!(j["quality"]["doubts"], serde_json::json!([]));
    }
}
