//! What the V4L2 device code decides, apart from the device: format negotiation, what to do
//! with each dequeued buffer (driver error flag, bytes used, frames that do not convert), and
//! which read failures are a stall and which a lost camera (both make the capture thread close
//! and reopen the source after its backoff). The device is reached through two small traits,
//! [`FormatControl`] and [`BufferQueue`], which `device.rs` implements over the `v4l` crate and
//! the tests here implement with fakes, so all of it is compiled and tested without the `v4l2`
//! feature and without a camera.

use std::io::ErrorKind;
use std::sync::Arc;
use std::time::Duration;

use crate::capture::pixel_format::{to_frame, FormatChoice, PixelFormat};
use crate::capture::source::{CapturedFrame, SourceError};

/// Frames in a row that may be damaged or fail to convert (a corrupt MJPEG frame now and then
/// is normal) before the camera is reported down.
pub const MAX_BAD_FRAMES: u32 = 10;

/// A format as the driver reports it (`VIDIOC_G_FMT` / `VIDIOC_S_FMT`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DriverFormat {
    pub fourcc: [u8; 4],
    pub width_px: u32,
    pub height_px: u32,
    /// Bytes per line (0 = packed, or a compressed format).
    pub stride: u32,
}

/// The format settings of an open device.
pub trait FormatControl {
    /// The four-character codes the device offers (`VIDIOC_ENUM_FMT`).
    fn offered(&mut self) -> std::io::Result<Vec<[u8; 4]>>;
    /// Asks for `want`; returns what the driver chose instead (it may change any field).
    fn set_format(&mut self, want: DriverFormat) -> std::io::Result<DriverFormat>;
}

/// What the camera streams after [`negotiate`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Negotiated {
    pub format: PixelFormat,
    pub width: usize,
    pub height: usize,
    pub stride: usize,
    /// The driver chose another frame size than the config asked for (a warning, not an
    /// error: the pipeline takes the size from the source).
    pub size_changed: bool,
}

/// Picks the pixel format (`pixel_format` in the config: `auto` or one format) among those the
/// device offers, asks for it at `width_px` x `height_px`, and checks the driver's answer: a
/// different pixel format is an error (the conversion would misread the bytes), a different
/// size is accepted and reported in [`Negotiated::size_changed`]. Errors say what was asked and
/// what the device offered or chose.
pub fn negotiate(
    dev: &mut impl FormatControl,
    pixel_format: &str,
    width_px: u32,
    height_px: u32,
) -> Result<Negotiated, String> {
    let choice = FormatChoice::parse(pixel_format)?;
    let offered = dev
        .offered()
        .map_err(|e| format!("listing formats: {}", io_reason(&e)))?;
    let format = choice.choose(&offered)?;
    let got = dev
        .set_format(DriverFormat {
            fourcc: format.fourcc(),
            width_px,
            height_px,
            stride: 0,
        })
        .map_err(|e| format!("setting {format}: {}", io_reason(&e)))?;
    if got.fourcc != format.fourcc() {
        return Err(format!(
            "asked for {format}, the driver chose {}",
            String::from_utf8_lossy(&got.fourcc)
        ));
    }
    if got.width_px == 0 || got.height_px == 0 {
        return Err(format!(
            "asked for {width_px}x{height_px} {format}, the driver chose an empty size {}x{}",
            got.width_px, got.height_px
        ));
    }
    Ok(Negotiated {
        format,
        width: got.width_px as usize,
        height: got.height_px as usize,
        stride: got.stride as usize,
        size_changed: (got.width_px, got.height_px) != (width_px, height_px),
    })
}

/// What the driver says about one dequeued buffer (`struct v4l2_buffer`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BufferMeta {
    /// `V4L2_BUF_FLAG_ERROR`: the data is damaged (a USB transfer error, a torn frame).
    pub error: bool,
    /// Bytes of the buffer that hold the frame (0: the driver does not say; all of it).
    pub bytes_used: u32,
    pub sequence: u32,
    /// Driver timestamp, s.
    pub timestamp_s: f64,
}

/// The stream of filled buffers of an open device.
pub trait BufferQueue {
    /// The next filled buffer, waiting at most `timeout` (an `ErrorKind::TimedOut` error when
    /// none came).
    fn dequeue(&mut self, timeout: Duration) -> std::io::Result<(&[u8], BufferMeta)>;
}

