//! dispwatch: camera-based structural displacement monitoring.
#![cfg_attr(test, allow(clippy::unwrap_used))]
pub mod capture;
pub mod cmd;
pub mod track;

// Synthetic test sequences with known motion, and time-history plots.
pub mod plot;
pub mod synth;
