//! One delivery task per sink: takes that sink's entries from the outbox in order, hands
//! them to the sink, and acts on the answer. A sink that fails only delays its own queue.
//!
//! - `Delivered`: the entries leave the outbox.
//! - `Retry`: the same entries are tried again after a capped exponential backoff with
//!   jitter ([`RetryDelay`]); nothing behind them is sent first (order per sink).
//! - `Rejected`: logged, counted, and the entries leave the outbox (trying again would get
//!   the same answer).
//!
//! With grouping (`group_window_s > 0`) the task waits that long after the first entry of
//! a batch is seen, then sends every waiting entry (up to [`MAX_GROUP`]) in one delivery.

use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use serde::Serialize;
use tokio::sync::{watch, Notify};

use super::outbox::{Entry, Outbox};
use super::retry::RetryDelay;
use super::{Delivery, Sink, Transition};

/// Most transitions in one grouped delivery.
pub const MAX_GROUP: usize = 100;

/// Counters of one sink queue (for health and `/metrics`).
#[derive(Debug, Default)]
pub struct SinkStats {
    /// Transitions delivered.
    pub delivered: AtomicU64,
    /// Failed attempts that will be retried.
    pub retries: AtomicU64,
    /// Transitions rejected by the receiver (not retried).
    pub rejected: AtomicU64,
    /// Failures in a row now (0 after a success).
    pub consecutive_failures: AtomicU64,
    pub last_error: Mutex<Option<String>>,
    /// Wall time of the last success, ms since the Unix epoch (0 = never).
    pub last_delivered_ms: AtomicU64,
}

/// A snapshot of [`SinkStats`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SinkStatus {
    pub id: String,
    pub pending: usize,
    pub delivered: u64,
    pub retries: u64,
    pub rejected: u64,
    pub consecutive_failures: u64,
    pub last_error: Option<String>,
    pub last_delivered_ms: Option<u64>,
}

impl SinkStats {
    pub fn snapshot(&self, id: &str, pending: usize) -> SinkStatus {
        let last = self.last_delivered_ms.load(Relaxed);
        SinkStatus {
            id: id.to_string(),
            pending,
            delivered: self.delivered.load(Relaxed),
            retries: self.retries.load(Relaxed),
            rejected: self.rejected.load(Relaxed),
            consecutive_failures: self.consecutive_failures.load(Relaxed),
            last_error: self
                .last_error
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .clone(),
            last_delivered_ms: (last > 0).then_some(last),
        }
    }

    fn set_error(&self, e: Option<String>) {
        *self.last_error.lock().unwrap_or_else(|p| p.into_inner()) = e;
    }
}

/// How a delivery task runs.
#[derive(Clone, Debug)]
pub struct DeliveryOptions {
    pub retry_initial: Duration,
    pub retry_max: Duration,
    /// 0 = one transition per delivery.
    pub group_window: Duration,
}

fn unix_ms_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

fn seed_of(id: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in id.bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    h ^ unix_ms_now()
}

async fn blocking<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> Option<T> {
    tokio::task::spawn_blocking(f).await.ok()
}

/// Returns `true` when `stop` says stop (or its sender is gone) before `d` passes.
async fn sleep_or_stop(d: Duration, stop: &mut watch::Receiver<bool>) -> bool {
    if *stop.borrow() {
        return true;
    }
    tokio::select! {
        _ = tokio::time::sleep(d) => false,
        r = stop.changed() => r.is_err() || *stop.borrow(),
    }
}

/// Delivers `sink`'s queue until `stop` turns true. `wake` is notified after each push.
pub async fn run(
    sink: Arc<dyn Sink>,
    outbox: Arc<Outbox>,
    wake: Arc<Notify>,
    opts: DeliveryOptions,
    stats: Arc<SinkStats>,
    mut stop: watch::Receiver<bool>,
) {
    let id = sink.id().to_string();
    let limit = if opts.group_window.is_zero() {
        1
    } else {
        MAX_GROUP
    };
    let mut delay = RetryDelay::new(opts.retry_initial, opts.retry_max, seed_of(&id));
    loop {
        if *stop.borrow() {
            return;
        }
        let (o, i) = (outbox.clone(), id.clone());
        let mut batch: Vec<Entry> = blocking(move || o.pending(&i, limit))
            .await
            .unwrap_or_default();
        if batch.is_empty() {
            tokio::select! {
                _ = wake.notified() => {}
                r = stop.changed() => if r.is_err() || *stop.borrow() { return },
                // A safety net: entries pushed by a path that forgot to wake us still go.
                _ = tokio::time::sleep(Duration::from_secs(5)) => {}
            }
            continue;
        }
        if !opts.group_window.is_zero() && batch.len() < limit && batch[0].attempts == 0 {
            if sleep_or_stop(opts.group_window, &mut stop).await {
                return;
            }
            let (o, i) = (outbox.clone(), id.clone());
            batch = blocking(move || o.pending(&i, limit))
                .await
                .unwrap_or(batch);
        }
        let ids: Vec<i64> = batch.iter().map(|e| e.id).collect();
        let transitions: Vec<Transition> = batch.into_iter().map(|e| e.transition).collect();
        // The same batch until it is delivered or rejected: a retried group keeps its
        // idempotency key.
        loop {
            let answer = tokio::select! {
                a = sink.deliver(&transitions) => a,
                r = stop.changed() => {
                    if r.is_err() || *stop.borrow() {
                        // Left in the outbox: sent again after the restart.
                        return;
                    }
                    continue;
                }
            };
            let n = transitions.len() as u64;
            match answer {
                Delivery::Delivered => {
                    let (o, v) = (outbox.clone(), ids.clone());
                    blocking(move || o.remove(&v)).await;
                    stats.delivered.fetch_add(n, Relaxed);
                    stats.consecutive_failures.store(0, Relaxed);
                    stats.last_delivered_ms.store(unix_ms_now(), Relaxed);
                    stats.set_error(None);
                    delay.success();
                    break;
                }
                Delivery::Rejected(why) => {
                    tracing::warn!(sink = %id, transitions = n, reason = %why,
                        "alarm delivery rejected by the receiver; not retried");
                    let (o, v) = (outbox.clone(), ids.clone());
                    blocking(move || o.remove(&v)).await;
                    stats.rejected.fetch_add(n, Relaxed);
                    stats.consecutive_failures.store(0, Relaxed);
                    stats.set_error(Some(format!("rejected: {why}")));
                    delay.success();
                    break;
                }
                Delivery::Retry(why) => {
                    let wait = delay.failure();
                    if delay.failures() == 1 || delay.failures() % 10 == 0 {
                        tracing::warn!(sink = %id, failures = delay.failures(), reason = %why,
                            retry_in_s = wait.as_secs_f64(), "alarm delivery failed; retrying");
                    }
                    let (o, v) = (outbox.clone(), ids.clone());
                    blocking(move || o.record_attempt(&v)).await;
                    stats.retries.fetch_add(1, Relaxed);
                    stats.consecutive_failures.fetch_add(1, Relaxed);
                    stats.set_error(Some(why));
                    if sleep_or_stop(wait, &mut stop).await {
                        return;
                    }
                }
            }
        }
    }
}
