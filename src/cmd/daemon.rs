//! `dispwatch run`, `dispwatch demo` and `dispwatch check-config`.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use tokio::sync::mpsc;

use crate::config::{Config, ConfigError};
use crate::daemon::service::{self, Control, ServiceOptions};
use crate::mqtt::MqttError;
use crate::pipeline::notify::{watchdog_from_env, Notifier};
use crate::section::Problem;

/// Log output format.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines.
    #[default]
    Human,
    /// One JSON object per line (journald, log shippers).
    Json,
}

/// `dispwatch run`: the monitoring service.
#[derive(Clone, Debug, clap::Args)]
pub struct RunArgs {
    /// The config file (TOML; see config/ for examples).
    #[arg(long, short)]
    pub config: PathBuf,
    /// Print one line a second per target to standard output.
    #[arg(long)]
    pub print: bool,
    /// Log format (levels by RUST_LOG, default info).
    #[arg(long, value_enum, default_value_t = LogFormat::Human)]
    pub log_format: LogFormat,
}

/// `dispwatch demo`: the service on the synthetic scene with the embedded demo config.
#[derive(Clone, Debug, clap::Args)]
pub struct DemoArgs {
    /// Address of the HTTP API (overrides the demo config's 127.0.0.1:8080).
    #[arg(long)]
    pub listen: Option<SocketAddr>,
    /// Do not print the once-a-second lines.
    #[arg(long)]
    pub quiet: bool,
    /// Log format (levels by RUST_LOG, default info).
    #[arg(long, value_enum, default_value_t = LogFormat::Human)]
    pub log_format: LogFormat,
}

/// `dispwatch check-config FILE`: validates a config and prints what it describes.
#[derive(Clone, Debug, clap::Args)]
pub struct CheckConfigArgs {
    /// The config file.
    pub file: PathBuf,
}

pub use crate::daemon::DaemonError;

/// Every file the config names (`server.token_file`, `webhook[i].secret_file`,
/// `mqtt.password_file` and the MQTT TLS files), read now: one problem per file that cannot
/// be read, is empty or (TLS) holds no usable PEM, and the number of files read.
pub fn file_problems(cfg: &Config) -> (Vec<Problem>, usize) {
    let mut problems = Vec::new();
    let mut read = 0;
    if cfg.server.token_file.is_some() || !cfg.server.tokens.is_empty() {
        match cfg.server.load_credentials() {
            Ok(_) => read += usize::from(cfg.server.token_file.is_some()) + cfg.server.tokens.len(),
            Err(p) => problems.push(p),
        }
    }
    for (i, w) in cfg.webhooks.iter().enumerate() {
        let Some(path) = &w.secret_file else { continue };
        match w.load_secret() {
            Ok(_) => read += 1,
            Err(e) => problems.push(Problem::new(
                format!("webhook[{i}].secret_file"),
                if e.kind() == std::io::ErrorKind::InvalidData {
                    e.to_string()
                } else {
                    format!("cannot read {}: {e}", path.display())
                },
            )),
        }
    }
    if let Some(m) = &cfg.mqtt {
        if m.password_file.is_some() {
            match m.load_password() {
                Ok(_) => read += 1,
                Err(e) => problems.push(mqtt_problem(e)),
            }
        }
        let tls_files = [&m.ca_file, &m.client_cert_file, &m.client_key_file];
        let n = tls_files.iter().filter(|f| f.is_some()).count();
        if n > 0 {
            match crate::mqtt::tls::client_config(m) {
                Ok(_) => read += n,
                Err(e) => problems.push(mqtt_problem(e)),
            }
        }
    }
    (problems, read)
}

/// An MQTT file error as a problem at its key (the path and reason in the message).
fn mqtt_problem(e: MqttError) -> Problem {
    match e {
        MqttError::File { key, path, reason } => {
            Problem::new(key, format!("cannot read {}: {reason}", path.display()))
        }
        MqttError::Tls { key, path, reason } => {
            Problem::new(key, format!("{}: {reason}", path.display()))
        }
        MqttError::Config { key, reason } => Problem::new(key, reason),
        other => Problem::new("mqtt", other.to_string()),
    }
}

