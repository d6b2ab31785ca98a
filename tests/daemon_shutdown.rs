//! A stop under load drains in order: the pipeline stops first, the alarms persist what they
//! could not deliver, the store commits the last tracked frame, and the API closes its
//! stream clients last.

#![allow(clippy::unwrap_used)]

use std::time::Duration;

use dispwatch::config::Config;
use dispwatch::daemon::{Daemon, Parts, Stage};
use futures_util::StreamExt;
use tokio_tungstenite::tungstenite::Message;

const PATIENCE: Duration = Duration::from_secs(20);

/// A port nothing listens on: the webhook is refused, so every transition stays queued.
fn refused_url() -> String {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = l.local_addr().unwrap().port();
    drop(l);
    format!("http://127.0.0.1:{port}/hook")
}

fn config(storage: &std::path::Path) -> Config {
    let text = format!(
        r#"
unit = "stop-test"

[source]
kind = "synthetic"
width_px = 320
height_px = 240
fps = 400.0
pace = "fast"
amplitude_px = 2.0
frequency_hz = 5.0
seed = 5

[[target]]
name = "a"
roi = [60, 60, 64, 64]

[[target]]
name = "b"
roi = [180, 100, 64, 64]

[pipeline]
drop_policy = "block"
shutdown_deadline_s = 10.0

[storage]
path = "{}"
batch_ms = 50

[[alarm]]
id = "moving"
kind = "abs"
target = "a"
warning = {{ trigger_px = 0.5, clear_px = 0.3 }}
fire_hold_s = 0.01
clear_hold_s = 0.01

[[webhook]]
name = "ops"
url = "{}"
timeout_s = 0.5

[outbox]
initial_s = 0.05
max_s = 0.2
"#,
        storage.display(),
        refused_url()
    );
    Config::parse(&text, "stop-test.toml").unwrap()
}

async fn poll(what: &str, mut ok: impl FnMut() -> bool) {
    let t0 = std::time::Instant::now();
    while !ok() {
        assert!(t0.elapsed() < PATIENCE, "{what} did not happen in time");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stop_under_load_drains_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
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
    let store = daemon.store().cloned().expect("the store runs");
    let alarms = daemon.alarms().cloned().expect("the alarms run");
    let pipeline = daemon.pipeline().clone();

    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/stream"))
        .await
        .unwrap();
    let first = tokio::time::timeout(PATIENCE, ws.next()).await.unwrap();
    assert!(matches!(first, Some(Ok(Message::Text(_)))), "{first:?}");

    // Under load: frames flow as fast as the tracker takes them, alarms have fired and sit
    // undelivered in the outbox (the receiver refuses), samples have been committed.
    poll("an alarm transition", || alarms.status().firing > 0).await;
    poll("a commit", || store.stats().samples_written > 0).await;
    let before = pipeline.counters().tracked;

    let report = daemon.stop().await;
    assert_eq!(
        report.stopped,
        [Stage::Pipeline, Stage::Alarms, Stage::Store, Stage::Api],
        "{report:?}"
    );
    assert!(report.late.is_empty(), "{report:?}");
    assert!(report.pipeline.clean);
    assert!(
        report.pipeline.counters.tracked > before,
        "load went on until the stop"
    );

    // Samples: every one the tracker produced up to the last frame is on disk.
    let stats = store.stats();
    assert_eq!(stats.backlog_samples, 0, "{stats:?}");
    assert_eq!(
        stats.dropped_lagged_batches + stats.dropped_channel_batches,
        0,
        "{stats:?}"
    );
    let last_frame = pipeline.latest().borrow().as_ref().unwrap().frame_index as i64;
    let db = rusqlite::Connection::open(dir.path().join("history.sqlite")).unwrap();
    let (rows, max_frame): (i64, i64) = db
        .query_row("SELECT count(*), max(frame) FROM samples", [], |r| {
            Ok((r.get(0)?, r.get(1)?))
        })
        .unwrap();
    assert_eq!(rows as u64, stats.samples_written);
    assert_eq!(
        max_frame, last_frame,
        "the last tracked frame was committed"
    );

    // The outbox: what the refused receiver did not take is persisted for the next start.
    let outbox = rusqlite::Connection::open(dir.path().join("alarms.sqlite")).unwrap();
    let queued: i64 = outbox
        .query_row(
            "SELECT count(*) FROM outbox WHERE sink = 'webhook:ops'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert!(queued > 0, "undelivered transitions are kept on disk");

    // The client: its stream ends (after the samples it was owed) and the connection closes.
    // Which close code it gets when the stream ends is the stream endpoint's business.
    let mut closed = false;
    while let Ok(m) = tokio::time::timeout(PATIENCE, ws.next()).await {
        match m {
            Some(Ok(Message::Close(_))) | None | Some(Err(_)) => {
                closed = true;
                break;
            }
            Some(Ok(_)) => continue,
        }
    }
    assert!(closed, "the stream client was not closed");
}
