//! Many targets plus an optional reference region, tracked together frame by frame.

use super::camera::{CameraMotion, DenseCamera, PointPair};
use super::noise::CodedMotion;
use super::target::{Doubts, Measurement, Status, TargetTracker};
use super::{FeatureKind, Frame, Method, Roi, TargetModel, TrackError, TrackParams};

/// Weight of a frame in the running share of frames with a significant roll or zoom.
const ROLL_EVIDENCE_RATE: f64 = 0.05;
/// A camera whose share of significant frames reaches this rolls: its roll and zoom are kept
/// in every frame. (Three-sigma noise alone is significant in well under 1 % of frames.)
const ROLLS: f64 = 0.2;

/// A dense fit is doubted when fewer of its pixels than this are within Huber's bound (a
/// Gaussian residual has 82 % there).
const MIN_PIXEL_INLIERS: f64 = 0.6;
/// The dense fit and the windows' fit may differ by this much (px, at the corners of the
/// reference regions) before the dense one is doubted, beside five of the windows' sigma.
const AGREE_PX: f64 = 0.25;

/// A dense roll or zoom this many of its standard errors from zero is kept even when the
/// windows' fit did not find it significant (their roll is several times less precise): on
/// `roll-far` the first frames' roll of 0.02 to 0.06 degree was 10 to 30 standard errors of
/// the dense fit, but dropped, and 300 px away that was 0.13 to 0.35 px in ok samples. On
/// `shake` (no roll) the dense roll or zoom is at most 3.4 standard errors from zero (in 3
/// frames of 299 beyond 3).
const DENSE_ALONE_Z: f64 = 4.5;

/// Side of the blocks an inter-frame codec moves by one vector each, px: H.264's macroblock
/// (its partitions go down to 4 px, HEVC's prediction units from 4 to 64; 16 is the usual
/// choice in smooth motion). Each block's rounding is its own, so across the reference
/// regions they make a roll and zoom error besides the common shift.
const CODEC_BLOCK_PX: usize = 16;

/// A target region set aside for too little texture ([`Untextured::Lost`]) is tried again
/// on every this many frames (about 2 s at 30 frames/s; a failed try costs a few ms).
pub const RETRY_SETUP_FRAMES: u32 = 64;

/// What a setup does with a target region that has too little texture to track on its first
/// frame ([`TrackError::NoTexture`]). Every other error (a region outside the frame or too
/// small, a bad parameter, an untrackable reference region) fails the setup either way.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Untextured {
    /// The whole setup fails, naming the region (an interactive choice, a benchmark).
    Refuse,
    /// The target is set aside and the others are tracked: its samples are lost, and it is
    /// tried again on every [`RETRY_SETUP_FRAMES`]-th frame (a region in the dark at night,
    /// one weak region among good ones). Once set up on a later frame, its displacement
    /// counts from that frame ([`Tracker::set_up_on`]).
    Lost,
}

/// One target of the scene: tracked, or set aside until it can be set up.
enum Slot {
    Set {
        tracker: Box<TargetTracker>,
        /// Set up after the tracker's first frame: its displacement counts from there.
        late: Option<Late>,
    },
    Unset {
        roi: Roi,
        error: TrackError,
        /// Frames until the next try.
        wait: u32,
    },
}

/// A target set up on a later frame than the tracker's first. Its own measurement starts at
/// zero on that frame, but the camera's motion is removed relative to the first frame, so the
/// result it gave on its setup frame is its zero: subtracted from every later one, with that
/// result's own uncertainty added to theirs.
#[derive(Clone, Copy, Debug, Default)]
struct Late {
    /// The setup frame's result is not taken yet.
    fresh: bool,
    base: (f64, f64),
    base_rot_deg: f64,
    base_sigma_px: f64,
    /// Frames of the tracker's own count (its first frame is 0) it was set up on.
    frame: u64,
}

