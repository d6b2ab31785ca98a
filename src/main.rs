//! The `dispwatch` command line: argument parsing, logging setup and exit codes. The only
//! place `anyhow` lives. Exit codes: 78 (EX_CONFIG) for a bad config, 65 (EX_DATAERR) for bad
//! input data, 74 (EX_IOERR) for output that cannot be written, 1 for anything else.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use dispwatch::cmd;
use dispwatch::cmd::daemon::{self, LogFormat};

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
    /// Run the monitoring service with a config file.
    Run(daemon::RunArgs),
    /// Run the service on a generated scene (no camera, no files needed).
    Demo(daemon::DemoArgs),
    /// Check a config file and exit (78 when it is bad).
    CheckConfig(daemon::CheckConfigArgs),
    /// Track targets through a recorded sequence (frame folder or video) and write a CSV.
    Analyze(cmd::analyze::AnalyzeArgs),
    /// Measure the pixel-to-millimetre scale: checkerboard, known length or camera geometry.
    Calibrate(cmd::calibrate::CalibrateArgs),
    /// Write a test sequence with exactly known motion as a frame folder with truth.csv.
    Generate(cmd::generate::GenerateArgs),
    /// Write one target's stored history (history.sqlite) as CSV (analyze's columns) or JSON.
    Export(cmd::export::ExportArgs),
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
    /// History store: insert rate, size per million samples, one-day query time.
    Store {
        /// An hour of data instead of a day (a smoke run).
        #[arg(long)]
        quick: bool,
    },
    /// Time per frame of the tracker, frames in memory, one thread.
    Speed {
        /// Fewer frames and rounds (a smoke run).
        #[arg(long)]
        quick: bool,
    },
}

fn init_tracing(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match format {
        LogFormat::Human => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

/// Runs a daemon command on a fresh runtime and maps its error to an exit code.
fn service<F>(format: LogFormat, run: impl FnOnce() -> F) -> ExitCode
where
    F: std::future::Future<Output = Result<(), daemon::DaemonError>>,
{
    init_tracing(format);
    let rt = match runtime() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("dispwatch: cannot start the runtime: {e:#}");
            return ExitCode::FAILURE;
        }
    };
    match rt.block_on(run()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("dispwatch: {e}");
            ExitCode::from(u8::try_from(e.exit_code()).unwrap_or(1))
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::CheckConfig(a) => match daemon::check_config(&a) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                let e: daemon::DaemonError = e.into();
                eprintln!("dispwatch: {e}");
                ExitCode::from(u8::try_from(e.exit_code()).unwrap_or(1))
            }
        },
        Command::Run(a) => service(a.log_format, || daemon::run(a)),
        Command::Demo(a) => service(a.log_format, || daemon::demo(a)),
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
            BenchWhat::Store { quick } => match cmd::bench_store::run(quick) {
                Ok(table) => {
                    print!("{table}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("dispwatch bench store: {e}");
                    ExitCode::from(EXIT_IOERR)
                }
            },
            BenchWhat::Speed { quick } => {
                print!("{}", cmd::bench_speed::run(quick));
                ExitCode::SUCCESS
            }
        },
        Command::Export(args) => match cmd::export::run(&args) {
            Ok(rows) => {
                eprintln!("dispwatch: {rows} rows exported");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("dispwatch export: {e}");
                ExitCode::from(if e.is_input_error() {
                    EXIT_DATAERR
                } else {
                    EXIT_IOERR
                })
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
