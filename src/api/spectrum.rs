//! `GET /api/v1/targets/{id}/spectrum`, `/api/v1/modes` and `/targets/{id}/modes/history`:
//! the live vibration analysis ([`crate::modal`]) and its stored history. The JSON is the
//! contract in docs/vibration-live.md.

use axum::extract::{Path, State};
use axum::http::Uri;
use axum::Json;
use serde_json::{json, Value};

use super::error::ApiError;
use super::ApiState;
use crate::modal::view::{finite_all, modes_of, SharedModeView};
use crate::modal::{ModalHandle, ModalState};

/// The 404 of every vibration endpoint while `[vibration]` is off.
pub const OFF_MESSAGE: &str = "vibration analysis is off: set [vibration] enabled = true";

fn modal(state: &ApiState) -> Result<&ModalHandle, ApiError> {
    state.modal().ok_or_else(|| ApiError::NotFound {
        message: OFF_MESSAGE.to_string(),
    })
}

fn known(state: &ApiState, id: &str) -> Result<(), ApiError> {
    if state.handle().targets().iter().any(|n| n == id) {
        Ok(())
    } else {
        Err(ApiError::not_found(format!("target '{id}'")))
    }
}

/// A target's latest spectrum and modes.
pub(crate) async fn spectrum(
    State(state): State<ApiState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    known(&state, &id)?;
    let m = modal(&state)?;
    let sec = m.section();
    let unit = if state.handle().settings().scale.factors().is_some() {
        "mm"
    } else {
        "px"
    };
    let latest = m.latest();
    let t = latest.as_ref().and_then(|u| u.target(&id));
    let Some((t, s)) = t.and_then(|t| {
        t.spectrum
            .as_ref()
            .filter(|_| t.state == ModalState::Ready)
            .map(|s| (t, s))
    }) else {
        return Ok(Json(json!({
            "target": id,
            "state": ModalState::WarmingUp.name(),
            "updated_wall_ms": null,
            "window_s": sec.window_s,
            "rate_hz": latest.as_ref().map(|u| u.rate_hz).filter(|r| *r > 0.0),
            "segment_len": null, "segments": 0, "dof": null,
            "unit": unit,
            "freq_hz": [], "psd_dx": [], "psd_dy": [], "floor": [],
            "modes": [],
            "samples": t.map(|t| t.samples).unwrap_or(0),
            "usable_samples": t.map(|t| t.usable_samples).unwrap_or(0),
            "note": t.and_then(|t| t.note.clone()),
        })));
    };
    // Only the searched band: below it is drift, above it the tracker's noise.
    let band: Vec<usize> = s
        .freq_hz
        .iter()
        .enumerate()
        .filter(|(_, f)| (sec.min_frequency_hz..=sec.max_frequency_hz).contains(*f))
        .map(|(i, _)| i)
        .collect();
    let pick = |v: &[f64]| -> Vec<f64> { band.iter().filter_map(|&i| v.get(i).copied()).collect() };
    Ok(Json(json!({
        "target": id,
        "state": t.state.name(),
        "updated_wall_ms": t.updated_wall_ms,
        "window_s": s.record_s,
        "rate_hz": s.rate_hz,
        "segment_len": s.segment_len,
        "segments": s.segments,
        "segments_skipped": s.segments_skipped,
        "dof": crate::modal::view::finite(s.dof),
        "unit": t.unit,
        "freq_hz": finite_all(&pick(&s.freq_hz)),
        "psd_dx": finite_all(&pick(&s.psd_dx)),
        "psd_dy": finite_all(&pick(&s.psd_dy)),
        "floor": finite_all(&pick(&s.floor)),
        "threshold_factor": crate::modal::view::finite(s.threshold_factor),
        "modes": modes_of(t),
        "samples": t.samples,
        "usable_samples": t.usable_samples,
        "invalid_samples": s.invalid_samples,
        "bridged_samples": s.bridged_samples,
    })))
}

