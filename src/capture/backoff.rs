//! Capped exponential backoff between attempts to reopen a failed source.

use std::time::Duration;

/// Delay before the next attempt: `initial`, then doubled after each failure up to `max`;
/// a success resets it.
#[derive(Clone, Debug, PartialEq)]
pub struct Backoff {
    initial: Duration,
    max: Duration,
    next: Duration,
    failures: u32,
}

impl Backoff {
    /// `initial` is clamped to at most `max`.
    pub fn new(initial: Duration, max: Duration) -> Self {
        let initial = initial.min(max);
        Self {
            initial,
            max,
            next: initial,
            failures: 0,
        }
    }

    /// Records a failure and returns how long to wait before trying again.
    pub fn failure(&mut self) -> Duration {
        let d = self.next;
        self.failures = self.failures.saturating_add(1);
        self.next = (self.next * 2).min(self.max);
        d
    }

    /// Records a success: the next failure waits `initial` again.
    pub fn success(&mut self) {
        self.next = self.initial;
        self.failures = 0;
    }

    /// Failures since the last success.
    pub fn failures(&self) -> u32 {
        self.failures
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn doubles_caps_and_resets() {
        let ms = Duration::from_millis;
        let mut b = Backoff::new(ms(100), ms(1000));
        let got: Vec<_> = (0..6).map(|_| b.failure()).collect();
        assert_eq!(
            got,
            [ms(100), ms(200), ms(400), ms(800), ms(1000), ms(1000)]
        );
        assert_eq!(b.failures(), 6);
        b.success();
        assert_eq!(b.failure(), ms(100));
    }

    #[test]
    fn initial_above_max_is_clamped() {
        let mut b = Backoff::new(Duration::from_secs(10), Duration::from_secs(1));
        assert_eq!(b.failure(), Duration::from_secs(1));
    }
}
