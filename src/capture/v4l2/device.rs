//! The V4L2 device: the `v4l` crate behind the [`FormatControl`] and [`BufferQueue`] seams of
//! [`super::driver`], which makes every decision (format negotiation, damaged buffers, stalls,
//! a lost camera) and is tested without a device. This file only opens, maps and closes.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::Duration;

use v4l::buffer::{Flags, Type};
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::capture::Parameters;
use v4l::video::Capture;
use v4l::{Device, FourCC};

use super::controls::{configure, ControlDevice, ControlInfo, ControlKind};
use super::driver::{
    io_reason, negotiate, read_frame, BufferMeta, BufferQueue, DriverFormat, FormatControl,
    Negotiated,
};
use crate::capture::settings::{Pace, V4l2Config};
use crate::capture::source::{CapturedFrame, FrameSource, SourceError, SourceInfo, SourceReport};

/// A V4L2 camera streaming through memory-mapped buffers.
pub struct V4l2Source {
    cfg: V4l2Config,
    // Field order matters: the stream must be dropped before the device.
    stream: Option<Stream<'static>>,
    device: Option<Device>,
    negotiated: Option<Negotiated>,
    report: SourceReport,
}

impl V4l2Source {
    pub fn new(cfg: V4l2Config) -> Self {
        Self {
            cfg,
            stream: None,
            device: None,
            negotiated: None,
            report: SourceReport::default(),
        }
    }

    fn open_err(&self, reason: String) -> SourceError {
        SourceError::Open {
            what: self.describe(),
            reason,
        }
    }
}

/// The device's format ioctls. A request starts from the current format, so the fields the
/// seam does not carry (field order, colorspace) stay as the driver had them.
struct DeviceFormats<'a>(&'a Device);

impl FormatControl for DeviceFormats<'_> {
    fn offered(&mut self) -> std::io::Result<Vec<[u8; 4]>> {
        Ok(self
            .0
            .enum_formats()?
            .iter()
            .map(|d| d.fourcc.repr)
            .collect())
    }

    fn set_format(&mut self, want: DriverFormat) -> std::io::Result<DriverFormat> {
        let mut f = self.0.format()?;
        f.width = want.width_px;
        f.height = want.height_px;
        f.fourcc = FourCC::new(&want.fourcc);
        let got = self.0.set_format(&f)?;
        Ok(DriverFormat {
            fourcc: got.fourcc.repr,
            width_px: got.width,
            height_px: got.height,
            stride: got.stride,
        })
    }
}

/// The device's control ioctls (`VIDIOC_QUERY_EXT_CTRL`, `G/S_EXT_CTRLS`).
pub(crate) struct DeviceControls<'a>(pub &'a Device);

impl ControlDevice for DeviceControls<'_> {
    fn controls(&mut self) -> std::io::Result<Vec<ControlInfo>> {
        use v4l::control::{Flags as CFlags, MenuItem, Type as CType};
        // v4l unwraps a menu item name that is not UTF-8; a strange driver must not panic us.
        let list = catch_unwind(AssertUnwindSafe(|| self.0.query_controls())).map_err(|_| {
            std::io::Error::other("the driver returned a control description v4l cannot read")
        })??;
        Ok(list
            .into_iter()
            .filter(|d| d.typ != CType::CtrlClass)
            .map(|d| ControlInfo {
                id: d.id,
                label: d.name.clone(),
                kind: match d.typ {
                    CType::Integer | CType::Integer64 => ControlKind::Integer,
                    CType::Boolean => ControlKind::Boolean,
                    CType::Menu => ControlKind::Menu,
                    CType::IntegerMenu => ControlKind::IntegerMenu,
                    _ => ControlKind::Other,
                },
                minimum: d.minimum,
                maximum: d.maximum,
                step: d.step,
                default: d.default,
                menu: d
                    .items
                    .iter()
                    .flatten()
                    .map(|(i, item)| {
                        let name = match item {
                            MenuItem::Name(n) => n.clone(),
                            MenuItem::Value(v) => v.to_string(),
                        };
                        (i64::from(*i), name)
                    })
                    .collect(),
                inactive: d.flags.contains(CFlags::INACTIVE),
                read_only: d.flags.contains(CFlags::READ_ONLY)
                    || d.flags.contains(CFlags::DISABLED),
            })
            .collect())
    }

    fn get(&mut self, id: u32) -> std::io::Result<i64> {
        match self.0.control(id)?.value {
            v4l::control::Value::Integer(v) => Ok(v),
            v4l::control::Value::Boolean(b) => Ok(i64::from(b)),
            _ => Err(std::io::Error::other("not an integer control")),
        }
    }

    fn set(&mut self, info: &ControlInfo, value: i64) -> std::io::Result<()> {
        let value = match info.kind {
            ControlKind::Boolean => v4l::control::Value::Boolean(value != 0),
            _ => v4l::control::Value::Integer(value),
        };
        self.0
            .set_control(v4l::control::Control { id: info.id, value })
    }
}

/// The memory-mapped stream's dequeue.
struct MmapQueue<'a, 'b>(&'a mut Stream<'b>);

impl BufferQueue for MmapQueue<'_, '_> {
    fn dequeue(&mut self, timeout: Duration) -> std::io::Result<(&[u8], BufferMeta)> {
        self.0.set_timeout(timeout);
        let (buf, meta) = self.0.next()?;
        Ok((
            buf,
            BufferMeta {
                error: meta.flags.contains(Flags::ERROR),
                bytes_used: meta.bytesused,
                sequence: meta.sequence,
                timestamp_s: meta.timestamp.sec as f64 + meta.timestamp.usec as f64 * 1e-6,
            },
        ))
    }
}