/// The modes the targets share, with their operating deflection shape.
pub(crate) async fn shared(State(state): State<ApiState>) -> Result<Json<Value>, ApiError> {
    let m = modal(&state)?;
    let latest = m.latest();
    let Some(u) = latest.as_deref() else {
        return Ok(Json(json!({"updated_wall_ms": null, "modes": []})));
    };
    let modes: Vec<SharedModeView> = u
        .shared
        .iter()
        .map(|s| SharedModeView::new(s, &u.shared_names))
        .collect();
    Ok(Json(json!({
        "updated_wall_ms": u.wall_time_ms,
        "modes": modes,
    })))
}

/// `from_ms` and `to_ms` (both optional, ms since the Unix epoch) of a mode history query.
pub fn history_range(query: Option<&str>) -> Result<(i64, i64), String> {
    let (mut from, mut to) = (None, None);
    for pair in query.unwrap_or("").split('&').filter(|p| !p.is_empty()) {
        let (k, v) = pair.split_once('=').unwrap_or((pair, ""));
        let slot = match k {
            "from_ms" => &mut from,
            "to_ms" => &mut to,
            "token" => continue,
            other => {
                return Err(format!(
                    "unknown parameter '{}', expected from_ms and to_ms",
                    other.chars().take(40).collect::<String>()
                ))
            }
        };
        if slot.is_some() {
            return Err(format!("{k} is given twice"));
        }
        let n = v.trim().parse::<i64>().map_err(|_| {
            format!(
                "{k} '{}' is not valid, expected ms since the Unix epoch (a whole number)",
                v.chars().take(40).collect::<String>()
            )
        })?;
        *slot = Some(n);
    }
    let (from, to) = (from.unwrap_or(0), to.unwrap_or(i64::MAX));
    if from > to {
        return Err(format!("from_ms {from} is after to_ms {to}"));
    }
    Ok((from, to))
}

/// The stored mode history of a target (needs the history store).
pub(crate) async fn history(
    State(state): State<ApiState>,
    Path(id): Path<String>,
    uri: Uri,
) -> Result<Json<Value>, ApiError> {
    let (from, to) = history_range(uri.query()).map_err(ApiError::bad_request)?;
    known(&state, &id)?;
    let Some(store) = state.store().cloned() else {
        return Err(ApiError::NotFound {
            message: "mode history needs the history store: set [storage] enabled = true".into(),
        });
    };
    let name = id.clone();
    let rows = tokio::task::spawn_blocking(move || store.mode_history(&name, from, to))
        .await
        .map_err(|e| ApiError::Internal {
            detail: e.to_string(),
        })?;
    let rows = match rows {
        Ok(r) => r,
        // No file yet (the writer has not opened it): no history yet.
        Err(e) => {
            tracing::debug!(error = %e, "mode history read failed");
            Vec::new()
        }
    };
    let rows: Vec<Value> = rows
        .iter()
        .map(|r| {
            json!({
                "wall_time_ms": r.wall_time_ms,
                "mode": r.mode,
                "frequency_hz": r.frequency_hz,
                "frequency_sd_hz": r.frequency_sd_hz,
                "damping": r.damping,
                "damping_sd": r.damping_sd,
                "damping_method": r.damping_method,
                "amplitude_rms": r.amplitude_rms,
                "axis": r.axis,
                "unit": r.unit,
            })
        })
        .collect();
    Ok(Json(json!({"target": id, "rows": rows})))
}

