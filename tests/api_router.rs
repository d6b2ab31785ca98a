//! The router through `tower::ServiceExt::oneshot`, over a real pipeline on the synthetic
//! scene: every endpoint, errors as JSON, auth, CORS, and the OpenAPI file against the routes.

#![allow(clippy::unwrap_used)]

mod config_toml;

use std::time::Duration;

use axum::body::Body;
use axum::http::{header, Request, StatusCode};
use axum::Router;
use config_toml::ConfigToml;
use dispwatch::api::{self, ApiState, ROUTES};
use dispwatch::config::{Config, Secret};
use dispwatch::pipeline::{self, Handle};
use serde_json::Value;
use tower::ServiceExt;

/// Two targets and a reference region on the synthetic scene, with the source `source`.
fn scene_with(source: ConfigToml) -> ConfigToml {
    source
        .reference([240, 180, 64, 48])
        .mm_per_px(0.5)
        .target("span-1", [40, 60, 48, 48])
        .target("span-2", [160, 60, 48, 48])
}

fn scene() -> ConfigToml {
    scene_with(ConfigToml::synthetic(320, 240).realtime(200.0))
}

fn config(c: ConfigToml) -> Config {
    Config::parse(&c.text(), "test").unwrap()
}

async fn started(cfg: &Config) -> Handle {
    let h = pipeline::start(cfg).unwrap();
    let mut rx = h.latest();
    tokio::time::timeout(Duration::from_secs(20), rx.wait_for(|b| b.is_some()))
        .await
        .expect("a batch within 20 s")
        .unwrap();
    h
}

fn router(h: &Handle, cfg: &Config) -> Router {
    let token = cfg.server.load_token().unwrap();
    api::app(ApiState::new(h.clone(), &cfg.server, token))
}

async fn get(
    app: &Router,
    uri: &str,
    auth: Option<&str>,
) -> (StatusCode, axum::http::HeaderMap, Vec<u8>) {
    let mut req = Request::get(uri);
    if let Some(t) = auth {
        req = req.header(header::AUTHORIZATION, format!("Bearer {t}"));
    }
    let resp = app
        .clone()
        .oneshot(req.body(Body::empty()).unwrap())
        .await
        .unwrap();
    let status = resp.status();
    let headers = resp.headers().clone();
    let body = axum::body::to_bytes(resp.into_body(), 64 << 20)
        .await
        .unwrap();
    (status, headers, body.to_vec())
}

