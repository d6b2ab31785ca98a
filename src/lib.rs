//! dispwatch: camera-based structural displacement monitoring.
//!
//! # Layout
//!
//! One folder a concern; arrows point one way: a module uses only those above it here
//! (`tests/layout.rs` fails otherwise; test code is exempt). Each module owns its config
//! section and checks it; `config` only parses and checks what crosses sections.
//!
//! - [`secret`]: a config secret whose `Debug` hides it (a leaf).
//! - [`section`]: the [`section::Problem`] every section's `check()` returns (a leaf).
//! - [`track`]: the pure numeric core (filters, interpolation, pyramids, corners, centroid,
//!   Lucas–Kanade solvers, template matching, targets). No clock, no files, no logging.
//! - [`vibration`]: displacement series -> Welch spectra, modes (frequency, damping,
//!   uncertainty) and shared modes across targets (pure, beside `track`).
//! - [`synth`]: test sequences with exactly known motion (pure, deterministic).
//! - [`calib`]: pixels to millimetres (scale factor, checkerboard, lens distortion).
//! - [`capture`]: frame sources behind one trait (V4L2, replays, synthetic scene, files);
//!   owns `[source]`.
//! - [`pipeline`]: capture thread -> bounded ring -> tracker thread -> fan-out; owns
//!   `[pipeline]`, `[tracker]`, `[scale]`, `[[target]]` and takes only those.
//! - [`modal`]: the live vibration analysis (its own thread on the sample stream: spectra,
//!   modes and shared modes every `[vibration] update_s`).
//! - [`alarm`]: alarm rules (pure state machine) and their delivery (webhooks, MQTT outbox);
//!   owns `[[alarm]]`, `[[webhook]]`, `[outbox]`.
//! - [`mqtt`]: the optional MQTT output (samples, status, last will; the alarm sink); owns
//!   `[mqtt]`.
//! - [`store`]: history on disk (SQLite, WAL): samples, minute rollups, retention, export;
//!   owns `[storage]`.
//! - [`api`]: the HTTP API (REST, WebSocket stream, metrics, dashboard); owns `[server]`.
//! - [`config`]: the TOML file: parsing, spans, errors that name key and line, and the
//!   rules that cross sections.
//! - [`daemon`]: the composition root: builds store, alarms, MQTT, pipeline and API in
//!   order, one stop token, one deadline for the whole shutdown; the service around it.
//! - [`plot`]: time-history PNGs.
//! - [`cmd`]: the command implementations behind `main.rs`.
#![cfg_attr(test, allow(clippy::unwrap_used))]
pub mod alarm;
pub mod api;
pub mod calib;
pub mod capture;
pub mod cmd;
pub mod config;
pub mod daemon;
pub mod modal;
pub mod mqtt;
pub mod pipeline;
pub mod plot;
pub mod secret;
pub mod section;
pub mod store;
pub mod synth;
pub mod track;
pub mod vibration;
