//! `GET /api/v1/openapi.json`: the API described by hand (OpenAPI 3.1).

use axum::Json;
use serde_json::{json, Value};

fn err(desc: &str) -> Value {
    json!({"description": desc, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}})
}

fn ok_json(desc: &str) -> Value {
    json!({"description": desc, "content": {"application/json": {"schema": {"type": "object"}}}})
}

fn id_param() -> Value {
    json!({"name": "id", "in": "path", "required": true, "description": "Target name as configured.", "schema": {"type": "string"}})
}

/// Every name a sample's `quality.doubts` may hold.
fn doubt_names() -> Vec<&'static str> {
    crate::track::Doubts::ALL.iter().map(|(_, n)| *n).collect()
}

/// The document.
pub fn document() -> Value {
    json!({
        "openapi": "3.1.0",
        "info": {
            "title": "dispwatch API",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Camera-based structural displacement monitoring. When a token is configured, every endpoint but /api/v1/health needs `Authorization: Bearer <token>` (or `?token=` for browsers); a missing or wrong token gets 401. Tokens have a role ([server] tokens): `read` tokens get 403 on anything but GET; the setup endpoints (PUT /api/v1/targets, POST /api/v1/suggest, POST /api/v1/trackability) exist only with an admin token configured (or dispwatch demo on loopback)."
        },
        "components": {
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}},
            "schemas": {
                "Error": {"type": "object", "required": ["error"], "properties": {"error": {"type": "string"}}},
                "Transition": {"type": "object", "description": "One alarm transition, as webhooks receive it.", "properties": {
                    "target": {"type": "string"}, "rule": {"type": "string"}, "kind": {"type": "string"},
                    "level": {"enum": ["warning", "alarm"]}, "phase": {"enum": ["firing", "resolved"]},
                    "value": {"type": "number"}, "threshold": {"type": "number"}, "unit": {"type": "string"},
                    "since_ms": {"type": "integer"}, "at_ms": {"type": "integer"},
                    "fingerprint": {"type": "string"}, "idempotency_key": {"type": "string"}, "unit_name": {"type": "string"}}},
                "Sample": {"type": "object", "properties": {
                    "frame_index": {"type": "integer"}, "source_time_s": {"type": "number"},
                    "wall_time_ms": {"type": "integer"}, "target": {"type": "integer"},
                    "name": {"type": "string"}, "dx_px": {"type": "number"}, "dy_px": {"type": "number"},
                    "dx_mm": {"type": ["number", "null"]}, "dy_mm": {"type": ["number", "null"]},
                    "status": {"enum": ["ok", "suspect", "lost"]},
                    "quality": {"type": "object", "description": "The tracker's quality figures: inliers, points, zncc, residual, min_eig, fb_error_px, crosscheck_px, spread_px, reacquired, sigma_px (standard error, 1 sigma, radial, px), sigma_mm (sigma_px times the scale at the target, mm; null without a scale), rot_deg, doubts (why the sample is not ok, [] when ok: lost by not_seen, outside, set_aside, camera_lost; suspect by few_points, low_zncc, period, imprecise, crosscheck, camera); NaN as null.",
                        "properties": {"doubts": {"type": "array", "items": {"enum": doubt_names()}}}},
                    "camera": {"oneOf": [{"$ref": "#/components/schemas/Camera"}, {"type": "null"}],
                        "description": "The camera's motion in the sample's frame (fitted to the reference regions, removed from every target); null without a reference region or when its fit failed. In /latest and the stream."}}},
                "Camera": {"type": "object", "required": ["roll_deg", "zoom", "dx_px", "dy_px"], "properties": {
                    "roll_deg": {"type": "number", "description": "Roll, degrees (+ turns +x towards +y); 0 when not significant."},
                    "zoom": {"type": "number", "description": "Scale factor, 1 = none (1 when not significant)."},
                    "dx_px": {"type": "number", "description": "Shift at the centre of the reference points, px (+x right)."},
                    "dy_px": {"type": "number", "description": "Same, px (+y down)."}}}
            }
        },
        "security": [{"bearer": []}],
        "paths": {
            "/": {"get": {"summary": "Live dashboard page (HTML).", "responses": {
                "200": {"description": "The page.", "content": {"text/html": {}}}, "401": err("Missing or wrong token.")}}},
            "/api/v1/health": {"get": {"summary": "Overall, per-source and per-target health.", "security": [],
                "responses": {"200": ok_json("ok"), "503": ok_json("degraded or down (same body)")}}},
            "/api/v1/targets": {"get": {"summary": "Configured targets (id, name, roi, scale, units) with their latest sample.",
                "responses": {"200": ok_json("Targets."), "401": err("Missing or wrong token.")}},
                "put": {"summary": "Setup (only when an admin token is configured, or dispwatch demo on loopback): replace every target and the reference region(s). Checked as check-config checks the file (unique names, regions inside the frame, alarm targets exist) and every new or moved region must be trackable on the latest frame; then the config file is written atomically with comments and layout kept (previous file as <name>.bak), the pipeline reloads without closing the camera, and the change is logged and recorded in the store's `changes` table with the token's name. Names are identities: a removed or renamed name keeps its history under the old name; a target an [[alarm]] rule names cannot be removed or renamed here (400). Needs an admin token; a foreign Origin gets 403.",
                    "requestBody": {"required": true, "content": {"application/json": {"schema": {"type": "object", "required": ["targets"], "properties": {
                        "targets": {"type": "array", "items": {"type": "object", "required": ["name", "roi"], "properties": {"name": {"type": "string"}, "roi": {"type": "array", "items": {"type": "integer"}, "minItems": 4, "maxItems": 4, "description": "[x, y, w, h] px"}}}},
                        "reference_roi": {"type": ["array", "null"], "items": {"type": "integer"}, "description": "One reference region [x, y, w, h] px; not together with a non-empty `references`."},
                        "references": {"type": "array", "description": "Every reference region (the camera's motion is fitted to all of them): replaces `reference_roi` and the [[reference]] tables; [] removes them; absent leaves the [[reference]] tables alone. One unnamed region in a file without [[reference]] tables is written as reference_roi.",
                            "items": {"type": "object", "required": ["roi"], "properties": {"name": {"type": ["string", "null"]}, "roi": {"type": "array", "items": {"type": "integer"}, "minItems": 4, "maxItems": 4, "description": "[x, y, w, h] px"}}}}}}}}},
                    "responses": {"200": ok_json("`by` (token name), `file`, `backup`, `recorded` (in the store), `source_restarted`, `needs_restart`, `targets`, `reference_roi`, `references` (the [[reference]] regions now configured)."),
                        "400": err("Bad input; the message starts with the field: `targets[1].name: name 'a' is used twice...`, `targets[0].roi: region ... does not fit`, `targets[2].roi: region ... has too little texture`, `targets: target 'x' is watched by alarm rule ...`. Nothing was written."),
                        "401": err("Missing or wrong token."), "403": err("Read-only token, or a foreign Origin."), "413": err("Body over the limit."),
                        "503": err("No frame tracked yet.")}}},
            "/api/v1/suggest": {"post": {"summary": "Setup (as PUT /api/v1/targets): the best-textured regions of a size in the latest frame, ranked by the tracker's own texture score (median smallest eigenvalue of its windows; periodic textures last). Body {size_px: [w, h], count (1 to 32, default 5), avoid: [[x, y, w, h]], expected_motion_px}.",
                "responses": {"200": ok_json("`candidates`: [Trackability] best first."), "400": err("Bad input, naming the field."),
                    "401": err("Missing or wrong token."), "403": err("Read-only token, or a foreign Origin."), "503": err("No frame tracked yet.")}}},
            "/api/v1/trackability": {"post": {"summary": "Setup (as PUT /api/v1/targets): how the tracker would track each region of the latest frame. Body {regions: [[x, y, w, h]] (at most 64), expected_motion_px (default 10)}.",
                "responses": {"200": ok_json("`regions`: [{roi, trackable, reason, points: [[x, y]], min_eig (grey^2/px^2), periodic, alias_lags_px, edge_margin_px, edge_warning}]."), "400": err("Bad input, naming the field."),
                    "401": err("Missing or wrong token."), "403": err("Read-only token, or a foreign Origin."), "503": err("No frame tracked yet.")}}},
            "/api/v1/changes": {"get": {"summary": "The audit trail of target setup: every change made through PUT /api/v1/targets, newest first, with `at_ms` (Unix ms), `who` (the token's name), `action` and `detail` (the request as applied). Needs the history store (404 without).",
                "parameters": [{"name": "limit", "in": "query", "schema": {"type": "integer", "minimum": 1, "maximum": 1000, "default": 100}}],
                "responses": {"200": ok_json("`changes`: [{at_ms, who, action, detail}]"), "400": err("Bad limit (named)."), "401": err("Missing or wrong token."), "404": err("No history store.")}}},
            "/api/v1/setup": {"get": {"summary": "Whether target setup from the browser is on (`enabled`, `why` not), the caller's role and the body limit.",
                "responses": {"200": ok_json("`enabled`, `role`, `file`, `why`, `body_limit_bytes`."), "401": err("Missing or wrong token.")}}},
            "/api/v1/targets/{id}/latest": {"get": {"summary": "Latest sample of one target.", "parameters": [id_param()],
                "responses": {"200": {"description": "The sample.", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Sample"}}}},
                    "404": err("Unknown target, or no sample yet."), "401": err("Missing or wrong token.")}}},
            "/api/v1/targets/{id}/history": {"get": {"summary": "Samples in a time range, downsampled keeping each bucket's min and max.",
                "parameters": [id_param(),
                    {"name": "from", "in": "query", "description": "Start, ms since the Unix epoch (included).", "schema": {"type": "integer"}},
                    {"name": "to", "in": "query", "description": "End, ms since the Unix epoch (included).", "schema": {"type": "integer"}},
                    {"name": "max_points", "in": "query", "description": "At most this many points (4 to 100000, default 1000).", "schema": {"type": "integer", "minimum": 4, "maximum": 100000}}],
                "responses": {"200": ok_json("`source`: `store` (the history file) or `memory` (the last 10 minutes); `resolution`: `raw`, `points`: [{t_ms, frame_index, dx_px, dy_px, dx_mm, dy_mm, status}] (store points add `run`), or `minute` (long ranges, or past the raw retention), `points`: [{t_ms, last_t_ms, count, ok_count, dx_px, dy_px, dx_mm, dy_mm (means), dx_px_min, dx_px_max, dy_px_min, dy_px_max, dx_mm_min, ..., status}]"),
                    "400": err("Bad parameter."), "404": err("Unknown target."), "401": err("Missing or wrong token.")}}},
            "/api/v1/alarms": {"get": {"summary": "Alarm rules with the state of each level (normal, pending, firing, clearing), the recent transitions (newest first), the outbox and every sink's delivery counters.",
                "responses": {"200": ok_json("`enabled`, `firing`, `states`: [{target, rule, kind, unit, value, levels: [{level, state, since_ms, trigger, clear, fingerprint}]}], `transitions`: [Transition], `outbox`, `sinks`"), "401": err("Missing or wrong token.")}}},
            "/api/v1/snapshot.png": {"get": {"summary": "Latest frame with targets drawn in their status colour (PNG).",
                "responses": {"200": {"description": "PNG image.", "content": {"image/png": {}}}, "404": err("No frame yet."), "401": err("Missing or wrong token.")}}},
            "/api/v1/snapshot.jpg": {"get": {"summary": "As snapshot.png, JPEG.",
                "responses": {"200": {"description": "JPEG image.", "content": {"image/jpeg": {}}}, "404": err("No frame yet."), "401": err("Missing or wrong token.")}}},
            "/api/v1/stream": {"get": {"summary": "WebSocket: {type:hello}, then {type:sample,...Sample, camera} per sample (camera: the frame's Camera or null), {type:lag,skipped:N} when behind; closed with 1008 when behind too long.",
                "parameters": [
                    {"name": "targets", "in": "query", "description": "Comma-separated target names (default all).", "schema": {"type": "string"}},
                    {"name": "hz", "in": "query", "description": "At most this many samples per second per target (0 < hz <= 1000).", "schema": {"type": "number"}}],
                "responses": {"101": {"description": "Switching to WebSocket."}, "400": err("Bad parameter."),
                    "503": err("Too many stream clients."), "401": err("Missing or wrong token.")}}},
            "/api/v1/targets/{id}/spectrum": {"get": {"summary": "Latest live spectrum and modes of one target ([vibration]): Welch PSD of dx and dy within [min_frequency_hz, max_frequency_hz], the noise floor, and each mode's frequency, damping, amplitude and uncertainties.",
                "parameters": [id_param()],
                "responses": {"200": ok_json("`target`, `state` (`ready` or `warming_up`: arrays empty), `updated_wall_ms` (null before the first), `window_s`, `rate_hz`, `segment_len`, `segments`, `dof`, `unit` (mm or px; PSD in unit^2/Hz), `freq_hz`, `psd_dx`, `psd_dy`, `floor`, `modes`: [{frequency_hz, frequency_sd_hz, damping, damping_sd, damping_method (sdof_fit, half_power, none), amplitude_rms, axis (x, y), snr}]; NaN is null"),
                    "404": err("Unknown target, or [vibration] is off."), "401": err("Missing or wrong token.")}}},
            "/api/v1/modes": {"get": {"summary": "Modes two or more targets share, with the operating deflection shape (relative amplitude, phase and coherence per target).",
                "responses": {"200": ok_json("`updated_wall_ms`, `modes`: [{frequency_hz, targets: [{target, amplitude, phase_deg, coherence, axis, has_mode}]}]"),
                    "404": err("[vibration] is off."), "401": err("Missing or wrong token.")}}},
            "/api/v1/targets/{id}/modes/history": {"get": {"summary": "Stored mode history of one target: one row per mode and update (mode = rank by frequency, 0 = lowest).",
                "parameters": [id_param(),
                    {"name": "from_ms", "in": "query", "description": "Start, ms since the Unix epoch (included).", "schema": {"type": "integer"}},
                    {"name": "to_ms", "in": "query", "description": "End, ms since the Unix epoch (included).", "schema": {"type": "integer"}}],
                "responses": {"200": ok_json("`target`, `rows`: [{wall_time_ms, mode, frequency_hz, frequency_sd_hz, damping, damping_sd, damping_method, amplitude_rms, axis, unit}], oldest first"),
                    "400": err("Bad parameter."), "404": err("Unknown target, or no history store."), "401": err("Missing or wrong token.")}}},
            "/api/v1/openapi.json": {"get": {"summary": "This document.", "responses": {"200": ok_json("OpenAPI 3.1.")}}},
            "/metrics": {"get": {"summary": "Prometheus metrics (text format 0.0.4), names prefixed dispwatch_.",
                "responses": {"200": {"description": "Metrics.", "content": {"text/plain": {}}}, "401": err("Missing or wrong token.")}}}
        }
    })
}

pub(crate) async fn serve() -> Json<Value> {
    Json(document())
}
