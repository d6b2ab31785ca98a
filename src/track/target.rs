//! One region of interest -> one displacement per frame.

use super::{Frame, Roi, TrackError, TrackParams};

/// How far a sample can be trusted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Status {
    /// Consistent, well-conditioned, confirmed.
    Ok,
    /// A value is given but something disagrees (few inliers, low correlation, cross-check).
    Suspect,
    /// No trustworthy value: the target is occluded, out of view or not found. The displacement
    /// fields then hold the prediction, never a silently frozen measurement.
    Lost,
}

impl Status {
    /// The less trustworthy of two statuses.
    pub fn worst(self, other: Status) -> Status {
        self.max(other)
    }
    /// `ok`, `suspect` or `lost`.
    pub fn name(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Suspect => "suspect",
            Status::Lost => "lost",
        }
    }
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Quality figures of one sample.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Quality {
    /// Points tracked and kept as inliers.
    pub inliers: u32,
    /// Points the target has.
    pub points: u32,
    /// Median ZNCC between each point's reference window and its window in this frame (-1..1).
    pub zncc: f32,
    /// Median RMS residual after photometric normalisation, grey levels.
    pub residual: f32,
    /// Smallest eigenvalue of the LK normal matrix, median over points (per pixel, grey^2/px^2).
    pub min_eig: f32,
    /// Median forward-backward error, px (NaN when the check is off).
    pub fb_error_px: f32,
    /// Distance between the LK result and the template cross-check, px (NaN when not run).
    pub crosscheck_px: f32,
    /// Spread of the inliers around the consensus (robust standard deviation), px.
    pub spread_px: f32,
    /// True when this frame needed a template search to find the target again.
    pub reacquired: bool,
}

/// One frame's measurement of one target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measurement {
    /// Displacement from frame 0, px (+x right).
    pub dx_px: f64,
    /// Displacement from frame 0, px (+y down).
    pub dy_px: f64,
    pub status: Status,
    pub quality: Quality,
}

/// Tracks one region of interest against the reference frame.
pub struct TargetTracker {
    roi: Roi,
    params: TrackParams,
    points: Vec<(f64, f64)>,
    last: (f64, f64),
}

impl TargetTracker {
    /// Chooses the feature points of `roi` in `frame0`.
    pub fn new(frame0: &Frame, roi: Roi, params: &TrackParams) -> Result<Self, TrackError> {
        if !roi.fits(frame0.width(), frame0.height()) {
            return Err(TrackError::RoiOutside {
                roi,
                width: frame0.width(),
                height: frame0.height(),
            });
        }
        Ok(Self {
            roi,
            params: params.clone(),
            points: vec![roi.centre()],
            last: (0.0, 0.0),
        })
    }

    /// The region in frame 0.
    pub fn roi(&self) -> Roi {
        self.roi
    }

    /// The parameters this target was built with.
    pub fn params(&self) -> &TrackParams {
        &self.params
    }

    /// Feature points in frame 0 coordinates.
    pub fn points(&self) -> &[(f64, f64)] {
        &self.points
    }

    /// Tracks one frame (same size as frame 0; [`super::Tracker`] checks that).
    pub fn track(&mut self, _frame: &Frame) -> Result<Measurement, TrackError> {
        Ok(Measurement {
            dx_px: self.last.0,
            dy_px: self.last.1,
            status: Status::Lost,
            quality: Quality::default(),
        })
    }
}
