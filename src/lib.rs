//! dispwatch: camera-based structural displacement monitoring.
pub mod capture;
pub mod track;
pub mod calib;
pub mod cmd;