/// One frame's result for one target: the target's own measurement, and the displacement after
/// the camera's motion (shake, roll, zoom; from the reference regions) has been removed at the
/// target's own position.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackerSample {
    /// 0-based index of the target, in the order the regions were given.
    pub target: usize,
    /// Displacement from frame 0 with the camera motion removed, px (+x right, +y down).
    pub dx_px: f64,
    /// See `dx_px`.
    pub dy_px: f64,
    /// Worst of the target's and the camera estimate's status; suspect when three standard
    /// errors (`sigma_px`) exceed 0.1 px.
    pub status: Status,
    /// Why it is not ok: the target's own doubts, the camera estimate's (`camera`,
    /// `camera_lost`) and `imprecise` when three `sigma_px` exceed the ok limit. Empty exactly
    /// when `status` is ok ([`Doubts::status`]).
    pub doubts: Doubts,
    /// Standard error of `(dx_px, dy_px)`, 1 sigma, radial (the RMS length of the error
    /// vector), px: the target's own and the camera motion's at the target's position (with,
    /// for inter-coded frames, the motion vectors' rounding of the reference regions).
    pub sigma_px: f64,
    /// Rotation of the target about its region's centre, degrees (0 with the translation
    /// model).
    pub rot_deg: f64,
    /// The camera's motion in this frame (the same for every target of the frame); `None`
    /// without a reference region or when it could not be fitted.
    pub camera: Option<CameraMotion>,
    /// The target's own measurement (before the camera motion is removed).
    pub raw: Measurement,
}

impl TrackerSample {
    /// The lost sample of target `i` while it is set aside ([`Untextured::Lost`]): no
    /// displacement (zero, infinite sigma), no points.
    pub fn set_aside(i: usize, camera: Option<CameraMotion>) -> Self {
        let quality = super::Quality {
            doubts: Doubts::SET_ASIDE,
            zncc: f32::NAN,
            residual: f32::NAN,
            fb_error_px: f32::NAN,
            crosscheck_px: f32::NAN,
            spread_px: f32::NAN,
            sigma_px: f32::INFINITY,
            ..Default::default()
        };
        Self {
            target: i,
            dx_px: 0.0,
            dy_px: 0.0,
            status: Status::Lost,
            doubts: Doubts::SET_ASIDE,
            sigma_px: f64::INFINITY,
            rot_deg: 0.0,
            camera,
            raw: Measurement {
                dx_px: 0.0,
                dy_px: 0.0,
                status: Status::Lost,
                quality,
            },
        }
    }
}

/// Tracks every target of a scene against the reference frame (frame 0, so there is no drift).
pub struct Tracker {
    slots: Vec<Slot>,
    /// The targets' parameters (a set-aside target is set up with them later).
    params: TrackParams,
    /// Frames tracked since the first (the one the setup was built on).
    frames_tracked: u64,
    references: Vec<TargetTracker>,
    last_reference: Option<Measurement>,
    camera: Option<CameraMotion>,
    /// Dense alignment of the reference regions' pixels (refines the windows' fit).
    dense: Option<DenseCamera>,
    pairs: Vec<PointPair>,
    buf: Vec<f64>,
    /// Running share of recent frames whose roll or zoom was significant (a camera that rolls
    /// keeps its fitted roll and zoom even in frames where they are small).
    roll_evidence: f64,
    /// The frames are inter-coded ([`TrackParams::inter_coded`]): the camera's estimate
    /// carries the motion vectors' rounding of the reference regions, as a target's does.
    inter_coded: bool,
    /// The camera's recent motion at the reference regions, for that term.
    coded: CodedMotion,
    /// Where the reference regions' codec blocks are ([`CodecBlocks`]).
    blocks: CodecBlocks,
    width: usize,
    height: usize,
}

/// The reference regions' parameters: a dense grid of windows (every 8 px, up to 64 a region),
/// so that the roll and zoom are known well enough to be removed far from the region.
/// (The template-only methods and the centroid keep their own single point: their reference
/// gives a translation.)
fn reference_params(p: &TrackParams) -> TrackParams {
    if !windowed(p) {
        return p.clone();
    }
    TrackParams {
        features: FeatureKind::Grid,
        max_points: p.max_points.max(64),
        min_distance_px: 8.0,
        // The camera fit explains the roll across the region from its points.
        target_model: TargetModel::Translation,
        ..p.clone()
    }
}

/// The method tracks a grid of windows (not one template or a centroid).
fn windowed(p: &TrackParams) -> bool {
    !matches!(p.features, FeatureKind::Centroid)
        && !matches!(p.method, Method::Template | Method::TemplateSsd)
}

