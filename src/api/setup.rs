//! `PUT /api/v1/targets`: the whole target list and the reference region from the browser,
//! checked, written to the config file and applied without closing the camera.
//!
//! The API does not know the config file (the arrows point from `config` and `daemon` to
//! `api`): the daemon hands it a [`ConfigWriter`] (`config::edit::ConfigFile`), which edits
//! the file with `toml_edit` (comments and layout kept), checks the result exactly as
//! `check-config` does, and writes it atomically with a `.bak` of the previous file. The API
//! adds what needs a frame (every new or moved region must be trackable on the latest frame,
//! judged by the tracker: [`super::suggest::assess`]), reloads the pipeline, logs the change
//! and records it in the store's audit table with the token's name.
//!
//! These endpoints (and `/suggest`, `/trackability`) exist only when an admin token is
//! configured, or for `dispwatch demo` on a loopback address; they need an admin token when
//! tokens are configured, and the `guard` refuses a foreign `Origin` (no CORS for writes).
//!
//! Names are the targets' identity: history, alarm rules and MQTT topics follow the name. A
//! name that disappears from the list (removed, or renamed: the same thing here) keeps its
//! stored history under the old name, and a new name starts a new history; a target an
//! `[[alarm]]` rule names cannot be removed or renamed from the browser (400 with the rule),
//! since the rule would then watch nothing.

use std::path::PathBuf;

use axum::body::Bytes;
use axum::extract::State;
use axum::http::Extensions;
use axum::Json;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::auth::Caller;
use super::error::ApiError;
use super::suggest::{assess, parse_body, track_params, DEFAULT_MOTION_PX};
use super::ApiState;
use crate::pipeline::Settings;

/// One target as the browser sends it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetEdit {
    pub name: String,
    /// `[x, y, w, h]`, px.
    pub roi: [u32; 4],
}

/// One reference region as the browser sends it (a `[[reference]]` table).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceEdit {
    /// Optional label.
    #[serde(default)]
    pub name: Option<String>,
    /// `[x, y, w, h]`, px.
    pub roi: [u32; 4],
}

/// The body of `PUT /api/v1/targets`: every target, in order, and the reference region(s).
/// Either `reference_roi` (one region; `null` or absent: none) or `references` (the whole
/// list of reference regions, replacing `reference_roi` and every `[[reference]]` table; `[]`:
/// none). Absent `references` leaves the file's `[[reference]]` tables as they are.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetsEdit {
    pub targets: Vec<TargetEdit>,
    #[serde(default)]
    pub reference_roi: Option<[u32; 4]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub references: Option<Vec<ReferenceEdit>>,
}

impl TargetsEdit {
    /// Every reference region the edit names, in order, as (request field, region).
    pub fn reference_regions(&self) -> Vec<(String, [u32; 4])> {
        let mut out: Vec<(String, [u32; 4])> = self
            .reference_roi
            .map(|r| ("reference_roi".to_string(), r))
            .into_iter()
            .collect();
        if let Some(list) = &self.references {
            for (i, r) in list.iter().enumerate() {
                out.push((format!("references[{i}].roi"), r.roi));
            }
        }
        out
    }
}

/// What writing an edit did.
#[derive(Clone, Debug)]
pub struct Written {
    /// The settings of the new file, for the pipeline.
    pub settings: Settings,
    /// The file written (`None` for the demo's config, kept in memory).
    pub file: Option<PathBuf>,
    /// The previous file, kept.
    pub backup: Option<PathBuf>,
}

/// Why an edit was not written.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The edit is wrong: `field` names it in the request (`targets[1].roi`,
    /// `reference_roi`, `targets`), or the config key when the problem is elsewhere.
    #[error("{field}: {message}")]
    Invalid { field: String, message: String },
    /// The file could not be read or written (nothing was changed).
    #[error("cannot write the config file: {detail}")]
    Write { detail: String },
}

/// Writes target edits to the config (implemented by `config::edit::ConfigFile`).
pub trait ConfigWriter: Send + Sync {
    /// Checks `edit` against the current file as `check-config` would and writes it
    /// atomically; on any error nothing is written.
    fn write_targets(&self, edit: &TargetsEdit) -> Result<Written, SetupError>;
}

impl From<SetupError> for ApiError {
    fn from(e: SetupError) -> Self {
        match e {
            SetupError::Invalid { .. } => ApiError::bad_request(e.to_string()),
            SetupError::Write { detail } => ApiError::Internal { detail },
        }
    }
}

