//! dispwatch: camera-based structural displacement monitoring.
pub mod capture;
pub mod track;

// Synthetic test sequences with known motion, and time-history plots.
pub mod plot;
pub mod synth;