/// The codec blocks ([`CODEC_BLOCK_PX`] on the frame's grid) the reference regions cover,
/// each weighted by the share of it they cover (the dense fit weighs pixels alike), for the
/// roll and zoom error their independent vector roundings make: for a least-squares
/// similarity over blocks `i` at `c_i` with weights `w_i` and the same error `s` per axis, the
/// roll and zoom coefficients have variance `s^2 sum w_i^2 r_i^2 / (sum w_i r_i^2)^2`, `r_i`
/// the distance from the weighted centroid, and move a point `r` away by that times `r^2`
/// per axis.
#[derive(Clone, Copy, Debug, Default)]
struct CodecBlocks {
    centroid: (f64, f64),
    /// `sqrt(sum w_i^2 r_i^2) / sum w_i r_i^2`, 1/px; 0 when the regions span one block.
    gain: f64,
}

impl CodecBlocks {
    fn new(rois: &[Roi]) -> Self {
        let b = CODEC_BLOCK_PX;
        let mut cells: Vec<((f64, f64), f64)> = Vec::new();
        for r in rois {
            let (rx, ry) = (r.x as usize, r.y as usize);
            let (rx1, ry1) = (rx + r.w as usize, ry + r.h as usize);
            for by in (ry / b)..ry1.div_ceil(b) {
                for bx in (rx / b)..rx1.div_ceil(b) {
                    // The block's part inside the region: its centre and its share.
                    let (x0, x1) = ((bx * b).max(rx), ((bx + 1) * b).min(rx1));
                    let (y0, y1) = ((by * b).max(ry), ((by + 1) * b).min(ry1));
                    if x1 > x0 && y1 > y0 {
                        let w = ((x1 - x0) * (y1 - y0)) as f64 / (b * b) as f64;
                        let c = ((x0 + x1) as f64 / 2.0, (y0 + y1) as f64 / 2.0);
                        cells.push((c, w));
                    }
                }
            }
        }
        let sw: f64 = cells.iter().map(|c| c.1).sum();
        if cells.is_empty() || sw <= 0.0 {
            return Self::default();
        }
        let centroid = (
            cells.iter().map(|c| c.0 .0 * c.1).sum::<f64>() / sw,
            cells.iter().map(|c| c.0 .1 * c.1).sum::<f64>() / sw,
        );
        let r2 = |c: (f64, f64)| (c.0 - centroid.0).powi(2) + (c.1 - centroid.1).powi(2);
        let num: f64 = cells.iter().map(|c| c.1 * c.1 * r2(c.0)).sum();
        let den: f64 = cells.iter().map(|c| c.1 * r2(c.0)).sum();
        let gain = if den > 0.0 { num.sqrt() / den } else { 0.0 };
        Self { centroid, gain }
    }

    /// The radial error (px) at `p` of the roll and zoom made by the blocks' own roundings,
    /// when one block's rounding is `term` px radial (the camera's codec term).
    fn roll_zoom_px(&self, p: (f64, f64), term: f64) -> f64 {
        let r = (p.0 - self.centroid.0).hypot(p.1 - self.centroid.1);
        term * r * self.gain
    }
}

impl Tracker {
    /// Chooses feature points in every region of `frame0`. Errors name the region at fault.
    pub fn new(
        frame0: &Frame,
        rois: &[Roi],
        reference_roi: Option<Roi>,
        params: &TrackParams,
    ) -> Result<Self, TrackError> {
        let refs: Vec<Roi> = reference_roi.into_iter().collect();
        Self::with_references(frame0, rois, &refs, params)
    }

    /// [`Tracker::new`] with any number of reference regions (on the static scene); the
    /// camera's motion is fitted to the points of all of them together.
    pub fn with_references(
        frame0: &Frame,
        rois: &[Roi],
        references: &[Roi],
        params: &TrackParams,
    ) -> Result<Self, TrackError> {
        Self::set_up_on(frame0, rois, references, params, Untextured::Refuse)
    }

