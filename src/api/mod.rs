//! The HTTP API: REST, a WebSocket stream, Prometheus metrics and the dashboard page, built
//! as [`app`]`(state) -> Router` over the pipeline's [`Handle`].
//!
//! Every endpoint is listed in [`ROUTES`] and documented in the OpenAPI file served at
//! `/api/v1/openapi.json` (a test checks both agree). Limits: request timeout, body limit
//! (413), header read timeout and a cap on connections ([`serve`]), and a cap on stream
//! clients; an optional bearer token guards
//! every endpoint but health; CORS is off unless `[server] cors_origins` lists origins;
//! `Host` and, on WebSocket upgrades and writes, `Origin` are checked first (`guard`).

mod auth;
mod cors;
mod crowd;
mod dashboard;
mod error;
mod guard;
mod health;
pub mod history;
mod listener;
mod metrics;
mod openapi;
pub mod query;
pub mod settings;
pub mod setup;
mod snapshot;
mod spectrum;
mod stream;
pub mod suggest;
mod targets;

use std::sync::atomic::AtomicU64;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::extract::{DefaultBodyLimit, Request, State};
use axum::middleware::{from_fn_with_state, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use tokio::sync::{watch, Semaphore};

pub use auth::constant_time_eq;
pub use error::ApiError;
pub use history::{downsample, History, HistoryPoint};
pub use listener::CappedListener;
pub use openapi::document as openapi_document;
pub use settings::ServerSection;

use crate::alarm::AlarmsHandle;
use crate::pipeline::Handle;
use crate::secret::Secret;

/// Default samples kept per target for `/history` (10 minutes at 60 samples/s); the
/// window is `[server] history_samples`.
pub const HISTORY_CAPACITY: usize = 36_000;

/// Largest request body accepted, bytes. No endpoint reads a body yet: a request announcing
/// a longer one gets 413 before routing (see `body_limit`), and `DefaultBodyLimit` holds
/// for any future extractor.
pub const BODY_LIMIT_BYTES: usize = 16 * 1024;

/// Every route as `(method, path)`, in the router's syntax.
pub const ROUTES: &[(&str, &str)] = &[
    ("GET", "/"),
    ("GET", "/api/v1/health"),
    ("GET", "/api/v1/targets"),
    ("GET", "/api/v1/targets/{id}/latest"),
    ("GET", "/api/v1/targets/{id}/history"),
    ("GET", "/api/v1/alarms"),
    ("GET", "/api/v1/snapshot.png"),
    ("GET", "/api/v1/snapshot.jpg"),
    ("GET", "/api/v1/stream"),
    ("GET", "/api/v1/openapi.json"),
    ("GET", "/metrics"),
    ("GET", "/api/v1/setup"),
    ("GET", "/api/v1/targets/{id}/spectrum"),
    ("GET", "/api/v1/modes"),
    ("GET", "/api/v1/targets/{id}/modes/history"),
    ("GET", "/api/v1/changes"),
];

/// The routes that exist only when setup is on (an admin token, or the demo on loopback:
/// see [`setup`]), documented in the OpenAPI file like [`ROUTES`].
pub const SETUP_ROUTES: &[(&str, &str)] = &[
    ("PUT", "/api/v1/targets"),
    ("POST", "/api/v1/suggest"),
    ("POST", "/api/v1/trackability"),
];

/// Counters of the stream endpoint (for `/metrics` and health).
#[derive(Default)]
pub(crate) struct StreamStats {
    pub clients: AtomicU64,
    pub lag_notices: AtomicU64,
    pub skipped: AtomicU64,
    pub closed_slow: AtomicU64,
}

struct Shared {
    handle: Handle,
    history: Arc<History>,
    started: Instant,
    /// Every token in effect (the single `token` first, as an admin named `token`).
    credentials: std::sync::RwLock<Vec<settings::Credential>>,
    server: ServerSection,
    host_names: guard::HostNames,
    ws_slots: Arc<Semaphore>,
    stream: StreamStats,
    connections: Arc<AtomicU64>,
    /// Who holds the connection slots (see `crowd`), shared with [`serve`].
    crowd: Arc<crowd::Registry>,
    stop: watch::Sender<bool>,
    /// The MQTT output's counters, when `[mqtt]` is configured (set once at start).
    mqtt: std::sync::OnceLock<crate::mqtt::MqttHandle>,
    /// Set once by [`ApiState::with_alarms`].
    alarms: std::sync::OnceLock<AlarmsHandle>,
    /// The history on disk, when one is attached ([`ApiState::with_store`]).
    store: std::sync::OnceLock<crate::store::StoreHandle>,
    /// `[storage] path` as configured, shown by health when no store is attached.
    storage_path: std::sync::OnceLock<std::path::PathBuf>,
    /// Where target edits go ([`ApiState::with_setup`]), and whether the demo on loopback
    /// opens them without a token.
    setup: std::sync::OnceLock<(Arc<dyn setup::ConfigWriter>, bool)>,
    /// The live vibration analysis, when `[vibration]` is on ([`ApiState::with_modal`]).
    modal: std::sync::OnceLock<crate::modal::ModalHandle>,
}

/// What the handlers share; cheap to clone.
#[derive(Clone)]
pub struct ApiState {
    inner: Arc<Shared>,
}

impl ApiState {
    /// State over a running pipeline. `token` is the one in effect (see
    /// [`ServerSection::load_token`]). Must be called inside a Tokio runtime: it starts the
    /// task that keeps the in-memory history.
    pub fn new(handle: Handle, server: &ServerSection, token: Option<Secret>) -> Self {
        let history = Arc::new(History::new(server.history_samples));
        tokio::spawn(history.clone().follow(handle.clone()));
        Self {
            inner: Arc::new(Shared {
                handle,
                history,
                started: Instant::now(),
                credentials: std::sync::RwLock::new(
                    token
                        .into_iter()
                        .map(|secret| settings::Credential {
                            name: "token".into(),
                            secret,
                            role: settings::Role::Admin,
                        })
                        .collect(),
                ),
                server: server.clone(),
                host_names: guard::HostNames::new(&server.allowed_hosts),
                ws_slots: Arc::new(Semaphore::new(server.max_ws_clients.max(1))),
                stream: StreamStats::default(),
                connections: Arc::new(AtomicU64::new(0)),
                crowd: crowd::Registry::new(crowd::CrowdLimits {
                    max_connections: server.max_connections,
                    per_client: server.max_connections_per_client,
                    reserve: server.reserve_connections,
                    crowded_idle: Duration::try_from_secs_f64(server.crowded_idle_s)
                        .unwrap_or(Duration::from_secs(1)),
                }),
                stop: watch::channel(false).0,
                mqtt: std::sync::OnceLock::new(),
                alarms: std::sync::OnceLock::new(),
                store: std::sync::OnceLock::new(),
                storage_path: std::sync::OnceLock::new(),
                setup: std::sync::OnceLock::new(),
                modal: std::sync::OnceLock::new(),
            }),
        }
    }

    /// Shows these alarms in `/api/v1/alarms`, health and `/metrics` (without it the API
    /// reports alarms as not configured). Only the first call takes effect.
    pub fn with_alarms(self, alarms: AlarmsHandle) -> Self {
        let _ = self.inner.alarms.set(alarms);
        self
    }

    pub(crate) fn alarms(&self) -> Option<&AlarmsHandle> {
        self.inner.alarms.get()
    }

    /// Lets the browser set up targets through `writer` (see [`setup`]): the setup
    /// endpoints exist when an admin token is configured, or when `open_demo` (the demo
    /// on a loopback address: no token needed). Only the first call takes effect; call it
    /// after [`ApiState::with_credentials`] and before [`app`].
    pub fn with_setup(self, writer: Arc<dyn setup::ConfigWriter>, open_demo: bool) -> Self {
        let _ = self.inner.setup.set((writer, open_demo));
        self
    }

    /// Whether the setup endpoints are on.
    pub fn setup_enabled(&self) -> bool {
        self.inner
            .setup
            .get()
            .is_some_and(|(_, demo)| *demo || self.has_admin())
    }

    pub(crate) fn setup_writer(&self) -> Option<Arc<dyn setup::ConfigWriter>> {
        if !self.setup_enabled() {
            return None;
        }
        self.inner.setup.get().map(|(w, _)| w.clone())
    }

    /// Shows `[storage] path` in health when no store is attached (storage disabled or
    /// failed to open). Only the first call takes effect.
    pub fn with_storage_path(self, path: Option<std::path::PathBuf>) -> Self {
        if let Some(p) = path {
            let _ = self.inner.storage_path.set(p);
        }
        self
    }

    pub(crate) fn storage_path(&self) -> Option<&std::path::PathBuf> {
        self.inner.storage_path.get()
    }

    /// Serves history from `store` (the in-memory window stays as the fallback) and shows
    /// its state in health and `/metrics`. A second call keeps the first store.
    pub fn with_store(self, store: crate::store::StoreHandle) -> Self {
        let _ = self.inner.store.set(store);
        self
    }

    /// Serves the live vibration analysis (`/spectrum`, `/modes`, `modes` stream messages,
    /// mode gauges). Only the first call takes effect.
    pub fn with_modal(self, modal: crate::modal::ModalHandle) -> Self {
        let _ = self.inner.modal.set(modal);
        self
    }

    /// The live vibration analysis, when on.
    pub fn modal(&self) -> Option<&crate::modal::ModalHandle> {
        self.inner.modal.get()
    }

    /// The attached history store, if any.
    pub fn store(&self) -> Option<&crate::store::StoreHandle> {
        self.inner.store.get()
    }

    pub fn handle(&self) -> &Handle {
        &self.inner.handle
    }

    pub fn history(&self) -> &History {
        &self.inner.history
    }

    /// Tells every stream client to close (the server is stopping).
    pub fn shutdown(&self) {
        self.inner.stop.send_replace(true);
    }

    /// Replaces the tokens in effect with `credentials` (see
    /// [`ServerSection::load_credentials`]): the single token of [`ApiState::new`] too.
    pub fn with_credentials(self, credentials: Vec<settings::Credential>) -> Self {
        *self
            .inner
            .credentials
            .write()
            .unwrap_or_else(|p| p.into_inner()) = credentials;
        self
    }

    pub(crate) fn credentials(&self) -> std::sync::RwLockReadGuard<'_, Vec<settings::Credential>> {
        self.inner
            .credentials
            .read()
            .unwrap_or_else(|p| p.into_inner())
    }

    /// Whether an admin token is configured.
    pub(crate) fn has_admin(&self) -> bool {
        self.credentials()
            .iter()
            .any(|c| c.role == settings::Role::Admin)
    }

    pub(crate) fn server(&self) -> &ServerSection {
        &self.inner.server
    }

    pub(crate) fn host_names(&self) -> &guard::HostNames {
        &self.inner.host_names
    }

    pub(crate) fn stream_stats(&self) -> &StreamStats {
        &self.inner.stream
    }

    pub(crate) fn ws_slots(&self) -> &Arc<Semaphore> {
        &self.inner.ws_slots
    }

    pub(crate) fn uptime(&self) -> Duration {
        self.inner.started.elapsed()
    }

    pub(crate) fn stopping(&self) -> watch::Receiver<bool> {
        self.inner.stop.subscribe()
    }

    /// Reports the MQTT output in health and `/metrics` (only the first call counts).
    pub fn set_mqtt(&self, mqtt: crate::mqtt::MqttHandle) {
        let _ = self.inner.mqtt.set(mqtt);
    }

    pub(crate) fn mqtt(&self) -> Option<&crate::mqtt::MqttHandle> {
        self.inner.mqtt.get()
    }

    /// Connections closed to make room, and refused (per-address cap), since start.
    pub(crate) fn crowd_counts(&self) -> (u64, u64) {
        use std::sync::atomic::Ordering::Relaxed;
        let c = &self.inner.crowd;
        (c.evicted.load(Relaxed), c.refused.load(Relaxed))
    }

    /// Open HTTP connections (kept by [`CappedListener`]).
    pub fn connections(&self) -> &Arc<AtomicU64> {
        &self.inner.connections
    }
}

