//! dispwatch: camera-based structural displacement monitoring.
//!
//! # Layout
//!
//! One folder a concern; a module uses only those above it in this list, never the reverse.
//!
//! - [`track`]: the pure numeric core (filters, interpolation, pyramids, corners, centroid,
//!   Lucas–Kanade solvers, template matching, targets). No clock, no files, no logging.
//! - [`synth`]: test sequences with exactly known motion (pure, deterministic).
//! - [`calib`]: pixels to millimetres (scale factor, checkerboard, lens distortion).
//! - [`capture`]: frame sources (files, video, cameras, generated scenes).
//! - [`plot`]: time-history PNGs.
//! - [`cmd`]: the command implementations behind `main.rs`.
#![cfg_attr(test, allow(clippy::unwrap_used))]
pub mod calib;
pub mod capture;
pub mod cmd;
pub mod plot;
pub mod synth;
pub mod track;
