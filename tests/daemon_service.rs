//! The service around the pipeline: systemd notifications over a socket the test binds via
//! the notifier, watchdog fed by the tracker loop (also with the camera down), reload from
//! the config file, shutdown.

#![allow(clippy::unwrap_used)]

use std::os::unix::net::UnixDatagram;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use dispwatch::config::Config;
use dispwatch::daemon::service::{self, Control, ServiceOptions};
use dispwatch::pipeline::notify::Notifier;
use dispwatch::pipeline::Handle;
use tokio::sync::mpsc;

const PATIENCE: Duration = Duration::from_secs(20);

fn demo_fast() -> String {
    dispwatch::config::DEMO_TOML.replace("pace = \"realtime\"", "pace = \"fast\"")
}

/// Receives datagrams until one contains `want`; returns everything received.
fn recv_until(sock: &UnixDatagram, want: &str) -> Vec<String> {
    sock.set_read_timeout(Some(PATIENCE)).unwrap();
    let mut got = Vec::new();
    let mut buf = [0u8; 1024];
    loop {
        let n = sock
            .recv(&mut buf)
            .unwrap_or_else(|e| panic!("no {want} within the patience ({e}); got {got:?}"));
        let m = String::from_utf8_lossy(&buf[..n]).to_string();
        let hit = m.contains(want);
        got.push(m);
        if hit {
            return got;
        }
    }
}

fn bind() -> (tempfile::TempDir, UnixDatagram, Notifier) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&path).unwrap();
    let n = Notifier::new(path.to_str().unwrap()).unwrap();
    (dir, sock, n)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ready_watchdog_and_stopping_are_notified() {
    let (_dir, sock, notifier) = bind();
    let cfg = Config::parse(&demo_fast(), "demo").unwrap();
    let (tx, rx) = mpsc::channel(4);
    let opts = ServiceOptions {
        notifier: Some(notifier),
        watchdog: Some(Duration::from_millis(100)),
        ..Default::default()
    };
    let task = tokio::spawn(service::run(cfg, opts, rx));
    let sock = tokio::task::spawn_blocking(move || {
        let got = recv_until(&sock, "READY=1");
        assert!(got.last().unwrap().contains("STATUS=synthetic"), "{got:?}");
        recv_until(&sock, "WATCHDOG=1");
        recv_until(&sock, "WATCHDOG=1");
        sock
    })
    .await
    .unwrap();
    tx.send(Control::Shutdown).await.unwrap();
    let report = tokio::time::timeout(PATIENCE, task)
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    assert!(report.clean);
    assert!(report.counters.produced > 0);
    tokio::task::spawn_blocking(move || recv_until(&sock, "STOPPING=1"))
        .await
        .unwrap();
}

/// A camera that cannot be opened: READY=1 still comes (the source is marked down), and the
/// watchdog is still fed, so systemd never restarts the daemon for a lost camera.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_down_camera_is_ready_and_keeps_the_watchdog_fed() {
    let (_dir, sock, notifier) = bind();
    let text = r#"
[source]
kind = "v4l2"
device = "/dev/video-does-not-exist"
width_px = 640
height_px = 480
[[target]]
name = "a"
roi = [10, 10, 64, 64]
[pipeline]
retry_initial_s = 0.01
retry_max_s = 0.05
"#;
    let cfg = Config::parse(text, "cam").unwrap();
    let (tx, rx) = mpsc::channel(4);
    let opts = ServiceOptions {
        notifier: Some(notifier),
        watchdog: Some(Duration::from_millis(100)),
        ..Default::default()
    };
    let task = tokio::spawn(service::run(cfg, opts, rx));
    tokio::task::spawn_blocking(move || {
        let got = recv_until(&sock, "READY=1");
        assert!(got.last().unwrap().contains("down"), "{got:?}");
        for _ in 0..3 {
            recv_until(&sock, "WATCHDOG=1");
        }
    })
    .await
    .unwrap();
    tx.send(Control::Shutdown).await.unwrap();
    assert!(
        tokio::time::timeout(PATIENCE, task)
            .await
            .unwrap()
            .unwrap()
            .unwrap()
            .clean
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reload_reads_the_file_again_and_a_bad_file_keeps_the_running_config() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.toml");
    std::fs::write(&path, demo_fast()).unwrap();
    let cfg = Config::load(&path).unwrap();
    let (tx, rx) = mpsc::channel(4);
    let slot: Arc<Mutex<Option<Handle>>> = Arc::default();
    let s2 = slot.clone();
    let opts = ServiceOptions {
        config_path: Some(path.clone()),
        on_start: Some(Box::new(move |h| *s2.lock().unwrap() = Some(h))),
        ..Default::default()
    };
    let task = tokio::spawn(service::run(cfg, opts, rx));
    let h = loop {
        if let Some(h) = slot.lock().unwrap().clone() {
            break h;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    };
    assert_eq!(h.targets(), ["span-1", "span-2", "span-3"]);
    std::fs::write(&path, demo_fast().replace("span-3", "pier")).unwrap();
    tx.send(Control::Reload).await.unwrap();
    let t0 = std::time::Instant::now();
    while h.targets() != ["span-1", "span-2", "pier"] {
        assert!(
            t0.elapsed() < PATIENCE,
            "reload not applied: {:?}",
            h.targets()
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    std::fs::write(&path, "[source]\nkind = 3\n").unwrap();
    tx.send(Control::Reload).await.unwrap();
    tx.send(Control::Shutdown).await.unwrap();
    assert!(
        tokio::time::timeout(PATIENCE, task)
            .await
            .unwrap()
            .unwrap()
            .unwrap()
            .clean
    );
    assert_eq!(h.targets(), ["span-1", "span-2", "pier"]);
}

#[test]
fn status_lines_name_every_target() {
    let cfg = Config::parse(&demo_fast(), "demo").unwrap();
    let h = dispwatch::pipeline::start(&cfg).unwrap();
    let lines = service::target_lines(&h);
    assert_eq!(lines.len(), 3);
    assert!(lines[0].starts_with("span-1"), "{lines:?}");
    h.shutdown_blocking(PATIENCE);
}