async fn request_timeout(State(state): State<ApiState>, req: Request, next: Next) -> Response {
    let limit = Duration::from_secs_f64(state.server().request_timeout_s);
    match tokio::time::timeout(limit, next.run(req)).await {
        Ok(r) => r,
        Err(_) => ApiError::unavailable("request timed out").into_response(),
    }
}

/// Refuses a request whose `Content-Length` is over [`BODY_LIMIT_BYTES`] with 413, whatever
/// the route or method (hyper then closes the connection instead of reading the body).
async fn body_limit(req: Request, next: Next) -> Response {
    let length = req
        .headers()
        .get(axum::http::header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u64>().ok());
    match length {
        Some(length) if length > BODY_LIMIT_BYTES as u64 => ApiError::PayloadTooLarge {
            length,
            limit: BODY_LIMIT_BYTES,
        }
        .into_response(),
        _ => next.run(req).await,
    }
}

/// Time an evicted connection has to finish a request that began as it was chosen.
const EVICT_GRACE: Duration = Duration::from_secs(1);

/// A connection taken from the reserve (see `crowd`) serves health and requests with the
/// token only; anything else gets 503 and the connection is closed.
async fn reserve(State(state): State<ApiState>, req: Request, next: Next) -> Response {
    let reserved = req
        .extensions()
        .get::<Arc<crowd::ConnInfo>>()
        .is_some_and(|c| c.reserved);
    if reserved && !auth::open_path(req.uri().path()) && !auth::authenticated(&state, &req) {
        let mut r = ApiError::unavailable(
            "the server is near its connection limit: only health and requests with the token are served now, try again later",
        )
        .into_response();
        r.headers_mut().insert(
            axum::http::header::CONNECTION,
            axum::http::HeaderValue::from_static("close"),
        );
        return r;
    }
    next.run(req).await
}

