//! Per-target rate limits on the source clock: `sample_rate_hz` for the sample topic,
//! `latest_rate_hz` for the retained latest topic.
//!
//! Time is cut into slots of `1 / rate` s; the first sample of each slot passes. On the
//! source clock, so a fast replay is decimated by recorded time, and the rate never drifts
//! (30 frames/s to 10 Hz passes exactly every third frame).

/// Keeps at most `rate_hz` samples a second of one stream; 0 keeps every sample.
#[derive(Clone, Debug, PartialEq)]
pub struct Decimator {
    rate_hz: f64,
    last_slot: Option<i64>,
}

/// Frame times like `k / fps` land a hair below a slot boundary; this much slack (s times
/// rate, i.e. a millionth of a slot) keeps them in the slot they belong to.
const SLOT_SLACK: f64 = 1e-6;

impl Decimator {
    pub fn new(rate_hz: f64) -> Self {
        Self {
            rate_hz: if rate_hz.is_finite() && rate_hz > 0.0 {
                rate_hz
            } else {
                0.0
            },
            last_slot: None,
        }
    }

    /// Whether the sample at `time_s` (source clock) passes.
    pub fn keep(&mut self, time_s: f64) -> bool {
        if self.rate_hz == 0.0 || !time_s.is_finite() {
            return true;
        }
        let slot = (time_s * self.rate_hz + SLOT_SLACK).floor() as i64;
        // A different slot passes, also an earlier one: the source clock restarts with a
        // reopened replay, and that stream must not fall silent until it catches up.
        if self.last_slot == Some(slot) {
            return false;
        }
        self.last_slot = Some(slot);
        true
    }
}

/// One decimator per target name (targets come and go with reloads).
#[derive(Debug, Default)]
pub struct PerTarget {
    rate_hz: f64,
    by_name: std::collections::HashMap<std::sync::Arc<str>, Decimator>,
}

impl PerTarget {
    pub fn new(rate_hz: f64) -> Self {
        Self {
            rate_hz,
            by_name: Default::default(),
        }
    }

    /// Whether `name`'s sample at `time_s` passes.
    pub fn keep(&mut self, name: &std::sync::Arc<str>, time_s: f64) -> bool {
        let rate = self.rate_hz;
        self.by_name
            .entry(name.clone())
            .or_insert_with(|| Decimator::new(rate))
            .keep(time_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn kept(rate: f64, fps: f64, frames: u32) -> usize {
        let mut d = Decimator::new(rate);
        (0..frames).filter(|&k| d.keep(f64::from(k) / fps)).count()
    }

    #[test]
    fn thirty_frames_to_ten_hertz_keeps_every_third() {
        let mut d = Decimator::new(10.0);
        let pattern: Vec<bool> = (0..9).map(|k| d.keep(f64::from(k) / 30.0)).collect();
        assert_eq!(
            pattern,
            [true, false, false, true, false, false, true, false, false]
        );
        assert_eq!(kept(10.0, 30.0, 300), 100);
    }

    #[test]
    fn zero_rate_keeps_everything_and_a_restarted_clock_passes() {
        assert_eq!(kept(0.0, 30.0, 50), 50);
        let mut d = Decimator::new(1.0);
        assert!(d.keep(10.0));
        assert!(!d.keep(10.5));
        assert!(d.keep(0.0), "the clock restarted");
    }

    #[test]
    fn targets_are_decimated_independently() {
        let mut p = PerTarget::new(1.0);
        let (a, b): (std::sync::Arc<str>, std::sync::Arc<str>) = ("a".into(), "b".into());
        assert!(p.keep(&a, 0.0));
        assert!(p.keep(&b, 0.0));
        assert!(!p.keep(&a, 0.5));
        assert!(p.keep(&a, 1.0));
    }

    proptest! {
        #[test]
        fn rate_is_kept_within_one_sample(fps in 1.0f64..240.0, rate in 0.1f64..60.0) {
            let frames = (fps * 20.0) as u32;
            let got = kept(rate, fps, frames) as f64;
            let span_s = f64::from(frames) / fps;
            let want = (rate.min(fps)) * span_s;
            prop_assert!((got - want).abs() <= 1.0 + want * 0.01, "got {got}, want {want}");
        }
    }
}
