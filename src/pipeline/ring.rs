//! The bounded ring between the capture thread and the tracker worker, with a named full
//! policy and exact counters.
//!
//! Invariant, checked under one lock: `produced == tracked + dropped + in_flight`, where
//! `in_flight` is what waits in the ring plus what the worker holds (popped, not yet done).

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::Duration;

use super::settings::DropPolicy;

/// What a push did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pushed {
    /// Queued; nothing lost.
    Queued,
    /// Queued after evicting the oldest waiting item (counted in `dropped`).
    DroppedOldest,
    /// The ring is closed; the item was discarded and not counted.
    Closed,
}

/// What a pop got.
#[derive(Debug, PartialEq, Eq)]
pub enum Popped<T> {
    Item(T),
    Timeout,
    Closed,
}

/// A snapshot of the ring's counters, taken atomically.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct RingCounters {
    /// Items pushed (accepted into the ring).
    pub produced: u64,
    /// Items the worker finished.
    pub tracked: u64,
    /// Items evicted by the drop-oldest policy.
    pub dropped: u64,
    /// Items waiting plus the one the worker holds.
    pub in_flight: u64,
    /// Items waiting now.
    pub len: usize,
    /// Most items ever waiting at once (never above `capacity`).
    pub high_water: usize,
    /// The ring's capacity.
    pub capacity: usize,
}

struct State<T> {
    queue: VecDeque<T>,
    closed: bool,
    produced: u64,
    tracked: u64,
    dropped: u64,
    held: u64,
    high_water: usize,
}

/// A bounded multi-producer, single-consumer queue of frames.
pub struct Ring<T> {
    state: Mutex<State<T>>,
    not_empty: Condvar,
    not_full: Condvar,
    capacity: usize,
    policy: DropPolicy,
}

impl<T> Ring<T> {
    /// `capacity` is at least 1.
    pub fn new(capacity: usize, policy: DropPolicy) -> Self {
        let capacity = capacity.max(1);
        Self {
            state: Mutex::new(State {
                queue: VecDeque::with_capacity(capacity),
                closed: false,
                produced: 0,
                tracked: 0,
                dropped: 0,
                held: 0,
                high_water: 0,
            }),
            not_empty: Condvar::new(),
            not_full: Condvar::new(),
            capacity,
            policy,
        }
    }

