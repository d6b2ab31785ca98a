//! A delivery channel for alarm transitions (one webhook receiver, one MQTT broker, ...).
//!
//! The outbox calls [`Sink::deliver`] with one or more transitions (more when grouping is
//! on) and acts on the answer: delivered entries leave the outbox, retryable failures are
//! retried with capped exponential backoff and jitter, rejected ones are logged and removed.

use std::future::Future;
use std::pin::Pin;

use super::Transition;

/// What became of one delivery attempt.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Delivery {
    /// The receiver acknowledged (HTTP 2xx, MQTT PUBACK).
    Delivered,
    /// Try again later (timeout, connection refused, HTTP 5xx or 429), with the reason.
    Retry(String),
    /// Never try again (HTTP 4xx but 408/429), with the reason; logged and counted.
    Rejected(String),
}

/// A boxed future of a delivery (dyn-compatible without an async-trait crate).
pub type DeliveryFuture<'a> = Pin<Box<dyn Future<Output = Delivery> + Send + 'a>>;

/// One delivery channel with its own queue in the outbox.
pub trait Sink: Send + Sync {
    /// Stable id of the queue in the outbox, e.g. `webhook:ops` or `mqtt`; the outbox keys
    /// undelivered entries by it across restarts.
    fn id(&self) -> &str;
    /// Sends the transitions (in order, oldest first) as one delivery.
    fn deliver<'a>(&'a self, batch: &'a [Transition]) -> DeliveryFuture<'a>;
}
