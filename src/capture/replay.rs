//! Replays: a folder of frames or a video file (ffmpeg), and frames held in memory
//! (benchmarks, tests). Time is `index / fps`; looping continues the clock.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::Duration;

use super::files::{list_frame_files, CaptureError, FolderFrames};
use super::settings::{Pace, ReplayConfig};
use super::source::{
    CapturedFrame, Coding, CodingReport, FrameSource, SourceError, SourceInfo, SourceReport,
};
use super::video::{VideoFrames, VideoKiller};
use crate::track::Frame;

/// Frame rate of a folder replay when the config gives none, frames/s.
pub const DEFAULT_FOLDER_FPS: f64 = 30.0;

enum Input {
    Folder(FolderFrames),
    /// Decoded on a reader thread so `next_frame` can honour its timeout even when ffmpeg
    /// hangs; the killer ends the child on close.
    Video {
        rx: Receiver<Result<Frame, CaptureError>>,
        killer: VideoKiller,
    },
}

/// A folder or video replay as a [`FrameSource`].
pub struct ReplaySource {
    cfg: ReplayConfig,
    input: Option<Input>,
    fps: f64,
    index: u64,
    size: Option<(usize, usize)>,
    /// Folder files in a row that could not be used, across loops (reset by a good one).
    bad_run: usize,
    /// How the frames were coded: a folder's images raw (JPEG files intra), a video file's
    /// from its codec.
    coding: Coding,
}

impl ReplaySource {
    pub fn new(cfg: ReplayConfig) -> Self {
        Self {
            fps: cfg.fps.unwrap_or(DEFAULT_FOLDER_FPS),
            cfg,
            input: None,
            index: 0,
            size: None,
            bad_run: 0,
            coding: Coding::Unknown,
        }
    }

    fn what(&self) -> String {
        format!("replay {}", self.cfg.path.display())
    }

    fn start(&mut self) -> Result<(), SourceError> {
        let open_err = |e: CaptureError| SourceError::Open {
            what: self.what(),
            reason: e.to_string(),
        };
        let path = &self.cfg.path;
        if path.is_dir() {
            let folder = FolderFrames::open(path).map_err(open_err)?;
            self.coding = super::source::folder_coding(path);
            self.input = Some(Input::Folder(folder));
        } else {
            let video = VideoFrames::open(path).map_err(open_err)?;
            self.coding = video.coding();
            if self.cfg.fps.is_none() {
                self.fps = video.fps().unwrap_or(DEFAULT_FOLDER_FPS);
            }
            let info = video.info();
            self.size = Some((info.width, info.height));
            let killer = video.killer();
            let (tx, rx) = mpsc::sync_channel(2);
            std::thread::Builder::new()
                .name("dispwatch-ffmpeg-read".into())
                .spawn(move || {
                    for item in video {
                        if tx.send(item).is_err() {
                            break;
                        }
                    }
                })
                .map_err(|e| SourceError::Open {
                    what: format!("replay {}", path.display()),
                    reason: format!("cannot start the reader thread: {e}"),
                })?;
            self.input = Some(Input::Video { rx, killer });
        }
        Ok(())
    }

    fn read(&mut self, timeout: Duration) -> Result<Option<Frame>, SourceError> {
        let what = self.what();
        match self.input.as_mut() {
            None => Err(SourceError::Read {
                what,
                reason: "not opened".into(),
            }),
            Some(Input::Folder(f)) => {
                let files = f.len();
                match f.next() {
                    None => Ok(None),
                    Some(Ok(frame)) => {
                        self.bad_run = 0;
                        Ok(Some(frame))
                    }
                    Some(Err(e)) => {
                        // One bad file is skipped; a folder that was removed or emptied, or
                        // a full pass without one usable file, is the source failing.
                        if let Err(gone) = list_frame_files(&self.cfg.path) {
                            return Err(SourceError::Read {
                                what,
                                reason: gone.to_string(),
                            });
                        }
                        self.bad_run += 1;
                        if self.bad_run >= files {
                            return Err(SourceError::Read {
                                what,
                                reason: format!(
                                    "none of the {files} frame files could be used (last: {e})"
                                ),
                            });
                        }
                        Err(SourceError::BadFrame {
                            what,
                            reason: e.to_string(),
                        })
                    }
                }
            }
            Some(Input::Video { rx, .. }) => match rx.recv_timeout(timeout) {
                Ok(r) => r.map(Some).map_err(|e| SourceError::Read {
                    what,
                    reason: e.to_string(),
                }),
                Err(RecvTimeoutError::Disconnected) => Ok(None),
                Err(RecvTimeoutError::Timeout) => Err(SourceError::Stalled {
                    what,
                    seconds: timeout.as_secs_f64(),
                }),
            },
        }
    }
}

