//! dispwatch: camera-based structural displacement monitoring.
//!
//! # Layout
//!
//! One folder a concern; arrows point one way (a module uses only those above it here).
//!
//! - [`track`]: the pure numeric core (filters, interpolation, pyramids, corners, centroid,
//!   Lucas–Kanade solvers, template matching, targets). No clock, no files, no logging.
//! - [`vibration`]: displacement series -> Welch spectra, modes (frequency, damping,
//!   uncertainty) and shared modes across targets (pure, beside `track`).
//! - [`synth`]: test sequences with exactly known motion (pure, deterministic).
//! - [`calib`]: pixels to millimetres (scale factor, checkerboard, lens distortion).
//! - [`capture`]: frame sources behind one trait (V4L2, replays, synthetic scene, files).
//! - [`config`]: the daemon's TOML config, checked with errors that name key and line.
//! - [`pipeline`]: capture thread -> bounded ring -> tracker thread -> fan-out; the service.
//! - [`alarm`]: alarm rules (pure state machine) and their delivery (webhooks, MQTT outbox).
//! - [`mqtt`]: the optional MQTT output (samples, status, last will; the alarm sink).
//! - [`store`]: history on disk (SQLite, WAL): samples, minute rollups, retention, export.
//! - [`api`]: the HTTP API (REST, WebSocket stream, metrics, dashboard) over the pipeline.
//! - [`plot`]: time-history PNGs.
//! - [`cmd`]: the command implementations behind `main.rs`.
#![cfg_attr(test, allow(clippy::unwrap_used))]
pub mod alarm;
pub mod api;
pub mod calib;
pub mod capture;
pub mod cmd;
pub mod config;
pub mod mqtt;
pub mod pipeline;
pub mod plot;
pub mod store;
pub mod synth;
pub mod track;
pub mod vibration;
