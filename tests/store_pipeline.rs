//! The store on a real pipeline: a full disk (simulated with `PRAGMA max_page_count`, which
//! also binds root) degrades the store while the stream keeps flowing, and writing resumes by
//! itself with nothing lost; the API then serves history from the store and shows its state.

#![allow(clippy::unwrap_used)]

mod config_toml;

use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::{Request, StatusCode};
use config_toml::ConfigToml;
use dispwatch::api::{self, ApiState};
use dispwatch::config::Config;
use dispwatch::pipeline::{self, StreamItem};
use dispwatch::store::{self, StoreOptions, StoreState, HISTORY_FILE};
use serde_json::Value;
use tower::ServiceExt;

/// Two targets at 120 frames/s, every frame tracked.
fn scene() -> Config {
    let text = ConfigToml::synthetic(320, 240)
        .realtime(120.0)
        .mm_per_px(0.5)
        .target("span-1", [40, 60, 48, 48])
        .target("span-2", [160, 60, 48, 48])
        .set("pipeline", "drop_policy", "block")
        .text();
    Config::parse(&text, "test").unwrap()
}

fn wait_until(what: &str, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < Duration::from_secs(30), "timed out: {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_degrades_the_store_not_the_stream_and_writing_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = scene();
    let handle = pipeline::start(&cfg).unwrap();
    let mut o = StoreOptions::new(dir.path().join(HISTORY_FILE));
    o.retry = Duration::from_millis(50);
    let st = store::start_with_pipeline(o, &handle).unwrap();
    let st2 = st.clone();
    tokio::task::spawn_blocking(move || {
        wait_until("first commit", || st2.stats().samples_written > 0);
        // Cap the file at its size now: the next pages cannot be had.
        let pages: i64 = rusqlite::Connection::open(st2.path())
            .unwrap()
            .query_row("PRAGMA page_count", [], |r| r.get(0))
            .unwrap();
        st2.set_page_limit(Some(pages as u64));
        wait_until("degraded", || st2.state() == StoreState::Degraded);
    })
    .await
    .unwrap();
    let stats = st.stats();
    assert!(
        stats.reason.as_deref().unwrap().contains("full"),
        "{stats:?}"
    );

    // Meanwhile the stream goes on: new batches arrive while the store is degraded.
    let mut sub = handle.subscribe();
    let mut got = 0;
    let t0 = Instant::now();
    while got < 20 {
        assert!(t0.elapsed() < Duration::from_secs(10), "stream stalled");
        if let Some(StreamItem::Batch(_)) = sub.recv().await {
            got += 1;
        }
    }
    let app = api::app(ApiState::new(handle.clone(), &cfg.server, None).with_store(st.clone()));
    let (code, health) = get(&app, "/api/v1/health").await;
    assert_eq!(code, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(health["status"], "degraded");
    assert_eq!(health["storage"]["state"], "degraded");
    assert!(health["storage"]["backlog_samples"].as_u64().unwrap() > 0);
    let (_, metrics) = get_text(&app, "/metrics").await;
    assert!(metrics.contains("dispwatch_store_up 0"), "{metrics}");

    // Room again: the backlog goes in by itself.
    st.set_page_limit(None);
    let st2 = st.clone();
    tokio::task::spawn_blocking(move || {
        wait_until("recovered", || {
            st2.state() == StoreState::Ok && st2.stats().backlog_samples < 100
        });
    })
    .await
    .unwrap();
    handle.shutdown(Duration::from_secs(5)).await;
    let st2 = st.clone();
    tokio::task::spawn_blocking(move || assert!(st2.flush_blocking(Duration::from_secs(10))))
        .await
        .unwrap();
    let s = st.stats();
    assert_eq!(s.dropped_backlog_samples, 0);
    assert_eq!(s.dropped_channel_batches + s.dropped_lagged_batches, 0);

    // Nothing lost: frames are contiguous per target from the first stored one.
    let c = rusqlite::Connection::open(st.path()).unwrap();
    for target in [1i64, 2] {
        let mut q = c
            .prepare("SELECT frame FROM samples WHERE target = ?1 ORDER BY t_ms, frame")
            .unwrap();
        let frames: Vec<i64> = q
            .query_map([target], |r| r.get(0))
            .unwrap()
            .map(Result::unwrap)
            .collect();
        assert!(frames.len() as u64 * 2 >= s.samples_written);
        assert!(
            frames.windows(2).all(|w| w[1] == w[0] + 1),
            "gap in target {target}"
        );
    }

    // History now comes from the store (raw: the range is short).
    let (code, h) = get(&app, "/api/v1/targets/span-1/history?max_points=100").await;
    assert_eq!(code, StatusCode::OK);
    assert_eq!(h["source"], "store");
    assert_eq!(h["resolution"], "raw");
    let n = h["count"].as_u64().unwrap();
    assert!((4..=100).contains(&n), "{n}");
    assert!(h["points"][0]["dy_mm"].is_number());
    let (_, health) = get(&app, "/api/v1/health").await;
    assert_eq!(health["storage"]["state"], "ok");
    assert!(st.close(Duration::from_secs(10)));
}

async fn get_text(app: &axum::Router, uri: &str) -> (StatusCode, String) {
    let resp = app
        .clone()
        .oneshot(Request::get(uri).body(Body::empty()).unwrap())
        .await
        .unwrap();
    let code = resp.status();
    let body = axum::body::to_bytes(resp.into_body(), 1 << 24)
        .await
        .unwrap();
    (code, String::from_utf8_lossy(&body).into_owned())
}

async fn get(app: &axum::Router, uri: &str) -> (StatusCode, Value) {
    let (code, text) = get_text(app, uri).await;
    (code, serde_json::from_str(&text).unwrap())
}