impl ReplaySource {
    /// As `read`, and a skipped file keeps its slot on the clock (the next frame's time is
    /// still its position in the folder over the rate).
    fn read_counted(&mut self, timeout: Duration) -> Result<Option<Frame>, SourceError> {
        let r = self.read(timeout);
        if matches!(r, Err(SourceError::BadFrame { .. })) {
            self.index += 1;
        }
        r
    }
}

impl FrameSource for ReplaySource {
    fn describe(&self) -> String {
        self.what()
    }

    fn report(&self) -> SourceReport {
        SourceReport {
            clock: Some("frame-index"),
            coding: Some(CodingReport {
                coding: self.coding,
                from: if self.cfg.coding != "auto" {
                    "config".to_string()
                } else if self.cfg.path.is_dir() {
                    "frame files".to_string()
                } else if self.coding == Coding::Unknown {
                    "not found".to_string()
                } else {
                    "ffmpeg's codec name".to_string()
                },
            }),
            ..SourceReport::default()
        }
    }

    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        self.close();
        self.bad_run = 0;
        self.start()?;
        if let Ok(Some(c)) = super::settings::coding_override(&self.cfg.coding) {
            self.coding = c;
        }
        let (width, height) = self.size.unwrap_or((0, 0));
        Ok(SourceInfo {
            width,
            height,
            fps: Some(self.fps),
            pace: self.cfg.pace,
            coding: self.coding,
        })
    }

    fn next_frame(&mut self, timeout: Duration) -> Result<Option<CapturedFrame>, SourceError> {
        let mut frame = self.read_counted(timeout)?;
        if frame.is_none() && self.cfg.looping && self.index > 0 {
            self.close();
            self.start()?;
            frame = self.read_counted(timeout)?;
        }
        let Some(frame) = frame else {
            return Ok(None);
        };
        let source_time_s = self.index as f64 / self.fps;
        self.index += 1;
        Ok(Some(CapturedFrame {
            frame: Arc::new(frame),
            source_time_s,
        }))
    }

    fn close(&mut self) {
        if let Some(Input::Video { killer, .. }) = self.input.take() {
            killer.kill();
        }
    }
}

/// Frames held in memory, replayed `repeat` times (or forever): no decode, no copy.
pub struct MemoryReplay {
    frames: Arc<Vec<Arc<Frame>>>,
    fps: f64,
    pace: Pace,
    total: Option<u64>,
    index: u64,
}

impl MemoryReplay {
    /// `total` frames in all (cycling through `frames`), `None` for endless.
    pub fn new(frames: Vec<Frame>, fps: f64, pace: Pace, total: Option<u64>) -> Self {
        Self {
            frames: Arc::new(frames.into_iter().map(Arc::new).collect()),
            fps,
            pace,
            total,
            index: 0,
        }
    }
}

impl FrameSource for MemoryReplay {
    fn describe(&self) -> String {
        format!("memory replay of {} frames", self.frames.len())
    }

