//! `dispwatch run`, `dispwatch demo` and `dispwatch check-config`.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::mpsc;

use crate::alarm::AlarmsHandle;
use crate::api::{self, ApiState};
use crate::config::{Config, ConfigError};
use crate::mqtt::{MqttError, MqttOutput};
use crate::pipeline::notify::{watchdog_from_env, Notifier};
use crate::pipeline::service::{self, Control, ServiceOptions};
use crate::pipeline::PipelineError;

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

/// What stops the daemon commands. `main` exits with [`DaemonError::exit_code`].
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A section's value that can only be checked at start (a token file).
    #[error("config {0}")]
    Setting(#[from] crate::section::Problem),
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    #[error("[mqtt] {0}")]
    Mqtt(#[from] MqttError),
    #[error("cannot listen on {addr}: {reason}")]
    Listen { addr: SocketAddr, reason: String },
    #[error(transparent)]
    Webhook(#[from] crate::alarm::webhook::WebhookError),
    #[error("cannot install the {signal} handler: {reason}")]
    Signal {
        signal: &'static str,
        reason: String,
    },
}

impl DaemonError {
    /// 78 (EX_CONFIG) for a bad config, so systemd's RestartPreventExitStatus=78 does not
    /// loop on it; 1 otherwise.
    pub fn exit_code(&self) -> i32 {
        match self {
            // Every MQTT start error is a config problem (unreadable or bad file, bad key).
            DaemonError::Config(_)
            | DaemonError::Setting(_)
            | DaemonError::Webhook(_)
            | DaemonError::Mqtt(_) => 78,
            _ => 1,
        }
    }
}

/// Validates the file; prints a summary on success.
pub fn check_config(args: &CheckConfigArgs) -> Result<(), ConfigError> {
    let cfg = Config::load(&args.file)?;
    println!(
        "{}: ok: {} source, {} target(s){}, ring {} ({}), listen {}, {} alarm rule(s), {} webhook(s)",
        args.file.display(),
        cfg.source.kind(),
        cfg.targets.len(),
        if cfg.reference_roi.is_some() {
            " + reference"
        } else {
            ""
        },
        cfg.pipeline.ring_capacity,
        cfg.pipeline.drop_policy.name(),
        cfg.server.listen,
        cfg.alarms.len(),
        cfg.webhooks.len()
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

/// How long the HTTP server may take to close its connections after the pipeline stopped.
const HTTP_SHUTDOWN_DEADLINE: Duration = Duration::from_secs(2);

/// How long shutdown waits for the broker to acknowledge the offline status.
const MQTT_SHUTDOWN_DEADLINE: Duration = Duration::from_secs(2);

/// Starts the MQTT output when `[mqtt]` is configured. Its files (password, CA, client
/// certificate) are read now, so a bad one stops the start as a config error; a broker that
/// is down does not: it is retried in the background. The alarm outbox registers
/// [`MqttOutput::sink`] (id `mqtt`) from the returned output.
pub fn start_mqtt(cfg: &Config) -> Result<Option<Arc<MqttOutput>>, DaemonError> {
    let Some(section) = &cfg.mqtt else {
        return Ok(None);
    };
    Ok(Some(Arc::new(MqttOutput::start(
        section,
        &cfg.unit_name(),
    )?)))
}

async fn serve(cfg: Config, config_path: Option<PathBuf>, print: bool) -> Result<(), DaemonError> {
    let control = signals()?;
    // Token and address are checked before the pipeline starts: a bad one is a config error.
    let token = cfg.server.load_token()?;
    let addr = cfg.server.listen;
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|e| DaemonError::Listen {
            addr,
            reason: e.to_string(),
        })?;
    let local = listener.local_addr().unwrap_or(addr);
    tracing::info!(listen = %local, auth = token.is_some(), "HTTP API and dashboard at http://{local}/");
    let mqtt = start_mqtt(&cfg)?;
    // Webhook secrets are read now: a bad secret_file is a config error, like the token.
    let mut sinks = crate::alarm::service::webhook_sinks(&cfg.webhooks)?;
    if let Some(m) = &mqtt {
        sinks.push(Arc::new(m.sink()));
    }
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server_task = Arc::new(Mutex::new(None));
    let alarms_slot: Arc<Mutex<Option<AlarmsHandle>>> = Arc::new(Mutex::new(None));
    let store_slot = Arc::new(Mutex::new(None));
    let on_start = {
        let server = cfg.server.clone();
        let slot = server_task.clone();
        let mqtt = mqtt.clone();
        let alarm_cfg = cfg.clone();
        let alarms_out = alarms_slot.clone();
        let storage = cfg.storage.clone();
        let store_slot = store_slot.clone();
        move |handle: crate::pipeline::Handle| {
            let mut state = ApiState::new(handle.clone(), &server, token);
            if let Some(m) = &mqtt {
                m.follow(handle.clone());
                state.set_mqtt(m.handle());
            }
            if let Some(store) = crate::store::start_for_daemon(&storage, &handle) {
                state = state.with_store(store.clone());
                *store_slot.lock().unwrap_or_else(|p| p.into_inner()) = Some(store);
            }
            let alarm_dir = crate::alarm::service::storage_dir(&alarm_cfg);
            match AlarmsHandle::start(&alarm_cfg, &handle, sinks, &alarm_dir) {
                Ok(a) => {
                    if let Some(store) = state.store().cloned() {
                        record_transitions(&a, store);
                    }
                    state = state.with_alarms(a.clone());
                    *alarms_out.lock().unwrap_or_else(|p| p.into_inner()) = Some(a);
                }
                Err(e) => tracing::error!(error = %e, "alarms not started"),
            }
            let task = tokio::spawn(async move {
                let stop = async move {
                    let _ = stop_rx.await;
                };
                if let Err(e) = api::serve(listener, state, stop).await {
                    tracing::error!(error = %e, "HTTP server failed");
                }
            });
            *slot.lock().unwrap_or_else(|p| p.into_inner()) = Some(task);
        }
    };
    let opts = ServiceOptions {
        config_path,
        notifier: Notifier::from_env(),
        watchdog: watchdog_from_env(),
        print_status: print,
        on_start: Some(Box::new(on_start)),
        ..Default::default()
    };
    let deadline = Duration::from_secs_f64(cfg.pipeline.shutdown_deadline_s);
    let result = service::run(cfg, opts, control).await;
    let alarms = alarms_slot.lock().unwrap_or_else(|p| p.into_inner()).take();
    if let Some(a) = alarms {
        // Undelivered alerts stay in the outbox for the next start.
        a.shutdown(HTTP_SHUTDOWN_DEADLINE).await;
    }
    if let Some(m) = &mqtt {
        m.shutdown(MQTT_SHUTDOWN_DEADLINE).await;
    }
    let store = store_slot.lock().unwrap_or_else(|p| p.into_inner()).take();
    if let Some(store) = store {
        // The pipeline has stopped: commit the last batch and close the file.
        let closed = tokio::task::spawn_blocking(move || store.close(deadline)).await;
        if !matches!(closed, Ok(true)) {
            tracing::warn!("the history store did not close within the deadline");
        }
    }
    let _ = stop_tx.send(());
    let task = server_task.lock().unwrap_or_else(|p| p.into_inner()).take();
    if let Some(task) = task {
        if tokio::time::timeout(HTTP_SHUTDOWN_DEADLINE, task)
            .await
            .is_err()
        {
            tracing::warn!("HTTP connections did not close within the deadline; exiting anyway");
        }
    }
    result?;
    Ok(())
}

/// Every alarm transition also goes to the history store (beside the samples it explains).
/// The outbox, not this copy, is what delivery relies on.
fn record_transitions(alarms: &AlarmsHandle, store: crate::store::StoreHandle) {
    let mut rx = alarms.subscribe_transitions();
    tokio::spawn(async move {
        use tokio::sync::broadcast::error::RecvError;
        loop {
            match rx.recv().await {
                Ok(t) => store.record_transition(&t),
                Err(RecvError::Lagged(n)) => {
                    tracing::warn!(missed = n, "history store missed alarm transitions")
                }
                Err(RecvError::Closed) => break,
            }
        }
    });
}

/// `dispwatch run --config FILE`.
pub async fn run(args: RunArgs) -> Result<(), DaemonError> {
    let cfg = Config::load(&args.config)?;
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
