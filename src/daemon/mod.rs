//! The composition root: builds the daemon's parts in order into one [`Daemon`], gives every
//! task one [`StopToken`], and stops them in order within one deadline.
//!
//! Start (each part sees the ones before it):
//! 1. pipeline prepared: tracker thread up, source not opened yet (no frame flows);
//! 2. store, subscribed to the stream, so it sees the first frame; then the vibration
//!    analysis (`[vibration]`), subscribed too, its updates recorded in the store;
//! 3. MQTT connection (its alarm sink is needed by the alarms);
//! 4. alarms (rules over the pipeline, outbox in `[storage] path`, sinks: webhooks + MQTT),
//!    their transitions copied to the store; MQTT then follows the samples;
//! 5. source opened (frames flow);
//! 6. HTTP API on the listener bound before anything started.
//!
//! Stop ([`Daemon::stop`]), within `[pipeline] shutdown_deadline_s` for the whole: the stop
//! token is set (the service tasks end), then the pipeline stops and drains its ring (at
//! most half the deadline: a hung device must not eat the drains), the alarms evaluate the
//! last samples and persist their outbox, MQTT says offline, the store commits its last
//! batch and closes, and the API closes its clients last (they see every sample that was
//! tracked). Parts still running at the deadline are left, and the report says which.

pub mod service;
pub mod stop;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::task::JoinHandle;

use crate::alarm::webhook::WebhookError;
use crate::alarm::AlarmsHandle;
use crate::api::ApiState;
use crate::capture::FrameSource;
use crate::config::{Config, ConfigError};
use crate::mqtt::{MqttError, MqttOutput};
use crate::pipeline::{self, Handle, PipelineError, PipelineOptions, ShutdownReport};
use crate::store::StoreHandle;
pub use stop::{StopToken, Stopper};

/// What stops the daemon from starting. `main` exits with [`DaemonError::exit_code`].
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
    Webhook(#[from] WebhookError),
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

/// Binds the API's address (before anything starts, so a taken port is the first error).
pub async fn bind(addr: SocketAddr) -> Result<tokio::net::TcpListener, DaemonError> {
    tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|e| DaemonError::Listen {
            addr,
            reason: e.to_string(),
        })
}

/// What the daemon is built with besides the config.
#[derive(Default)]
pub struct Parts {
    /// The API's listener; `None` leaves out everything but the pipeline (store, alarms,
    /// MQTT, API): the service tests drive the pipeline alone.
    pub listener: Option<tokio::net::TcpListener>,
    /// Use this source instead of the config's (tests).
    pub source: Option<Box<dyn FrameSource>>,
    /// Test hooks of the pipeline.
    pub pipeline: PipelineOptions,
    /// The config file, which target edits from the browser write (`api::setup`).
    pub config_path: Option<std::path::PathBuf>,
    /// `dispwatch demo`: target edits go to the demo config in memory, and need no token
    /// on a loopback address.
    pub demo: bool,
}

/// One part of the daemon, in the order [`Daemon::stop`] stops them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    Pipeline,
    Alarms,
    Mqtt,
    Store,
    Api,
}

/// How a stop went.
#[derive(Clone, Debug, PartialEq)]
pub struct StopReport {
    /// The pipeline's report; its `clean` is true only when every part ended in time.
    pub pipeline: ShutdownReport,
    /// The parts that ended, in the order they did (each before the next started stopping).
    pub stopped: Vec<Stage>,
    /// The parts still running at the deadline.
    pub late: Vec<Stage>,
    /// Time the whole stop took.
    pub elapsed: Duration,
}

/// The running daemon: every part, and the one stop.
pub struct Daemon {
    stopper: Stopper,
    deadline: Duration,
    pipeline: Handle,
    store: Option<StoreHandle>,
    mqtt: Option<Arc<MqttOutput>>,
    alarms: Option<AlarmsHandle>,
    /// The live vibration analysis (`[vibration] enabled`).
    modal: Option<crate::modal::ModalHandle>,
    api: Option<ApiPart>,
    /// Tasks that end on the stop token (the service tasks).
    tasks: Vec<JoinHandle<()>>,
    /// Set once the alarms have stopped: the transition copier then empties its queue and
    /// ends (the stop token alone would end it before the alarms' last transitions).
    alarms_done: Stopper,
    copier: Option<JoinHandle<()>>,
}

/// The HTTP server: its state, its task, and what tells it to close (last of all).
struct ApiPart {
    state: ApiState,
    server: JoinHandle<()>,
    close: tokio::sync::oneshot::Sender<()>,
}