async fn get_json(app: &Router, uri: &str, auth: Option<&str>) -> (StatusCode, Value) {
    let (s, h, b) = get(app, uri, auth).await;
    assert!(
        h[header::CONTENT_TYPE]
            .to_str()
            .unwrap()
            .starts_with("application/json"),
        "{uri}: {:?}",
        h[header::CONTENT_TYPE]
    );
    (s, serde_json::from_slice(&b).unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rest_endpoints_answer_json() {
    let cfg = config(scene());
    let h = started(&cfg).await;
    let app = router(&h, &cfg);

    let (s, j) = get_json(&app, "/api/v1/health", None).await;
    let want = if j["status"] == "ok" {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    assert_eq!(s, want, "{j}");
    assert!(["ok", "degraded", "down"].contains(&j["status"].as_str().unwrap()));
    assert_eq!(j["sources"][0]["state"], "up");
    assert!(j["sources"][0]["last_frame_ms"].as_i64().unwrap() > 0);
    assert_eq!(j["targets"].as_array().unwrap().len(), 2);
    assert!(j["ring"]["produced"].as_u64().unwrap() >= 1);
    assert_eq!(j["version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(j["storage"]["state"], "memory");

    let (s, j) = get_json(&app, "/api/v1/targets", None).await;
    assert_eq!(s, StatusCode::OK);
    let t = &j["targets"][1];
    assert_eq!(t["id"], "span-2");
    assert_eq!(t["roi"]["x"], 160);
    assert_eq!(t["units"], "mm");
    assert_eq!(t["scale_mm_per_px"]["y"], 0.5);
    assert_eq!(t["latest"]["name"], "span-2");

    let (s, j) = get_json(&app, "/api/v1/targets/span-1/latest", None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(j["name"], "span-1");
    assert!(j["dx_mm"].is_number());

    let (s, j) = get_json(&app, "/api/v1/targets/nope/latest", None).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert_eq!(j["error"], "target 'nope' not found");

    // Let the history fill a little.
    tokio::time::sleep(Duration::from_millis(400)).await;
    let (s, j) = get_json(&app, "/api/v1/targets/span-1/history?max_points=8", None).await;
    assert_eq!(s, StatusCode::OK, "{j}");
    let n = j["count"].as_u64().unwrap();
    assert!((1..=8).contains(&n), "{j}");
    let pts = j["points"].as_array().unwrap();
    assert!(pts
        .windows(2)
        .all(|w| w[0]["t_ms"].as_i64() <= w[1]["t_ms"].as_i64()));
    let t0 = pts[0]["t_ms"].as_i64().unwrap();
    let (_, j) = get_json(
        &app,
        &format!(
            "/api/v1/targets/span-1/history?from={}&to={}",
            t0 + 1_000_000,
            t0 + 2_000_000
        ),
        None,
    )
    .await;
    assert_eq!(j["count"], 0);
    for bad in [
        "max_points=2",
        "max_points=abc",
        "from=10&to=5",
        "colour=red",
    ] {
        let (s, j) = get_json(&app, &format!("/api/v1/targets/span-1/history?{bad}"), None).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{bad}: {j}");
        assert!(j["error"].is_string());
    }
    let (s, _) = get_json(&app, "/api/v1/targets/nope/history", None).await;
    assert_eq!(s, StatusCode::NOT_FOUND);

    let (s, j) = get_json(&app, "/api/v1/alarms", None).await;
    assert_eq!(s, StatusCode::OK);
    assert!(j["states"].is_array());

    let (s, j) = get_json(&app, "/no/such/route", None).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert_eq!(j["error"], "route not found");
    let resp = app
        .clone()
        .oneshot(
            Request::post("/api/v1/targets")
                .body(Body::empty())
                .unwrap(),
        )
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::METHOD_NOT_ALLOWED);

    let (s, j) = get_json(&app, "/api/v1/stream", None).await;
    assert_eq!(s, StatusCode::BAD_REQUEST);
    assert!(j["error"].as_str().unwrap().contains("WebSocket"));

    let (s, hd, body) = get(&app, "/", None).await;
    assert_eq!(s, StatusCode::OK);
    assert!(hd[header::CONTENT_TYPE]
        .to_str()
        .unwrap()
        .starts_with("text/html"));
    let page = String::from_utf8(body).unwrap();
    assert!(page.contains("id=\"sample-count\""));
    assert!(
        !page.contains("http://") && !page.contains("https://"),
        "no CDN"
    );
    h.shutdown(Duration::from_secs(5)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_are_prometheus_text() {
    let cfg = config(scene());
    let h = started(&cfg).await;
    let app = router(&h, &cfg);
    let (s, hd, body) = get(&app, "/metrics", None).await;
    assert_eq!(s, StatusCode::OK);
    assert!(hd[header::CONTENT_TYPE]
        .to_str()
        .unwrap()
        .starts_with("text/plain; version=0.0.4"));
    let text = String::from_utf8(body).unwrap();
    for name in [
        "dispwatch_frames_produced_total",
        "dispwatch_frames_tracked_total",
        "dispwatch_frames_dropped_total",
        "dispwatch_source_up 1",
        "dispwatch_source_reconnects_total",
        "dispwatch_ws_clients 0",
        "dispwatch_stream_lagged_batches_total",
        "dispwatch_webhook_deliveries_total",
        "dispwatch_target_displacement_mm{target=\"span-1\",axis=\"x\"}",
        "dispwatch_target_displacement_mm{target=\"span-2\",axis=\"y\"}",
        "dispwatch_target_zncc{target=\"span-1\"}",
        "dispwatch_target_status{target=\"span-1\",status=\"ok\"}",
        "dispwatch_target_doubt{target=\"span-1\",doubt=\"period\"}",
        "dispwatch_target_doubt{target=\"span-2\",doubt=\"camera_lost\"}",
        "dispwatch_target_sigma_px{target=\"span-1\"}",
    ] {
        assert!(text.contains(name), "missing {name} in\n{text}");
    }
    // Every sample line is `name{labels} value` with a number Prometheus can parse.
    for line in text.lines().filter(|l| !l.starts_with('#')) {
        let v = line.rsplit(' ').next().unwrap();
        assert!(
            v.parse::<f64>().is_ok() || ["NaN", "+Inf", "-Inf"].contains(&v),
            "{line}"
        );
        assert!(line.starts_with("dispwatch_"), "{line}");
    }
    h.shutdown(Duration::from_secs(5)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn snapshot_draws_targets_on_the_frame() {
    let cfg = config(scene());
    let h = started(&cfg).await;
    let app = router(&h, &cfg);
    let (s, hd, body) = get(&app, "/api/v1/snapshot.png", None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(hd[header::CONTENT_TYPE], "image/png");
    let img = image::load_from_memory(&body).unwrap().to_rgb8();
    assert_eq!((img.width(), img.height()), (320, 240));
    // The reference region is outlined in blue, and every target in a status colour.
    assert_eq!(img.get_pixel(260, 180).0, [40, 120, 255]);
    let status_colours = [[40, 200, 60], [255, 176, 0], [230, 30, 30]];
    let coloured = img
        .pixels()
        .filter(|p| status_colours.contains(&p.0))
        .count();
    assert!(coloured > 4 * 40, "target outlines drawn ({coloured} px)");
    let (s, hd, body) = get(&app, "/api/v1/snapshot.jpg", None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(hd[header::CONTENT_TYPE], "image/jpeg");
    assert_eq!(&body[..2], &[0xFF, 0xD8]);
    h.shutdown(Duration::from_secs(5)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dead_source_is_down_and_has_no_snapshot() {
    let cfg = config(scene_with(ConfigToml::replay(std::path::Path::new(
        "/nonexistent/dispwatch-frames",
    ))));
    let h = pipeline::start(&cfg).unwrap();
    let mut rx = h.watch_source();
    tokio::time::timeout(
        Duration::from_secs(10),
        rx.wait_for(|s| s.state == pipeline::SourceState::Down),
    )
    .await
    .unwrap()
    .unwrap();
    let app = router(&h, &cfg);
    let (s, j) = get_json(&app, "/api/v1/health", None).await;
    assert_eq!(s, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(j["status"], "down");
    assert_eq!(j["sources"][0]["up"], false);
    assert!(j["sources"][0]["reason"].is_string());
    assert_eq!(j["targets"][0]["status"], "no-data");
    let (s, j) = get_json(&app, "/api/v1/snapshot.png", None).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert_eq!(j["error"], "no frame yet");
    let (s, _) = get_json(&app, "/api/v1/targets/span-1/latest", None).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    h.shutdown(Duration::from_secs(5)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn token_guards_everything_but_health() {
    let cfg = config(scene().set("server", "token", "correct horse"));
    let h = started(&cfg).await;
    let app = router(&h, &cfg);
    let (s, _) = get_json(&app, "/api/v1/health", None).await;
    assert_ne!(s, StatusCode::UNAUTHORIZED);
    for (method, path) in ROUTES {
        assert_eq!(*method, "GET");
        if *path == "/api/v1/health" {
            continue;
        }
        let uri = path.replace("{id}", "span-1");
        for auth in [
            None,
            Some("wrong"),
            Some("correct horsf"),
            Some("correct hors"),
            Some(""),
        ] {
            let (s, hd, body) = get(&app, &uri, auth).await;
            assert_eq!(s, StatusCode::UNAUTHORIZED, "{uri} with {auth:?}");
            assert_eq!(hd[header::WWW_AUTHENTICATE], "Bearer");
            let j: Value = serde_json::from_slice(&body).unwrap();
            assert_eq!(j["error"], "missing or wrong bearer token");
        }
    }
    let (s, _, _) = get(&app, "/api/v1/targets", Some("correct horse")).await;
    assert_eq!(s, StatusCode::OK);
    let (s, _, _) = get(&app, "/metrics?token=correct%20horse", None).await;
    assert_eq!(s, StatusCode::OK);
    let (s, _, _) = get(
        &app,
        "/api/v1/targets/span-1/history?token=correct+horse&max_points=10",
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK);
    h.shutdown(Duration::from_secs(5)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cors_is_off_unless_configured() {
    let cfg = config(scene());
    let h = started(&cfg).await;
    let app = router(&h, &cfg);
    let req = Request::get("/api/v1/targets")
        .header(header::ORIGIN, "http://elsewhere")
        .body(Body::empty())
        .unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    assert!(resp
        .headers()
        .get(header::ACCESS_CONTROL_ALLOW_ORIGIN)
        .is_none());

    let cfg = config(
        scene()
            .set("server", "cors_origins", ["http://dash.local"])
            .set("server", "token", "t"),
    );
    let app = router(&h, &cfg);
    let pre = Request::options("/api/v1/targets")
        .header(header::ORIGIN, "http://dash.local")
        .header(header::ACCESS_CONTROL_REQUEST_METHOD, "GET")
        .body(Body::empty())
        .unwrap();
    let resp = app.clone().oneshot(pre).await.unwrap();
    assert_eq!(resp.status(), StatusCode::NO_CONTENT);
    assert_eq!(
        resp.headers()[header::ACCESS_CONTROL_ALLOW_ORIGIN],
        "http://dash.local"
    );
    let req = Request::get("/api/v1/targets")
        .header(header::ORIGIN, "http://other")
        .header(header::AUTHORIZATION, "Bearer t")
        .body(Body::empty())
        .unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    assert!(resp
        .headers()
        .get(header::ACCESS_CONTROL_ALLOW_ORIGIN)
        .is_none());
    h.shutdown(Duration::from_secs(5)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_route_is_documented_and_served() {
    let cfg = config(scene());
    let h = started(&cfg).await;
    let app = router(&h, &cfg);
    let (s, doc) = get_json(&app, "/api/v1/openapi.json", None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(doc, dispwatch::api::openapi_document());
    let paths = doc["paths"].as_object().unwrap();
    for (method, path) in ROUTES {
        let op = &paths
            .get(*path)
            .unwrap_or_else(|| panic!("{path} not in openapi.json"))[method.to_lowercase()];
        assert!(
            op["summary"].is_string() && op["responses"].is_object(),
            "{path}"
        );
        // The route exists in the router: a 404 here would be the fallback's.
        let (s, _, body) = get(&app, &path.replace("{id}", "span-1"), None).await;
        // The vibration endpoints answer a JSON 404 of their own without [vibration] or a
        // store: the route exists.
        let text = String::from_utf8_lossy(&body);
        if text.contains("vibration analysis is off") || text.contains("needs the history store") {
            continue;
        }
        assert_ne!(
            s,
            StatusCode::NOT_FOUND,
            "{path}: {}",
            String::from_utf8_lossy(&body)
        );
    }
    for p in paths.keys() {
        assert!(
            ROUTES.iter().chain(api::SETUP_ROUTES).any(|(_, r)| r == p),
            "{p} documented but not routed"
        );
    }
    h.shutdown(Duration::from_secs(5)).await;
}

#[test]
fn secret_is_not_in_debug_output() {
    let s = Secret::new("hunter2");
    assert!(!format!("{s:?}").contains("hunter2"));
}
