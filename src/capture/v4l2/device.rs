//! The V4L2 device: format negotiation, memory-mapped streaming, driver timestamps.

use std::io::ErrorKind;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Arc;
use std::time::Duration;

use v4l::buffer::{Flags, Type};
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::capture::Parameters;
use v4l::video::Capture;
use v4l::{Device, FourCC};

use crate::capture::pixel_format::{to_frame, FormatChoice, PixelFormat};
use crate::capture::settings::{Pace, V4l2Config};
use crate::capture::source::{CapturedFrame, FrameSource, SourceError, SourceInfo};

/// Frames in a row that may fail to convert (a corrupt MJPEG frame now and then is normal)
/// before the camera is reported down.
const MAX_BAD_FRAMES: u32 = 10;

struct Negotiated {
    format: PixelFormat,
    width: usize,
    height: usize,
    stride: usize,
}

/// A V4L2 camera streaming through memory-mapped buffers.
pub struct V4l2Source {
    cfg: V4l2Config,
    // Field order matters: the stream must be dropped before the device.
    stream: Option<Stream<'static>>,
    device: Option<Device>,
    negotiated: Option<Negotiated>,
}

impl V4l2Source {
    pub fn new(cfg: V4l2Config) -> Self {
        Self {
            cfg,
            stream: None,
            device: None,
            negotiated: None,
        }
    }

    fn open_err(&self, reason: String) -> SourceError {
        SourceError::Open {
            what: self.describe(),
            reason,
        }
    }
}

fn io_reason(e: &std::io::Error) -> String {
    match e.kind() {
        ErrorKind::NotFound => "no such device (unplugged?)".into(),
        ErrorKind::PermissionDenied => {
            format!("{e} (the service user needs the `video` group)")
        }
        _ if e.raw_os_error() == Some(19) => "device gone (ENODEV: unplugged?)".into(),
        _ => e.to_string(),
    }
}

impl FrameSource for V4l2Source {
    fn describe(&self) -> String {
        format!("v4l2 {}", self.cfg.device.display())
    }

    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        self.close();
        let choice = FormatChoice::parse(&self.cfg.pixel_format).map_err(|e| self.open_err(e))?;
        let dev = Device::with_path(&self.cfg.device).map_err(|e| self.open_err(io_reason(&e)))?;
        let offered: Vec<[u8; 4]> = dev
            .enum_formats()
            .map_err(|e| self.open_err(format!("listing formats: {}", io_reason(&e))))?
            .iter()
            .map(|d| d.fourcc.repr)
            .collect();
        let format = choice.choose(&offered).map_err(|e| self.open_err(e))?;
        let mut want = dev
            .format()
            .map_err(|e| self.open_err(format!("reading the format: {}", io_reason(&e))))?;
        want.width = self.cfg.width_px;
        want.height = self.cfg.height_px;
        want.fourcc = FourCC::new(&format.fourcc());
        let got = dev
            .set_format(&want)
            .map_err(|e| self.open_err(format!("setting {format}: {}", io_reason(&e))))?;
        if got.fourcc.repr != format.fourcc() {
            return Err(self.open_err(format!(
                "asked for {format}, the driver chose {}",
                String::from_utf8_lossy(&got.fourcc.repr)
            )));
        }
        if (got.width, got.height) != (self.cfg.width_px, self.cfg.height_px) {
            tracing::warn!(
                device = %self.cfg.device.display(),
                asked = %format!("{}x{}", self.cfg.width_px, self.cfg.height_px),
                got = %format!("{}x{}", got.width, got.height),
                "camera chose another frame size"
            );
        }
        let fps = self.cfg.fps.round().max(1.0) as u32;
        if let Err(e) = dev.set_params(&Parameters::with_fps(fps)) {
            tracing::warn!(device = %self.cfg.device.display(), error = %e, "cannot set the frame rate");
        }
        let stream = Stream::with_buffers(&dev, Type::VideoCapture, self.cfg.buffers)
            .map_err(|e| self.open_err(format!("mapping buffers: {}", io_reason(&e))))?;
        self.negotiated = Some(Negotiated {
            format,
            width: got.width as usize,
            height: got.height as usize,
            stride: got.stride as usize,
        });
        self.stream = Some(stream);
        self.device = Some(dev);
        tracing::info!(device = %self.cfg.device.display(), %format, width = got.width, height = got.height, "camera opened");
        Ok(SourceInfo {
            width: got.width as usize,
            height: got.height as usize,
            fps: Some(self.cfg.fps),
            // The device paces itself.
            pace: Pace::Fast,
        })
    }

    fn next_frame(&mut self, timeout: Duration) -> Result<Option<CapturedFrame>, SourceError> {
        let what = self.describe();
        let (Some(stream), Some(n)) = (self.stream.as_mut(), self.negotiated.as_ref()) else {
            return Err(SourceError::Read {
                what,
                reason: "not opened".into(),
            });
        };
        stream.set_timeout(timeout);
        let mut bad = 0;
        loop {
            let (buf, meta) = match stream.next() {
                Ok(x) => x,
                Err(e) if e.kind() == ErrorKind::TimedOut => {
                    return Err(SourceError::Stalled {
                        what,
                        seconds: timeout.as_secs_f64(),
                    })
                }
                Err(e) => {
                    return Err(SourceError::Read {
                        what,
                        reason: io_reason(&e),
                    })
                }
            };
            if meta.flags.contains(Flags::ERROR) {
                // The driver says the buffer is damaged (a USB transfer error, a torn frame).
                bad += 1;
                tracing::debug!(%what, sequence = meta.sequence, "skipping a frame the driver marked damaged");
                if bad >= MAX_BAD_FRAMES {
                    return Err(SourceError::Read {
                        what,
                        reason: format!("{bad} frames in a row marked damaged by the driver (V4L2_BUF_FLAG_ERROR)"),
                    });
                }
                continue;
            }
            let used = match meta.bytesused as usize {
                0 => buf,
                u => &buf[..u.min(buf.len())],
            };
            match to_frame(n.format, n.width, n.height, n.stride, used) {
                Ok(frame) => {
                    let source_time_s =
                        meta.timestamp.sec as f64 + meta.timestamp.usec as f64 * 1e-6;
                    return Ok(Some(CapturedFrame {
                        frame: Arc::new(frame),
                        source_time_s,
                    }));
                }
                Err(reason) => {
                    bad += 1;
                    tracing::debug!(%what, %reason, "skipping a frame that does not convert");
                    if bad >= MAX_BAD_FRAMES {
                        return Err(SourceError::Read { what, reason });
                    }
                }
            }
        }
    }

    fn close(&mut self) {
        // v4l's stream panics in Drop when STREAMOFF fails for a reason other than ENODEV;
        // a failing camera must not take the capture thread down with it.
        if let Some(stream) = self.stream.take() {
            if catch_unwind(AssertUnwindSafe(|| drop(stream))).is_err() {
                tracing::warn!(device = %self.cfg.device.display(), "stopping the stream failed");
            }
        }
        self.device = None;
        self.negotiated = None;
    }
}

impl Drop for V4l2Source {
    fn drop(&mut self) {
        self.close();
    }
}
