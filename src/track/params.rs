//! Tracker parameters, each selectable by name (`FromStr` / `Display` use the CLI spelling).

use super::TrackError;

macro_rules! named_enum {
    ($(#[$m:meta])* $name:ident { $($(#[$vm:meta])* $var:ident => $s:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub enum $name { $($(#[$vm])* $var),+ }
        impl $name {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$var),+];
            /// The name used on the command line and in config files.
            pub fn name(self) -> &'static str { match self { $($name::$var => $s),+ } }
        }
        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result { f.write_str(self.name()) }
        }
        impl std::str::FromStr for $name {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                $(if s.eq_ignore_ascii_case($s) { return Ok($name::$var); })+
                let names: Vec<&str> = $name::ALL.iter().map(|v| v.name()).collect();
                Err(format!("'{}' is not one of: {}", s, names.join(", ")))
            }
        }
    };
}

named_enum! {
    /// Which Lucas–Kanade solver tracks the points.
    Method {
        /// Traditional LK (Eq. 11): one level, one solve, no iteration.
        Lk => "lk",
        /// Pyramid LK (Eq. 12–13): one solve per level, coarse to fine.
        Pyramid => "pyramid",
        /// Iterative warp LK at full resolution until the update is below `tolerance_px`.
        Warp => "warp",
        /// Iterative warp LK at every pyramid level (the default).
        PyramidWarp => "pyramid-warp",
        /// No LK: sub-pixel ZNCC template matching of the whole region (the cross-check).
        Template => "template",
        /// No LK: sub-pixel SSD template matching (the paper's Eq. 14); breaks under lighting
        /// changes, kept for comparison with the paper.
        TemplateSsd => "template-ssd",
    }
}

named_enum! {
    /// Gradient operator used for the LK system (see [`crate::track::filter`]).
    Gradient {
        /// (f(x+1) - f(x-1)) / 2.
        Central => "central",
        /// Sobel 3x3, normalised to unit gain.
        Sobel => "sobel",
        /// Scharr 3x3, normalised to unit gain.
        Scharr => "scharr",
        /// Five-tap fourth-order central difference: nearly unbiased up to high frequencies.
        Central5 => "central5",
        /// The derivative of the cubic B-spline interpolant: central difference of the spline
        /// coefficients. The most accurate here (0.14 % gain error at 0.7 rad/px).
        Spline => "spline",
        /// The paper's second-derivative Sobel variant: LK on the Gaussian-derivative images,
        /// whose gradients come from Sobel (so the system is built from second derivatives).
        SobelSecond => "sobel2",
    }
}

named_enum! {
    /// Sub-pixel interpolation of the current frame.
    Interp {
        /// Bilinear (2x2).
        Bilinear => "bilinear",
        /// Keys cubic convolution, a = -0.5 (4x4).
        Bicubic => "bicubic",
        /// Cubic B-spline with exact prefilter (4x4): the most accurate here.
        BSpline => "bspline",
    }
}

named_enum! {
    /// How feature points are chosen inside a target's region.
    FeatureKind {
        /// Harris corner response R = det(M) - k trace(M)^2, k = 0.04 (Eq. 6–7).
        Harris => "harris",
        /// Shi–Tomasi: the smaller eigenvalue of M.
        ShiTomasi => "shi-tomasi",
        /// The centroid of the segmented object (Otsu threshold, largest connected component).
        Centroid => "centroid",
        /// A regular grid of windows over the region, kept where the texture is strong enough.
        Grid => "grid",
    }
}

named_enum! {
    /// How a target's points combine into one displacement.
    TargetModel {
        /// The mean of the inliers' displacements: the target translates (the paper's).
        Translation => "translation",
        /// A similarity (rotation, scale, translation) fitted to the points, reporting the
        /// displacement of the region's centre and its rotation (`rot_deg`): a target that
        /// rotates or a camera that rolls.
        Similarity => "similarity",
    }
}

