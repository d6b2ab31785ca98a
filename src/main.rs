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
    /// Measure the pixel-to-millimetre scale: checkerboard, known length or camera geometry.
    Calibrate(cmd::calibrate::CalibrateArgs),
    /// Write a test sequence with exactly known motion as a frame folder with truth.csv.
    Generate(cmd::generate::GenerateArgs),
    /// Measure accuracy or speed (tables for the README).
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Every generated sequence, every method, against the exact truth.
    Accuracy {
        /// full (the README's table) or small.
        #[arg(long, default_value = "full")]
        scale: dispwatch::synth::Scale,
        /// Only sequences whose name contains this.
        #[arg(long)]
        only: Option<String>,
    },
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
        Command::Calibrate(args) => match cmd::calibrate::run(&args) {
            Ok(text) => {
                print!("{text}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("dispwatch calibrate: {e}");
                ExitCode::from(EXIT_DATAERR)
            }
        },
        Command::Generate(args) => match cmd::generate::run(&args) {
            Ok(text) => {
                print!("{text}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("dispwatch generate: {e}");
                ExitCode::from(EXIT_DATAERR)
            }
        },
        Command::Bench { what } => match what {
            BenchWhat::Accuracy { scale, only } => {
                match cmd::bench_accuracy::run(scale, only.as_deref()) {
                    Ok(table) => {
                        print!("{table}");
                        ExitCode::SUCCESS
                    }
                    Err(e) => {
                        eprintln!("dispwatch bench accuracy: {e}");
                        ExitCode::from(EXIT_DATAERR)
                    }
                }
            }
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