/// The vibration series of `/metrics` (only with `[vibration]` on): per target the first
/// modes by frequency (`mode="0"` the lowest) and the analysis' own cost.
pub(crate) fn metrics_series(out: &mut String, state: &ApiState) {
    use std::fmt::Write;
    let Some(m) = state.modal() else { return };
    let label = |v: &str| {
        v.replace('\\', "\\\\")
            .replace('"', "\\\"")
            .replace('\n', "\\n")
    };
    let st = m.stats();
    let mut one = |name: &str, kind: &str, help: &str, v: f64| {
        let _ = writeln!(
            out,
            "# HELP {name} {help}\n# TYPE {name} {kind}\n{name} {v}"
        );
    };
    one(
        "dispwatch_vibration_updates_total",
        "counter",
        "Vibration analyses run (every target each time).",
        st.updates as f64,
    );
    one(
        "dispwatch_vibration_update_seconds",
        "gauge",
        "Time the last vibration update took (every target and the shared modes).",
        st.last_compute_s,
    );
    one(
        "dispwatch_vibration_update_max_seconds",
        "gauge",
        "Longest vibration update since start.",
        st.max_compute_s,
    );
    one(
        "dispwatch_vibration_lagged_batches_total",
        "counter",
        "Sample batches the vibration analysis missed (they are holes in its windows).",
        st.lagged_batches as f64,
    );
    let latest = m.latest();
    let rows = latest
        .as_deref()
        .map(crate::store::modes::rows_of)
        .unwrap_or_default();
    type Field = fn(&crate::store::modes::ModeRow) -> Option<f64>;
    let series: [(&str, &str, Field); 3] = [
        (
            "dispwatch_mode_frequency_hz",
            "Natural frequency of a target's mode (mode 0 = lowest found).",
            |r| r.frequency_hz,
        ),
        (
            "dispwatch_mode_damping_ratio",
            "Damping ratio of a target's mode (fraction of critical).",
            |r| r.damping,
        ),
        (
            "dispwatch_mode_amplitude_rms",
            "RMS amplitude of a target's mode over the window, in the unit label's unit.",
            |r| r.amplitude_rms,
        ),
    ];
    for (name, help, value) in series {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} gauge");
        for r in &rows {
            let Some(v) = value(r) else { continue };
            let unit = if name == "dispwatch_mode_amplitude_rms" {
                format!(",unit=\"{}\"", r.unit)
            } else {
                String::new()
            };
            let _ = writeln!(
                out,
                "{name}{{target=\"{}\",mode=\"{}\"{unit}}} {v}",
                label(&r.target),
                r.mode
            );
        }
    }
}

/// The `{"type":"modes"}` messages of one WebSocket client: every vibration update, one
/// message per target (of the client's `targets` filter).
pub(crate) struct ModesFeed {
    rx: Option<tokio::sync::broadcast::Receiver<std::sync::Arc<crate::modal::ModalUpdate>>>,
    pending: Vec<std::sync::Arc<crate::modal::ModalUpdate>>,
}

impl ModesFeed {
    pub(crate) fn new(state: &ApiState) -> Self {
        Self {
            rx: state.modal().map(|m| m.subscribe()),
            pending: Vec::new(),
        }
    }

    /// Waits for the next update and keeps it for [`ModesFeed::ready`]; never resolves
    /// without `[vibration]` or once the analysis has ended.
    pub(crate) async fn wait(&mut self) {
        use tokio::sync::broadcast::error::RecvError;
        loop {
            let Some(rx) = self.rx.as_mut() else {
                return std::future::pending().await;
            };
            match rx.recv().await {
                Ok(u) => {
                    self.pending.push(u);
                    return;
                }
                // A client this far behind on updates (every update_s) gets the next ones.
                Err(RecvError::Lagged(_)) => continue,
                Err(RecvError::Closed) => self.rx = None,
            }
        }
    }

    /// The messages ready now (kept by [`ModesFeed::wait`] or already received).
    pub(crate) fn ready(&mut self, filter: Option<&[String]>) -> Vec<String> {
        if let Some(rx) = self.rx.as_mut() {
            while let Ok(u) = rx.try_recv() {
                self.pending.push(u);
            }
        }
        let mut out = Vec::new();
        for u in self.pending.drain(..) {
            for m in crate::modal::view::messages(&u) {
                if filter.is_some_and(|f| !f.iter().any(|n| n == m.target)) {
                    continue;
                }
                if let Ok(t) = serde_json::to_string(&m) {
                    out.push(t);
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn history_range_reads_and_refuses() {
        assert_eq!(history_range(None).unwrap(), (0, i64::MAX));
        assert_eq!(
            history_range(Some("from_ms=5&to_ms=9&token=x")).unwrap(),
            (5, 9)
        );
        assert!(history_range(Some("from_ms=9&to_ms=5"))
            .unwrap_err()
            .contains("after"));
        assert!(history_range(Some("from=1")).unwrap_err().contains("from"));
        assert!(history_range(Some("to_ms=abc"))
            .unwrap_err()
            .contains("to_ms"));
        assert!(history_range(Some("to_ms=1&to_ms=2"))
            .unwrap_err()
            .contains("twice"));
    }
}
