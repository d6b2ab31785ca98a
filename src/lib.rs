//! dispwatch: camera-based structural displacement monitoring.
pub mod calib;
pub mod capture;
pub mod cmd;
pub mod track;