/// The part of a buffer that holds the frame.
pub fn used_part(buf: &[u8], bytes_used: u32) -> &[u8] {
    match bytes_used as usize {
        0 => buf,
        u => &buf[..u.min(buf.len())],
    }
}

/// The next good frame from `queue`: damaged buffers and frames that do not convert are
/// skipped (each logged), up to [`MAX_BAD_FRAMES`] in a row, after which the camera is
/// reported down; a timeout is a stall and any other failure a read error (see [`io_reason`]).
/// `what` names the source in errors.
pub fn read_frame(
    queue: &mut impl BufferQueue,
    n: &Negotiated,
    what: &str,
    timeout: Duration,
) -> Result<CapturedFrame, SourceError> {
    let mut bad = 0;
    loop {
        let (buf, meta) = queue
            .dequeue(timeout)
            .map_err(|e| read_failure(what, &e, timeout))?;
        let reason = if meta.error {
            tracing::debug!(%what, sequence = meta.sequence, "skipping a frame the driver marked damaged");
            "frames in a row marked damaged by the driver (V4L2_BUF_FLAG_ERROR)".to_string()
        } else {
            match to_frame(
                n.format,
                n.width,
                n.height,
                n.stride,
                used_part(buf, meta.bytes_used),
            ) {
                Ok(frame) => {
                    return Ok(CapturedFrame {
                        frame: Arc::new(frame),
                        source_time_s: meta.timestamp_s,
                    })
                }
                Err(reason) => {
                    tracing::debug!(%what, %reason, "skipping a frame that does not convert");
                    format!("frames in a row do not convert, the last: {reason}")
                }
            }
        };
        bad += 1;
        if bad >= MAX_BAD_FRAMES {
            return Err(SourceError::Read {
                what: what.to_string(),
                reason: format!("{bad} {reason}"),
            });
        }
    }
}

/// A failed dequeue as the source's error: a timeout is [`SourceError::Stalled`], anything else
/// [`SourceError::Read`] with [`io_reason`]. Both make the capture thread reopen the camera.
pub fn read_failure(what: &str, e: &std::io::Error, timeout: Duration) -> SourceError {
    if e.kind() == ErrorKind::TimedOut {
        SourceError::Stalled {
            what: what.to_string(),
            seconds: timeout.as_secs_f64(),
        }
    } else {
        SourceError::Read {
            what: what.to_string(),
            reason: io_reason(e),
        }
    }
}

/// `ENODEV`: the device node is there but the camera behind it is gone.
const ENODEV: i32 = 19;

