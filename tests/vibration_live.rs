//! The live vibration analysis in the daemon: the demo scene (two modes, 0.5 Hz and 2.2 Hz,
//! tracked from frames at `pace = "fast"`) comes back through `/spectrum`, `/modes`, the
//! WebSocket, `/metrics` and the mode history; `[vibration]` errors name their key and line;
//! without `[vibration]` the endpoints say how to turn it on; the modes reach a real MQTT
//! broker (Mosquitto: the test fails under `CI` without it, prints a skip otherwise).

#![allow(clippy::unwrap_used)]

mod child;

use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::{Request, StatusCode};
use dispwatch::config::Config;
use dispwatch::daemon::{Daemon, Parts};
use futures_util::StreamExt;
use serde_json::Value;
use tokio_tungstenite::tungstenite::Message;
use tower::ServiceExt;

const PATIENCE: Duration = Duration::from_secs(240);

/// The demo, as fast as the tracker goes, every frame tracked, history in `dir`.
fn demo(dir: &std::path::Path) -> Config {
    let text = dispwatch::config::DEMO_TOML
        .replace("pace = \"realtime\"", "pace = \"fast\"")
        .replace("drop_policy = \"drop-oldest\"", "drop_policy = \"block\"")
        .replace(
            "path = \"$TMPDIR/dispwatch-demo\"",
            &format!("path = \"{}\"", dir.display()),
        );
    Config::parse(&text, "demo-fast").unwrap()
}

async fn get(app: &axum::Router, uri: &str) -> (StatusCode, Value) {
    let resp = app
        .clone()
        .oneshot(Request::get(uri).body(Body::empty()).unwrap())
        .await
        .unwrap();
    let status = resp.status();
    let body = axum::body::to_bytes(resp.into_body(), 64 << 20)
        .await
        .unwrap();
    let v = serde_json::from_slice(&body)
        .unwrap_or(Value::String(String::from_utf8_lossy(&body).to_string()));
    (status, v)
}

async fn text(app: &axum::Router, uri: &str) -> String {
    let resp = app
        .clone()
        .oneshot(Request::get(uri).body(Body::empty()).unwrap())
        .await
        .unwrap();
    let body = axum::body::to_bytes(resp.into_body(), 64 << 20)
        .await
        .unwrap();
    String::from_utf8_lossy(&body).to_string()
}

fn freqs(modes: &Value) -> Vec<f64> {
    modes
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|m| m["frequency_hz"].as_f64())
        .collect()
}

