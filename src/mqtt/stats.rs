//! Counters of the MQTT output, shared by its tasks and read by health and `/metrics`
//! through [`MqttHandle`].

use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};

use serde::Serialize;

use super::queue::OutQueue;

/// What a message is, for the per-kind counters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kind {
    Sample,
    Latest,
    Status,
    Alarm,
    /// Vibration mode updates (`<prefix>/<unit>/<target>/modes`).
    Modes,
}

impl Kind {
    pub const ALL: [Kind; 5] = [
        Kind::Sample,
        Kind::Latest,
        Kind::Status,
        Kind::Alarm,
        Kind::Modes,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Kind::Sample => "sample",
            Kind::Latest => "latest",
            Kind::Status => "status",
            Kind::Alarm => "alarm",
            Kind::Modes => "modes",
        }
    }

    fn index(self) -> usize {
        match self {
            Kind::Sample => 0,
            Kind::Latest => 1,
            Kind::Status => 2,
            Kind::Alarm => 3,
            Kind::Modes => 4,
        }
    }
}

/// The live counters.
#[derive(Debug, Default)]
pub(crate) struct MqttStats {
    /// Messages written to the broker connection, per [`Kind`].
    published: [AtomicU64; 5],
    /// QoS 1 publishes the broker acknowledged (PUBACK).
    acked: AtomicU64,
    connected: AtomicBool,
    /// Successful connections after the first.
    reconnects: AtomicU64,
    /// Failed connection attempts and lost connections.
    connection_errors: AtomicU64,
    /// Sample batches the output missed because it fell behind the pipeline's stream.
    lagged: AtomicU64,
    online_since_ms: AtomicI64,
    last_error: Mutex<Option<String>>,
}

impl MqttStats {
    pub(crate) fn published(&self, kind: Kind) {
        self.published[kind.index()].fetch_add(1, Relaxed);
    }

    pub(crate) fn acked(&self) {
        self.acked.fetch_add(1, Relaxed);
    }

    pub(crate) fn lagged(&self, n: u64) {
        self.lagged.fetch_add(n, Relaxed);
    }

    /// A CONNACK arrived; `first` is false for every connection after the first.
    pub(crate) fn connected(&self, first: bool, now_ms: i64) {
        self.connected.store(true, Relaxed);
        self.online_since_ms.store(now_ms, Relaxed);
        if !first {
            self.reconnects.fetch_add(1, Relaxed);
        }
    }

    /// The connection (or an attempt) failed with `error`.
    pub(crate) fn failed(&self, error: String) {
        self.connected.store(false, Relaxed);
        self.connection_errors.fetch_add(1, Relaxed);
        *self.last_error.lock().unwrap_or_else(|p| p.into_inner()) = Some(error);
    }

    pub(crate) fn disconnected(&self) {
        self.connected.store(false, Relaxed);
    }

    pub(crate) fn is_connected(&self) -> bool {
        self.connected.load(Relaxed)
    }

    pub(crate) fn online_since_ms(&self) -> i64 {
        self.online_since_ms.load(Relaxed)
    }

    pub(crate) fn last_error(&self) -> Option<String> {
        self.last_error
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }
}

/// One consistent-enough snapshot of the counters (each counter is read once).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MqttSnapshot {
    /// The broker, `mqtt://host:port` (never credentials).
    pub broker: String,
    pub client_id: String,
    pub connected: bool,
    /// Samples published on `<target>/sample`.
    pub published_samples: u64,
    /// Messages published on `<target>/latest`.
    pub published_latest: u64,
    pub published_status: u64,
    /// Alarm transitions published (each attempt; see `acked`).
    pub published_alarms: u64,
    /// QoS 1 publishes the broker acknowledged.
    pub acked: u64,
    /// Samples evicted from the full queue (the broker was slow or down).
    pub dropped_oldest: u64,
    /// Sample batches missed by falling behind the pipeline's stream.
    pub lagged_batches: u64,
    pub queue_len: usize,
    pub queue_capacity: usize,
    pub queue_high_water: usize,
    pub reconnects: u64,
    pub connection_errors: u64,
    pub last_error: Option<String>,
}

/// Read side of the MQTT output's counters, for health and `/metrics`; cheap to clone.
#[derive(Clone)]
pub struct MqttHandle {
    pub(crate) stats: Arc<MqttStats>,
    pub(crate) queue: Arc<OutQueue>,
    pub(crate) broker: String,
    pub(crate) client_id: String,
}

impl MqttHandle {
    pub fn snapshot(&self) -> MqttSnapshot {
        let s = &self.stats;
        let p = |k: Kind| s.published[k.index()].load(Relaxed);
        MqttSnapshot {
            broker: self.broker.clone(),
            client_id: self.client_id.clone(),
            connected: s.is_connected(),
            published_samples: p(Kind::Sample),
            published_latest: p(Kind::Latest),
            published_status: p(Kind::Status),
            published_alarms: p(Kind::Alarm),
            acked: s.acked.load(Relaxed),
            dropped_oldest: self.queue.dropped_oldest(),
            lagged_batches: s.lagged.load(Relaxed),
            queue_len: self.queue.len(),
            queue_capacity: self.queue.capacity(),
            queue_high_water: self.queue.high_water(),
            reconnects: s.reconnects.load(Relaxed),
            connection_errors: s.connection_errors.load(Relaxed),
            last_error: s.last_error(),
        }
    }

    /// Messages published of one kind.
    pub fn published(&self, kind: Kind) -> u64 {
        self.stats.published[kind.index()].load(Relaxed)
    }
}

impl std::fmt::Debug for MqttHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MqttHandle")
            .field("broker", &self.broker)
            .finish_non_exhaustive()
    }
}
