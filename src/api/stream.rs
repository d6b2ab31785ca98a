//! `GET /api/v1/stream` (WebSocket): one JSON message per sample, optionally decimated
//! (`?hz=`) and filtered (`?targets=a,b`).
//!
//! Messages: `{"type":"hello",...}` first, then `{"type":"sample",...sample fields,
//! "camera":{roll_deg,zoom,dx_px,dy_px} or null}` (the frame's camera motion, null without a
//! reference region), and
//! `{"type":"lag","skipped":N}` when this client fell `N` batches behind, and with
//! `[vibration]` a `{"type":"modes",...}` per target after each vibration update. Each client has its
//! own task reading the broadcast, so a slow client never slows the tracker or the others.
//! A client that stays behind is closed: one that keeps lagging (lags again within
//! `[server] ws_max_behind_s` of its previous lag, for longer than `ws_max_behind_s` in
//! all) gets close code 1008; one whose send does not complete within `ws_max_behind_s` is
//! dropped. A single burst of lag is only reported.

use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;

use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::State;
use axum::http::Uri;
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use tokio::sync::OwnedSemaphorePermit;
use tokio::time::Instant;

use super::error::ApiError;
use super::query::stream_params;
use super::{ApiState, StreamStats};
use crate::pipeline::{CameraSample, Sample, StreamItem};

/// Close code for a client that stayed behind (policy violation).
pub const CLOSE_TOO_SLOW: u16 = 1008;
/// Close code when the server stops.
pub const CLOSE_GOING_AWAY: u16 = 1001;

#[derive(Serialize)]
struct SampleMsg<'a> {
    #[serde(rename = "type")]
    kind: &'static str,
    #[serde(flatten)]
    sample: &'a Sample,
    /// The batch's camera motion (null without a reference region).
    camera: Option<CameraSample>,
}