fn caller(ext: &Extensions) -> String {
    ext.get::<Caller>()
        .map_or_else(|| "anonymous".to_string(), |c| c.name.clone())
}

/// Every region that is new or moved must be trackable on the latest frame.
fn check_texture(state: &ApiState, edit: &TargetsEdit) -> Result<(), ApiError> {
    let running = state.handle().settings();
    let frame = state
        .handle()
        .latest_frame()
        .borrow()
        .as_ref()
        .map(|f| f.frame.clone());
    let Some(frame) = frame else {
        return Err(ApiError::unavailable(
            "no frame has been tracked yet, so the regions cannot be checked: try again in a moment",
        ));
    };
    let params = track_params(state)?;
    let mut regions: Vec<(String, [u32; 4])> = edit
        .targets
        .iter()
        .enumerate()
        .filter(|(_, t)| !running.targets.iter().any(|o| o.roi == t.roi))
        .map(|(i, t)| (format!("targets[{i}].roi"), t.roi))
        .collect();
    let running_refs: Vec<[u32; 4]> = running
        .reference_roi
        .into_iter()
        .chain(running.references.iter().map(|r| r.roi))
        .collect();
    for (field, r) in edit.reference_regions() {
        if !running_refs.contains(&r) {
            regions.push((field, r));
        }
    }
    for (field, roi) in regions {
        let fits = u64::from(roi[0]) + u64::from(roi[2]) <= frame.width() as u64
            && u64::from(roi[1]) + u64::from(roi[3]) <= frame.height() as u64;
        if !fits {
            return Err(ApiError::bad_request(format!(
                "{field}: region {roi:?} is outside the {}x{} frame",
                frame.width(),
                frame.height()
            )));
        }
        let t = assess(&frame, roi, &params, DEFAULT_MOTION_PX);
        if !t.trackable {
            return Err(ApiError::bad_request(format!(
                "{field}: {}",
                t.reason.unwrap_or_else(|| "not trackable".into())
            )));
        }
    }
    Ok(())
}

/// `PUT /api/v1/targets`.
pub(crate) async fn put_targets(
    State(state): State<ApiState>,
    ext: Extensions,
    body: Bytes,
) -> Result<Json<Value>, ApiError> {
    let who = caller(&ext);
    let Some(writer) = state.setup_writer() else {
        return Err(ApiError::not_found("route"));
    };
    let edit: TargetsEdit = parse_body(&body)?;
    if edit.reference_roi.is_some() && edit.references.as_ref().is_some_and(|l| !l.is_empty()) {
        return Err(ApiError::bad_request(
            "references: both reference_roi and references are given, expected one or the other (put every reference region in references)",
        ));
    }
    if let Err(e) = check_texture(&state, &edit) {
        tracing::info!(who = %who, error = %e, "target change refused");
        return Err(e);
    }
    let written = {
        let edit = edit.clone();
        tokio::task::spawn_blocking(move || writer.write_targets(&edit))
            .await
            .map_err(|e| ApiError::Internal {
                detail: format!("config write task: {e}"),
            })?
    };
    let written = match written {
        Ok(w) => w,
        Err(e) => {
            tracing::info!(who = %who, error = %e, "target change refused");
            return Err(e.into());
        }
    };
    let h = state.handle().clone();
    let settings = written.settings.clone();
    let report = tokio::task::spawn_blocking(move || h.reload(settings))
        .await
        .map_err(|e| ApiError::Internal {
            detail: format!("reload task: {e}"),
        })?
        .map_err(|e| ApiError::Internal {
            detail: format!("reload after writing the config: {e}"),
        })?;
    let names: Vec<&str> = edit.targets.iter().map(|t| t.name.as_str()).collect();
    tracing::info!(who = %who, targets = ?names, reference_roi = ?edit.reference_roi,
        file = ?written.file, source_restarted = report.source_restarted,
        "targets changed from the API");
    let recorded = match state.store() {
        Some(store) => {
            let store = store.clone();
            let detail = serde_json::to_string(&edit).unwrap_or_default();
            let who = who.clone();
            let now = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_millis() as i64);
            match tokio::task::spawn_blocking(move || {
                store.record_change(now, &who, "put_targets", &detail)
            })
            .await
            {
                Ok(Ok(())) => true,
                Ok(Err(e)) => {
                    tracing::warn!(error = %e, "the change is applied but not recorded in the store");
                    false
                }
                Err(e) => {
                    tracing::warn!(error = %e, "audit record task failed");
                    false
                }
            }
        }
        None => false,
    };
    Ok(Json(json!({
        "by": who,
        "file": written.file,
        "backup": written.backup,
        "recorded": recorded,
        "source_restarted": report.source_restarted,
        "needs_restart": report.needs_restart,
        "targets": edit.targets,
        "reference_roi": edit.reference_roi,
        "references": written.settings.references.iter().map(|r| json!({"name": r.name, "roi": r.roi})).collect::<Vec<_>>(),
    })))
}

