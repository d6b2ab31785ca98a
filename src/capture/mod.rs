//! Frame sources: files (folders of frames, video through ffmpeg), cameras, generated scenes.
//!
//! Owns devices and files; knows nothing of tracking or HTTP.

pub mod files;

pub use files::{CaptureError, FolderFrames};