pub(crate) async fn stream(
    State(state): State<ApiState>,
    uri: Uri,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Response {
    let Ok(ws) = ws else {
        return ApiError::bad_request("expected a WebSocket upgrade (GET with Upgrade: websocket)")
            .into_response();
    };
    let q = match stream_params(uri.query()) {
        Ok(q) => q,
        Err(e) => return ApiError::bad_request(e.message).into_response(),
    };
    let period = q.period();
    let names = state.handle().targets();
    let filter: Option<Vec<String>> = match q.targets {
        None => None,
        Some(wanted) => {
            if let Some(bad) = wanted.iter().find(|w| !names.contains(w)) {
                return ApiError::bad_request(format!(
                    "unknown target '{bad}' in targets, expected some of {names:?}"
                ))
                .into_response();
            }
            Some(wanted)
        }
    };
    let Ok(slot) = state.ws_slots().clone().try_acquire_owned() else {
        return ApiError::unavailable("too many stream clients, try again later").into_response();
    };
    ws.max_message_size(64 * 1024)
        .on_upgrade(move |socket| client(socket, state, filter, period, q.hz, slot))
}

async fn client(
    mut socket: WebSocket,
    state: ApiState,
    filter: Option<Vec<String>>,
    period: Option<Duration>,
    hz: Option<f64>,
    _slot: OwnedSemaphorePermit,
) {
    let stats = state.stream_stats();
    stats.clients.fetch_add(1, Relaxed);
    let max_behind = Duration::from_secs_f64(state.server().ws_max_behind_s);
    let mut sub = state.handle().subscribe();
    let mut stop = state.stopping();
    let hello = serde_json::json!({
        "type": "hello",
        "targets": filter.clone().unwrap_or_else(|| state.handle().targets()),
        "hz": hz,
        "max_behind_s": max_behind.as_secs_f64(),
    });
    let mut ok = send(&mut socket, hello.to_string(), max_behind, stats).await;
    // Start of the current run of lags, and the latest lag.
    let mut behind_since: Option<Instant> = None;
    let mut last_lag: Option<Instant> = None;
    let mut last_sent: Vec<(String, Instant)> = Vec::new();
    let mut close = None;
    let mut peer_closed = false;
    let mut modes = super::spectrum::ModesFeed::new(&state);
    while ok {
        for text in modes.ready(filter.as_deref()) {
            ok = ok && send(&mut socket, text, max_behind, stats).await;
        }
        if !ok {
            break;
        }
        let item = match sub.try_recv() {
            Ok(Some(item)) => item,
            Err(()) => break,
            Ok(None) => {
                tokio::select! {
                    item = sub.recv() => match item {
                        Some(i) => i,
                        None => break,
                    },
                    msg = socket.recv() => match msg {
                        Some(Ok(Message::Close(_))) => {
                            peer_closed = true;
                            break;
                        }
                        None | Some(Err(_)) => break,
                        Some(Ok(_)) => continue,
                    },
                    _ = stop.wait_for(|s| *s) => {
                        close = Some((CLOSE_GOING_AWAY, "server stopping"));
                        break;
                    }
                    () = modes.wait() => continue,
                }
            }
        };
        match item {
            StreamItem::Lagged(n) => {
                stats.lag_notices.fetch_add(1, Relaxed);
                stats.skipped.fetch_add(n, Relaxed);
                let now = Instant::now();
                if last_lag.is_none_or(|t| now.duration_since(t) > max_behind) {
                    behind_since = Some(now);
                }
                last_lag = Some(now);
                if behind_since.is_some_and(|t| now.duration_since(t) > max_behind) {
                    close = Some((CLOSE_TOO_SLOW, "too slow: behind for too long"));
                    stats.closed_slow.fetch_add(1, Relaxed);
                    break;
                }
                let msg = serde_json::json!({"type": "lag", "skipped": n});
                ok = send(&mut socket, msg.to_string(), max_behind, stats).await;
            }
            StreamItem::Batch(b) => {
                let now = Instant::now();
                for s in &b.samples {
                    if let Some(f) = &filter {
                        if !f.iter().any(|n| **n == *s.name) {
                            continue;
                        }
                    }
                    if let Some(p) = period {
                        match last_sent.iter_mut().find(|(n, _)| **n == *s.name) {
                            Some((_, t)) if now.duration_since(*t) < p => continue,
                            Some((_, t)) => *t = now,
                            None => last_sent.push((s.name.to_string(), now)),
                        }
                    }
                    let text = match serde_json::to_string(&SampleMsg {
                        kind: "sample",
                        sample: s,
                        camera: b.camera,
                    }) {
                        Ok(t) => t,
                        Err(_) => continue,
                    };
                    ok = send(&mut socket, text, max_behind, stats).await;
                    if !ok {
                        break;
                    }
                }
            }
        }
    }
    if peer_closed {
        // The reply (the client's own code) was queued on receipt and goes out on the next
        // read or write; a send would be refused after the peer's close, so read once more
        // (it flushes the reply, then ends): the client sees its close echoed.
        let _ = tokio::time::timeout(Duration::from_secs(1), socket.recv()).await;
    }
    if let Some((code, reason)) = close {
        let frame = CloseFrame {
            code,
            reason: reason.into(),
        };
        let _ = tokio::time::timeout(
            Duration::from_secs(1),
            socket.send(Message::Close(Some(frame))),
        )
        .await;
    }
    stats.clients.fetch_sub(1, Relaxed);
}

/// Sends one text message within `limit`; `false` when the client is gone or stuck (a stuck
/// one is counted as closed for being slow).
async fn send(socket: &mut WebSocket, text: String, limit: Duration, stats: &StreamStats) -> bool {
    match tokio::time::timeout(limit, socket.send(Message::text(text))).await {
        Ok(Ok(())) => true,
        Ok(Err(_)) => false,
        Err(_) => {
            stats.closed_slow.fetch_add(1, Relaxed);
            false
        }
    }
}
