//! Sliding time windows for the windowed rule kinds: range (peak-to-peak) with monotonic
//! deques (O(1) amortised per sample, whatever the window), and the change of a value
//! across the window (rate, frame drops). Times in ms, pure.

use std::collections::VecDeque;

/// Max minus min of the values of the last `window_ms`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RangeWindow {
    window_ms: i64,
    /// Decreasing values (front = max of the window).
    maxq: VecDeque<(i64, f64)>,
    /// Increasing values (front = min of the window).
    minq: VecDeque<(i64, f64)>,
}

impl RangeWindow {
    pub fn new(window_ms: i64) -> Self {
        Self {
            window_ms,
            ..Default::default()
        }
    }

    /// Adds a value at `t_ms` and returns the range of the window ending there.
    pub fn push(&mut self, t_ms: i64, v: f64) -> f64 {
        while self.maxq.back().is_some_and(|&(_, x)| x <= v) {
            self.maxq.pop_back();
        }
        self.maxq.push_back((t_ms, v));
        while self.minq.back().is_some_and(|&(_, x)| x >= v) {
            self.minq.pop_back();
        }
        self.minq.push_back((t_ms, v));
        let start = t_ms - self.window_ms;
        while self.maxq.front().is_some_and(|&(t, _)| t < start) {
            self.maxq.pop_front();
        }
        while self.minq.front().is_some_and(|&(t, _)| t < start) {
            self.minq.pop_front();
        }
        match (self.maxq.front(), self.minq.front()) {
            (Some(&(_, hi)), Some(&(_, lo))) => hi - lo,
            _ => 0.0,
        }
    }

    /// Forgets every value (the window restarts after a gap of untrustworthy samples).
    pub fn clear(&mut self) {
        self.maxq.clear();
        self.minq.clear();
    }
}

/// Points `(t_ms, values)` of the last `window_ms`, for the change across the window.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SpanWindow<const N: usize> {
    window_ms: i64,
    points: VecDeque<(i64, [f64; N])>,
}

impl<const N: usize> SpanWindow<N> {
    pub fn new(window_ms: i64) -> Self {
        Self {
            window_ms,
            points: VecDeque::new(),
        }
    }

    /// Adds a point; returns the oldest point still in the window and the time span to it,
    /// once the window spans at least half its length (before that there is no rate yet).
    pub fn push(&mut self, t_ms: i64, v: [f64; N]) -> Option<([f64; N], f64)> {
        self.points.push_back((t_ms, v));
        let start = t_ms - self.window_ms;
        while self.points.front().is_some_and(|&(t, _)| t < start) {
            self.points.pop_front();
        }
        let &(t0, v0) = self.points.front()?;
        let span_ms = t_ms - t0;
        (span_ms > 0 && span_ms * 2 >= self.window_ms).then_some((v0, span_ms as f64 / 1000.0))
    }

    pub fn clear(&mut self) {
        self.points.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_follows_the_window() {
        let mut w = RangeWindow::new(1000);
        assert_eq!(w.push(0, 1.0), 0.0);
        assert_eq!(w.push(500, 3.0), 2.0);
        assert_eq!(w.push(900, -1.0), 4.0);
        // t=0 (1.0) left the window; 3.0 and -1.0 remain.
        assert_eq!(w.push(1400, 0.0), 4.0);
        // 3.0 left at 1501.
        assert_eq!(w.push(1600, 0.5), 1.5);
        assert_eq!(w.push(3000, 2.0), 0.0);
    }

    #[test]
    fn range_matches_brute_force() {
        let mut w = RangeWindow::new(700);
        let pts: Vec<(i64, f64)> = (0..300)
            .map(|i| (i * 37, ((i * 7919) % 101) as f64 / 10.0))
            .collect();
        for (k, &(t, v)) in pts.iter().enumerate() {
            let got = w.push(t, v);
            let inwin: Vec<f64> = pts[..=k]
                .iter()
                .filter(|(u, _)| *u >= t - 700)
                .map(|p| p.1)
                .collect();
            let want = inwin.iter().cloned().fold(f64::MIN, f64::max)
                - inwin.iter().cloned().fold(f64::MAX, f64::min);
            assert!((got - want).abs() < 1e-12, "at {t}: {got} vs {want}");
        }
    }

    #[test]
    fn span_needs_half_a_window() {
        let mut w = SpanWindow::<1>::new(1000);
        assert_eq!(w.push(0, [0.0]), None);
        assert_eq!(w.push(400, [1.0]), None);
        assert_eq!(w.push(500, [2.0]), Some(([0.0], 0.5)));
        assert_eq!(w.push(1200, [3.0]), Some(([1.0], 0.8)));
    }
}