impl Daemon {
    /// Builds and starts every part in order (see the module doc). Files the config names
    /// (token, webhook secrets, MQTT credentials) are read first: a bad one is a config
    /// error and nothing has started. Must be called inside a Tokio runtime.
    pub async fn start(cfg: &Config, parts: Parts) -> Result<Self, DaemonError> {
        let stopper = Stopper::new();
        let deadline = Duration::from_secs_f64(cfg.pipeline.shutdown_deadline_s);
        let full = parts.listener.is_some();
        let credentials = if full {
            cfg.server.load_credentials()?
        } else {
            Vec::new()
        };
        let mut sinks = if full {
            crate::alarm::service::webhook_sinks(&cfg.webhooks)?
        } else {
            Vec::new()
        };
        let source = parts.source.unwrap_or_else(|| pipeline::open_source(cfg));
        tracing::info!(source = %source.describe(), targets = cfg.targets.len(),
            ring = cfg.pipeline.ring_capacity, policy = cfg.pipeline.drop_policy.name(), "starting");
        let prepared = pipeline::prepare(cfg, source, parts.pipeline)?;
        let handle = prepared.handle().clone();
        let mut daemon = Daemon {
            stopper,
            deadline,
            pipeline: handle.clone(),
            store: None,
            mqtt: None,
            alarms: None,
            modal: None,
            api: None,
            tasks: Vec::new(),
            alarms_done: Stopper::new(),
            copier: None,
        };
        let Some(listener) = parts.listener else {
            prepared.start()?;
            return Ok(daemon);
        };
        daemon.store = crate::store::start_for_daemon(&cfg.storage, &handle);
        daemon.modal = start_modal(cfg, &handle, daemon.store.as_ref());
        if let Some(section) = &cfg.mqtt {
            let m = Arc::new(MqttOutput::start(section, &cfg.unit_name())?);
            sinks.push(Arc::new(m.sink()));
            daemon.mqtt = Some(m);
        }
        match AlarmsHandle::start_with_modal(
            cfg,
            &handle,
            daemon.modal.as_ref(),
            sinks,
            &cfg.storage.dir(),
        ) {
            Ok(a) => {
                if let Some(store) = &daemon.store {
                    let done = daemon.alarms_done.token();
                    daemon.copier = Some(record_transitions(&a, store.clone(), done));
                }
                daemon.alarms = Some(a);
            }
            Err(e) => tracing::error!(error = %e, "alarms not started"),
        }
        if let Some(m) = &daemon.mqtt {
            m.follow(handle.clone());
            if let Some(v) = &daemon.modal {
                m.follow_modes(v);
            }
        }
        prepared.start()?;
        let local = listener.local_addr().map_err(|e| DaemonError::Listen {
            addr: cfg.server.listen,
            reason: e.to_string(),
        })?;
        tracing::info!(listen = %local, auth = !credentials.is_empty(), "HTTP API and dashboard at http://{local}/");
        let mut state = ApiState::new(handle, &cfg.server, None)
            .with_credentials(credentials)
            .with_storage_path(cfg.storage.path.clone());
        if let Some(m) = &daemon.mqtt {
            state.set_mqtt(m.handle());
        }
        if let Some(s) = &daemon.store {
            state = state.with_store(s.clone());
        }
        if let Some(a) = &daemon.alarms {
            state = state.with_alarms(a.clone());
        }
        let writer: Option<Arc<dyn crate::api::setup::ConfigWriter>> =
            match (parts.config_path, parts.demo) {
                (Some(p), _) => Some(Arc::new(crate::config::edit::ConfigFile::on_disk(p))),
                (None, true) => Some(Arc::new(crate::config::edit::ConfigFile::in_memory(
                    crate::config::DEMO_TOML.to_string(),
                ))),
                (None, false) => None,
            };
        if let Some(w) = writer {
            state = state.with_setup(w, parts.demo && local.ip().is_loopback());
        }
        tracing::info!(
            setup = state.setup_enabled(),
            "target setup from the browser {}",
            if state.setup_enabled() {
                "on"
            } else {
                "off (needs an admin token)"
            }
        );
        if let Some(m) = &daemon.modal {
            state = state.with_modal(m.clone());
        }
        let (close, closed) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn({
            let state = state.clone();
            async move {
                let closed = async move {
                    let _ = closed.await;
                };
                if let Err(e) = crate::api::serve(listener, state, closed).await {
                    tracing::error!(error = %e, "HTTP server failed");
                }
            }
        });
        daemon.api = Some(ApiPart {
            state,
            server,
            close,
        });
        Ok(daemon)
    }

    /// The pipeline (latest samples, counters, reload).
    pub fn pipeline(&self) -> &Handle {
        &self.pipeline
    }

    /// The API's state, when the daemon serves one.
    pub fn api(&self) -> Option<&ApiState> {
        self.api.as_ref().map(|a| &a.state)
    }

    /// The history store, when it runs.
    pub fn store(&self) -> Option<&StoreHandle> {
        self.store.as_ref()
    }

    /// The live vibration analysis, when `[vibration]` is on.
    pub fn modal(&self) -> Option<&crate::modal::ModalHandle> {
        self.modal.as_ref()
    }

    /// The alarms, when they run.
    pub fn alarms(&self) -> Option<&AlarmsHandle> {
        self.alarms.as_ref()
    }

    /// A token for one more task that must end when the daemon stops.
    pub fn stop_token(&self) -> StopToken {
        self.stopper.token()
    }

    /// Keeps `task` to end it at the stop (it should select on [`Daemon::stop_token`]).
    pub fn adopt(&mut self, task: JoinHandle<()>) {
        self.tasks.push(task);
    }