    /// [`Tracker::with_references`], with a choice of what a target region without enough
    /// texture does ([`Untextured`]). With [`Untextured::Lost`] the tracker is built even
    /// when no target can be set up yet (the daemon at night); [`Tracker::unset_targets`]
    /// lists those set aside and why.
    pub fn set_up_on(
        frame0: &Frame,
        rois: &[Roi],
        references: &[Roi],
        params: &TrackParams,
        untextured: Untextured,
    ) -> Result<Self, TrackError> {
        params.validate()?;
        let slots = rois
            .iter()
            .map(|roi| match TargetTracker::new(frame0, *roi, params) {
                Ok(t) => Ok(Slot::Set {
                    tracker: Box::new(t),
                    late: None,
                }),
                Err(error @ TrackError::NoTexture { .. }) if untextured == Untextured::Lost => {
                    Ok(Slot::Unset {
                        roi: *roi,
                        error,
                        wait: RETRY_SETUP_FRAMES,
                    })
                }
                Err(e) => Err(e),
            })
            .collect::<Result<Vec<_>, _>>()?;
        let rp = reference_params(params);
        let blocks = CodecBlocks::new(references);
        let references = references
            .iter()
            .map(|roi| TargetTracker::new(frame0, *roi, &rp))
            .collect::<Result<Vec<_>, _>>()?;
        let dense = if references.is_empty() {
            None
        } else {
            let rois: Vec<Roi> = references.iter().map(|r| r.roi()).collect();
            DenseCamera::new(frame0, &rois, params.smooth_sigma_px)
        };
        Ok(Self {
            slots,
            params: params.clone(),
            frames_tracked: 0,
            references,
            last_reference: None,
            camera: None,
            dense,
            pairs: Vec::new(),
            buf: Vec::new(),
            roll_evidence: 0.0,
            inter_coded: params.inter_coded,
            coded: CodedMotion::default(),
            blocks,
            width: frame0.width(),
            height: frame0.height(),
        })
    }

    /// Number of targets, set up or set aside.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// True without any target.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// Target `i`'s tracker (feature points, region); `None` while it is set aside
    /// ([`Untextured::Lost`]) or past the last target.
    pub fn target(&self, i: usize) -> Option<&TargetTracker> {
        match self.slots.get(i)? {
            Slot::Set { tracker, .. } => Some(tracker),
            Slot::Unset { .. } => None,
        }
    }

    /// The trackers of the targets that are set up, in target order.
    pub fn set_up_targets(&self) -> impl Iterator<Item = &TargetTracker> {
        (0..self.slots.len()).filter_map(|i| self.target(i))
    }

    /// The targets set aside for too little texture ([`Untextured::Lost`]): index, region and
    /// why, as the last try found.
    pub fn unset_targets(&self) -> impl Iterator<Item = (usize, Roi, &TrackError)> {
        self.slots.iter().enumerate().filter_map(|(i, s)| match s {
            Slot::Unset { roi, error, .. } => Some((i, *roi, error)),
            Slot::Set { .. } => None,
        })
    }

    /// The frame (counted from the tracker's first, 0) target `i` was set up on after being
    /// set aside; `None` for a target set up on the first frame or still set aside.
    pub fn set_up_late_on(&self, i: usize) -> Option<u64> {
        match self.slots.get(i)? {
            Slot::Set { late, .. } => late.map(|l| l.frame),
            Slot::Unset { .. } => None,
        }
    }

    /// The first reference-region tracker, if one was given.
    pub fn reference(&self) -> Option<&TargetTracker> {
        self.references.first()
    }

    /// Every reference-region tracker.
    pub fn references(&self) -> &[TargetTracker] {
        &self.references
    }

    /// The first reference region's latest measurement (its motion is the camera's).
    pub fn last_reference(&self) -> Option<&Measurement> {
        self.last_reference.as_ref()
    }

