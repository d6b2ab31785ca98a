//! A camera that stops is an alarm, end to end: the real binary replays a folder of frames;
//! the folder is emptied (the camera is gone), the source is marked down with the reason, the
//! `source_lost` rule fires and its webhook arrives; the frames come back, the source comes
//! back by itself and the rule resolves, with the daemon running throughout.

#![allow(clippy::unwrap_used)]

mod child;
mod frames;
mod receiver;

use std::net::SocketAddr;
use std::time::Duration;

use child::{free_port, health, spawn};
use dispwatch::config::Config;
use receiver::{Got, Receiver};
use serde_json::Value;

const PATIENCE: Duration = Duration::from_secs(60);

const SCENE: &str = r#"
[source]
kind = "synthetic"
width_px = 160
height_px = 120
amplitude_px = 1.0

[[target]]
name = "a"
roi = [40, 30, 48, 48]
"#;

fn daemon_config(
    folder: &std::path::Path,
    storage: &std::path::Path,
    url: &str,
    listen: SocketAddr,
) -> String {
    format!(
        r#"
[source]
kind = "replay"
path = "{}"
fps = 50.0
pace = "realtime"
loop = true

[[target]]
name = "a"
roi = [40, 30, 48, 48]

[pipeline]
stall_timeout_s = 0.5
retry_initial_s = 0.05
retry_max_s = 0.5

[server]
listen = "{}"

[storage]
path = "{}"

[[alarm]]
id = "camera"
kind = "source_lost"
warning = {{ trigger_s = 0.3 }}
clear_hold_s = 0.3
"#,
        folder.display(),
        listen,
        storage.display()
    ) + &child::webhook_toml(url)
}

fn camera(g: &[Got], phase: &str) -> bool {
    g.iter().any(|g| {
        let j = g.json();
        j["rule"] == "camera" && j["kind"] == "source_lost" && j["phase"] == phase
    })
}

async fn wait_health(listen: SocketAddr, what: &str, pred: impl Fn(&Value) -> bool) -> Value {
    child::wait_health(listen, what, PATIENCE, pred).await
}

#[tokio::test(flavor = "current_thread")]
async fn an_emptied_replay_folder_fires_source_lost_and_resolves_when_frames_return() {
    let rx = Receiver::start(200).await;
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("frames");
    let frames = frames::scene_frames(&Config::parse(SCENE, "scene").unwrap(), 3);
    frames::write_frames(&folder, &frames);
    let cfg = dir.path().join("camera.toml");
    let listen = free_port();
    std::fs::write(
        &cfg,
        daemon_config(&folder, &dir.path().join("state"), &rx.url(), listen),
    )
    .unwrap();
    let mut child = spawn(&[], &cfg);

    wait_health(listen, "tracking", |h| {
        h["ring"]["tracked"].as_u64() > Some(20)
    })
    .await;
    assert!(!camera(&rx.got(), "firing"), "fired while frames flowed");

    // The camera goes away.
    for e in std::fs::read_dir(&folder).unwrap() {
        std::fs::remove_file(e.unwrap().path()).unwrap();
    }
    let h = wait_health(listen, "source down", |h| {
        h["sources"][0]["state"] == "down"
    })
    .await;
    let reason = h["sources"][0]["reason"].as_str().unwrap_or("");
    assert!(reason.contains("frames"), "reason names the cause: {h}");
    assert!(
        rx.wait_for(PATIENCE, |g| camera(g, "firing")).await,
        "no source_lost webhook: {:?}",
        rx.got().iter().map(Got::json).collect::<Vec<_>>()
    );
    let fired = rx
        .got()
        .into_iter()
        .find(|g| camera(std::slice::from_ref(g), "firing"))
        .unwrap()
        .json();
    assert_eq!(fired["level"], "warning", "{fired}");
    assert_eq!(fired["target"], "source", "{fired}");
    assert!(fired["value"].as_f64().unwrap() >= 0.3, "{fired}");
    assert!(child.try_wait().unwrap().is_none(), "the daemon exited");

    // It comes back: the source recovers by itself and the alarm resolves.
    frames::write_frames(&folder, &frames);
    wait_health(listen, "source up", |h| h["sources"][0]["state"] == "up").await;
    assert!(
        rx.wait_for(PATIENCE, |g| camera(g, "resolved")).await,
        "source_lost never resolved"
    );
    let h = health(listen).unwrap();
    assert!(h["sources"][0]["reconnects"].as_u64() >= Some(1), "{h}");

    child.kill().unwrap();
    child.wait().unwrap();
}
