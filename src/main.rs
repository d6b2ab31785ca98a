//! The `dispwatch` command line: argument parsing, logging setup and exit codes. The only
//! place `anyhow` lives. Exit codes: 78 (EX_CONFIG) for a bad config, 65 (EX_DATAERR) for bad
//! input data, 74 (EX_IOERR) for output that cannot be written, 1 for anything else.

use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};

use dispwatch::cmd;
use dispwatch::cmd::daemon::{self, LogFormat};

/// Exit code for a bad config (sysexits EX_CONFIG).
const EXIT_CONFIG: u8 = 78;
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
    /// List the V4L2 cameras, or one camera's formats and controls as config lines.
    Cameras(cmd::cameras::CamerasArgs),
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
    /// `analyze` whole process per frame on generated 1080p/4K PGM folders and an H.264 mp4,
    /// beside plain reading, `ffmpeg -f null` and OpenCV-on-Python measured in the same run.
    E2e {
        /// Fewer frames, one round (a smoke run).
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

/// The command that failed, as context of its error (`dispwatch calibrate: ...`).
#[derive(Debug)]
struct Failed(&'static str);

impl std::fmt::Display for Failed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.0)
    }
}

/// Runs a daemon command on a fresh runtime.
fn service<F>(format: LogFormat, run: impl FnOnce() -> F) -> anyhow::Result<()>
where
    F: std::future::Future<Output = Result<(), daemon::DaemonError>>,
{
    init_tracing(format);
    let rt = runtime().context(Failed("cannot start the runtime"))?;
    Ok(rt.block_on(run())?)
}

/// Every command; its error carries the type [`exit_code`] maps.
fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::CheckConfig(a) => {
            daemon::check_config(&a).map_err(daemon::DaemonError::from)?;
        }
        Command::Run(a) => service(a.log_format, || daemon::run(a))?,
        Command::Demo(a) => service(a.log_format, || daemon::demo(a))?,
        Command::Calibrate(args) => {
            print!(
                "{}",
                cmd::calibrate::run(&args).context(Failed("calibrate"))?
            );
        }
        Command::Cameras(args) => {
            print!("{}", cmd::cameras::run(&args).context(Failed("cameras"))?);
        }
        Command::Generate(args) => {
            print!("{}", cmd::generate::run(&args).context(Failed("generate"))?);
        }
        Command::Bench { what } => match what {
            BenchWhat::Accuracy { scale, only } => {
                let table = cmd::bench_accuracy::run(scale, only.as_deref())
                    .context(Failed("bench accuracy"))?;
                print!("{table}");
            }
            BenchWhat::Store { quick } => {
                print!(
                    "{}",
                    cmd::bench_store::run(quick).context(Failed("bench store"))?
                );
            }
            BenchWhat::Speed { quick } => print!("{}", cmd::bench_speed::run(quick)),
            BenchWhat::E2e { quick } => {
                print!(
                    "{}",
                    cmd::bench_e2e::run(quick).context(Failed("bench e2e"))?
                );
            }
        },
        Command::Export(args) => {
            let rows = cmd::export::run(&args).context(Failed("export"))?;
            eprintln!("dispwatch: {rows} rows exported");
        }
        Command::Analyze(args) => {
            let (frames, targets) = cmd::analyze::run(&args).context(Failed("analyze"))?;
            if !args.quiet {
                eprintln!("dispwatch: {frames} frames, {targets} targets tracked");
            }
        }
    }
    Ok(())
}

/// The exit code of an error, by its type: 78 for a bad config (every daemon error says
/// which it is), 65 for bad input data, 74 for output that cannot be written, 1 otherwise.
fn exit_code(e: &anyhow::Error) -> u8 {
    let code = if let Some(d) = e.downcast_ref::<daemon::DaemonError>() {
        u8::try_from(d.exit_code()).unwrap_or(1)
    } else if e.downcast_ref::<dispwatch::config::ConfigError>().is_some() {
        EXIT_CONFIG
    } else if e.downcast_ref::<dispwatch::calib::CalibError>().is_some()
        || e.downcast_ref::<cmd::generate::GenerateError>().is_some()
        || e.downcast_ref::<dispwatch::synth::SynthError>().is_some()
    {
        EXIT_DATAERR
    } else if e.downcast_ref::<dispwatch::store::StoreError>().is_some() {
        EXIT_IOERR
    } else if let Some(x) = e.downcast_ref::<cmd::export::ExportError>() {
        if x.is_input_error() {
            EXIT_DATAERR
        } else {
            EXIT_IOERR
        }
    } else if let Some(x) = e.downcast_ref::<cmd::cameras::CamerasError>() {
        if x.is_input_error() {
            EXIT_DATAERR
        } else if matches!(x, cmd::cameras::CamerasError::Device { .. }) {
            EXIT_IOERR
        } else {
            1
        }
    } else if let Some(x) = e.downcast_ref::<cmd::analyze::AnalyzeError>() {
        if x.is_input_error() {
            EXIT_DATAERR
        } else {
            EXIT_IOERR
        }
    } else {
        1
    };
    code.max(1)
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // `dispwatch calibrate: <why>` for a command's error, `dispwatch: <why>` for the
            // daemon's (whose messages name the file and key themselves). Only the error's
            // own message: its sources are already in it.
            match e.downcast_ref::<Failed>() {
                Some(cmd) => match e.chain().nth(1) {
                    Some(why) => eprintln!("dispwatch {cmd}: {why}"),
                    None => eprintln!("dispwatch {cmd}"),
                },
                None => eprintln!("dispwatch: {e}"),
            }
            ExitCode::from(exit_code(&e))
        }
    }
}
