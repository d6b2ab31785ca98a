//! dispwatch: camera-based structural displacement monitoring.
//!
//! # Layout
//!
//! - [`track`]: the pure numeric core (images in, displacements out).
//! - [`capture`]: frame sources behind one trait (V4L2, replays, synthetic scene).
//! - [`config`]: the daemon's TOML config, checked with errors that name key and line.
//! - [`pipeline`]: capture thread -> bounded ring -> tracker thread -> fan-out; the service.
//! - [`api`]: the HTTP API (REST, WebSocket stream, metrics, dashboard) over the pipeline.
//! - [`cmd`]: subcommand arguments and run functions.
//!
//! Arrows point one way: `track` <- `capture` <- `config` <- `pipeline` <- `api` <- `cmd`
//! (a module uses only those to its left).
pub mod api;
pub mod capture;
pub mod cmd;
pub mod config;
pub mod pipeline;
pub mod track;
