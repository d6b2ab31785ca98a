//! The bounded queue between the pipeline's stream and the broker connection. Full policy:
//! drop the oldest message and count it, so the newest samples go out when the broker comes
//! back and the tracker never waits.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::Mutex;

use tokio::sync::Notify;

/// What the queue does when full (the only policy: samples are worth less the older they are).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WhenFull {
    DropOldest,
}

/// One message waiting for the broker.
#[derive(Clone, Debug, PartialEq)]
pub struct Outbound {
    pub topic: String,
    pub payload: Vec<u8>,
    pub qos: rumqttc::QoS,
    pub retain: bool,
    pub kind: super::stats::Kind,
}

/// A bounded FIFO with counted drop-oldest; push never blocks.
#[derive(Debug)]
pub struct OutQueue {
    items: Mutex<VecDeque<Outbound>>,
    capacity: usize,
    dropped_oldest: AtomicU64,
    high_water: AtomicU64,
    ready: Notify,
}

impl OutQueue {
    /// `capacity` is at least 1.
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            items: Mutex::new(VecDeque::with_capacity(capacity.min(4096))),
            capacity,
            dropped_oldest: AtomicU64::new(0),
            high_water: AtomicU64::new(0),
            ready: Notify::new(),
        }
    }

    pub fn policy(&self) -> WhenFull {
        WhenFull::DropOldest
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, VecDeque<Outbound>> {
        self.items.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Appends `m`; evicts (and counts) the oldest when full. Returns whether one was evicted.
    pub fn push(&self, m: Outbound) -> bool {
        let evicted = {
            let mut q = self.lock();
            let evicted = if q.len() >= self.capacity {
                q.pop_front();
                true
            } else {
                false
            };
            q.push_back(m);
            self.high_water.fetch_max(q.len() as u64, Relaxed);
            evicted
        };
        if evicted {
            self.dropped_oldest.fetch_add(1, Relaxed);
        }
        self.ready.notify_one();
        evicted
    }

    /// A copy of the oldest message, left in place until [`OutQueue::pop_sent`].
    pub fn front(&self) -> Option<Outbound> {
        self.lock().front().cloned()
    }

    /// Removes the oldest message if it is still `sent` (it may have been evicted meanwhile).
    pub fn pop_sent(&self, sent: &Outbound) {
        let mut q = self.lock();
        if q.front() == Some(sent) {
            q.pop_front();
        }
    }

    /// Waits until something was pushed (returns at once if a push happened since the last
    /// wait).
    pub async fn pushed(&self) {
        self.ready.notified().await;
    }

    pub fn len(&self) -> usize {
        self.lock().len()
    }

    pub fn is_empty(&self) -> bool {
        self.lock().is_empty()
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Messages evicted because the queue was full.
    pub fn dropped_oldest(&self) -> u64 {
        self.dropped_oldest.load(Relaxed)
    }

    /// Most messages ever waiting at once.
    pub fn high_water(&self) -> usize {
        self.high_water.load(Relaxed) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mqtt::stats::Kind;

    fn msg(i: u32) -> Outbound {
        Outbound {
            topic: format!("t/{i}"),
            payload: i.to_le_bytes().to_vec(),
            qos: rumqttc::QoS::AtMostOnce,
            retain: false,
            kind: Kind::Sample,
        }
    }

    #[test]
    fn full_queue_drops_the_oldest_and_counts_each_drop() {
        let q = OutQueue::new(3);
        for i in 0..5 {
            q.push(msg(i));
        }
        assert_eq!(q.len(), 3);
        assert_eq!(q.dropped_oldest(), 2);
        assert_eq!(q.high_water(), 3);
        let f = q.front().unwrap();
        assert_eq!(f.topic, "t/2", "the oldest two went");
        q.pop_sent(&f);
        assert_eq!(q.front().unwrap().topic, "t/3");
        assert_eq!(q.policy(), WhenFull::DropOldest);
    }

    #[test]
    fn a_message_evicted_while_in_flight_is_not_popped_twice() {
        let q = OutQueue::new(2);
        q.push(msg(0));
        q.push(msg(1));
        let f = q.front().unwrap();
        q.push(msg(2)); // evicts msg 0 while it was being sent
        q.pop_sent(&f);
        assert_eq!(q.len(), 2);
        assert_eq!(q.front().unwrap().topic, "t/1");
    }

    #[test]
    fn pushes_plus_drops_equal_what_was_offered() {
        let q = OutQueue::new(7);
        let mut sent = 0;
        for i in 0..100 {
            q.push(msg(i));
            if i % 3 == 0 {
                if let Some(f) = q.front() {
                    q.pop_sent(&f);
                    sent += 1;
                }
            }
        }
        assert_eq!(sent + q.dropped_oldest() as usize + q.len(), 100);
    }

    #[tokio::test]
    async fn a_push_wakes_the_sender() {
        let q = std::sync::Arc::new(OutQueue::new(2));
        let q2 = q.clone();
        let waiter = tokio::spawn(async move { q2.pushed().await });
        tokio::task::yield_now().await;
        q.push(msg(0));
        tokio::time::timeout(std::time::Duration::from_secs(5), waiter)
            .await
            .unwrap()
            .unwrap();
    }
}
