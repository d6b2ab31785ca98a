//! One level of one rule: hysteresis between a trigger and a clear threshold, and hold times
//! before firing and before resolving. Pure: it is told the time of each observation.
//!
//! ```text
//!            value beyond trigger            held fire_hold_s
//!   Normal ------------------------> Pending ----------------> Firing  (emit firing)
//!     ^   <------------------------     |                       |  ^
//!     |     value back within trigger   |      value within     |  | value beyond clear
//!     |     (or a gap: see `pause`)                clear        v  |  (or a gap)
//!     +------------------------------------------------------ Clearing
//!          held clear_hold_s (emit resolved)
//! ```
//!
//! Consecutive firings are therefore at least `fire_hold_s + clear_hold_s` apart: a value
//! flapping around a threshold gives at most one firing and one resolved per hold time.

use serde::Serialize;

use super::config::Thresholds;
use super::Phase;

/// Where a level is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum State {
    /// Nothing to report.
    Normal,
    /// Beyond the trigger since the time given, waiting for the fire hold.
    Pending,
    /// Fired and not resolved.
    Firing,
    /// Fired; within the clear threshold, waiting for the clear hold.
    Clearing,
}

impl State {
    /// Whether a receiver has been told this level is firing (and not yet resolved).
    pub fn active(self) -> bool {
        matches!(self, State::Firing | State::Clearing)
    }
}

/// A transition the level made: what to tell receivers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Edge {
    pub phase: Phase,
    /// The value of the observation that completed the hold.
    pub value: f64,
    /// The threshold crossed (trigger when firing, clear when resolving).
    pub threshold: f64,
    /// When the condition began (the start of the hold), ms.
    pub since_ms: i64,
    /// When the hold completed, ms.
    pub at_ms: i64,
}

/// One level's state machine.
#[derive(Clone, Debug, PartialEq)]
pub struct LevelMachine {
    trigger: f64,
    clear: f64,
    fire_hold_ms: i64,
    clear_hold_ms: i64,
    state: State,
    /// Start of the current hold (Pending, Clearing) or of the firing (Firing), ms.
    since_ms: i64,
    /// Latest value seen, for the API.
    last_value: Option<f64>,
}

impl LevelMachine {
    pub fn new(t: Thresholds, fire_hold_s: f64, clear_hold_s: f64) -> Self {
        Self {
            trigger: t.trigger,
            clear: t.clear,
            fire_hold_ms: (fire_hold_s * 1000.0).round() as i64,
            clear_hold_ms: (clear_hold_s * 1000.0).round() as i64,
            state: State::Normal,
            since_ms: 0,
            last_value: None,
        }
    }

    pub fn state(&self) -> State {
        self.state
    }

    /// When the current state (hold or firing) began, ms; `None` when normal.
    pub fn since_ms(&self) -> Option<i64> {
        (self.state != State::Normal).then_some(self.since_ms)
    }

    pub fn last_value(&self) -> Option<f64> {
        self.last_value
    }

    pub fn trigger(&self) -> f64 {
        self.trigger
    }

    pub fn clear(&self) -> f64 {
        self.clear
    }

    /// Puts the level back in the firing state it had before a restart (fired at
    /// `fired_at_ms`): it goes on from there, so no second firing is made, and it resolves
    /// through the usual clear hold once the value is within the clear threshold.
    pub fn restore_firing(&mut self, fired_at_ms: i64) {
        self.state = State::Firing;
        self.since_ms = fired_at_ms;
    }

    /// A negative trigger (signed component rules) fires below it.
    fn beyond_trigger(&self, v: f64) -> bool {
        if self.trigger >= 0.0 {
            v >= self.trigger
        } else {
            v <= self.trigger
        }
    }

    fn within_clear(&self, v: f64) -> bool {
        if self.trigger >= 0.0 {
            v <= self.clear
        } else {
            v >= self.clear
        }
    }