/// The whole API.
pub fn app(state: ApiState) -> Router {
    let mut router = Router::new();
    if state.setup_enabled() {
        router = router
            .route("/api/v1/targets", axum::routing::put(setup::put_targets))
            .route(
                "/api/v1/suggest",
                axum::routing::post(suggest::suggest_handler),
            )
            .route(
                "/api/v1/trackability",
                axum::routing::post(suggest::trackability),
            );
    }
    router
        .route("/", get(dashboard::page))
        .route("/api/v1/setup", get(setup::setup_state))
        .route("/api/v1/changes", get(setup::changes))
        .route("/api/v1/health", get(health::health))
        .route("/api/v1/targets", get(targets::list))
        .route("/api/v1/targets/{id}/latest", get(targets::latest))
        .route("/api/v1/targets/{id}/history", get(targets::history))
        .route("/api/v1/alarms", get(targets::alarms))
        .route("/api/v1/snapshot.png", get(snapshot::png))
        .route("/api/v1/snapshot.jpg", get(snapshot::jpeg))
        .route("/api/v1/stream", get(stream::stream))
        .route("/api/v1/openapi.json", get(openapi::serve))
        .route("/metrics", get(metrics::metrics))
        .route("/api/v1/targets/{id}/spectrum", get(spectrum::spectrum))
        .route("/api/v1/modes", get(spectrum::shared))
        .route("/api/v1/targets/{id}/modes/history", get(spectrum::history))
        .fallback(error::not_found)
        .method_not_allowed_fallback(error::method_not_allowed)
        .layer(from_fn_with_state(state.clone(), auth::require))
        .layer(from_fn_with_state(state.clone(), reserve))
        .layer(from_fn_with_state(state.clone(), request_timeout))
        .layer(from_fn_with_state(state.clone(), cors::cors))
        .layer(DefaultBodyLimit::max(BODY_LIMIT_BYTES))
        .layer(axum::middleware::from_fn(body_limit))
        .layer(from_fn_with_state(state.clone(), guard::guard))
        .with_state(state)
}

