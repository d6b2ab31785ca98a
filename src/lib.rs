//! dispwatch: camera-based structural displacement monitoring.
#![cfg_attr(test, allow(clippy::unwrap_used))]
pub mod calib;
pub mod capture;
pub mod cmd;
pub mod plot;
pub mod synth;
pub mod track;