    /// One trustworthy observation of the value at `t_ms` (times must not go back; an older
    /// time is treated as `t_ms` equal to the last).
    pub fn observe(&mut self, t_ms: i64, v: f64) -> Option<Edge> {
        self.last_value = Some(v);
        match self.state {
            State::Normal => {
                if self.beyond_trigger(v) {
                    self.state = State::Pending;
                    self.since_ms = t_ms;
                    return self.try_fire(t_ms, v);
                }
                None
            }
            State::Pending => {
                if self.beyond_trigger(v) {
                    self.try_fire(t_ms, v)
                } else {
                    self.state = State::Normal;
                    None
                }
            }
            State::Firing => {
                if self.within_clear(v) {
                    self.state = State::Clearing;
                    self.since_ms = t_ms;
                    return self.try_resolve(t_ms, v);
                }
                None
            }
            State::Clearing => {
                if self.within_clear(v) {
                    self.try_resolve(t_ms, v)
                } else {
                    // Between clear and trigger, or beyond: still firing (hysteresis).
                    self.state = State::Firing;
                    self.since_ms = t_ms;
                    None
                }
            }
        }
    }

    /// No trustworthy observation (suspect or lost sample, no data): the state is kept, a
    /// hold in progress starts over. So neither a firing nor a resolve ever completes on
    /// untrustworthy samples, and a firing level stays firing through them.
    pub fn pause(&mut self, t_ms: i64) {
        match self.state {
            State::Pending => self.state = State::Normal,
            State::Clearing => {
                self.state = State::Firing;
                self.since_ms = t_ms;
            }
            State::Normal | State::Firing => {}
        }
    }

    fn try_fire(&mut self, t_ms: i64, v: f64) -> Option<Edge> {
        if t_ms.saturating_sub(self.since_ms) < self.fire_hold_ms {
            return None;
        }
        let since = self.since_ms;
        self.state = State::Firing;
        self.since_ms = t_ms;
        Some(Edge {
            phase: Phase::Firing,
            value: v,
            threshold: self.trigger,
            since_ms: since,
            at_ms: t_ms,
        })
    }

