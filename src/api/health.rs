//! `GET /api/v1/health`: 200 when ok, 503 when degraded or down, so probes use it as is.
//!
//! - down: the source is down or ended, or the tracker loop has not turned for 5 s;
//! - degraded: the source is starting, a target is lost or has no sample yet, the alarm
//!   outbox is in memory (its file cannot be opened or written), or the history store
//!   cannot write (disk full, read-only, I/O error);
//! - ok otherwise (a `suspect` target is reported but does not degrade).
//!
//! The MQTT output (`mqtt`, null when off) is reported but never degrades the status.

use std::time::Duration;

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde_json::{json, Value};

use super::ApiState;
use crate::pipeline::SourceState;
use crate::track::Status;

/// A tracker loop that has not turned for this long is hung.
const HEARTBEAT_STALE: Duration = Duration::from_secs(5);

fn unix_ms_now() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// The health document and whether it is ok.
pub(crate) fn report(state: &ApiState) -> (bool, Value) {
    let h = state.handle();
    let src = h.source_status();
    let batch = h.latest().borrow().clone();
    let names = h.targets();
    let now_ms = unix_ms_now();
    let mut any_bad_target = false;
    let targets: Vec<Value> = names
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let s = batch
                .as_ref()
                .and_then(|b| b.samples.get(i))
                .filter(|s| &*s.name == name.as_str());
            match s {
                Some(s) => {
                    any_bad_target |= s.status == Status::Lost;
                    json!({"name": name, "status": s.status.name(),
                        "frame_index": s.frame_index,
                        "age_s": (now_ms - s.wall_time_ms) as f64 / 1000.0})
                }
                None => {
                    any_bad_target = true;
                    json!({"name": name, "status": "no-data", "frame_index": null, "age_s": null})
                }
            }
        })
        .collect();
    let hb = h.heartbeat_age();
    let alarms = state.alarms().map(|a| a.status());
    // An outbox in memory loses undelivered alerts on a restart: degraded.
    let alarms_degraded = alarms.as_ref().is_some_and(|a| a.outbox.state == "memory");
    let overall =
        if matches!(src.state, SourceState::Down | SourceState::Ended) || hb > HEARTBEAT_STALE {
            "down"
        } else if src.state == SourceState::Starting || any_bad_target || alarms_degraded {
            "degraded"
        } else {
            "ok"
        };
    let stats = state.stream_stats();
    let store = state.store().map(|s| s.stats());
    // A failing disk does not stop monitoring, but it is not "ok" either.
    let overall = match (&store, overall) {
        (Some(s), "ok") if s.state != crate::store::StoreState::Ok => "degraded",
        (_, o) => o,
    };
    let storage = match store {
        Some(s) => json!({
            "state": s.state,
            "reason": s.reason,
            "since_ms": s.since_ms,
            "path": s.path,
            "samples_written": s.samples_written,
            "backlog_samples": s.backlog_samples,
            "dropped_samples": s.dropped_backlog_samples,
            "dropped_batches": s.dropped_lagged_batches + s.dropped_channel_batches,
            "last_commit_ms": s.last_commit_ms,
            "disk_bytes": s.disk_bytes,
            "history_samples_per_target": state.history().capacity(),
        }),
        None => json!({
            "state": "memory",
            "path": state.storage_path(),
            "history_samples_per_target": state.history().capacity(),
        }),
    };
    let mut doc = json!({
        "status": overall,
        "version": env!("CARGO_PKG_VERSION"),
        "uptime_s": state.uptime().as_secs_f64(),
        "sources": [{
            "description": src.description,
            "state": src.state,
            "up": src.state == SourceState::Up,
            "reason": src.reason,
            "fps": src.fps,
            "configured_fps": configured_fps(&h.settings().source),
            "since_ms": src.since_ms,
            "last_frame_ms": batch.as_ref().map(|b| b.wall_time_ms),
            "reconnects": src.restarts,
            "width_px": src.width,
            "height_px": src.height,
            "invalid_frames": h.counters().invalid,
            "last_invalid": src.last_invalid,
            "last_invalid_ms": src.last_invalid_ms,
            "controls": src.report.controls,
            "warnings": src.report.warnings,
            "clock": src.report.clock,
        }],
        "tracker": {
            "heartbeat_age_s": hb.as_secs_f64(),
            "last_error": h.tracker_error(),
        },
        "targets": targets,
        "ring": h.counters(),
        "storage": storage,
        "alarms": match &alarms {
            Some(a) => serde_json::to_value(a).unwrap_or(Value::Null),
            None => json!({"enabled": false}),
        },
        "stream": {
            "clients": stats.clients.load(std::sync::atomic::Ordering::Relaxed),
            "max_clients": state.server().max_ws_clients,
        },
    });
    // A broker that is down is reported but does not degrade the unit: it keeps measuring,
    // and probes must not restart it for a network problem elsewhere.
    doc["mqtt"] = match state.mqtt() {
        Some(m) => json!(m.snapshot()),
        None => Value::Null,
    };
    (overall == "ok", doc)
}

pub(crate) async fn health(State(state): State<ApiState>) -> Response {
    let (ok, doc) = report(&state);
    let code = if ok {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    (code, Json(doc)).into_response()
}

/// The frame rate the config asks of the source, frames/s (none for a stream, or a replay
/// at its recorded rate).
fn configured_fps(s: &crate::capture::settings::SourceConfig) -> Option<f64> {
    use crate::capture::settings::SourceConfig as S;
    match s {
        S::Synthetic(c) => Some(c.fps),
        S::Replay(c) => c.fps,
        S::V4l2(c) => Some(c.fps),
        S::Stream(_) => None,
    }
}
