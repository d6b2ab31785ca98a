//! A webhook receiver for tests: a real HTTP server on 127.0.0.1:0 whose answer can be
//! switched between 200, 500, 400 and hanging, recording every request it got.

#![allow(dead_code, clippy::unwrap_used)]

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU16, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::body::Bytes;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode};
use axum::routing::post;
use axum::Router;

/// `HANG` as a mode: never answer (until the client gives up).
pub const HANG: u16 = 0;

/// One request as received.
#[derive(Clone, Debug)]
pub struct Got {
    pub at: Instant,
    pub headers: HeaderMap,
    pub body: Bytes,
    /// What the receiver answered (`HANG` when it did not).
    pub answered: u16,
}

impl Got {
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap()
    }
    pub fn header(&self, name: &str) -> Option<String> {
        self.headers
            .get(name)
            .map(|v| v.to_str().unwrap().to_string())
    }
}

#[derive(Clone)]
struct Shared {
    mode: Arc<AtomicU16>,
    got: Arc<Mutex<Vec<Got>>>,
}

/// The running receiver.
pub struct Receiver {
    pub addr: SocketAddr,
    mode: Arc<AtomicU16>,
    got: Arc<Mutex<Vec<Got>>>,
}

async fn hook(State(s): State<Shared>, headers: HeaderMap, body: Bytes) -> StatusCode {
    let mode = s.mode.load(Ordering::SeqCst);
    s.got.lock().unwrap().push(Got {
        at: Instant::now(),
        headers,
        body,
        answered: mode,
    });
    if mode == HANG {
        tokio::time::sleep(Duration::from_secs(3600)).await;
    }
    StatusCode::from_u16(mode).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR)
}

impl Receiver {
    /// Starts on 127.0.0.1:0, answering `mode`.
    pub async fn start(mode: u16) -> Self {
        let shared = Shared {
            mode: Arc::new(AtomicU16::new(mode)),
            got: Arc::default(),
        };
        let app = Router::new()
            .route("/hook", post(hook))
            .with_state(shared.clone());
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        tokio::spawn(async move {
            let _ = axum::serve(listener, app).await;
        });
        Self {
            addr,
            mode: shared.mode,
            got: shared.got,
        }
    }

    pub fn url(&self) -> String {
        format!("http://{}/hook", self.addr)
    }

    pub fn set(&self, mode: u16) {
        self.mode.store(mode, Ordering::SeqCst);
    }

    pub fn got(&self) -> Vec<Got> {
        self.got.lock().unwrap().clone()
    }

    /// Requests it answered with 2xx.
    pub fn accepted(&self) -> Vec<Got> {
        self.got()
            .into_iter()
            .filter(|g| (200..300).contains(&g.answered))
            .collect()
    }

    /// Waits (real time, polling) until `pred` holds for the requests, up to `limit`.
    pub async fn wait_for(&self, limit: Duration, pred: impl Fn(&[Got]) -> bool) -> bool {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            if pred(&self.got()) {
                return true;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        pred(&self.got())
    }
}