/// Most changes `GET /api/v1/changes` returns at once.
pub const MAX_CHANGES: usize = 1000;

/// `limit` of `GET /api/v1/changes` (1..=[`MAX_CHANGES`], default 100).
pub fn changes_limit(query: Option<&str>) -> Result<usize, String> {
    let mut limit = None;
    for pair in query.unwrap_or("").split('&').filter(|p| !p.is_empty()) {
        let (k, v) = pair.split_once('=').unwrap_or((pair, ""));
        match k {
            "token" => continue,
            "limit" if limit.is_some() => return Err("limit is given twice".into()),
            "limit" => {
                let n = v
                    .trim()
                    .parse::<usize>()
                    .ok()
                    .filter(|n| (1..=MAX_CHANGES).contains(n));
                limit = Some(n.ok_or_else(|| {
                    format!(
                        "limit '{}' is not valid, expected a whole number from 1 to {MAX_CHANGES}",
                        v.chars().take(40).collect::<String>()
                    )
                })?);
            }
            other => {
                return Err(format!(
                    "unknown parameter '{}', expected limit",
                    other.chars().take(40).collect::<String>()
                ))
            }
        }
    }
    Ok(limit.unwrap_or(100))
}

/// `GET /api/v1/changes`: the audit trail of setup changes (who, when, what), newest first.
pub(crate) async fn changes(
    State(state): State<ApiState>,
    uri: axum::http::Uri,
) -> Result<Json<Value>, ApiError> {
    let limit = changes_limit(uri.query()).map_err(ApiError::bad_request)?;
    let Some(store) = state.store().cloned() else {
        return Err(ApiError::NotFound {
            message: "the change record needs the history store: set [storage] enabled = true"
                .into(),
        });
    };
    let rows = tokio::task::spawn_blocking(move || store.changes(limit))
        .await
        .map_err(|e| ApiError::Internal {
            detail: format!("change record task: {e}"),
        })?
        .map_err(|e| ApiError::Internal {
            detail: format!("reading the change record: {e}"),
        })?;
    let rows: Vec<Value> = rows
        .into_iter()
        .map(|c| {
            // The detail is the request as recorded (JSON); kept as text if it is not.
            let detail =
                serde_json::from_str::<Value>(&c.detail).unwrap_or(Value::String(c.detail));
            json!({"at_ms": c.at_ms, "who": c.who, "action": c.action, "detail": detail})
        })
        .collect();
    Ok(Json(json!({ "changes": rows })))
}

/// `GET /api/v1/setup`: whether the setup endpoints are on, and why not.
pub(crate) async fn setup_state(State(state): State<ApiState>, ext: Extensions) -> Json<Value> {
    let role = ext.get::<Caller>().map(|c| c.role.name());
    Json(json!({
        "enabled": state.setup_enabled(),
        "role": role,
        "file": state.setup_writer().is_some(),
        "why": if state.setup_enabled() { None } else {
            Some("target setup needs an admin token in [server] (token, token_file or tokens with role = \"admin\"), or dispwatch demo on a loopback address")
        },
        "body_limit_bytes": super::BODY_LIMIT_BYTES,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_changes_limit_is_read_and_refused_with_its_range() {
        assert_eq!(changes_limit(None), Ok(100));
        assert_eq!(changes_limit(Some("limit=5&token=x")), Ok(5));
        for bad in [
            "limit=0",
            "limit=1001",
            "limit=-3",
            "limit=x",
            "limit=2&limit=3",
            "max=3",
        ] {
            let e = changes_limit(Some(bad)).unwrap_err();
            assert!(e.contains("limit"), "{bad}: {e}");
        }
    }
}