    fn lock(&self) -> MutexGuard<'_, State<T>> {
        // A panic while holding this lock leaves the counters consistent (every update is a
        // single statement), so poisoning is ignored.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn policy(&self) -> DropPolicy {
        self.policy
    }

    /// Adds an item; when full, evicts the oldest (`DropOldest`) or waits for room (`Block`).
    pub fn push(&self, item: T) -> Pushed {
        let mut s = self.lock();
        if s.closed {
            return Pushed::Closed;
        }
        let mut outcome = Pushed::Queued;
        if s.queue.len() >= self.capacity {
            match self.policy {
                DropPolicy::DropOldest => {
                    s.queue.pop_front();
                    s.dropped += 1;
                    outcome = Pushed::DroppedOldest;
                }
                DropPolicy::Block => {
                    while s.queue.len() >= self.capacity && !s.closed {
                        s = self.not_full.wait(s).unwrap_or_else(|p| p.into_inner());
                    }
                    if s.closed {
                        return Pushed::Closed;
                    }
                }
            }
        }
        s.queue.push_back(item);
        s.produced += 1;
        s.high_water = s.high_water.max(s.queue.len());
        drop(s);
        self.not_empty.notify_one();
        outcome
    }

    /// Takes the oldest item, waiting at most `timeout`. The caller must call
    /// [`Ring::done`] once it has finished with an item.
    pub fn pop(&self, timeout: Duration) -> Popped<T> {
        let mut s = self.lock();
        if s.queue.is_empty() && !s.closed {
            s = self
                .not_empty
                .wait_timeout_while(s, timeout, |s| s.queue.is_empty() && !s.closed)
                .map(|(s, _)| s)
                .unwrap_or_else(|p| p.into_inner().0);
        }
        match s.queue.pop_front() {
            Some(item) => {
                s.held += 1;
                drop(s);
                self.not_full.notify_one();
                Popped::Item(item)
            }
            None if s.closed => Popped::Closed,
            None => Popped::Timeout,
        }
    }

    /// Marks one popped item as finished.
    pub fn done(&self) {
        let mut s = self.lock();
        if s.held > 0 {
            s.held -= 1;
            s.tracked += 1;
        }
    }

    /// Stops the ring: pushes are refused and pops return `Closed` once it is empty.
    pub fn close(&self) {
        self.lock().closed = true;
        self.not_empty.notify_all();
        self.not_full.notify_all();
    }

    /// Empties the waiting items as drops (used when the worker leaves with items queued, so
    /// the counters still add up).
    pub fn drain_as_dropped(&self) {
        let mut s = self.lock();
        let n = s.queue.len() as u64;
        s.queue.clear();
        s.dropped += n;
    }

    /// Counts `n` popped items that will never be finished as dropped (the worker leaving
    /// with frames it held for a tracker that was not ready).
    pub fn drop_held(&self, n: u64) {
        let mut s = self.lock();
        let n = n.min(s.held);
        s.held -= n;
        s.dropped += n;
    }

    pub fn counters(&self) -> RingCounters {
        let s = self.lock();
        RingCounters {
            produced: s.produced,
            tracked: s.tracked,
            dropped: s.dropped,
            in_flight: s.queue.len() as u64 + s.held,
            len: s.queue.len(),
            high_water: s.high_water,
            capacity: self.capacity,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    const NOW: Duration = Duration::ZERO;

    #[test]
    fn drop_oldest_keeps_the_newest_and_counts() {
        let r = Ring::new(3, DropPolicy::DropOldest);
        for i in 0..5 {
            r.push(i);
        }
        let c = r.counters();
        assert_eq!((c.produced, c.dropped, c.len, c.high_water), (5, 2, 3, 3));
        assert_eq!(r.pop(NOW), Popped::Item(2));
        let c = r.counters();
        assert_eq!(c.in_flight, 3);
        r.done();
        let c = r.counters();
        assert_eq!(c.produced, c.tracked + c.dropped + c.in_flight);
        assert_eq!(r.pop(NOW), Popped::Item(3));
    }

    #[test]
    fn close_wakes_and_refuses() {
        let r = Arc::new(Ring::<u32>::new(1, DropPolicy::Block));
        assert_eq!(r.pop(Duration::from_millis(1)), Popped::Timeout);
        r.push(1);
        let r2 = r.clone();
        let blocked = std::thread::spawn(move || r2.push(2));
        // The blocked producer is released by close, its item refused.
        while r.counters().produced < 1 {}
        r.close();
        assert_eq!(blocked.join().unwrap(), Pushed::Closed);
        assert_eq!(r.push(3), Pushed::Closed);
        assert_eq!(r.pop(NOW), Popped::Item(1));
        assert_eq!(r.pop(NOW), Popped::Closed);
    }

    #[test]
    fn block_policy_never_drops() {
        let r = Arc::new(Ring::new(2, DropPolicy::Block));
        let r2 = r.clone();
        let producer = std::thread::spawn(move || {
            for i in 0..1000u32 {
                assert_ne!(r2.push(i), Pushed::Closed);
            }
        });
        let mut got = Vec::new();
        while got.len() < 1000 {
            if let Popped::Item(i) = r.pop(Duration::from_millis(100)) {
                got.push(i);
                r.done();
            }
            assert!(r.counters().len <= 2);
        }
        producer.join().unwrap();
        assert_eq!(got, (0..1000).collect::<Vec<_>>());
        let c = r.counters();
        assert_eq!(
            (c.produced, c.tracked, c.dropped, c.in_flight),
            (1000, 1000, 0, 0)
        );
    }

    proptest::proptest! {
        /// Any interleaving of pushes, pops and dones keeps the ring within capacity and the
        /// counters exact.
        #[test]
        fn counters_add_up(ops in proptest::collection::vec(0u8..3, 0..200), cap in 1usize..6) {
            let r = Ring::new(cap, DropPolicy::DropOldest);
            let mut held = 0;
            for op in ops {
                match op {
                    0 => { r.push(()); }
                    1 => if let Popped::Item(()) = r.pop(NOW) { held += 1; },
                    _ => if held > 0 { r.done(); held -= 1; },
                }
                let c = r.counters();
                proptest::prop_assert!(c.len <= cap);
                proptest::prop_assert_eq!(c.produced, c.tracked + c.dropped + c.in_flight);
            }
        }
    }
}
