//! The `dispwatch` command line: argument parsing, logging setup and exit codes. The only
//! place `anyhow` lives.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use dispwatch::cmd;

/// Exit code for bad input data (sysexits EX_DATAERR).
const EXIT_DATAERR: u8 = 65;
/// Exit code for a failure of the system (sysexits EX_IOERR).
const EXIT_IOERR: u8 = 74;

#[derive(Parser)]
#[command(
    name = "dispwatch",
    version,
    about = "Camera-based structural displacement monitoring"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Track targets through a recorded sequence (frame folder or video) and write a CSV.
    Analyze(cmd::analyze::AnalyzeArgs),
    /// Measure accuracy or speed (tables for the README).
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Time per frame of the tracker, frames in memory, one thread.
    Speed {
        /// Fewer frames and rounds (a smoke run).
        #[arg(long)]
        quick: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Bench { what } => match what {
            BenchWhat::Speed { quick } => {
                print!("{}", cmd::bench_speed::run(quick));
                ExitCode::SUCCESS
            }
        },
        Command::Analyze(args) => match cmd::analyze::run(&args) {
            Ok((frames, targets)) => {
                if !args.quiet {
                    eprintln!("dispwatch: {frames} frames, {targets} targets tracked");
                }
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("dispwatch analyze: {e}");
                ExitCode::from(if e.is_input_error() {
                    EXIT_DATAERR
                } else {
                    EXIT_IOERR
                })
            }
        },
    }
}
