//! What a target reports per frame: a displacement, how far it can be trusted ([`Status`]), and
//! the figures behind that ([`Quality`]). Shared by the tracker, the pipeline, the store and the
//! API.

/// How far a sample can be trusted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Status {
    /// Consistent, well-conditioned, confirmed.
    Ok,
    /// A value is given but something disagrees (few inliers, low correlation, cross-check).
    Suspect,
    /// No trustworthy value: the target is occluded, out of view or not found. The displacement
    /// fields then hold the prediction, and the target is searched for in the next frame.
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

impl std::str::FromStr for Status {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ok" => Ok(Status::Ok),
            "suspect" => Ok(Status::Suspect),
            "lost" => Ok(Status::Lost),
            _ => Err(format!("'{s}' is not a status (ok, suspect, lost)")),
        }
    }
}

/// Quality figures of one sample.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Quality {
    /// Points kept as inliers.
    pub inliers: u32,
    /// Points the target has.
    pub points: u32,
    /// Median ZNCC between the inliers' reference windows and their windows in this frame.
    pub zncc: f32,
    /// Median RMS residual after photometric normalisation, grey levels.
    pub residual: f32,
    /// Smallest eigenvalue of the LK normal matrix per pixel, median over points (grey²/px²).
    pub min_eig: f32,
    /// Median forward-backward error of the windows that were checked, px: only questionable
    /// windows are (residual above the others', correlation below `ok_zncc`), so 0 means none
    /// needed it. NaN when the check is off.
    pub fb_error_px: f32,
    /// Distance between the LK result and the ZNCC template cross-check, px (NaN when off).
    pub crosscheck_px: f32,
    /// Robust spread of the inliers around the consensus, px.
    pub spread_px: f32,
    /// Pyramid levels used above full resolution.
    pub levels: u32,
    /// True when this frame needed a template search to find the target.
    pub reacquired: bool,
    /// Standard error of the displacement (radial, 1 sigma), px: for the LK methods the
    /// largest of the windows' scatter, the LK covariance figure and the white-noise model
    /// (with the camera's, the codec's and, for the one-solve methods, the unconverged
    /// step's terms; docs/tracker.md); for the template methods the match's setup-measured
    /// bias, noise and model-error terms. Ok needs three of it within `ok_error_px`.
    /// Infinite for a lost sample; 0 where nothing was measured (frame 0, a stored row).
    pub sigma_px: f32,
    /// Rotation of the points about the region's centre in the image, degrees (0 with the
    /// translation model); the camera's roll is still in it.
    pub rot_deg: f32,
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