    /// The camera's motion in the last frame (roll, zoom, shift), fitted to the reference
    /// regions' points; `None` without a reference region or when the fit failed.
    pub fn camera(&self) -> Option<&CameraMotion> {
        self.camera.as_ref()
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
        // The camera: every converged point of every reference region seen, one similarity.
        // A region's own verdict is not taken as it is: a roll spreads its points, which
        // the fit explains; what counts is whether the fit keeps most of them and whether
        // the windows still correlate. Nor are its translation inliers: the consensus about
        // one displacement drops the windows far out in the roll's spread, and the similarity
        // of the rest read the roll short (`marker-roll`: 0.3-0.4 px off 170 px away).
        let mut first = None;
        let mut seen_any = false;
        let mut doubt = false;
        let mut windows = 0usize;
        self.pairs.clear();
        for (i, r) in self.references.iter_mut().enumerate() {
            let m = r.track(frame)?;
            if m.status != Status::Lost {
                r.converged_pairs(&mut self.pairs);
                if windowed(r.params()) {
                    windows += m.quality.points as usize;
                }
                seen_any = true;
                doubt |= m.quality.zncc < r.params().ok_zncc;
            }
            if i == 0 {
                first = Some(m);
            }
        }
        // Fewer than half the reference windows converged: most of the regions are hidden
        // or changed, and what is left pins the roll poorly.
        doubt |= 2 * self.pairs.len() < windows;
        let always = self.roll_evidence >= ROLLS;
        let window = if seen_any {
            CameraMotion::fit(&self.pairs, &mut self.buf, always)
        } else {
            None
        };
        self.camera = window;
        let mut refused = None;
        if let (Some(d), true) = (self.dense.as_mut(), seen_any) {
            // Start from the windows' fit with its roll and zoom whatever their significance,
            // or from the first region's translation (template-only methods have no points).
            let c = d.centre();
            let init = match CameraMotion::fit(&self.pairs, &mut self.buf, true) {
                Some(w) => Some(w.params_about(c)),
                None => first
                    .as_ref()
                    .filter(|r| r.status != Status::Lost)
                    .map(|r| [0.0, 0.0, r.dx_px, r.dy_px]),
            };
            let fit = init.and_then(|i| d.fit(frame, i));
            // No dense fit (too few of the regions' pixels match, or it did not settle): the
            // windows' similarity alone is not trusted.
            doubt |= fit.is_none();
            if let Some(f) = fit {
                let mut m = CameraMotion::from_dense(&f, window.as_ref(), always);
                if !always
                    && window.as_ref().is_some_and(|w| !w.significant)
                    && f.roll_zoom_z() < DENSE_ALONE_Z
                {
                    m = m.without_roll();
                }
                // The windows' fit should agree at the regions' corners.
                let agrees = window.as_ref().is_none_or(|w| {
                    d.corners().iter().all(|&q| {
                        let (a, b) = (m.displacement_at(q), w.displacement_at(q));
                        (a.0 - b.0).hypot(a.1 - b.1) <= AGREE_PX.max(5.0 * w.sigma_at(q))
                    })
                });
                if agrees {
                    doubt |= f.inlier_share < MIN_PIXEL_INLIERS;
                    self.camera = Some(m);
                } else {
                    // Refused for disagreeing with the windows: one of the two is wrong, and
                    // which is not known. The windows' fit is kept, and the gap between the
                    // two at each target counts in its sigma (`refused`).
                    doubt = true;
                    refused = Some(m);
                }
            }
        }
        if let Some(c) = &self.camera {
            self.roll_evidence +=
                ROLL_EVIDENCE_RATE * (c.significant as u8 as f64 - self.roll_evidence);
        }
        let cam_status = match (&self.camera, &first) {
            _ if self.references.is_empty() => Status::Ok,
            // No points to fit (a template-only method): the first region's translation.
            (None, Some(r)) if r.status != Status::Lost => r.status,
            (None, _) => Status::Lost,
            // A dense fit from the first region's translation alone.
            (Some(c), Some(r)) if c.dense && window.is_none() => {
                if doubt {
                    Status::Suspect
                } else {
                    r.status
                }
            }
            (Some(c), _) if doubt || 2 * c.points < c.offered || c.points < 6 => Status::Suspect,
            (Some(_), _) => Status::Ok,
        };
        let cam_doubts = match cam_status {
            Status::Ok => Doubts::NONE,
            Status::Suspect => Doubts::CAMERA,
            Status::Lost => Doubts::CAMERA_LOST,
        };
        // The camera's roll and zoom as kept: each target's windows see them at their own
        // positions (taken out of the scatter behind the target's standard error).
        let linear = self.camera.map(|c| {
            let p = c.params();
            (p[0], p[1])
        });
        // Inter-coded frames: the reference regions are pictures moved by motion vectors too,
        // off by their rounding as a whole (up to 1/8 px per axis) when the camera moves,
        // which neither the windows' scatter nor the dense fit's residuals show, and which
        // need not be the targets' own (other blocks, other textures, other vectors): the
        // camera's term, from its own recent motion at the regions' centre, is added at every
        // target beside the camera's covariance (measured on `shake` and `roll-zoom` through
        // libx264 at CRF 23: the camera is off by 0.06-0.10 px RMS in P and B frames).
        let cam_codec_px = match &self.camera {
            Some(c) if self.inter_coded => {
                let at = self.dense.as_ref().map_or(c.centre_px, |d| d.centre());
                let own = c.sigma_at(at);
                self.coded.sigma(c.displacement_at(at), own)
            }
            _ => 0.0,
        };
        self.frames_tracked += 1;
        for (i, slot) in self.slots.iter_mut().enumerate() {
            if let Slot::Unset { roi, error, wait } = slot {
                *wait = wait.saturating_sub(1);
                if *wait == 0 {
                    match TargetTracker::new(frame, *roi, &self.params) {
                        Ok(t) => {
                            *slot = Slot::Set {
                                tracker: Box::new(t),
                                late: Some(Late {
                                    fresh: true,
                                    frame: self.frames_tracked,
                                    ..Late::default()
                                }),
                            }
                        }
                        Err(e) => {
                            *error = e;
                            *wait = RETRY_SETUP_FRAMES;
                        }
                    }
                }
            }
            let (t, late) = match slot {
                Slot::Set { tracker, late } => (tracker, late),
                Slot::Unset { .. } => {
                    out.push(TrackerSample::set_aside(i, self.camera));
                    continue;
                }
            };
            let m = t.track_seen_by(frame, linear)?;
            let own = m.quality.sigma_px as f64;
            let (dx, dy, sigma) = match (&self.camera, self.references.is_empty()) {
                (_, true) => (m.dx_px, m.dy_px, own),
                (Some(c), false) => {
                    let p0 = t.measured_point(&m);
                    let (dx, dy) = c.remove(p0, (m.dx_px, m.dy_px));
                    // Each codec block's own rounding, as a roll and zoom when the camera
                    // keeps them (a translation-only camera applies none).
                    let p = c.params();
                    let blocks = if p[0] != 0.0 || p[1] != 0.0 {
                        self.blocks.roll_zoom_px(p0, cam_codec_px)
                    } else {
                        0.0
                    };
                    let gap = refused.as_ref().map_or(0.0, |r: &CameraMotion| {
                        let (a, b) = (r.displacement_at(p0), c.displacement_at(p0));
                        (a.0 - b.0).hypot(a.1 - b.1)
                    });
                    let cam = c.sigma_at(p0).hypot(cam_codec_px).hypot(blocks).hypot(gap);
                    (dx, dy, own.hypot(cam))
                }
                // The first region's translation, uncertain by its own standard error.
                (None, false) => match &first {
                    Some(r) => (
                        m.dx_px - r.dx_px,
                        m.dy_px - r.dy_px,
                        own.hypot(r.quality.sigma_px as f64),
                    ),
                    None => (m.dx_px, m.dy_px, f64::INFINITY),
                },
            };
            // The target's own turn: the image's less the camera's roll, when a turn was
            // measured at all (a target whose turn is not significant reports 0, not minus
            // the camera's roll: a still target under a rolling camera does not turn).
            let mut rot_deg = if m.quality.rot_deg != 0.0 {
                m.quality.rot_deg as f64 - self.camera.map_or(0.0, |c| c.roll_deg)
            } else {
                0.0
            };
            let (mut dx, mut dy, mut sigma) = (dx, dy, sigma);
            if let Some(l) = late.as_mut() {
                if l.fresh {
                    *l = Late {
                        fresh: false,
                        base: (dx, dy),
                        base_rot_deg: rot_deg,
                        base_sigma_px: sigma,
                        frame: l.frame,
                    };
                }
                dx -= l.base.0;
                dy -= l.base.1;
                rot_deg -= l.base_rot_deg;
                sigma = sigma.hypot(l.base_sigma_px);
            }
            let mut status = m.status.worst(cam_status);
            let mut doubts = m.quality.doubts | cam_doubts;
            // (NaN: a method without a standard error, judged by its own rules.)
            if status != Status::Lost && 3.0 * sigma > t.params().ok_error_px as f64 {
                status = Status::Suspect;
                doubts |= Doubts::IMPRECISE;
            }
            debug_assert_eq!(status, doubts.status(), "{doubts:?}");
            out.push(TrackerSample {
                target: i,
                dx_px: dx,
                dy_px: dy,
                status,
                doubts,
                sigma_px: sigma,
                rot_deg,
                camera: self.camera,
                raw: m,
            });
        }
        self.last_reference = first;
        Ok(())
    }

    /// Convenience wrapper around [`Tracker::track_into`] that allocates.
    pub fn track(&mut self, frame: &Frame) -> Result<Vec<TrackerSample>, TrackError> {
        let mut out = Vec::with_capacity(self.slots.len());
        self.track_into(frame, &mut out)?;
        Ok(out)
    }
}

#[cfg(test)]
#[path = "tracker_coded_tests.rs"]
mod coded_tests;

#[cfg(test)]
#[path = "tracker_aside_tests.rs"]
mod aside_tests;
