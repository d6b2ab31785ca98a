//! Command implementations behind the CLI: each takes its clap arguments and returns a result;
//! `main.rs` only maps results to messages and exit codes.

pub mod analyze;
pub mod analyze_spectrum;
pub mod bench_accuracy;
pub mod bench_e2e;
pub mod bench_speed;
pub mod bench_store;
pub mod calibrate;
pub mod cameras;
pub mod daemon;
pub mod export;
pub mod generate;
