//! Checks every frame on the capture thread before it may enter the ring: a frame that fails
//! is counted as invalid and never reaches the tracker.
//!
//! The books: `Counters::invalid` counts frames rejected here (and frames a source could not
//! decode); they are not part of `produced`, so `produced == tracked + dropped + in_flight`
//! keeps holding for the frames that entered the ring.

use crate::track::{Frame, FramePixels};

/// Why a frame was rejected.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum InvalidFrame {
    #[error("frame has a zero side ({width}x{height})")]
    ZeroSize { width: usize, height: usize },
    #[error("frame buffer holds {len} pixels, expected {width}x{height} = {expected}")]
    BadBuffer {
        width: usize,
        height: usize,
        len: usize,
        expected: usize,
    },
    #[error("frame is {width}x{height}, expected {want_width}x{want_height}")]
    WrongSize {
        width: usize,
        height: usize,
        want_width: usize,
        want_height: usize,
    },
    #[error("frame is all zeros ({width}x{height}): lens cap, dead sensor or blank decode")]
    AllZero { width: usize, height: usize },
}

/// The size every frame of one open of a source must have: the size the source announced,
/// or, when it announced none, the first valid frame's.
#[derive(Clone, Debug, Default)]
pub(crate) struct FrameCheck {
    size: Option<(usize, usize)>,
}

/// Pixels between the samples of the cheap all-zero pre-check (prime, so it does not line up
/// with row lengths): a 4K frame costs about 8000 reads unless it is almost all zero.
const ZERO_PROBE_STRIDE: usize = 1021;

impl FrameCheck {
    /// `announced` is the source's `(width, height)`; zeros mean "the first frame tells".
    pub(crate) fn new(announced: (usize, usize)) -> Self {
        let size = (announced.0 > 0 && announced.1 > 0).then_some(announced);
        Self { size }
    }

    /// Checks one frame; the first valid frame fixes the size when none was announced.
    pub(crate) fn check(&mut self, f: &Frame) -> Result<(), InvalidFrame> {
        let (width, height) = (f.width(), f.height());
        if width == 0 || height == 0 {
            return Err(InvalidFrame::ZeroSize { width, height });
        }
        let len = match f.pixels() {
            FramePixels::U8(d) => d.len(),
            FramePixels::U16(d) => d.len(),
        };
        let expected = width.saturating_mul(height);
        if len != expected {
            return Err(InvalidFrame::BadBuffer {
                width,
                height,
                len,
                expected,
            });
        }
        if let Some((ww, wh)) = self.size {
            if (ww, wh) != (width, height) {
                return Err(InvalidFrame::WrongSize {
                    width,
                    height,
                    want_width: ww,
                    want_height: wh,
                });
            }
        }
        let zero = match f.pixels() {
            FramePixels::U8(d) => all_zero(d),
            FramePixels::U16(d) => all_zero(d),
        };
        if zero {
            return Err(InvalidFrame::AllZero { width, height });
        }
        self.size = Some((width, height));
        Ok(())
    }
}

/// True when every element is zero. A strided probe answers for any real image at once; only
/// a frame whose probe is all zero is scanned in full.
pub(crate) fn all_zero<T: Copy + Default + PartialEq>(d: &[T]) -> bool {
    let zero = T::default();
    if d.iter().step_by(ZERO_PROBE_STRIDE).any(|&v| v != zero) {
        return false;
    }
    d.iter().all(|&v| v == zero)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(w: usize, h: usize, v: u8) -> Frame {
        Frame::from_u8(w, h, vec![v; w * h]).unwrap()
    }

    #[test]
    fn announced_size_is_enforced() {
        let mut c = FrameCheck::new((8, 6));
        assert!(c.check(&frame(8, 6, 9)).is_ok());
        let e = c.check(&frame(6, 8, 9)).unwrap_err();
        assert_eq!(
            e,
            InvalidFrame::WrongSize {
                width: 6,
                height: 8,
                want_width: 8,
                want_height: 6
            }
        );
        assert!(e.to_string().contains("expected 8x6"), "{e}");
    }

    #[test]
    fn first_valid_frame_fixes_the_size_when_none_was_announced() {
        let mut c = FrameCheck::new((0, 0));
        // A black frame first must not fix the size.
        assert!(c.check(&frame(4, 4, 0)).is_err());
        assert!(c.check(&frame(8, 6, 1)).is_ok());
        assert!(matches!(
            c.check(&frame(4, 4, 1)),
            Err(InvalidFrame::WrongSize { .. })
        ));
        assert!(c.check(&frame(8, 6, 1)).is_ok());
    }

    #[test]
    fn all_zero_frames_are_rejected_but_one_lit_pixel_is_enough() {
        let mut c = FrameCheck::new((0, 0));
        assert!(matches!(
            c.check(&frame(64, 48, 0)),
            Err(InvalidFrame::AllZero { .. })
        ));
        // A pixel the strided probe does not visit.
        let mut d = vec![0u8; 64 * 48];
        d[5] = 1;
        assert!(c.check(&Frame::from_u8(64, 48, d).unwrap()).is_ok());
        let z16 = Frame::from_u16(4, 4, vec![0; 16]).unwrap();
        assert!(FrameCheck::new((4, 4)).check(&z16).is_err());
        let mut d16 = vec![0u16; 16];
        d16[15] = 3;
        let lit = Frame::from_u16(4, 4, d16).unwrap();
        assert!(FrameCheck::new((4, 4)).check(&lit).is_ok());
    }

    proptest::proptest! {
        #[test]
        fn all_zero_agrees_with_the_plain_scan(
            d in proptest::collection::vec(proptest::prop_oneof![9 => proptest::strategy::Just(0u8), 1 => 1u8..], 0..5000)
        ) {
            proptest::prop_assert_eq!(all_zero(&d), d.iter().all(|&v| v == 0));
        }
    }
}
