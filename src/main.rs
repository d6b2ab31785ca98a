//! The `dispwatch` command line. Errors become exit codes here: 78 (EX_CONFIG) for a bad
//! config, 1 for anything else.

use clap::{Parser, Subcommand};
use dispwatch::cmd::daemon::{self, LogFormat};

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

fn main() {
    let cli = Cli::parse();
    let result: Result<(), daemon::DaemonError> = match cli.command {
        Command::CheckConfig(a) => daemon::check_config(&a).map_err(Into::into),
        Command::Run(a) => {
            init_tracing(a.log_format);
            match runtime() {
                Ok(rt) => rt.block_on(daemon::run(a)),
                Err(e) => {
                    eprintln!("dispwatch: cannot start the runtime: {e:#}");
                    std::process::exit(1);
                }
            }
        }
        Command::Demo(a) => {
            init_tracing(a.log_format);
            match runtime() {
                Ok(rt) => rt.block_on(daemon::demo(a)),
                Err(e) => {
                    eprintln!("dispwatch: cannot start the runtime: {e:#}");
                    std::process::exit(1);
                }
            }
        }
    };
    if let Err(e) = result {
        eprintln!("dispwatch: {e}");
        std::process::exit(e.exit_code());
    }
}
