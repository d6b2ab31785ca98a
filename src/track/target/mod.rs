//! One region of interest -> one displacement per frame.
//!
//! A target keeps the windows of its feature points from the reference frame (frame 0) at every
//! pyramid level, and tracks each new frame against them, so errors never accumulate (no drift).
//!
//! Per frame:
//! 1. Predict the displacement from the motion so far ([`super::motion`]: hold, constant
//!    velocity or constant acceleration, whichever has predicted best lately), so that large
//!    steps per frame (a free fall past 100 px/frame) start within reach of the solver.
//! 2. Choose how many pyramid levels are needed from how wrong recent predictions were: with
//!    smooth motion the solver works at full resolution only, where a periodic texture (bricks,
//!    a grid) cannot alias; coarse levels are used only when the motion is erratic or the
//!    full-resolution attempt fails.
//! 3. Read only the region around the predicted position from the frame, smooth it, build its
//!    pyramid and spline coefficients (buffers reused: the cost does not grow with the frame),
//!    and run the chosen LK solver for every point from the prediction.
//! 4. Combine the points robustly: median consensus, inliers within `inlier_px` (or 3 robust
//!    standard deviations), then the mean of the inliers.
//! 5. Judge the result (inlier share, ZNCC of the windows). If it is poor, escalate: all pyramid
//!    levels, then the prediction without velocity, then a template search (ZNCC) in a wide
//!    radius, each candidate refined by LK; keep the best.
//! 6. Report ok / suspect / lost with quality figures; a lost target reports the prediction and
//!    is searched for again in the next frame.
//!
//! One file an idea: [`measurement`] (what a sample says), `region` (a prepared region of a
//! frame), `reference` (choosing points and windows in frame 0), `ladder` (the steps above for
//! one frame), `attempt` (one LK attempt and the robust combination), `judge` (ok / suspect /
//! lost, one pure function), `alias` (periodic textures) and `search` (whole-region template
//! matching: the search fallback, the cross-check, the template-only methods); `dense` (a
//! noise-limited or inter-coded target's result refined by a fit over its whole region).

mod alias;
mod attempt;
mod dense;
mod judge;
mod ladder;
pub mod measurement;
mod memory;
mod reference;
mod region;
mod search;
mod template_sigma;

#[cfg(test)]
mod adapt_tests;
#[cfg(test)]
mod coded_tests;
#[cfg(test)]
mod field_conditions;
#[cfg(test)]
mod template_sigma_tests;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod turn_tests;

pub use measurement::{Doubts, Measurement, Quality, Status};
pub use memory::TargetMemory;

use super::image::ImageF32;
use super::lk::LkScratch;
use super::motion::MotionModel;
use super::template::ScoreMap;
use super::{Roi, TrackParams};
use alias::Alias;
use attempt::PointResult;
use reference::TrackPoint;
use region::Region;

/// Tracks one region of interest against the reference frame.
pub struct TargetTracker {
    roi: Roi,
    params: TrackParams,
    lmax: usize,
    points: Vec<TrackPoint>,
    reference: Region,
    ref_w: usize,
    ref_h: usize,
    /// ROI of frame 0 at the search level, and that level.
    search_tmpl: ImageF32,
    search_level: usize,
    /// ROI of frame 0, smoothed, for the cross-check.
    xcheck_tmpl: ImageF32,
    /// The current frame read on a grid turned with the target, for the cross-check of a
    /// turned target (reused; empty until one is needed).
    xcheck_turned: ImageF32,
    min_eig: f32,
    /// Displacements at which the region looks like itself in frame 0 (a periodic texture:
    /// bars, bricks, a grid), with the mean loss of window correlation there (`1 - ZNCC`),
    /// which is what tells the true position from its alias.
    aliases: Vec<Alias>,
    /// Extra reach of the current region so that every alias can be compared, px.
    alias_reach: i64,
    /// Which period of its texture the target is on is in doubt: it was found again on
    /// another period than the motion said and the texture has not confirmed it since; its
    /// samples are suspect ([`TargetTracker::period_in_doubt`]).
    period_doubt: bool,
    /// Pixels in a typical (median) full-resolution window.
    win_px: f64,
    /// White noise of frame 0's region for the setup's choices (its quietest blocks), grey.
    setup_noise_px: f64,
    /// What white noise does to the mean of the windows (built at the first frame).
    noise: Option<crate::track::noise::NoiseModel>,
    /// The whole region prepared for the dense fit, for a noise-limited or inter-coded
    /// target only ([`dense`]).
    dense: Option<dense::DenseTarget>,
    /// The standard error model of the whole-region match, for the template methods only
    /// ([`template_sigma`]).
    template_sigma: Option<template_sigma::TemplateSigma>,
    // Motion state.
    frame_no: u64,
    motion: MotionModel,
    // Reused buffers.
    cur: Region,
    search: Region,
    map: ScoreMap,
    scratch: LkScratch,
    results: Vec<PointResult>,
    best_results: Vec<PointResult>,
    sort_buf: Vec<f64>,
    current_xy: Vec<(f64, f64, bool)>,
}

