//! Many targets plus an optional reference region, tracked together frame by frame.

use super::target::{Measurement, Status, TargetTracker};
use super::{Frame, Roi, TrackError, TrackParams};

/// One frame's result for one target: the target's own measurement, and the displacement after
/// the reference region's motion (camera shake) has been subtracted.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackerSample {
    /// 0-based index of the target, in the order the regions were given.
    pub target: usize,
    /// Displacement from frame 0 with the reference motion removed, px (+x right, +y down).
    pub dx_px: f64,
    /// See `dx_px`.
    pub dy_px: f64,
    /// Worst of the target's and the reference's status.
    pub status: Status,
    /// The target's own measurement (before reference subtraction).
    pub raw: Measurement,
}

/// Tracks every target of a scene against the reference frame (frame 0, so there is no drift).
pub struct Tracker {
    targets: Vec<TargetTracker>,
    reference: Option<TargetTracker>,
    last_reference: Option<Measurement>,
    width: usize,
    height: usize,
}

impl Tracker {
    /// Chooses feature points in every region of `frame0`. Errors name the region at fault.
    pub fn new(
        frame0: &Frame,
        rois: &[Roi],
        reference_roi: Option<Roi>,
        params: &TrackParams,
    ) -> Result<Self, TrackError> {
        params.validate()?;
        let targets = rois
            .iter()
            .map(|roi| TargetTracker::new(frame0, *roi, params))
            .collect::<Result<Vec<_>, _>>()?;
        let reference = reference_roi
            .map(|roi| TargetTracker::new(frame0, roi, params))
            .transpose()?;
        Ok(Self {
            targets,
            reference,
            last_reference: None,
            width: frame0.width(),
            height: frame0.height(),
        })
    }

    /// The per-target trackers (feature points, regions).
    pub fn targets(&self) -> &[TargetTracker] {
        &self.targets
    }

    /// The reference-region tracker, if one was given.
    pub fn reference(&self) -> Option<&TargetTracker> {
        self.reference.as_ref()
    }

    /// The reference region's latest measurement (its motion is the camera's).
    pub fn last_reference(&self) -> Option<&Measurement> {
        self.last_reference.as_ref()
    }

    /// Tracks one frame; `out` is cleared and receives one sample per target, in order.
    /// The only error is a frame whose size differs from frame 0's.
    pub fn track_into(
        &mut self,
        frame: &Frame,
        out: &mut Vec<TrackerSample>,
    ) -> Result<(), TrackError> {
        if frame.width() != self.width || frame.height() != self.height {
            return Err(TrackError::FrameSizeChanged {
                width: frame.width(),
                height: frame.height(),
                ref_width: self.width,
                ref_height: self.height,
            });
        }
        out.clear();
        let reference = match self.reference.as_mut() {
            Some(r) => Some(r.track(frame)?),
            None => None,
        };
        for (i, t) in self.targets.iter_mut().enumerate() {
            let m = t.track(frame)?;
            let (mut dx, mut dy, mut status) = (m.dx_px, m.dy_px, m.status);
            if let Some(r) = &reference {
                dx -= r.dx_px;
                dy -= r.dy_px;
                status = status.worst(r.status);
            }
            out.push(TrackerSample {
                target: i,
                dx_px: dx,
                dy_px: dy,
                status,
                raw: m,
            });
        }
        self.last_reference = reference;
        Ok(())
    }

    /// Convenience wrapper around [`Tracker::track_into`] that allocates.
    pub fn track(&mut self, frame: &Frame) -> Result<Vec<TrackerSample>, TrackError> {
        let mut out = Vec::with_capacity(self.targets.len());
        self.track_into(frame, &mut out)?;
        Ok(out)
    }
}
