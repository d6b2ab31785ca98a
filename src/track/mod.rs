//! The pure numeric tracking core: images in, displacements out.
//!
//! No clock, no files, no logging, no async: every function is deterministic and takes its
//! parameters explicitly. The daemon (`pipeline`) and the offline command (`analyze`) both drive
//! [`Tracker`], so they produce the same numbers for the same frames.
//!
//! Layers, lowest first: [`image`] (frames and `f32` images), [`filter`] (Gaussian smoothing,
//! gradient operators), [`interp`] (bilinear, bicubic, cubic B-spline), [`pyramid`],
//! [`corners`] (Harris, Shi–Tomasi), [`centroid`] (Otsu + connected components), [`lk`] (the
//! Lucas–Kanade solvers), [`template`] (SSD / ZNCC matching), [`target`] (one region of
//! interest -> one displacement per frame), and [`Tracker`] (many targets plus an optional
//! reference region that removes camera shake). [`rng`] (SplitMix64) serves every generated image
//! (`synth`, the demo source, rendered checkerboards); [`testscene`] makes the core's own test
//! and benchmark scenes.

pub mod camera;
pub mod centroid;
pub mod corners;
pub mod filter;
pub mod image;
pub mod interp;
pub mod lk;
pub mod motion;
pub mod noise;
pub mod params;
pub mod pyramid;
pub mod rng;
pub mod target;
pub mod template;
pub mod testscene;
mod tracker;

pub use camera::CameraMotion;
pub use image::{Frame, FramePixels, Image, ImageF32};
pub use params::{FeatureKind, Gradient, Interp, Method, TargetModel, TrackParams};
pub use target::{Doubts, Measurement, Quality, Status, TargetTracker};
pub use tracker::{Tracker, TrackerSample, Untextured, RETRY_SETUP_FRAMES};

/// A rectangular region of interest in frame pixels: top-left corner and size.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Roi {
    /// Left edge, px.
    pub x: u32,
    /// Top edge, px.
    pub y: u32,
    /// Width, px.
    pub w: u32,
    /// Height, px.
    pub h: u32,
}

impl Roi {
    /// Centre of the region in pixel coordinates.
    pub fn centre(&self) -> (f64, f64) {
        (
            self.x as f64 + (self.w as f64 - 1.0) / 2.0,
            self.y as f64 + (self.h as f64 - 1.0) / 2.0,
        )
    }

    /// True when the whole region lies inside a `width` x `height` frame.
    pub fn fits(&self, width: usize, height: usize) -> bool {
        self.w > 0
            && self.h > 0
            && (self.x as u64 + self.w as u64) <= width as u64
            && (self.y as u64 + self.h as u64) <= height as u64
    }
}

impl std::fmt::Display for Roi {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{},{},{},{}", self.x, self.y, self.w, self.h)
    }
}

impl std::str::FromStr for Roi {
    type Err = String;
    /// Parses `X,Y,W,H` (non-negative integers, W and H at least 1).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        if parts.len() != 4 {
            return Err(format!(
                "region '{s}' must be X,Y,W,H (four non-negative integers)"
            ));
        }
        let mut v = [0u32; 4];
        for (i, p) in parts.iter().enumerate() {
            v[i] = p.parse().map_err(|_| {
                format!(
                    "region '{s}': '{p}' is not a non-negative integer (expected X,Y,W,H in px)"
                )
            })?;
        }
        if v[2] == 0 || v[3] == 0 {
            return Err(format!(
                "region '{s}': width and height must be at least 1 px"
            ));
        }
        Ok(Roi {
            x: v[0],
            y: v[1],
            w: v[2],
            h: v[3],
        })
    }
}

/// What can go wrong in the numeric core.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum TrackError {
    #[error("image buffer of {len} values does not match {width}x{height}")]
    BadImageBuffer {
        width: usize,
        height: usize,
        len: usize,
    },
    #[error("region {roi} does not fit in the {width}x{height} frame")]
    RoiOutside {
        roi: Roi,
        width: usize,
        height: usize,
    },
    #[error("region {roi} is too small: at least {min_px}x{min_px} px is needed")]
    RoiTooSmall { roi: Roi, min_px: u32 },
    #[error("frame is {width}x{height} but the reference frame was {ref_width}x{ref_height}")]
    FrameSizeChanged {
        width: usize,
        height: usize,
        ref_width: usize,
        ref_height: usize,
    },
    #[error("region {roi} has too little texture to track (no usable feature point found)")]
    NoTexture { roi: Roi },
    #[error("parameter {name} = {value} is out of range: {expected}")]
    BadParam {
        name: &'static str,
        value: String,
        expected: &'static str,
    },
}