/// Every knob of the tracker, with defaults that work without tuning.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackParams {
    /// LK solver.
    pub method: Method,
    /// Gradient operator.
    pub gradient: Gradient,
    /// Interpolation of the current frame at sub-pixel positions.
    pub interp: Interp,
    /// Feature point selection.
    pub features: FeatureKind,
    /// Gaussian pre-smoothing sigma, px (0 = none). Applied to reference and current frames.
    pub smooth_sigma_px: f32,
    /// Side of the square LK window around each point, px (odd; even values are rounded up).
    pub window_px: u32,
    /// Pyramid levels above full resolution that may be used (0 = none).
    pub max_levels: u32,
    /// Maximum number of feature points per target.
    pub max_points: u32,
    /// Minimum distance between two feature points, px.
    pub min_distance_px: f32,
    /// Harris constant k (Eq. 6).
    pub harris_k: f32,
    /// Iterative methods stop when the update is below this, px.
    pub tolerance_px: f32,
    /// Iteration cap per pyramid level for the iterative methods.
    pub max_iterations: u32,
    /// A point whose ZNCC with its reference window falls below this is rejected (-1..1).
    pub min_zncc: f32,
    /// Below this ZNCC (but above `min_zncc`) a target is reported suspect.
    pub ok_zncc: f32,
    /// Points further than this from the target's consensus displacement are outliers
    /// whatever the spread, px; closer ones must also lie within three robust standard
    /// deviations of the points (at least 0.05 px).
    pub inlier_px: f32,
    /// Share of the points that must agree for the sample to be ok (0..1).
    pub min_inlier_share: f32,
    /// Forward-backward check: a point whose backward track misses its origin by more than
    /// this is rejected, px (0 = off).
    pub fb_max_px: f32,
    /// Search radius for re-acquiring a lost target by template matching, px.
    pub search_radius_px: u32,
    /// Re-acquire a target by template search when LK fails (off = the solver alone, as in
    /// the paper's traditional LK).
    pub reacquire: bool,
    /// Template cross-check: the LK result and the ZNCC template match must agree within
    /// this, px, or the sample is suspect (0 = no cross-check).
    pub crosscheck_px: f32,
    /// A sample is ok only when three of its standard errors (`sigma_px`) are within this,
    /// px (default 0.1). Raise it where the alarm thresholds are far above a tenth of a pixel
    /// and the frames cannot be that precise (an H.264 network camera: its moving targets'
    /// sigma carries the motion vectors' rounding, about 0.1 px).
    pub ok_error_px: f32,
    /// How the points combine: translation only, or a similarity about the region's centre.
    pub target_model: TargetModel,
    /// Choose the window from the measured noise of each target's region at setup: a
    /// noise-limited region gets a larger window and a texture floor relative to its noise
    /// (docs/tracker.md, "Noise-adaptive parameters"); other regions use exactly these
    /// parameters. Off = these parameters whatever the noise.
    pub adapt_to_noise: bool,
    /// The frames went through an inter-frame codec (H.264, HEVC, VP9...) or nothing says
    /// they did not: a frame may be a previous picture moved by quantised motion vectors, an
    /// error common to all windows of a target that their scatter cannot show. Each sample's
    /// standard error then carries the motion-vector rounding for the target's recent motion
    /// (docs/tracker.md, "Noise", inter-coded frames). Set by whoever builds the tracker from
    /// the source's coding (`capture::Coding`); off for raw and intra-coded frames.
    pub inter_coded: bool,
}

impl Default for TrackParams {
    fn default() -> Self {
        Self {
            method: Method::PyramidWarp,
            gradient: Gradient::Scharr,
            interp: Interp::BSpline,
            features: FeatureKind::ShiTomasi,
            smooth_sigma_px: 1.0,
            window_px: 21,
            max_levels: 3,
            max_points: 16,
            min_distance_px: 8.0,
            harris_k: 0.04,
            tolerance_px: 0.001,
            max_iterations: 20,
            min_zncc: 0.7,
            ok_zncc: 0.9,
            inlier_px: 1.0,
            min_inlier_share: 0.5,
            fb_max_px: 0.3,
            search_radius_px: 200,
            reacquire: true,
            crosscheck_px: 1.0,
            ok_error_px: 0.1,
            target_model: TargetModel::Similarity,
            adapt_to_noise: true,
            inter_coded: false,
        }
    }
}

impl TrackParams {
    /// The defaults for `method`. The one-solve methods (`lk`, `pyramid`) linearise the image
    /// once, which is accurate only where the image is smooth on the scale of the motion, so
    /// they smooth more (sigma 2.5 px), use a larger window (31 px) and the spline gradient,
    /// whose gain error would otherwise pass straight into the displacement. The iterative
    /// methods converge to the same answer whatever the gradient and need little smoothing.
    pub fn for_method(method: Method) -> Self {
        let base = Self {
            method,
            ..Self::default()
        };
        match method {
            Method::Lk | Method::Pyramid => Self {
                gradient: Gradient::Spline,
                smooth_sigma_px: 2.5,
                window_px: 31,
                ..base
            },
            _ => base,
        }
    }

