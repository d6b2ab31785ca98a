//! The one trait every frame source implements, and building a source from the config.

use std::sync::Arc;
use std::time::Duration;

use super::settings::{Pace, SourceConfig};
use crate::track::{Frame, Roi};

/// Why a source is down. Every variant but [`SourceError::BadFrame`] marks the source down
/// and is retried by the pipeline; none ends the daemon.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SourceError {
    /// One frame could not be used (a truncated or corrupt file, a wrong size) but the source
    /// is fine: the frame is counted invalid and the next one is read. A source that only
    /// delivers these for longer than the stall timeout is marked down.
    #[error("{what} delivered an unusable frame: {reason}")]
    BadFrame { what: String, reason: String },
    #[error("cannot open {what}: {reason}")]
    Open { what: String, reason: String },
    #[error("reading {what} failed: {reason}")]
    Read { what: String, reason: String },
    #[error("{what} delivered no frame for {seconds:.1} s")]
    Stalled { what: String, seconds: f64 },
    #[error("{what} is not available in this build: {reason}")]
    Unsupported { what: String, reason: String },
}

/// What an opened source delivers.
#[derive(Clone, Debug, PartialEq)]
pub struct SourceInfo {
    /// Frame width, px (0 when only the first frame will tell).
    pub width: usize,
    /// Frame height, px (0 when only the first frame will tell).
    pub height: usize,
    /// Nominal frame rate, frames/s, when known.
    pub fps: Option<f64>,
    /// `Realtime`: the capture thread waits until each frame's `source_time_s` (replays,
    /// synthetic); `Fast`: no waiting. Live cameras are paced by the device and say `Fast`.
    pub pace: Pace,
}

/// One frame as a source delivers it.
#[derive(Clone, Debug)]
pub struct CapturedFrame {
    /// Shared so an in-memory replay does not copy, and the ring never copies.
    pub frame: Arc<Frame>,
    /// Source clock, s: driver timestamp for cameras, `index / fps` for replays and the
    /// synthetic scene. Monotonic within one open; replays continue it across loops.
    pub source_time_s: f64,
}

/// What a source says about itself beside its frames, for health (`sources[]`): the camera
/// controls as set and read back, warnings (an automatic focus or exposure left on, a
/// refused control value), and which clock stamps its frames.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct SourceReport {
    /// `[source.controls]`, requested vs actual (V4L2 only).
    pub controls: Vec<super::v4l2::controls::ControlReadback>,
    /// Things the operator should fix, each with how.
    pub warnings: Vec<String>,
    /// What `source_time_s` is: `driver` (V4L2 buffer timestamps), `stream` (the stream's own
    /// presentation timestamps), `receive` (the time each frame was received, since open), or
    /// `frame-index` (replays and the synthetic scene: index / fps). `None` when unknown.
    pub clock: Option<&'static str>,
}

/// A source of grey frames, driven from one dedicated thread (blocking calls are fine).
pub trait FrameSource: Send {
    /// A short human description (`v4l2 /dev/video0`, `replay /data/run3`).
    fn describe(&self) -> String;

    /// Opens (or reopens after a failure) the source.
    fn open(&mut self) -> Result<SourceInfo, SourceError>;

    /// Blocks for the next frame, at most about `timeout`; `Ok(None)` is the end of the input
    /// (a non-looping replay). A source that cannot honour the timeout returns
    /// [`SourceError::Stalled`] when it is exceeded.
    fn next_frame(&mut self, timeout: Duration) -> Result<Option<CapturedFrame>, SourceError>;

    /// Releases the device or file; the next call is `open`.
    fn close(&mut self);

    /// The source's report after the latest `open` (read by the capture thread after each).
    fn report(&self) -> SourceReport {
        SourceReport::default()
    }
}

/// Builds the source `cfg` describes (not opened yet). The synthetic scene draws its targets
/// at `targets` and its fixed reference at `reference`; `scale` (mm/px) converts its
/// `amplitude_mm`.
pub fn open_source(
    cfg: &SourceConfig,
    targets: &[Roi],
    reference: Option<Roi>,
    scale: Option<(f64, f64)>,
) -> Box<dyn FrameSource> {
    match cfg {
        SourceConfig::Synthetic(s) => Box::new(super::synthetic::SyntheticSource::new(
            s, targets, reference, scale,
        )),
        SourceConfig::Replay(r) => Box::new(super::replay::ReplaySource::new(r.clone())),
        SourceConfig::V4l2(v) => super::v4l2::source(v.clone()),
        SourceConfig::Stream(st) => Box::new(super::stream::StreamSource::new(st.clone())),
    }
}
