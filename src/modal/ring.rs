//! One target's last `window_s` of samples, in source time, bounded.

use std::collections::VecDeque;

use crate::vibration::Observation;

/// Hard bound on the samples a ring keeps, whatever the rate (3600 s at 145 frames/s): a
/// source that lies about its clock cannot grow it without limit.
pub const MAX_SAMPLES: usize = 1 << 19;

/// The samples of one target inside the window, oldest first.
#[derive(Clone, Debug, Default)]
pub struct TargetRing {
    samples: VecDeque<Observation>,
}

impl TargetRing {
    /// Appends `obs` and drops what is older than `window_s` before it. A time that goes
    /// backwards (a replay that loops, a source restarted with its own clock) starts the ring
    /// over: the grid needs increasing times.
    pub fn push(&mut self, obs: Observation, window_s: f64) {
        if self.samples.back().is_some_and(|b| obs.time_s <= b.time_s) {
            self.samples.clear();
        }
        self.samples.push_back(obs);
        while self
            .samples
            .front()
            .is_some_and(|f| f.time_s < obs.time_s - window_s)
            || self.samples.len() > MAX_SAMPLES
        {
            self.samples.pop_front();
        }
    }

    /// Time from the first to the last sample, s.
    pub fn span_s(&self) -> f64 {
        match (self.samples.front(), self.samples.back()) {
            (Some(a), Some(b)) => b.time_s - a.time_s,
            _ => 0.0,
        }
    }

    /// Samples kept.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Usable (`ok`) samples kept.
    pub fn usable(&self) -> usize {
        self.samples.iter().filter(|o| o.usable).count()
    }

    /// The samples, oldest first, as one slice (the ring is made contiguous once per update).
    pub fn as_slice(&mut self) -> &[Observation] {
        self.samples.make_contiguous()
    }

    /// The sample rate: the inverse of the median step between consecutive samples (the
    /// median ignores dropped frames and jitter); `None` with fewer than 3 samples.
    pub fn rate_hz(&self) -> Option<f64> {
        let n = self.samples.len();
        if n < 3 {
            return None;
        }
        let from = n.saturating_sub(1025);
        let mut steps: Vec<f64> = self
            .samples
            .range(from..)
            .zip(self.samples.range(from + 1..))
            .map(|(a, b)| b.time_s - a.time_s)
            .filter(|d| d.is_finite() && *d > 0.0)
            .collect();
        if steps.is_empty() {
            return None;
        }
        let mid = steps.len() / 2;
        let (_, m, _) = steps.select_nth_unstable_by(mid, f64::total_cmp);
        Some(1.0 / *m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(t: f64) -> Observation {
        Observation {
            time_s: t,
            dx: 0.0,
            dy: 0.0,
            usable: true,
        }
    }

    #[test]
    fn keeps_the_window_and_restarts_when_time_goes_back() {
        let mut r = TargetRing::default();
        for k in 0..300 {
            r.push(obs(k as f64 / 30.0), 5.0);
        }
        assert!((r.span_s() - 5.0).abs() < 1.0 / 30.0, "{}", r.span_s());
        assert_eq!(r.len(), 151);
        let rate = r.rate_hz().unwrap();
        assert!((rate - 30.0).abs() < 1e-6, "{rate}");
        r.push(obs(0.5), 5.0);
        assert_eq!(r.len(), 1);
    }

    #[test]
    fn the_rate_ignores_dropped_frames() {
        let mut r = TargetRing::default();
        for k in (0..300).filter(|k| k % 7 != 3) {
            r.push(obs(k as f64 / 25.0), 60.0);
        }
        assert!((r.rate_hz().unwrap() - 25.0).abs() < 1e-6);
    }
}
