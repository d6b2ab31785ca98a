//! Subcommands: argument structs (clap) and their run functions. `main.rs` only dispatches.

pub mod daemon;