impl FrameSource for V4l2Source {
    fn describe(&self) -> String {
        format!("v4l2 {}", self.cfg.device.display())
    }

    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        self.close();
        let dev = Device::with_path(&self.cfg.device).map_err(|e| self.open_err(io_reason(&e)))?;
        let n = negotiate(
            &mut DeviceFormats(&dev),
            &self.cfg.pixel_format,
            self.cfg.width_px,
            self.cfg.height_px,
        )
        .map_err(|e| self.open_err(e))?;
        if n.size_changed {
            tracing::warn!(
                device = %self.cfg.device.display(),
                asked = %format!("{}x{}", self.cfg.width_px, self.cfg.height_px),
                got = %format!("{}x{}", n.width, n.height),
                "camera chose another frame size"
            );
        }
        // Controls before streaming, on every open: a camera that was unplugged comes back
        // with its defaults (autofocus on).
        let (controls, warnings) = configure(&mut DeviceControls(&dev), &self.cfg.controls)
            .map_err(|e| self.open_err(e.to_string()))?;
        for c in &controls {
            tracing::info!(device = %self.cfg.device.display(), control = %c.name, requested = %c.requested, actual = ?c.actual, outcome = ?c.outcome, "camera control");
        }
        for w in &warnings {
            tracing::warn!(device = %self.cfg.device.display(), "{w}");
        }
        let coding = crate::capture::Coding::of_pixel_format(n.format);
        self.report = SourceReport {
            controls,
            warnings,
            clock: Some("driver"),
            coding: Some(crate::capture::CodingReport {
                coding,
                from: n.format.to_string(),
            }),
        };
        let fps = self.cfg.fps.round().max(1.0) as u32;
        if let Err(e) = dev.set_params(&Parameters::with_fps(fps)) {
            tracing::warn!(device = %self.cfg.device.display(), error = %e, "cannot set the frame rate");
        }
        let stream = Stream::with_buffers(&dev, Type::VideoCapture, self.cfg.buffers)
            .map_err(|e| self.open_err(format!("mapping buffers: {}", io_reason(&e))))?;
        tracing::info!(device = %self.cfg.device.display(), format = %n.format, width = n.width, height = n.height, "camera opened");
        self.negotiated = Some(n);
        self.stream = Some(stream);
        self.device = Some(dev);
        Ok(SourceInfo {
            width: n.width,
            height: n.height,
            fps: Some(self.cfg.fps),
            // The device paces itself.
            pace: Pace::Fast,
            coding,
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
        read_frame(&mut MmapQueue(stream), n, &what, timeout).map(Some)
    }

    fn report(&self) -> SourceReport {
        self.report.clone()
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

/// Everything `dispwatch cameras DEVICE` lists of one camera, or why it cannot be read.
pub fn probe_device(path: &std::path::Path) -> Result<super::probe::Probe, String> {
    use super::probe::{FormatModes, Probe, SizeModes};
    use v4l::frameinterval::FrameIntervalEnum;
    use v4l::framesize::FrameSizeEnum;
    let dev = Device::with_path(path).map_err(|e| io_reason(&e))?;
    let caps = dev
        .query_caps()
        .map_err(|e| format!("querying the device: {}", io_reason(&e)))?;
    let mut formats = Vec::new();
    let descs = dev
        .enum_formats()
        .map_err(|e| format!("listing pixel formats: {}", io_reason(&e)))?;
    for d in descs {
        let mut sizes = Vec::new();
        for fs in dev.enum_framesizes(d.fourcc).unwrap_or_default() {
            match fs.size {
                FrameSizeEnum::Discrete(z) => {
                    let fps = dev
                        .enum_frameintervals(d.fourcc, z.width, z.height)
                        .unwrap_or_default()
                        .into_iter()
                        .filter_map(|i| match i.interval {
                            FrameIntervalEnum::Discrete(f) if f.numerator > 0 => {
                                Some(f64::from(f.denominator) / f64::from(f.numerator))
                            }
                            _ => None,
                        })
                        .collect();
                    sizes.push(SizeModes {
                        width_px: z.width,
                        height_px: z.height,
                        fps,
                        stepwise: None,
                    });
                }
                FrameSizeEnum::Stepwise(w) => sizes.push(SizeModes {
                    width_px: w.max_width,
                    height_px: w.max_height,
                    fps: Vec::new(),
                    stepwise: Some(format!(
                        "{}x{} to {}x{} in steps of {}x{}",
                        w.min_width,
                        w.min_height,
                        w.max_width,
                        w.max_height,
                        w.step_width,
                        w.step_height
                    )),
                }),
            }
        }
        formats.push(FormatModes {
            fourcc: String::from_utf8_lossy(&d.fourcc.repr).into_owned(),
            description: d.description.clone(),
            sizes,
        });
    }
    let mut ctl = DeviceControls(&dev);
    let controls = ctl
        .controls()
        .map_err(|e| format!("listing controls: {}", io_reason(&e)))?;
    let values = controls
        .iter()
        .filter_map(|c| ctl.get(c.id).ok().map(|v| (c.id, v)))
        .collect();
    Ok(Probe {
        card: caps.card,
        driver: caps.driver,
        bus: caps.bus,
        formats,
        controls,
        values,
    })
}
