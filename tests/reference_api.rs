//! The camera's motion in the API: `camera: {roll_deg, zoom, dx_px, dy_px}` in
//! `/api/v1/targets/{id}/latest` and on every WebSocket sample message, fitted to the
//! `[[reference]]` regions; null without a reference region; in the OpenAPI document. And
//! `quality.sigma_mm` beside `sigma_px` (null without a scale).

#![allow(clippy::unwrap_used)]

mod api_server;
mod config_toml;

use std::time::Duration;

use api_server::ApiServer;
use config_toml::ConfigToml;
use dispwatch::api::ApiState;
use dispwatch::config::Config;
use dispwatch::pipeline::{self, Handle};
use futures_util::StreamExt;
use serde_json::Value;
use tokio_tungstenite::tungstenite::Message;

fn scene() -> ConfigToml {
    unscaled().mm_per_px(0.5)
}

fn unscaled() -> ConfigToml {
    ConfigToml::synthetic(320, 240)
        .realtime(100.0)
        .target("span-1", [40, 60, 48, 48])
        .target("span-2", [160, 60, 48, 48])
}

/// Two `[[reference]]` regions in opposite corners.
fn with_references(c: ConfigToml) -> ConfigToml {
    c.raw("[[reference]]\nname = \"left\"\nroi = [8, 170, 64, 56]\n\n[[reference]]\nroi = [240, 170, 64, 56]\n")
}

async fn started(cfg: &Config) -> (Handle, ApiServer) {
    let h = pipeline::start(cfg).unwrap();
    let mut rx = h.latest();
    tokio::time::timeout(Duration::from_secs(20), rx.wait_for(|b| b.is_some()))
        .await
        .expect("a batch within 20 s")
        .unwrap();
    let state = ApiState::new(h.clone(), &cfg.server, cfg.server.load_token().unwrap());
    (h, ApiServer::start(state).await)
}

async fn get_json(api: &ApiServer, path: &str) -> Value {
    let body = reqwest::get(format!("{}{path}", api.url()))
        .await
        .unwrap()
        .error_for_status()
        .unwrap()
        .text()
        .await
        .unwrap();
    serde_json::from_str(&body).unwrap()
}

/// The first `{"type":"sample"}` message of the stream.
async fn first_stream_sample(api: &ApiServer) -> Value {
    let url = format!("ws://{}/api/v1/stream", api.addr);
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
    loop {
        let m = tokio::time::timeout(Duration::from_secs(10), ws.next())
            .await
            .expect("a message within 10 s")
            .unwrap()
            .unwrap();
        if let Message::Text(t) = m {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["type"] == "sample" {
                return v;
            }
        }
    }
}

fn assert_camera(c: &Value, origin: &str) {
    assert!(c.is_object(), "{origin}: camera is {c}");
    for k in ["roll_deg", "zoom", "dx_px", "dy_px"] {
        assert!(c[k].is_f64(), "{origin}: camera.{k} is {}", c[k]);
    }
    // A still synthetic camera: no zoom, no roll, a shift well under a pixel.
    let zoom = c["zoom"].as_f64().unwrap();
    assert!((zoom - 1.0).abs() < 0.01, "{origin}: zoom {zoom}");
    assert!(c["roll_deg"].as_f64().unwrap().abs() < 0.5, "{origin}: {c}");
    assert!(c["dx_px"].as_f64().unwrap().abs() < 1.0, "{origin}: {c}");
    assert!(c["dy_px"].as_f64().unwrap().abs() < 1.0, "{origin}: {c}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn camera_motion_is_in_latest_and_in_the_stream() {
    let cfg = Config::parse(&with_references(scene()).text(), "test").unwrap();
    assert_eq!(cfg.references.len(), 2);
    let (h, api) = started(&cfg).await;
    let batch = h.latest().borrow().clone().unwrap();
    assert!(
        batch.camera.is_some(),
        "the tracker fitted no camera motion"
    );
    let latest = get_json(&api, "/api/v1/targets/span-1/latest").await;
    assert_eq!(latest["name"], "span-1");
    assert_camera(&latest["camera"], "/latest");
    // sigma_mm is sigma_px times the scale (0.5 mm/px) at the target.
    let q = &latest["quality"];
    let (px, mm) = (q["sigma_px"].as_f64(), q["sigma_mm"].as_f64());
    let px = px.unwrap_or_else(|| panic!("no sigma_px: {q}"));
    let mm = mm.unwrap_or_else(|| panic!("no sigma_mm beside sigma_px: {q}"));
    assert!(px > 0.0 && (mm - 0.5 * px).abs() <= 1e-6 + 1e-5 * px, "{q}");
    let list = get_json(&api, "/api/v1/targets").await;
    assert_camera(&list["targets"][1]["latest"]["camera"], "/targets");
    assert_eq!(list["references"][0]["name"], "left", "{list}");
    assert_eq!(list["references"][1]["roi"]["x"], 240, "{list}");
    assert!(list["references"][1]["name"].is_null(), "{list}");
    let s = first_stream_sample(&api).await;
    assert_camera(&s["camera"], "stream");
    assert!(s["dx_px"].is_f64(), "{s}");
    api.stop(Duration::from_secs(5)).await;
    h.shutdown(Duration::from_secs(5)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn camera_and_sigma_mm_are_null_without_a_reference_region_and_a_scale() {
    let cfg = Config::parse(&unscaled().text(), "test").unwrap();
    let (h, api) = started(&cfg).await;
    let latest = get_json(&api, "/api/v1/targets/span-1/latest").await;
    assert!(latest.get("camera").is_some_and(Value::is_null), "{latest}");
    let q = &latest["quality"];
    assert!(q.get("sigma_mm").is_some_and(Value::is_null), "{q}");
    let s = first_stream_sample(&api).await;
    assert!(s.get("camera").is_some_and(Value::is_null), "{s}");
    api.stop(Duration::from_secs(5)).await;
    h.shutdown(Duration::from_secs(5)).await;
}

#[test]
fn openapi_documents_the_camera() {
    let doc = dispwatch::api::openapi_document();
    let sample = &doc["components"]["schemas"]["Sample"]["properties"];
    assert!(sample.get("camera").is_some(), "{sample}");
    let cam = &doc["components"]["schemas"]["Camera"]["properties"];
    for k in ["roll_deg", "zoom", "dx_px", "dy_px"] {
        assert_eq!(cam[k]["type"], "number", "Camera.{k}");
    }
    let stream = doc["paths"]["/api/v1/stream"]["get"]["summary"]
        .as_str()
        .unwrap();
    assert!(stream.contains("camera"), "{stream}");
}