fn near(fs: &[f64], want: f64, rel: f64) -> bool {
    fs.iter().any(|f| (f - want).abs() <= rel * want)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_demo_reports_both_modes_everywhere() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = demo(dir.path());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let daemon = Daemon::start(
        &cfg,
        Parts {
            listener: Some(listener),
            ..Default::default()
        },
    )
    .await
    .unwrap();
    let app = dispwatch::api::app(daemon.api().unwrap().clone());
    // At 1 Hz: this client reads the stream only later, and a fast-paced replay at full rate
    // would fill its buffer and get it closed as a slow client.
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/stream?hz=1"))
        .await
        .unwrap();

    // Warming up until the first full window.
    let (s, first) = get(&app, "/api/v1/targets/span-1/spectrum").await;
    assert_eq!(s, StatusCode::OK, "{first}");
    let t0 = Instant::now();
    let spectrum = loop {
        let (_, v) = get(&app, "/api/v1/targets/span-1/spectrum").await;
        if v["state"] == "ready" {
            break v;
        }
        assert_eq!(v["state"], "warming_up", "{v}");
        assert!(t0.elapsed() < PATIENCE, "no spectrum in time: {v}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(spectrum["unit"], "mm");
    assert_eq!(spectrum["window_s"].as_f64().unwrap().round(), 30.0);
    assert!((spectrum["rate_hz"].as_f64().unwrap() - 30.0).abs() < 0.01);
    let f = spectrum["freq_hz"].as_array().unwrap();
    assert!(!f.is_empty());
    assert!(f[0].as_f64().unwrap() >= 0.3 && f[f.len() - 1].as_f64().unwrap() <= 8.0);
    assert_eq!(spectrum["psd_dy"].as_array().unwrap().len(), f.len());
    eprintln!(
        "span-1: segment_len {}, segments {}, dof {}, modes {}",
        spectrum["segment_len"], spectrum["segments"], spectrum["dof"], spectrum["modes"]
    );
    let fs = freqs(&spectrum["modes"]);
    // The scene's two sines, 0.5 Hz (1 mm) and 2.2 Hz (0.15 mm), vertical.
    assert!(near(&fs, 0.5, 0.01), "{fs:?} in {}", spectrum["modes"]);
    assert!(near(&fs, 2.2, 0.01), "{fs:?} in {}", spectrum["modes"]);
    for m in spectrum["modes"].as_array().unwrap() {
        assert_eq!(m["axis"], "y", "{m}");
        assert!(m["frequency_sd_hz"].as_f64().unwrap() > 0.0, "{m}");
    }
    let first_mode = spectrum["modes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| (m["frequency_hz"].as_f64().unwrap() - 0.5).abs() < 0.01)
        .unwrap();
    // A sine of 1 mm amplitude has an RMS of 0.707 mm.
    let a = first_mode["amplitude_rms"].as_f64().unwrap();
    assert!((a - 0.707).abs() < 0.1, "{first_mode}");

    // Shared modes: all three targets at both frequencies, 60 degrees apart.
    let (s, shared) = get(&app, "/api/v1/modes").await;
    assert_eq!(s, StatusCode::OK);
    let sf = freqs(&shared["modes"]);
    assert!(near(&sf, 0.5, 0.01) && near(&sf, 2.2, 0.01), "{shared}");
    for m in shared["modes"].as_array().unwrap() {
        let t = m["targets"].as_array().unwrap();
        assert_eq!(t.len(), 3, "{m}");
        let phase = |name: &str| {
            t.iter().find(|x| x["target"] == name).unwrap()["phase_deg"]
                .as_f64()
                .unwrap()
        };
        let d = (phase("span-2") - phase("span-1")).rem_euclid(360.0);
        let off = (d - 60.0).abs().min((d - 300.0).abs());
        assert!(off < 10.0, "span-2 vs span-1: {d} degrees in {m}");
    }

    // The stream carries a modes message per target.
    let t0 = Instant::now();
    loop {
        let msg = tokio::time::timeout(PATIENCE, ws.next())
            .await
            .unwrap()
            .unwrap()
            .unwrap();
        if let Message::Text(t) = msg {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["type"] == "modes" && v["state"] == "ready" {
                assert!(["span-1", "span-2", "span-3"].contains(&v["target"].as_str().unwrap()));
                assert!(near(&freqs(&v["modes"]), 0.5, 0.01), "{v}");
                assert!(v["updated_wall_ms"].as_i64().unwrap() > 0);
                break;
            }
        }
        assert!(t0.elapsed() < PATIENCE, "no modes message");
    }

    // Gauges per target and mode (mode 0 = the lowest).
    let m = text(&app, "/metrics").await;
    let line = m
        .lines()
        .find(|l| l.starts_with("dispwatch_mode_frequency_hz{target=\"span-1\",mode=\"0\"}"))
        .unwrap_or_else(|| panic!("no mode gauge in\n{m}"));
    let v: f64 = line.rsplit(' ').next().unwrap().parse().unwrap();
    assert!((v - 0.5).abs() < 0.01, "{line}");
    assert!(m.contains("dispwatch_mode_damping_ratio"));
    assert!(m.contains("dispwatch_mode_amplitude_rms{target=\"span-1\",mode=\"0\",unit=\"mm\"}"));
    assert!(m.contains("dispwatch_vibration_updates_total"));

    // The store keeps one row per mode and update.
    let t0 = Instant::now();
    let rows = loop {
        let (s, h) = get(&app, "/api/v1/targets/span-1/modes/history").await;
        assert_eq!(s, StatusCode::OK, "{h}");
        let rows = h["rows"].as_array().unwrap().clone();
        if rows.len() >= 2 {
            break rows;
        }
        assert!(t0.elapsed() < PATIENCE, "no mode history: {h}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let low: Vec<f64> = rows
        .iter()
        .filter(|r| r["mode"] == 0)
        .map(|r| r["frequency_hz"].as_f64().unwrap())
        .collect();
    assert!(low.iter().all(|f| (f - 0.5).abs() < 0.01), "{low:?}");
    let (s, _) = get(&app, "/api/v1/targets/span-1/modes/history?from_ms=x").await;
    assert_eq!(s, StatusCode::BAD_REQUEST);
    let (s, _) = get(&app, "/api/v1/targets/nope/spectrum").await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    daemon.stop().await;

    // `dispwatch export --modes` writes the same rows as CSV.
    let out = dir.path().join("modes.csv");
    let n = dispwatch::cmd::export::run(&dispwatch::cmd::export::ExportArgs {
        db: dir.path().join("history.sqlite"),
        target: "span-1".into(),
        from: None,
        to: None,
        format: dispwatch::cmd::export::ExportFormat::Csv,
        out: Some(out.clone()),
        minutes: false,
        modes: true,
    })
    .unwrap();
    let csv = std::fs::read_to_string(&out).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], dispwatch::cmd::export::modes::HEADER);
    assert_eq!(lines.len() as u64, n + 1);
    assert!(
        n as usize >= rows.len(),
        "{n} rows exported, {} served",
        rows.len()
    );
    let cols: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(cols[3], "span-1");
    assert_eq!(cols[4], "0");
    let f: f64 = cols[5].parse().unwrap();
    assert!((f - 0.5).abs() < 0.01, "{}", lines[1]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_vibration_the_endpoints_say_how_to_turn_it_on() {
    let dir = tempfile::tempdir().unwrap();
    let text = dispwatch::config::DEMO_TOML
        .replace(
            "enabled = true\nwindow_s = 30.0",
            "enabled = false\nwindow_s = 30.0",
        )
        .replace(
            "path = \"$TMPDIR/dispwatch-demo\"",
            &format!("path = \"{}\"", dir.path().display()),
        );
    let cfg = Config::parse(&text, "demo-off").unwrap();
    assert!(!cfg.vibration.enabled);
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let daemon = Daemon::start(
        &cfg,
        Parts {
            listener: Some(listener),
            ..Default::default()
        },
    )
    .await
    .unwrap();
    assert!(daemon.modal().is_none());
    let app = dispwatch::api::app(daemon.api().unwrap().clone());
    for uri in ["/api/v1/targets/span-1/spectrum", "/api/v1/modes"] {
        let (s, v) = get(&app, uri).await;
        assert_eq!(s, StatusCode::NOT_FOUND, "{uri}");
        assert_eq!(
            v["error"], "vibration analysis is off: set [vibration] enabled = true",
            "{uri}"
        );
    }
    assert!(!text_has_mode_gauges(&app).await);
    daemon.stop().await;
}

async fn text_has_mode_gauges(app: &axum::Router) -> bool {
    text(app, "/metrics").await.contains("dispwatch_mode_")
}

#[test]
fn vibration_errors_name_the_key_and_line() {
    let base = "[source]\nkind = \"synthetic\"\n\n[[target]]\nname = \"a\"\nroi = [10, 10, 32, 32]\n\n[vibration]\nenabled = true\n";
    let err = |extra: &str| Config::parse(&format!("{base}{extra}"), "v.toml").unwrap_err();
    let e = err("window_s = 5.0\nupdate_s = 1.0\n");
    assert_eq!(e.key(), Some("vibration.window_s"), "{e}");
    assert_eq!(e.line(), Some(10), "{e}");
    assert!(e.to_string().contains("periods of min_frequency_hz"), "{e}");
    let e = err("window_s = 20.0\nupdate_s = 30.0\n");
    assert_eq!(e.key(), Some("vibration.update_s"), "{e}");
    assert_eq!(e.line(), Some(11), "{e}");
    assert!(e.to_string().contains("at most window_s"), "{e}");
    let e = err("window = \"kaiser\"\n");
    assert_eq!(e.key(), Some("vibration.window"), "{e}");
    let e = err("windw_s = 3.0\n");
    assert_eq!(e.key(), Some("vibration.windw_s"), "{e}");
    let ok = Config::parse(&format!("{base}window_s = 20.0\nupdate_s = 1.0\n"), "v").unwrap();
    assert_eq!(ok.vibration.window_s, 20.0);
}

/// The modes also go to the broker, one retained message per target on
/// `<prefix>/<unit>/<target>/modes` (a real Mosquitto on a free port: fails under `CI`
/// without it, prints a skip otherwise).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn modes_are_published_over_mqtt() {
    use rumqttc::{AsyncClient, Event, Incoming, MqttOptions, QoS};
    if !child::require_tool("mosquitto") {
        return;
    }
    let exe = child::tool_path("mosquitto").unwrap();
    let port = child::free_port().port();
    let dir = tempfile::tempdir().unwrap();
    let conf = dir.path().join("mosquitto.conf");
    std::fs::write(
        &conf,
        format!("listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n"),
    )
    .unwrap();
    struct Kill(std::process::Child);
    impl Drop for Kill {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let _broker = Kill(
        std::process::Command::new(exe)
            .arg("-c")
            .arg(&conf)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    );
    let t0 = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(t0.elapsed() < PATIENCE, "mosquitto did not listen");
        std::thread::sleep(Duration::from_millis(20));
    }
    let (client, mut el) = AsyncClient::new(
        MqttOptions::new(format!("vib-sub-{}", std::process::id()), "127.0.0.1", port),
        64,
    );
    client
        .subscribe("site/vib-mqtt/+/modes", QoS::AtLeastOnce)
        .await
        .unwrap();
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let sub = tokio::spawn(async move {
        loop {
            match el.poll().await {
                Ok(Event::Incoming(Incoming::SubAck(_))) => {
                    let _ = tx.send(None);
                }
                Ok(Event::Incoming(Incoming::Publish(p))) => {
                    let _ = tx.send(Some((p.topic.clone(), p.payload.to_vec())));
                }
                Ok(_) => {}
                Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
            }
        }
    });
    assert_eq!(
        tokio::time::timeout(PATIENCE, rx.recv()).await.unwrap(),
        Some(None),
        "no SUBACK"
    );
    let text = format!(
        r#"
unit = "vib-mqtt"
[source]
kind = "synthetic"
width_px = 160
height_px = 120
fps = 30.0
pace = "fast"
amplitude_px = 1.5
frequency_hz = 3.0
noise_sigma = 1.0
[[target]]
name = "a"
roi = [48, 28, 64, 64]
[pipeline]
drop_policy = "block"
[storage]
enabled = false
[vibration]
enabled = true
window_s = 10.0
update_s = 1.0
min_frequency_hz = 1.0
max_frequency_hz = 10.0
[mqtt]
url = "mqtt://127.0.0.1:{port}"
topic_prefix = "site"
retry_initial_s = 0.1
retry_max_s = 0.5
"#
    );
    let cfg = Config::parse(&text, "vib-mqtt.toml").unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let daemon = Daemon::start(
        &cfg,
        Parts {
            listener: Some(listener),
            ..Default::default()
        },
    )
    .await
    .unwrap();
    let t0 = Instant::now();
    let v = loop {
        let m = tokio::time::timeout(PATIENCE, rx.recv())
            .await
            .expect("no modes message")
            .unwrap();
        if let Some((topic, payload)) = m {
            assert_eq!(topic, "site/vib-mqtt/a/modes");
            let v: Value = serde_json::from_slice(&payload).unwrap();
            assert_eq!(v["type"], "modes");
            if v["state"] == "ready" {
                break v;
            }
        }
        assert!(t0.elapsed() < PATIENCE, "no ready modes message");
    };
    assert!(near(&freqs(&v["modes"]), 3.0, 0.005), "{v}");
    assert_eq!(v["unit"], "px");
    daemon.stop().await;
    sub.abort();
}