    fn try_resolve(&mut self, t_ms: i64, v: f64) -> Option<Edge> {
        if t_ms.saturating_sub(self.since_ms) < self.clear_hold_ms {
            return None;
        }
        let since = self.since_ms;
        self.state = State::Normal;
        Some(Edge {
            phase: Phase::Resolved,
            value: v,
            threshold: self.clear,
            since_ms: since,
            at_ms: t_ms,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn m(trigger: f64, clear: f64, fire: f64, clr: f64) -> LevelMachine {
        LevelMachine::new(
            Thresholds {
                trigger,
                clear,
                unit: "mm",
                in_px: false,
            },
            fire,
            clr,
        )
    }

    /// Feeds `(t_ms, value)` pairs; returns the edges as (phase, at_ms).
    fn run(l: &mut LevelMachine, script: &[(i64, f64)]) -> Vec<(Phase, i64)> {
        script
            .iter()
            .filter_map(|&(t, v)| l.observe(t, v))
            .map(|e| (e.phase, e.at_ms))
            .collect()
    }

    #[test]
    fn fires_after_the_hold_and_resolves_after_the_clear_hold() {
        let mut l = m(5.0, 4.0, 1.0, 2.0);
        let script: Vec<_> = (0..=60)
            .map(|i| (i * 100, if i < 30 { 6.0 } else { 3.0 }))
            .collect();
        let edges = run(&mut l, &script);
        // Beyond 5 from t=0: fires at 1000 ms. Within 4 from 3000: resolves at 5000 ms.
        assert_eq!(edges, [(Phase::Firing, 1000), (Phase::Resolved, 5000)]);
        assert_eq!(l.state(), State::Normal);
    }

    #[test]
    fn zero_holds_fire_and_resolve_on_the_first_sample() {
        let mut l = m(5.0, 4.0, 0.0, 0.0);
        assert_eq!(
            run(&mut l, &[(0, 1.0), (10, 5.0), (20, 4.5), (30, 4.0)]),
            [(Phase::Firing, 10), (Phase::Resolved, 30)]
        );
    }

    #[test]
    fn a_short_excursion_does_not_fire() {
        let mut l = m(5.0, 4.0, 1.0, 1.0);
        assert!(run(&mut l, &[(0, 6.0), (500, 6.0), (900, 4.9), (1500, 6.0)]).is_empty());
        assert_eq!(l.state(), State::Pending);
        assert_eq!(l.since_ms(), Some(1500), "the hold started over");
    }

    #[test]
    fn hysteresis_keeps_firing_between_clear_and_trigger() {
        let mut l = m(5.0, 4.0, 0.0, 0.5);
        assert_eq!(run(&mut l, &[(0, 5.5)]), [(Phase::Firing, 0)]);
        // 4.5 is below the trigger but above clear: still firing, for ever.
        assert!(run(&mut l, &[(100, 4.5), (10_000, 4.5), (20_000, 4.9)]).is_empty());
        assert_eq!(l.state(), State::Firing);
        // Dips within clear shorter than the clear hold do not resolve.
        assert!(run(&mut l, &[(20_100, 3.9), (20_400, 4.1), (20_500, 3.9)]).is_empty());
        assert_eq!(run(&mut l, &[(21_000, 3.0)]), [(Phase::Resolved, 21_000)]);
    }

    #[test]
    fn negative_trigger_fires_below_and_clears_above() {
        let mut l = m(-5.0, -4.0, 0.0, 0.0);
        assert!(run(&mut l, &[(0, 6.0), (1, -4.9)]).is_empty());
        assert_eq!(
            run(&mut l, &[(2, -5.0), (3, -4.5), (4, -3.9)]),
            [(Phase::Firing, 2), (Phase::Resolved, 4)]
        );
    }

    #[test]
    fn pause_restarts_holds_but_keeps_firing() {
        let mut l = m(5.0, 4.0, 1.0, 1.0);
        run(&mut l, &[(0, 6.0), (900, 6.0)]);
        l.pause(950);
        assert_eq!(l.state(), State::Normal);
        // The hold starts again at 1000: fires at 2000, not at 1000.
        assert_eq!(
            run(&mut l, &[(1000, 6.0), (1900, 6.0), (2000, 6.0)]),
            [(Phase::Firing, 2000)]
        );
        run(&mut l, &[(3000, 1.0), (3900, 1.0)]);
        l.pause(3950);
        assert_eq!(l.state(), State::Firing, "lost samples never resolve");
        assert_eq!(
            run(&mut l, &[(4000, 1.0), (4999, 1.0), (5000, 1.0)]),
            [(Phase::Resolved, 5000)]
        );
    }

    #[test]
    fn a_restored_firing_does_not_fire_again_and_resolves_after_the_clear_hold() {
        let mut l = m(5.0, 4.0, 0.0, 1.0);
        l.restore_firing(100);
        assert_eq!((l.state(), l.since_ms()), (State::Firing, Some(100)));
        assert!(run(&mut l, &[(1000, 6.0), (2000, 7.0)]).is_empty());
        assert_eq!(
            run(&mut l, &[(3000, 1.0), (3500, 1.0), (4000, 1.0)]),
            [(Phase::Resolved, 4000)]
        );
    }

    #[test]
    fn edges_carry_value_threshold_and_since() {
        let mut l = m(5.0, 4.0, 1.0, 0.0);
        l.observe(100, 5.2);
        let e = l.observe(1100, 5.7).unwrap();
        assert_eq!(
            (e.value, e.threshold, e.since_ms, e.at_ms),
            (5.7, 5.0, 100, 1100)
        );
        let e = l.observe(1200, 3.0).unwrap();
        assert_eq!((e.threshold, e.since_ms), (4.0, 1200));
    }

    proptest! {
        /// Any value stream: firings and resolves alternate, and consecutive firings (and
        /// consecutive resolves) are at least fire_hold + clear_hold apart.
        #[test]
        fn flapping_never_exceeds_one_firing_and_one_resolve_per_hold(
            values in proptest::collection::vec(0.0f64..10.0, 1..400),
            steps in proptest::collection::vec(1i64..400, 400),
            fire_ms in 1i64..2000,
            clear_ms in 1i64..2000,
            pauses in proptest::collection::vec(any::<bool>(), 400),
        ) {
            let mut l = m(5.0, 4.0, fire_ms as f64 / 1000.0, clear_ms as f64 / 1000.0);
            let mut t = 0i64;
            let mut edges = Vec::new();
            for (i, v) in values.iter().enumerate() {
                t += steps[i];
                if pauses[i] && i % 7 == 0 {
                    l.pause(t);
                } else if let Some(e) = l.observe(t, *v) {
                    edges.push(e);
                }
            }
            for w in edges.windows(2) {
                prop_assert_ne!(w[0].phase, w[1].phase, "phases alternate");
            }
            if let Some(first) = edges.first() {
                prop_assert_eq!(first.phase, Phase::Firing);
            }
            for w in edges.windows(3) {
                prop_assert!(w[2].at_ms - w[0].at_ms >= fire_ms + clear_ms,
                    "{:?}", w);
            }
            for e in &edges {
                let hold = if e.phase == Phase::Firing { fire_ms } else { clear_ms };
                prop_assert!(e.at_ms - e.since_ms >= hold);
            }
        }
    }
}