    /// Checks every field against its range; the error names the field and the range.
    pub fn validate(&self) -> Result<(), TrackError> {
        fn bad(name: &'static str, value: impl ToString, expected: &'static str) -> TrackError {
            TrackError::BadParam {
                name,
                value: value.to_string(),
                expected,
            }
        }
        let finite = |v: f32| v.is_finite();
        if !finite(self.smooth_sigma_px) || !(0.0..=10.0).contains(&self.smooth_sigma_px) {
            return Err(bad("smooth_sigma_px", self.smooth_sigma_px, "0 to 10 px"));
        }
        if !(5..=101).contains(&self.window_px) {
            return Err(bad("window_px", self.window_px, "5 to 101 px"));
        }
        if self.max_levels > 6 {
            return Err(bad("max_levels", self.max_levels, "0 to 6"));
        }
        if !(1..=1000).contains(&self.max_points) {
            return Err(bad("max_points", self.max_points, "1 to 1000"));
        }
        if !finite(self.min_distance_px) || !(1.0..=500.0).contains(&self.min_distance_px) {
            return Err(bad("min_distance_px", self.min_distance_px, "1 to 500 px"));
        }
        if !finite(self.harris_k) || !(0.0..=0.25).contains(&self.harris_k) {
            return Err(bad("harris_k", self.harris_k, "0 to 0.25"));
        }
        if !finite(self.tolerance_px) || !(1e-6..=1.0).contains(&self.tolerance_px) {
            return Err(bad("tolerance_px", self.tolerance_px, "0.000001 to 1 px"));
        }
        if !(1..=200).contains(&self.max_iterations) {
            return Err(bad("max_iterations", self.max_iterations, "1 to 200"));
        }
        if !finite(self.min_zncc) || !(-1.0..=1.0).contains(&self.min_zncc) {
            return Err(bad("min_zncc", self.min_zncc, "-1 to 1"));
        }
        if !finite(self.ok_zncc) || !(self.min_zncc..=1.0).contains(&self.ok_zncc) {
            return Err(bad("ok_zncc", self.ok_zncc, "min_zncc to 1"));
        }
        if !finite(self.inlier_px) || !(0.01..=100.0).contains(&self.inlier_px) {
            return Err(bad("inlier_px", self.inlier_px, "0.01 to 100 px"));
        }
        if !finite(self.min_inlier_share) || !(0.0..=1.0).contains(&self.min_inlier_share) {
            return Err(bad("min_inlier_share", self.min_inlier_share, "0 to 1"));
        }
        if !finite(self.fb_max_px) || !(0.0..=100.0).contains(&self.fb_max_px) {
            return Err(bad("fb_max_px", self.fb_max_px, "0 (off) to 100 px"));
        }
        if self.search_radius_px > 4096 {
            return Err(bad(
                "search_radius_px",
                self.search_radius_px,
                "0 to 4096 px",
            ));
        }
        if !finite(self.crosscheck_px) || !(0.0..=100.0).contains(&self.crosscheck_px) {
            return Err(bad(
                "crosscheck_px",
                self.crosscheck_px,
                "0 (off) to 100 px",
            ));
        }
        if !finite(self.ok_error_px) || !(0.01..=10.0).contains(&self.ok_error_px) {
            return Err(bad("ok_error_px", self.ok_error_px, "0.01 to 10 px"));
        }
        Ok(())
    }

    /// Half of the LK window, px (the window is `2 * half + 1` wide).
    pub fn half_window(&self) -> usize {
        (self.window_px as usize) / 2
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>().unwrap(), *m);
        }
        for g in Gradient::ALL {
            assert_eq!(g.name().parse::<Gradient>().unwrap(), *g);
        }
        assert!("nope".parse::<Interp>().unwrap_err().contains("bspline"));
    }

    #[test]
    fn defaults_validate_and_bad_values_name_the_field() {
        TrackParams::default().validate().unwrap();
        let p = TrackParams {
            window_px: 2,
            ..Default::default()
        };
        let e = p.validate().unwrap_err().to_string();
        assert!(e.contains("window_px"), "{e}");
        let p = TrackParams {
            smooth_sigma_px: f32::NAN,
            ..Default::default()
        };
        assert!(p.validate().is_err());
    }
}
