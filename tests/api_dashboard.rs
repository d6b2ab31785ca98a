//! The dashboard in a real headless Chromium (Debian's `chromium`): the page loads, the
//! plots receive samples over the WebSocket (the page writes its sample count into
//! `#sample-count`), and a screenshot is taken (`$CARGO_TARGET_TMPDIR/dashboard.png`).
//! Needs `chromium`: without it the test fails when `CI` is set and prints
//! `SKIPPED: <test> needs chromium` otherwise (see `child::require_tool`).

#![allow(clippy::unwrap_used)]

mod api_server;
mod child;
mod config_toml;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use api_server::ApiServer;
use config_toml::ConfigToml;
use dispwatch::api::ApiState;
use dispwatch::config::Config;
use dispwatch::pipeline;

const CHROMIUM: &str = "chromium";
const TOKEN: &str = "dash-token";
/// Each browser run is killed after this long.
const BROWSER_LIMIT: Duration = Duration::from_secs(25);

/// Runs Chromium headless with `extra` on `url`; returns its standard output.
fn chromium(url: &str, extra: &[&str]) -> String {
    let profile = tempfile::tempdir().unwrap();
    let mut child = Command::new(CHROMIUM)
        .args(child::CHROMIUM_FLAGS)
        .args(["--window-size=1280,900", "--virtual-time-budget=4000"])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .args(extra)
        .arg(url)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if t0.elapsed() > BROWSER_LIMIT {
            let _ = child.kill();
            panic!("chromium did not finish within {BROWSER_LIMIT:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().unwrap();
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The text of the element with `id` in a dumped DOM.
fn element_text<'a>(dom: &'a str, id: &str) -> Option<&'a str> {
    let open = format!("id=\"{id}\"");
    let rest = &dom[dom.find(&open)? + open.len()..];
    let rest = &rest[rest.find('>')? + 1..];
    Some(&rest[..rest.find('<')?])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_plots_live_samples_in_chromium() {
    if !child::require_tool(CHROMIUM) {
        return;
    }
    let text = ConfigToml::synthetic(640, 360)
        .realtime(60.0)
        .sine(3.0, 1.0)
        .mm_per_px(0.5)
        .target("span-1", [80, 120, 96, 96])
        .target("span-2", [320, 120, 96, 96])
        .set("server", "token", TOKEN)
        .text();
    let cfg = Config::parse(&text, "dashboard").unwrap();
    let handle = pipeline::start(&cfg).unwrap();
    let state = ApiState::new(
        handle.clone(),
        &cfg.server,
        cfg.server.load_token().unwrap(),
    );
    let server = ApiServer::start(state).await;
    let addr = server.addr;
    let url = format!("http://{addr}/?token={TOKEN}");

    let dom = tokio::task::spawn_blocking({
        let url = url.clone();
        move || chromium(&url, &["--dump-dom"])
    })
    .await
    .unwrap();
    assert_eq!(
        element_text(&dom, "ws-state"),
        Some("live"),
        "stream connected"
    );
    let samples: u64 = element_text(&dom, "sample-count").unwrap().parse().unwrap();
    assert!(samples > 0, "the plots received samples");
    assert!(dom.contains("<canvas"), "a plot per target");
    assert!(element_text(&dom, "health-status").is_some_and(|s| s != "?" && s != "unreachable"));

    let shot = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard.png");
    let _ = std::fs::remove_file(&shot);
    let arg = format!("--screenshot={}", shot.display());
    tokio::task::spawn_blocking(move || chromium(&url, &[&arg]))
        .await
        .unwrap();
    let img = image::open(&shot).unwrap();
    assert_eq!((img.width(), img.height()), (1280, 900));
    eprintln!(
        "{samples} samples plotted; screenshot at {}",
        shot.display()
    );

    server.stop(Duration::from_secs(5)).await;
    handle.shutdown(Duration::from_secs(5)).await;
}
