//! Alarms in the API: `GET /api/v1/alarms` shows each rule's levels and the transitions,
//! health has the alarm section, `/metrics` the alarm and webhook series; the transition
//! feed (for the history store) sees the same transitions.

#![allow(clippy::unwrap_used)]

mod config_toml;

use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::{Request, StatusCode};
use config_toml::ConfigToml;
use dispwatch::alarm::AlarmsHandle;
use dispwatch::api::{self, ApiState};
use dispwatch::config::Config;
use tower::ServiceExt;

/// A 1 mm sine (2 px at 0.5 mm/px) on one target, with the alarm rules `ALARMS`.
fn config() -> Config {
    let text = ConfigToml::synthetic(320, 240)
        .realtime(30.0)
        .sine(2.0, 1.0)
        .source("direction_deg", 90.0)
        .mm_per_px(0.5)
        .target("span-1", [100, 80, 64, 64])
        .listen("127.0.0.1:0")
        .raw(ALARMS)
        .text();
    Config::parse(&text, "t").unwrap()
}

const ALARMS: &str = r#"
[[alarm]]
id = "deflection"
kind = "abs"
target = "span-1"
warning = { trigger_mm = 0.5, clear_mm = 0.3 }
alarm = { trigger_mm = 50.0, clear_mm = 40.0 }
fire_hold_s = 0.05
clear_hold_s = 0.05

[[alarm]]
id = "camera"
kind = "source_lost"
alarm = { trigger_s = 30.0 }
"#;

async fn get(app: &axum::Router, path: &str) -> (StatusCode, String) {
    let r = app
        .clone()
        .oneshot(Request::get(path).body(Body::empty()).unwrap())
        .await
        .unwrap();
    let s = r.status();
    let b = axum::body::to_bytes(r.into_body(), 1 << 20).await.unwrap();
    (s, String::from_utf8(b.to_vec()).unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn alarm_states_transitions_health_and_metrics() {
    let cfg = config();
    let h = dispwatch::pipeline::start(&cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let alarms = AlarmsHandle::start(&cfg, &h, Vec::new(), dir.path()).unwrap();
    let mut feed = alarms.subscribe_transitions();
    let app = api::app(ApiState::new(h.clone(), &cfg.server, None).with_alarms(alarms.clone()));

    let first = tokio::time::timeout(Duration::from_secs(30), feed.recv())
        .await
        .expect("a transition within 30 s")
        .unwrap();
    assert_eq!(
        (first.rule.as_str(), first.level.name()),
        ("deflection", "warning")
    );
    let t0 = Instant::now();
    while alarms.recent().len() < 2 && t0.elapsed() < Duration::from_secs(30) {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }

    let (s, body) = get(&app, "/api/v1/alarms").await;
    assert_eq!(s, StatusCode::OK);
    let j: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(j["enabled"], true);
    let states = j["states"].as_array().unwrap();
    assert_eq!(states.len(), 2);
    assert_eq!(states[0]["rule"], "deflection");
    assert_eq!(states[0]["unit"], "mm");
    assert_eq!(
        states[0]["levels"][1]["state"], "normal",
        "50 mm is never reached"
    );
    assert_eq!(states[1]["target"], "source");
    assert_eq!(
        states[1]["levels"][0]["state"], "normal",
        "the source is up"
    );
    let tr = j["transitions"].as_array().unwrap();
    assert!(tr.len() >= 2);
    assert!(
        tr[0]["at_ms"].as_i64() >= tr[1]["at_ms"].as_i64(),
        "newest first"
    );
    assert_eq!(j["outbox"]["state"], "none", "no sinks: no file");

    let (_, body) = get(&app, "/api/v1/health").await;
    let j: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(j["alarms"]["enabled"], true);
    assert!(j["alarms"]["transitions"].as_u64().unwrap() >= 2);

    let (_, text) = get(&app, "/metrics").await;
    for name in [
        "dispwatch_alarm_transitions_total",
        "dispwatch_alarm_firing{target=\"span-1\",rule=\"deflection\",level=\"warning\"}",
        "dispwatch_alarm_firing{target=\"source\",rule=\"camera\",level=\"alarm\"} 0",
        "dispwatch_outbox_dropped_total 0",
        "dispwatch_webhook_deliveries_total",
    ] {
        assert!(text.contains(name), "missing {name} in\n{text}");
    }
    alarms.shutdown(Duration::from_secs(5)).await;
    h.shutdown(Duration::from_secs(5)).await;
}