impl TargetTracker {
    /// The region in frame 0.
    pub fn roi(&self) -> Roi {
        self.roi
    }

    /// The parameters this target was built with.
    pub fn params(&self) -> &TrackParams {
        &self.params
    }

    /// Feature points (window centres) in frame 0 coordinates.
    pub fn points(&self) -> Vec<(f64, f64)> {
        self.points.iter().map(|p| (p.x, p.y)).collect()
    }

    /// Where each point was found in the last frame (frame coordinates) and whether it was an
    /// inlier; for drawing overlays.
    pub fn current_points(&self) -> &[(f64, f64, bool)] {
        &self.current_xy
    }

    /// Texture score of the target: the median over its points of the windows' smallest
    /// structure-tensor eigenvalue in frame 0 (grey²/px²), what conditions the LK solve.
    pub fn min_eigenvalue(&self) -> f32 {
        self.min_eig
    }

    /// Shifts (px) at which the region matches itself in frame 0 (a periodic texture:
    /// bars, bricks, a grid); empty for a region that is not periodic within reach.
    pub fn alias_lags_px(&self) -> Vec<(f64, f64)> {
        self.aliases.iter().map(|a| a.0).collect()
    }

    /// Centre of the region in frame 0 (continuous pixel coordinates, pixel `i` centred on
    /// `i`): the point whose displacement the similarity model reports.
    pub fn centre_px(&self) -> (f64, f64) {
        (
            self.roi.x as f64 + (self.roi.w as f64 - 1.0) / 2.0,
            self.roi.y as f64 + (self.roi.h as f64 - 1.0) / 2.0,
        )
    }

    /// The frame-0 point whose displacement `m` (this target's last measurement) is: the
    /// region's centre when the similarity model found a rotation, else the inliers'
    /// centroid.
    pub fn measured_point(&self, m: &Measurement) -> (f64, f64) {
        // The similarity was kept exactly when it found a rotation (see `attempt`).
        if self.params.target_model == crate::track::TargetModel::Similarity
            && m.quality.rot_deg != 0.0
        {
            self.centre_px()
        } else {
            self.inlier_centroid()
        }
    }

    /// Frame-0 centroid of the points that were inliers in the last frame (the point whose
    /// displacement the mean of the inliers measures); the centroid of all points before the
    /// first frame or when none was an inlier.
    pub fn inlier_centroid(&self) -> (f64, f64) {
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
        for (p, c) in self.points.iter().zip(&self.current_xy) {
            if c.2 {
                sx += p.x;
                sy += p.y;
                n += 1;
            }
        }
        if n == 0 {
            for p in &self.points {
                sx += p.x;
                sy += p.y;
            }
            n = self.points.len().max(1);
        }
        (sx / n as f64, sy / n as f64)
    }

    /// Frame-0 position and last displacement of every point that was an inlier in the last
    /// frame, appended to `out` (what [`TargetTracker::converged_pairs`] gives when the
    /// method keeps no per-window results).
    pub fn inlier_pairs(&self, out: &mut Vec<crate::track::camera::PointPair>) {
        for (p, c) in self.points.iter().zip(&self.current_xy) {
            if c.2 {
                out.push(((p.x, p.y), (c.0 - p.x, c.1 - p.y)));
            }
        }
    }

    /// Frame-0 position and last displacement of every point whose window converged and
    /// passed its own checks (correlation, forward-backward, residual), whether or not the
    /// translation consensus kept it, appended to `out`. For a reference region: under a roll
    /// the consensus about one displacement drops the windows far from the region's centre,
    /// the very ones that pin the roll, and a similarity fitted to the rest reads the roll
    /// short; the camera fit rejects its own outliers about the similarity.
    pub fn converged_pairs(&self, out: &mut Vec<crate::track::camera::PointPair>) {
        if self.best_results.len() != self.points.len() {
            self.inlier_pairs(out);
            return;
        }
        for ((p, c), r) in self
            .points
            .iter()
            .zip(&self.current_xy)
            .zip(&self.best_results)
        {
            if c.2 || r.lk_ok {
                out.push(((p.x, p.y), (r.dx, r.dy)));
            }
        }
    }

    /// Size of the reference region kept per level-0 pixel count (for memory accounting).
    pub fn reference_size(&self) -> (usize, usize) {
        (self.ref_w, self.ref_h)
    }
}