/// The config at `path` with every file it names read: the first problem as an error with
/// its key and line, the others printed to standard error first (so one run names them all).
fn load_with_files(path: &Path) -> Result<(Config, usize), ConfigError> {
    let cfg = Config::load(path)?;
    let (problems, read) = file_problems(&cfg);
    if problems.is_empty() {
        return Ok((cfg, read));
    }
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let origin = path.display().to_string();
    let mut errors: Vec<ConfigError> = problems
        .into_iter()
        .map(|p| ConfigError::from_problem(p, &text, &origin))
        .collect();
    let first = errors.remove(0);
    for e in &errors {
        eprintln!("{e}");
    }
    Err(first)
}

/// Validates the file and reads the files it names; prints a summary on success.
pub fn check_config(args: &CheckConfigArgs) -> Result<(), ConfigError> {
    let (cfg, files_read) = load_with_files(&args.file)?;
    println!(
        "{}: ok: {} source, {} target(s){}, ring {} ({}), listen {}, {} alarm rule(s), {} webhook(s), {} file(s) read",
        args.file.display(),
        cfg.source.kind(),
        cfg.targets.len(),
        if cfg.reference().is_some() {
            " + reference"
        } else {
            ""
        },
        cfg.pipeline.ring_capacity,
        cfg.pipeline.drop_policy.name(),
        cfg.server.listen,
        cfg.alarms.len(),
        cfg.webhooks.len(),
        files_read
    );
    Ok(())
}

/// SIGINT and SIGTERM become `Shutdown`, SIGHUP becomes `Reload`.
fn signals() -> Result<mpsc::Receiver<Control>, DaemonError> {
    use tokio::signal::unix::{signal, SignalKind};
    let install = |kind: SignalKind, name: &'static str| {
        signal(kind).map_err(|e| DaemonError::Signal {
            signal: name,
            reason: e.to_string(),
        })
    };
    let mut int = install(SignalKind::interrupt(), "SIGINT")?;
    let mut term = install(SignalKind::terminate(), "SIGTERM")?;
    let mut hup = install(SignalKind::hangup(), "SIGHUP")?;
    // A file-size limit (RLIMIT_FSIZE) would otherwise kill the daemon with SIGXFSZ on the
    // first write past it. With a handler installed the write fails with EFBIG instead, the
    // store turns degraded like on a full disk, and monitoring goes on.
    let mut xfsz = install(SignalKind::from_raw(libc::SIGXFSZ), "SIGXFSZ")?;
    let (tx, rx) = mpsc::channel(8);
    tokio::spawn(async move {
        loop {
            let c = tokio::select! {
                _ = int.recv() => { tracing::info!("SIGINT"); Control::Shutdown }
                _ = term.recv() => { tracing::info!("SIGTERM"); Control::Shutdown }
                _ = hup.recv() => { tracing::info!("SIGHUP: reloading the config"); Control::Reload }
                _ = xfsz.recv() => { tracing::warn!("SIGXFSZ: a write went past the file-size limit"); continue }
            };
            if tx.send(c).await.is_err() {
                break;
            }
        }
    });
    Ok(rx)
}

/// The whole daemon on `cfg` until SIGINT or SIGTERM (SIGHUP reloads `config_path`).
async fn serve(cfg: Config, config_path: Option<PathBuf>, print: bool) -> Result<(), DaemonError> {
    let demo = config_path.is_none();
    let control = signals()?;
    // The address is bound before anything starts: a taken port is the first error.
    let listener = crate::daemon::bind(cfg.server.listen).await?;
    let opts = ServiceOptions {
        config_path,
        notifier: Notifier::from_env(),
        watchdog: watchdog_from_env(),
        print_status: print,
        listener: Some(listener),
        demo,
        ..Default::default()
    };
    service::run(cfg, opts, control).await?;
    Ok(())
}

/// `dispwatch run --config FILE`.
pub async fn run(args: RunArgs) -> Result<(), DaemonError> {
    let (cfg, _) = load_with_files(&args.config)?;
    serve(cfg, Some(args.config.clone()), args.print).await
}

/// `dispwatch demo`.
pub async fn demo(args: DemoArgs) -> Result<(), DaemonError> {
    let mut cfg = Config::demo()?;
    if let Some(addr) = args.listen {
        cfg.server.listen = addr;
    }
    if cfg.storage.path.is_none() {
        // The demo runs as any user: state (the alarm outbox) under the temp dir.
        cfg.storage.path = Some(std::env::temp_dir().join("dispwatch-demo"));
    }
    serve(cfg, None, !args.quiet).await
}
