//! dispwatch: camera-based structural displacement monitoring.
pub mod capture;
pub mod plot;
pub mod synth;
pub mod track;