    fn report(&self) -> SourceReport {
        SourceReport {
            clock: Some("frame-index"),
            ..Default::default()
        }
    }

    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        let first = self.frames.first().ok_or_else(|| SourceError::Open {
            what: self.describe(),
            reason: "no frames".into(),
        })?;
        Ok(SourceInfo {
            width: first.width(),
            height: first.height(),
            fps: Some(self.fps),
            pace: self.pace,
            coding: Coding::Raw,
        })
    }

    fn next_frame(&mut self, _timeout: Duration) -> Result<Option<CapturedFrame>, SourceError> {
        if self.total.is_some_and(|t| self.index >= t) || self.frames.is_empty() {
            return Ok(None);
        }
        let frame = self.frames[(self.index % self.frames.len() as u64) as usize].clone();
        let source_time_s = self.index as f64 / self.fps;
        self.index += 1;
        Ok(Some(CapturedFrame {
            frame,
            source_time_s,
        }))
    }

    fn close(&mut self) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_png(path: &std::path::Path, v: u8) {
        image::GrayImage::from_pixel(8, 6, image::Luma([v]))
            .save(path)
            .unwrap();
    }

    #[test]
    fn folder_replay_loops_and_keeps_the_clock() {
        let dir = tempfile::tempdir().unwrap();
        write_png(&dir.path().join("a.png"), 1);
        write_png(&dir.path().join("b.png"), 2);
        let mut src = ReplaySource::new(ReplayConfig {
            path: dir.path().to_path_buf(),
            fps: Some(10.0),
            pace: Pace::Fast,
            looping: true,
            coding: "auto".into(),
        });
        src.open().unwrap();
        let t = Duration::from_secs(1);
        let got: Vec<(f32, f64)> = (0..5)
            .map(|_| {
                let f = src.next_frame(t).unwrap().unwrap();
                (f.frame.get(0, 0), f.source_time_s)
            })
            .collect();
        assert_eq!(
            got.iter().map(|g| g.0).collect::<Vec<_>>(),
            [1.0, 2.0, 1.0, 2.0, 1.0]
        );
        assert!((got[4].1 - 0.4).abs() < 1e-12);
    }

    #[test]
    fn folder_replay_ends_without_loop_and_fails_when_gone() {
        let dir = tempfile::tempdir().unwrap();
        write_png(&dir.path().join("a.png"), 1);
        let mut src = ReplaySource::new(ReplayConfig {
            path: dir.path().to_path_buf(),
            fps: None,
            pace: Pace::Fast,
            looping: false,
            coding: "auto".into(),
        });
        src.open().unwrap();
        let t = Duration::from_secs(1);
        assert!(src.next_frame(t).unwrap().is_some());
        assert!(src.next_frame(t).unwrap().is_none());
        let gone = dir.path().join("gone");
        let mut src = ReplaySource::new(ReplayConfig {
            path: gone,
            fps: None,
            pace: Pace::Fast,
            looping: false,
            coding: "auto".into(),
        });
        let e = src.open().unwrap_err().to_string();
        assert!(e.contains("gone"), "{e}");
    }

    #[test]
    fn a_bad_file_is_skipped_and_a_folder_of_only_bad_files_fails() {
        let dir = tempfile::tempdir().unwrap();
        write_png(&dir.path().join("a.png"), 1);
        std::fs::write(dir.path().join("b.png"), b"not a png").unwrap();
        write_png(&dir.path().join("c.png"), 3);
        let cfg = ReplayConfig {
            path: dir.path().to_path_buf(),
            fps: Some(10.0),
            pace: Pace::Fast,
            looping: false,
            coding: "auto".into(),
        };
        let mut src = ReplaySource::new(cfg.clone());
        src.open().unwrap();
        let t = Duration::from_secs(1);
        assert_eq!(src.next_frame(t).unwrap().unwrap().frame.get(0, 0), 1.0);
        let e = src.next_frame(t).unwrap_err();
        assert!(
            matches!(&e, SourceError::BadFrame { reason, .. } if reason.contains("b.png")),
            "{e}"
        );
        let c = src.next_frame(t).unwrap().unwrap();
        assert_eq!(c.frame.get(0, 0), 3.0);
        assert!(
            (c.source_time_s - 0.2).abs() < 1e-12,
            "the bad file kept its slot"
        );

        let bad = tempfile::tempdir().unwrap();
        std::fs::write(bad.path().join("a.png"), b"x").unwrap();
        std::fs::write(bad.path().join("b.png"), b"y").unwrap();
        let mut src = ReplaySource::new(ReplayConfig {
            path: bad.path().to_path_buf(),
            looping: true,
            ..cfg
        });
        src.open().unwrap();
        assert!(matches!(
            src.next_frame(t),
            Err(SourceError::BadFrame { .. })
        ));
        let e = src.next_frame(t).unwrap_err();
        assert!(
            matches!(&e, SourceError::Read { reason, .. } if reason.contains("none of the 2")),
            "{e}"
        );
    }

    #[test]
    fn memory_replay_cycles_up_to_total() {
        let frames = vec![
            Frame::from_u8(2, 2, vec![1; 4]).unwrap(),
            Frame::from_u8(2, 2, vec![2; 4]).unwrap(),
        ];
        let mut m = MemoryReplay::new(frames, 100.0, Pace::Fast, Some(3));
        m.open().unwrap();
        let t = Duration::ZERO;
        let v: Vec<f32> = std::iter::from_fn(|| m.next_frame(t).unwrap())
            .map(|f| f.frame.get(0, 0))
            .collect();
        assert_eq!(v, [1.0, 2.0, 1.0]);
    }
}
