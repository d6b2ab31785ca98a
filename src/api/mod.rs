//! The HTTP API: REST, a WebSocket stream, Prometheus metrics and the dashboard page, built
//! as [`app`]`(state) -> Router` over the pipeline's [`Handle`].
//!
//! Every endpoint is listed in [`ROUTES`] and documented in the OpenAPI file served at
//! `/api/v1/openapi.json` (a test checks both agree). Limits: request timeout, body limit,
//! a cap on connections ([`serve`]) and on stream clients; an optional bearer token guards
//! every endpoint but health; CORS is off unless `[server] cors_origins` lists origins.

mod auth;
mod cors;
mod dashboard;
mod error;
mod health;
pub mod history;
mod listener;
mod metrics;
mod openapi;
mod snapshot;
mod stream;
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

use crate::alarm::AlarmsHandle;
use crate::config::{Secret, ServerSection};
use crate::pipeline::Handle;

/// Samples kept per target for `/history` (10 minutes at 60 samples/s).
pub const HISTORY_CAPACITY: usize = 36_000;

/// Largest request body accepted (no endpoint takes one yet), bytes.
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
    token: Option<Secret>,
    server: ServerSection,
    ws_slots: Arc<Semaphore>,
    stream: StreamStats,
    connections: Arc<AtomicU64>,
    stop: watch::Sender<bool>,
    /// The MQTT output's counters, when `[mqtt]` is configured (set once at start).
    mqtt: std::sync::OnceLock<crate::mqtt::MqttHandle>,
    /// Set once by [`ApiState::with_alarms`].
    alarms: std::sync::OnceLock<AlarmsHandle>,
    /// The history on disk, when one is attached ([`ApiState::with_store`]).
    store: std::sync::OnceLock<crate::store::StoreHandle>,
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
        let history = Arc::new(History::new(HISTORY_CAPACITY));
        tokio::spawn(history.clone().follow(handle.clone()));
        Self {
            inner: Arc::new(Shared {
                handle,
                history,
                started: Instant::now(),
                token,
                server: server.clone(),
                ws_slots: Arc::new(Semaphore::new(server.max_ws_clients.max(1))),
                stream: StreamStats::default(),
                connections: Arc::new(AtomicU64::new(0)),
                stop: watch::channel(false).0,
                mqtt: std::sync::OnceLock::new(),
                alarms: std::sync::OnceLock::new(),
                store: std::sync::OnceLock::new(),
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

    /// Serves history from `store` (the in-memory window stays as the fallback) and shows
    /// its state in health and `/metrics`. A second call keeps the first store.
    pub fn with_store(self, store: crate::store::StoreHandle) -> Self {
        let _ = self.inner.store.set(store);
        self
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

    pub(crate) fn token(&self) -> Option<&Secret> {
        self.inner.token.as_ref()
    }

    pub(crate) fn server(&self) -> &ServerSection {
        &self.inner.server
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

/// The whole API.
pub fn app(state: ApiState) -> Router {
    Router::new()
        .route("/", get(dashboard::page))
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
        .fallback(error::not_found)
        .method_not_allowed_fallback(error::method_not_allowed)
        .layer(from_fn_with_state(state.clone(), auth::require))
        .layer(from_fn_with_state(state.clone(), request_timeout))
        .layer(from_fn_with_state(state.clone(), cors::cors))
        .layer(DefaultBodyLimit::max(BODY_LIMIT_BYTES))
        .with_state(state)
}

/// Serves [`app`] on `listener` with at most `[server] max_connections` connections open,
/// until `shutdown` resolves; stream clients are told to close then.
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: ApiState,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let capped = CappedListener::new(
        listener,
        state.server().max_connections,
        state.connections().clone(),
    )
    .with_send_buffer(state.server().send_buffer_bytes);
    let st = state.clone();
    axum::serve(capped, app(state))
        .with_graceful_shutdown(async move {
            shutdown.await;
            st.shutdown();
        })
        .await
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
