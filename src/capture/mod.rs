//! Frame sources: files (folders of frames, video through ffmpeg), cameras, generated scenes.
//!
//! Owns devices and files; knows nothing of tracking or HTTP. Every source the daemon runs
//! implements [`FrameSource`]; the pipeline's capture thread drives it, paces it, and reopens
//! it with [`backoff::Backoff`] when it fails.

pub mod backoff;
pub mod files;
#[cfg(feature = "libav")]
pub mod libav;
pub mod pixel_format;
pub mod replay;
pub mod settings;
pub mod source;
pub mod stream;
pub mod synthetic;
pub mod v4l2;
pub mod video;

pub use files::{CaptureError, FolderFrames};
pub use settings::{
    Pace, ReplayConfig, SourceConfig, StreamConfig, SyntheticConfig, Transport, V4l2Config,
};
pub use source::{
    open_source, CapturedFrame, Coding, CodingReport, FrameSource, SourceError, SourceInfo,
    SourceReport,
};
pub use video::{VideoDecoder, VideoFrames};