/// Serves [`app`] on `listener` with at most `[server] max_connections` connections open,
/// until `shutdown` resolves; stream clients are told to close then, and it returns once
/// every connection has ended (each finishes its request in flight).
///
/// HTTP/1.1 only (as before: axum was built without HTTP/2). A client that has not sent a
/// request's whole head within `[server] header_read_timeout_s` is disconnected, so clients
/// that trickle headers (or send nothing) cannot hold the connection slots.
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: ApiState,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    use axum::serve::Listener as _;
    use hyper_util::rt::{TokioIo, TokioTimer};
    use hyper_util::service::TowerToHyperService;

    let mut capped = CappedListener::new(
        listener,
        state.server().max_connections,
        state.connections().clone(),
        state.inner.crowd.clone(),
    )
    .with_send_buffer(state.server().send_buffer_bytes);
    let header_timeout = Duration::from_secs_f64(state.server().header_read_timeout_s);
    let router = app(state.clone());
    let (stop_tx, stop_rx) = watch::channel(false);
    // Every connection task holds a receiver; `closed()` resolves when the last one ends.
    let (done_tx, done_rx) = watch::channel(());
    let mut shutdown = std::pin::pin!(shutdown);
    loop {
        let (io, _addr) = tokio::select! {
            c = capped.accept() => c,
            () = &mut shutdown => break,
        };
        let info = io.conn().clone();
        let inner = TowerToHyperService::new(router.clone());
        let for_requests = info.clone();
        // Each request knows its connection (the reserve check) and marks it busy.
        let svc = hyper::service::service_fn(move |mut req: Request<hyper::body::Incoming>| {
            req.extensions_mut().insert(for_requests.clone());
            let busy = for_requests.begin();
            let fut = hyper::service::Service::call(&inner, req);
            async move {
                let r = fut.await;
                drop(busy);
                r
            }
        });
        let mut stop = stop_rx.clone();
        let done = done_rx.clone();
        tokio::spawn(async move {
            info.started();
            let mut builder = hyper::server::conn::http1::Builder::new();
            builder
                .timer(TokioTimer::new())
                .header_read_timeout(header_timeout);
            let conn = builder
                .serve_connection(TokioIo::new(io), svc)
                .with_upgrades();
            let mut conn = std::pin::pin!(conn);
            // Mapped to `()` so the watch guard is not held across the graceful wait.
            let stopping = async move {
                let _ = stop.wait_for(|s| *s).await.map(|_| ());
            };
            tokio::select! {
                r = conn.as_mut() => {
                    if let Err(e) = r {
                        tracing::debug!(error = %e, "connection ended with an error");
                    }
                }
                () = stopping => {
                    conn.as_mut().graceful_shutdown();
                    let _ = conn.as_mut().await;
                }
                // Closed to make room (idle): a request that began meanwhile gets a moment.
                () = info.evict.notified() => {
                    conn.as_mut().graceful_shutdown();
                    let _ = tokio::time::timeout(EVICT_GRACE, conn.as_mut()).await;
                }
            }
            info.finished();
            drop(done);
        });
    }
    state.shutdown();
    stop_tx.send_replace(true);
    drop(done_rx);
    done_tx.closed().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use axum::body::Body;
    use axum::http::StatusCode;
    use tower::ServiceExt;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn slow_requests_time_out_with_a_json_error() {
        let text = crate::config::DEMO_TOML.replace(
            "listen = \"127.0.0.1:8080\"",
            "listen = \"127.0.0.1:0\"\nrequest_timeout_s = 0.1",
        );
        let cfg = crate::config::Config::parse(&text, "t").unwrap();
        let handle = crate::pipeline::start(&cfg).unwrap();
        let state = ApiState::new(handle.clone(), &cfg.server, None);
        let app: Router = Router::new()
            .route(
                "/slow",
                get(|| async {
                    tokio::time::sleep(Duration::from_secs(30)).await;
                    "late"
                }),
            )
            .layer(from_fn_with_state(state.clone(), request_timeout))
            .with_state(state);
        let t0 = Instant::now();
        let resp = app
            .oneshot(Request::get("/slow").body(Body::empty()).unwrap())
            .await
            .unwrap();
        assert!(t0.elapsed() < Duration::from_secs(5));
        assert_eq!(resp.status(), StatusCode::SERVICE_UNAVAILABLE);
        let body = axum::body::to_bytes(resp.into_body(), 1024).await.unwrap();
        let j: serde_json::Value = serde_json::from_slice(&body).unwrap();
        assert_eq!(j["error"], "request timed out");
        handle.shutdown(Duration::from_secs(5)).await;
    }
}