/// An I/O error of the device in words a user can act on (unplugged, permissions).
pub fn io_reason(e: &std::io::Error) -> String {
    match e.kind() {
        ErrorKind::NotFound => "no such device (unplugged?)".into(),
        ErrorKind::PermissionDenied => {
            format!("{e} (the service user needs the `video` group)")
        }
        _ if e.raw_os_error() == Some(ENODEV) => "device gone (ENODEV: unplugged?)".into(),
        _ => e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use std::collections::VecDeque;
    use std::io::Error;

    /// A device that offers `offered` and answers a format request with `answer(want)`.
    struct FakeFormats<F> {
        offered: std::io::Result<Vec<[u8; 4]>>,
        answer: F,
        asked: Vec<DriverFormat>,
    }

    impl<F: FnMut(DriverFormat) -> std::io::Result<DriverFormat>> FormatControl for FakeFormats<F> {
        fn offered(&mut self) -> std::io::Result<Vec<[u8; 4]>> {
            match &self.offered {
                Ok(v) => Ok(v.clone()),
                Err(e) => Err(Error::new(e.kind(), e.to_string())),
            }
        }
        fn set_format(&mut self, want: DriverFormat) -> std::io::Result<DriverFormat> {
            self.asked.push(want);
            (self.answer)(want)
        }
    }

    fn fake<F: FnMut(DriverFormat) -> std::io::Result<DriverFormat>>(
        offered: &[&[u8; 4]],
        answer: F,
    ) -> FakeFormats<F> {
        FakeFormats {
            offered: Ok(offered.iter().map(|c| **c).collect()),
            answer,
            asked: Vec::new(),
        }
    }

    #[test]
    fn auto_prefers_no_conversion_and_the_driver_may_change_the_size() {
        let mut dev = fake(&[b"MJPG", b"YUYV", b"GREY"], |w| {
            Ok(DriverFormat {
                width_px: 800,
                height_px: 600,
                stride: 800,
                ..w
            })
        });
        let n = negotiate(&mut dev, "auto", 640, 480).unwrap();
        assert_eq!(
            dev.asked,
            [DriverFormat {
                fourcc: *b"GREY",
                width_px: 640,
                height_px: 480,
                stride: 0
            }]
        );
        assert_eq!(n.format, PixelFormat::Grey);
        assert_eq!((n.width, n.height, n.stride), (800, 600, 800));
        assert!(n.size_changed);

        let mut dev = fake(&[b"MJPG", b"YUYV"], Ok);
        let n = negotiate(&mut dev, "auto", 640, 480).unwrap();
        assert_eq!(n.format, PixelFormat::Yuyv);
        assert!(!n.size_changed);
    }

    #[test]
    fn a_fixed_format_the_camera_lacks_names_what_it_offers() {
        let mut dev = fake(&[b"MJPG", b"H264"], Ok);
        let e = negotiate(&mut dev, "YUYV", 640, 480).unwrap_err();
        assert!(
            e.contains("does not offer YUYV") && e.contains("MJPG, H264"),
            "{e}"
        );
        assert!(dev.asked.is_empty(), "nothing asked of the driver");
        let e = negotiate(&mut dev, "rgb24", 640, 480).unwrap_err();
        assert!(e.contains("'rgb24'"), "{e}");
    }

    #[test]
    fn a_driver_that_picks_another_pixel_format_or_an_empty_size_is_refused() {
        let mut dev = fake(&[b"YUYV"], |w| {
            Ok(DriverFormat {
                fourcc: *b"MJPG",
                ..w
            })
        });
        let e = negotiate(&mut dev, "auto", 640, 480).unwrap_err();
        assert_eq!(e, "asked for YUYV, the driver chose MJPG");

        let mut dev = fake(&[b"GREY"], |w| Ok(DriverFormat { width_px: 0, ..w }));
        let e = negotiate(&mut dev, "GREY", 640, 480).unwrap_err();
        assert!(e.contains("empty size 0x480"), "{e}");
    }

    #[test]
    fn device_errors_during_negotiation_say_which_step_and_why() {
        let mut dev = fake(&[b"GREY"], |_| Err(Error::from_raw_os_error(ENODEV)));
        let e = negotiate(&mut dev, "auto", 640, 480).unwrap_err();
        assert_eq!(e, "setting GREY: device gone (ENODEV: unplugged?)");
        let mut dev = fake(&[], Ok);
        dev.offered = Err(Error::from(ErrorKind::PermissionDenied));
        let e = negotiate(&mut dev, "auto", 640, 480).unwrap_err();
        assert!(
            e.starts_with("listing formats:") && e.contains("`video` group"),
            "{e}"
        );
    }

    /// Buffers (or errors) handed out in order.
    struct FakeQueue {
        items: VecDeque<std::io::Result<(Vec<u8>, BufferMeta)>>,
        current: Vec<u8>,
        waited: Vec<Duration>,
    }

    impl FakeQueue {
        fn new(items: Vec<std::io::Result<(Vec<u8>, BufferMeta)>>) -> Self {
            Self {
                items: items.into(),
                current: Vec::new(),
                waited: Vec::new(),
            }
        }
    }

    impl BufferQueue for FakeQueue {
        fn dequeue(&mut self, timeout: Duration) -> std::io::Result<(&[u8], BufferMeta)> {
            self.waited.push(timeout);
            let (buf, meta) = self
                .items
                .pop_front()
                .unwrap_or_else(|| Err(Error::from(ErrorKind::TimedOut)))?;
            self.current = buf;
            Ok((&self.current, meta))
        }
    }

    const GREY_4X2: Negotiated = Negotiated {
        format: PixelFormat::Grey,
        width: 4,
        height: 2,
        stride: 4,
        size_changed: false,
    };

    fn good(v: u8, t: f64) -> std::io::Result<(Vec<u8>, BufferMeta)> {
        // Two spare bytes past `bytes_used`, as drivers leave in a larger buffer.
        let mut buf = vec![v; 8];
        buf.extend([255, 255]);
        Ok((
            buf,
            BufferMeta {
                bytes_used: 8,
                timestamp_s: t,
                ..Default::default()
            },
        ))
    }

    fn damaged() -> std::io::Result<(Vec<u8>, BufferMeta)> {
        Ok((
            vec![0; 8],
            BufferMeta {
                error: true,
                ..Default::default()
            },
        ))
    }

    const T: Duration = Duration::from_secs(2);

    #[test]
    fn a_good_buffer_becomes_a_frame_with_the_driver_timestamp() {
        let mut q = FakeQueue::new(vec![good(7, 12.5)]);
        let f = read_frame(&mut q, &GREY_4X2, "v4l2 /dev/video0", T).unwrap();
        assert_eq!((f.frame.width(), f.frame.height()), (4, 2));
        assert_eq!(f.frame.get(3, 1), 7.0);
        assert_eq!(f.source_time_s, 12.5);
        assert_eq!(q.waited, [T]);
    }

    #[test]
    fn damaged_and_unconvertible_buffers_are_skipped_until_too_many_in_a_row() {
        let short = Ok((vec![1; 3], BufferMeta::default()));
        let mut q = FakeQueue::new(vec![damaged(), short, damaged(), good(9, 1.0)]);
        let f = read_frame(&mut q, &GREY_4X2, "cam", T).unwrap();
        assert_eq!(f.frame.get(0, 0), 9.0);
        assert_eq!(q.waited.len(), 4);

        let n = MAX_BAD_FRAMES as usize;
        let mut items: Vec<_> = (0..n - 1).map(|_| damaged()).collect();
        items.push(good(1, 2.0));
        let mut q = FakeQueue::new(items);
        assert!(
            read_frame(&mut q, &GREY_4X2, "cam", T).is_ok(),
            "one short of the limit"
        );

        let mut q = FakeQueue::new((0..n).map(|_| damaged()).collect());
        let e = read_frame(&mut q, &GREY_4X2, "cam", T).unwrap_err();
        let SourceError::Read { what, reason } = &e else {
            panic!("{e:?}");
        };
        assert_eq!(what, "cam");
        assert!(
            reason.starts_with(&format!("{n} frames in a row marked damaged")),
            "{reason}"
        );
        assert!(q.items.is_empty());

        let mut q = FakeQueue::new(
            (0..n)
                .map(|_| Ok((vec![1; 3], BufferMeta::default())))
                .collect(),
        );
        let e = read_frame(&mut q, &GREY_4X2, "cam", T)
            .unwrap_err()
            .to_string();
        assert!(e.contains("do not convert") && e.contains("GREY"), "{e}");
    }

    #[test]
    fn bytes_used_limits_the_data_and_zero_means_all_of_it() {
        assert_eq!(used_part(&[1, 2, 3, 4], 2), [1, 2]);
        assert_eq!(used_part(&[1, 2, 3, 4], 0), [1, 2, 3, 4]);
        assert_eq!(used_part(&[1, 2, 3, 4], 99), [1, 2, 3, 4]);
    }

    #[test]
    fn a_timeout_is_a_stall_and_an_unplugged_camera_a_read_error() {
        let mut q = FakeQueue::new(vec![]);
        let e = read_frame(&mut q, &GREY_4X2, "cam", Duration::from_millis(1500)).unwrap_err();
        assert!(
            matches!(&e, SourceError::Stalled { what, seconds } if what == "cam" && *seconds == 1.5),
            "{e:?}"
        );
        let mut q = FakeQueue::new(vec![Err(Error::from_raw_os_error(ENODEV))]);
        let e = read_frame(&mut q, &GREY_4X2, "cam", T).unwrap_err();
        assert!(
            matches!(&e, SourceError::Read { reason, .. } if reason.contains("ENODEV")),
            "{e:?}"
        );
        // A bad-frame run is not carried into the next call: each call starts counting at 0.
        let mut items: Vec<_> = (0..MAX_BAD_FRAMES - 1).map(|_| damaged()).collect();
        items.push(good(1, 1.0));
        items.extend((0..MAX_BAD_FRAMES - 1).map(|_| damaged()));
        items.push(good(2, 2.0));
        let mut q = FakeQueue::new(items);
        assert!(read_frame(&mut q, &GREY_4X2, "cam", T).is_ok());
        assert_eq!(
            read_frame(&mut q, &GREY_4X2, "cam", T)
                .unwrap()
                .source_time_s,
            2.0
        );
    }

    #[test]
    fn io_reasons_name_the_likely_cause() {
        assert!(io_reason(&Error::from(ErrorKind::NotFound)).contains("unplugged"));
        assert!(io_reason(&Error::from(ErrorKind::PermissionDenied)).contains("`video` group"));
        assert!(io_reason(&Error::from_raw_os_error(ENODEV)).contains("ENODEV"));
        assert_eq!(io_reason(&Error::other("something else")), "something else");
    }
}
