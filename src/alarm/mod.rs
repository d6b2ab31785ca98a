//! Threshold and health alarms: a pure state machine per rule (no clock, no I/O), and the
//! delivery of its transitions (webhooks, MQTT) through a persistent outbox.
//!
//! The contract shared by the state machine and every delivery channel is
//! [`Transition`] (what happened) and [`Sink`] (where it goes).

pub mod sink;
pub mod transition;

pub use sink::{Delivery, Sink};
pub use transition::{Level, Phase, Transition};
