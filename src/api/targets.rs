//! `GET /api/v1/targets`, `/targets/{id}/latest`, `/targets/{id}/history` and `/alarms`.
//! A target's `id` is its configured name.

use axum::extract::{Path, State};
use axum::http::Uri;
use axum::Json;
use serde_json::{json, Value};

use super::error::ApiError;
use super::ApiState;

use super::query::history_params;

fn units(state: &ApiState) -> (&'static str, Option<(f64, f64)>) {
    match state.handle().settings().scale.factors() {
        Some(f) => ("mm", Some(f)),
        None => ("px", None),
    }
}

fn index_of(state: &ApiState, id: &str) -> Result<usize, ApiError> {
    state
        .handle()
        .targets()
        .iter()
        .position(|n| n == id)
        .ok_or_else(|| ApiError::not_found(format!("target '{id}'")))
}

/// Target `i`'s latest sample with `camera`: the camera motion of the same frame (null
/// without a reference region, or when the latest batch is of another frame).
fn latest_of(state: &ApiState, i: usize) -> Value {
    let h = state.handle();
    let s = h.watch_target_index(i).and_then(|rx| rx.borrow().clone());
    let Some(s) = s else {
        return Value::Null;
    };
    let camera = h
        .latest()
        .borrow()
        .as_ref()
        .filter(|b| b.frame_index == s.frame_index)
        .and_then(|b| b.camera);
    let mut v = serde_json::to_value(&s).unwrap_or(Value::Null);
    if let Value::Object(m) = &mut v {
        m.insert(
            "camera".into(),
            serde_json::to_value(camera).unwrap_or(Value::Null),
        );
    }
    v
}

pub(crate) async fn list(State(state): State<ApiState>) -> Json<Value> {
    let cfg = state.handle().settings();
    let (unit, scale) = units(&state);
    let targets: Vec<Value> = cfg
        .targets
        .iter()
        .enumerate()
        .map(|(i, t)| {
            json!({
                "id": t.name,
                "name": t.name,
                "index": i,
                "roi": {"x": t.roi[0], "y": t.roi[1], "w": t.roi[2], "h": t.roi[3]},
                "scale_mm_per_px": scale.map(|(x, y)| json!({"x": x, "y": y})),
                "units": unit,
                "latest": latest_of(&state, i),
            })
        })
        .collect();
    Json(json!({
        "targets": targets,
        "reference_roi": cfg.reference_roi.map(|r| json!({"x": r[0], "y": r[1], "w": r[2], "h": r[3]})),
        "references": cfg.references.iter().map(|r| json!({
            "name": r.name,
            "roi": {"x": r.roi[0], "y": r.roi[1], "w": r.roi[2], "h": r.roi[3]},
        })).collect::<Vec<_>>(),
    }))
}

pub(crate) async fn latest(
    State(state): State<ApiState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let i = index_of(&state, &id)?;
    match latest_of(&state, i) {
        Value::Null => Err(ApiError::not_found(format!(
            "sample of target '{id}' (none yet)"
        ))),
        v => Ok(Json(v)),
    }
}

/// `?from=&to=&max_points=` (see [`super::query::history_params`]): times in ms since the
/// Unix epoch, both ends included.
pub(crate) async fn history(
    State(state): State<ApiState>,
    Path(id): Path<String>,
    uri: Uri,
) -> Result<Json<Value>, ApiError> {
    let q = history_params(uri.query()).map_err(|e| ApiError::bad_request(e.message))?;
    index_of(&state, &id)?;
    let (from, to, max_points) = (q.from_ms, q.to_ms, q.max_points);
    if let Some(store) = state.store().cloned() {
        let name = id.clone();
        let read =
            tokio::task::spawn_blocking(move || store.history(&name, from, to, max_points)).await;
        match read {
            Ok(Ok(h)) => return Ok(Json(stored_history(&id, max_points, h))),
            // The file may not exist yet (degraded at start): the window in memory answers.
            Ok(Err(e)) => tracing::debug!(error = %e, "history store read failed; using memory"),
            Err(e) => tracing::warn!(error = %e, "history store read panicked; using memory"),
        }
    }
    let points = state.history().query(&id, from, to, max_points);
    Ok(Json(json!({
        "id": id,
        "source": "memory",
        "window_samples": state.history().capacity(),
        "max_points": max_points,
        "count": points.len(),
        "points": points,
    })))
}

/// Every rule's levels with their state, and the recent transitions (newest first).
pub(crate) async fn alarms(State(state): State<ApiState>) -> Json<Value> {
    let Some(a) = state.alarms() else {
        return Json(json!({"enabled": false, "states": [], "transitions": []}));
    };
    let status = a.status();
    Json(json!({
        "enabled": status.enabled,
        "firing": status.firing,
        "states": a.states(),
        "transitions": a.recent(),
        "outbox": status.outbox,
        "sinks": status.sinks,
    }))
}

/// The store's answer: raw samples downsampled keeping each bucket's extremes, or minute
/// envelopes (already at most `max_points`).
fn stored_history(id: &str, max_points: usize, h: crate::store::History) -> Value {
    let resolution = h.resolution();
    let points = match h {
        crate::store::History::Raw(raw) => {
            let kept = super::history::downsample(&raw, max_points, |p| (p.dx_px, p.dy_px));
            serde_json::to_value(kept)
        }
        crate::store::History::Minute(m) => serde_json::to_value(m),
    }
    .unwrap_or(Value::Null);
    json!({
        "id": id,
        "source": "store",
        "resolution": resolution,
        "max_points": max_points,
        "count": points.as_array().map_or(0, Vec::len),
        "points": points,
    })
}
