//! Threshold and health alarms: a pure state machine per rule (no clock, no I/O), and the
//! delivery of its transitions (webhooks, MQTT) through a persistent outbox.
//!
//! The contract shared by the state machine and every delivery channel is
//! [`Transition`] (what happened) and [`Sink`] (where it goes).
//!
//! - [`config`]: `[[alarm]]`, `[[webhook]]`, `[outbox]` and their checks.
//! - [`level`]: one level's hysteresis and hold times; [`window`]: sliding windows;
//!   [`engine`]: every rule, observations in, transitions out (pure, virtual time).
//! - [`modal`]: the vibration rules (`frequency_shift`, `vibration_amplitude`) over the live
//!   analysis' updates.
//! - [`fingerprint`]: fingerprints and idempotency keys.
//! - [`outbox`]: the SQLite outbox; [`retry`]: backoff with jitter; [`delivery`]: one task
//!   per sink; [`webhook`]: the HTTP sink with HMAC signatures.
//! - [`service`]: the running alarms ([`AlarmsHandle`]) over the pipeline.

pub mod config;
pub mod delivery;
pub mod engine;
pub mod fingerprint;
pub mod level;
pub mod modal;
pub mod outbox;
pub mod retry;
pub mod service;
pub mod sink;
pub mod transition;
pub mod webhook;
pub mod window;

pub use service::{AlarmsHandle, AlarmsStatus};
pub use sink::{Delivery, Sink};
pub use transition::{Level, Phase, Transition};