    /// Applies `new` (a reloaded config) to the pipeline; the sections outside it are only
    /// reported (they take effect at the next start).
    pub async fn reload(
        &self,
        old: &Config,
        new: &Config,
    ) -> Result<pipeline::ReloadReport, PipelineError> {
        let h = self.pipeline.clone();
        let settings = new.pipeline_settings();
        // Reopening a source joins its thread: keep that off the async workers.
        let mut report = tokio::task::spawn_blocking(move || h.reload(settings))
            .await
            .unwrap_or_else(|e| {
                Err(PipelineError::Thread {
                    thread: "reload",
                    reason: e.to_string(),
                })
            })?;
        report.needs_restart.extend(old.restart_only_changes(new));
        Ok(report)
    }

    /// Stops every part in order within the deadline (see the module doc).
    pub async fn stop(self) -> StopReport {
        let t0 = Instant::now();
        let end = t0 + self.deadline;
        let left = || end.saturating_duration_since(Instant::now());
        self.stopper.stop();
        let mut stopped = Vec::new();
        let mut late = Vec::new();
        let mut pipeline = self.pipeline.shutdown(self.deadline / 2).await;
        if pipeline.clean {
            stopped.push(Stage::Pipeline);
        } else {
            late.push(Stage::Pipeline);
        }
        if let Some(m) = self.modal.clone() {
            // Its stream has ended with the pipeline's: the last update is out.
            let wait = left();
            let _ = tokio::task::spawn_blocking(move || m.join_blocking(wait)).await;
        }
        if let Some(a) = &self.alarms {
            // Undelivered alerts stay in the outbox for the next start.
            a.shutdown(left()).await;
            stopped.push(Stage::Alarms);
        }
        self.alarms_done.stop();
        if let Some(c) = self.copier {
            let _ = tokio::time::timeout(left(), c).await;
        }
        if let Some(m) = &self.mqtt {
            m.shutdown(left()).await;
            stopped.push(Stage::Mqtt);
        }
        if let Some(store) = self.store {
            // The stream has ended: commit the last batch and close the file.
            let wait = left();
            let closed = tokio::task::spawn_blocking(move || store.close(wait)).await;
            if matches!(closed, Ok(true)) {
                stopped.push(Stage::Store);
            } else {
                tracing::warn!("the history store did not close within the deadline");
                late.push(Stage::Store);
            }
        }
        for t in self.tasks {
            // They select on the stop token; one that does not is ended here.
            if tokio::time::timeout(left(), t).await.is_err() {
                tracing::debug!("a daemon task did not end on the stop token");
            }
        }
        if let Some(api) = self.api {
            // Stream clients are told to close, then the server stops accepting and waits
            // for its connections.
            api.state.shutdown();
            let _ = api.close.send(());
            if tokio::time::timeout(left(), api.server).await.is_ok() {
                stopped.push(Stage::Api);
            } else {
                tracing::warn!(
                    "HTTP connections did not close within the deadline; exiting anyway"
                );
                late.push(Stage::Api);
            }
        }
        pipeline.clean = late.is_empty();
        StopReport {
            pipeline,
            stopped,
            late,
            elapsed: t0.elapsed(),
        }
    }
}

/// The vibration analysis when `[vibration] enabled`, its updates recorded in the store.
/// A failure to start is logged: monitoring goes on without it.
fn start_modal(
    cfg: &Config,
    pipeline: &Handle,
    store: Option<&StoreHandle>,
) -> Option<crate::modal::ModalHandle> {
    if !cfg.vibration.enabled {
        return None;
    }
    let m = crate::modal::ModalHandle::start(&cfg.vibration, pipeline)
        .map_err(|e| tracing::error!(error = %e, "vibration analysis not started"))
        .ok()?;
    if let Some(s) = store {
        if let Err(e) = s.record_modes(&m) {
            tracing::error!(error = %e, "mode history not recorded");
        }
    }
    Some(m)
}

/// Every alarm transition also goes to the history store (beside the samples it explains).
/// The outbox, not this copy, is what delivery relies on. Once `done` is set (the alarms
/// have stopped) it copies what is still queued, then ends.
fn record_transitions(
    alarms: &AlarmsHandle,
    store: StoreHandle,
    done: StopToken,
) -> JoinHandle<()> {
    let mut rx = alarms.subscribe_transitions();
    tokio::spawn(async move {
        use tokio::sync::broadcast::error::{RecvError, TryRecvError};
        loop {
            tokio::select! {
                r = rx.recv() => match r {
                    Ok(t) => store.record_transition(&t),
                    Err(RecvError::Lagged(n)) => {
                        tracing::warn!(missed = n, "history store missed alarm transitions")
                    }
                    Err(RecvError::Closed) => break,
                },
                () = done.stopped() => {
                    loop {
                        match rx.try_recv() {
                            Ok(t) => store.record_transition(&t),
                            Err(TryRecvError::Lagged(_)) => continue,
                            Err(_) => break,
                        }
                    }
                    break;
                }
            }
        }
    })
}
