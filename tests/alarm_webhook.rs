//! The real binary end to end: a synthetic scene whose sine crosses a low threshold fires
//! and resolves alarms; the webhook receiver answers 500, so transitions pile up in the
//! outbox; the daemon is killed (SIGKILL) and started again with the receiver answering
//! 200: every transition recorded before the kill arrives, each exactly once.

#![allow(clippy::unwrap_used)]

mod child;
mod config_toml;
mod receiver;

use std::collections::HashMap;
use std::path::Path;
use std::time::{Duration, Instant};

use config_toml::ConfigToml;
use receiver::Receiver;

const PATIENCE: Duration = Duration::from_secs(60);

fn config(url: &str, storage: &Path) -> String {
    // The 1 mm sine passes 0.5 mm twice a second: a firing and a resolve each time.
    ConfigToml::synthetic(320, 240)
        .top("unit", "it-unit")
        .realtime(30.0)
        .sine(2.0, 1.0)
        .source("direction_deg", 90.0)
        .source("noise_sigma", 1.0)
        .source("seed", 3)
        .mm_per_px(0.5)
        .target("span-1", [100, 80, 64, 64])
        .listen("127.0.0.1:0")
        .storage(storage)
        .raw(
            r#"
[[alarm]]
id = "deflection"
kind = "abs"
target = "span-1"
warning = { trigger_mm = 0.5, clear_mm = 0.3 }
fire_hold_s = 0.05
clear_hold_s = 0.05
"#,
        )
        .raw(&WEBHOOK.replace("{url}", url))
        .text()
}

/// The webhook, signed, and a fast-retrying outbox.
const WEBHOOK: &str = r#"
[[webhook]]
name = "ops"
url = "{url}"
timeout_s = 1.0
secret = "it-secret"

[outbox]
initial_s = 0.05
max_s = 0.2
"#;

/// Idempotency keys waiting in the outbox file.
fn outbox_keys(storage: &Path) -> Vec<String> {
    let path = storage.join("alarms.sqlite");
    if !path.exists() {
        return Vec::new();
    }
    let Ok(db) =
        rusqlite::Connection::open_with_flags(&path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
    else {
        return Vec::new();
    };
    let Ok(mut st) =
        db.prepare("SELECT idempotency_key FROM outbox WHERE sink = 'webhook:ops' ORDER BY id")
    else {
        return Vec::new();
    };
    st.query_map([], |r| r.get::<_, String>(0))
        .map(|rows| rows.filter_map(Result::ok).collect())
        .unwrap_or_default()
}

fn accepted_keys(rx: &Receiver) -> HashMap<String, usize> {
    let mut n = HashMap::new();
    for g in rx.accepted() {
        *n.entry(g.json()["idempotency_key"].as_str().unwrap().to_string())
            .or_insert(0) += 1;
    }
    n
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn undelivered_alerts_survive_sigkill_and_arrive_once_after_restart() {
    let rx = Receiver::start(500).await;
    let dir = tempfile::tempdir().unwrap();
    let storage = dir.path().join("state");
    let cfg = dir.path().join("it.toml");
    std::fs::write(&cfg, config(&rx.url(), &storage)).unwrap();

    let mut child = child::spawn(&[], &cfg);
    let t0 = Instant::now();
    // Transitions committed and at least one delivery tried (and refused with 500).
    while outbox_keys(&storage).len() < 4 || rx.got().is_empty() {
        assert!(t0.elapsed() < PATIENCE, "no transitions in the outbox");
        assert!(child.try_wait().unwrap().is_none(), "the daemon exited");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    child.kill().unwrap(); // SIGKILL: no shutdown code runs
    child.wait().unwrap();
    let before = outbox_keys(&storage);
    assert!(before.len() >= 4, "{before:?}");
    assert!(rx.accepted().is_empty());

    rx.set(200);
    let mut child = child::spawn(&[], &cfg);
    let t0 = Instant::now();
    loop {
        let got = accepted_keys(&rx);
        if before.iter().all(|k| got.contains_key(k)) {
            break;
        }
        assert!(
            t0.elapsed() < PATIENCE,
            "not all delivered: {before:?} vs {got:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // Room for duplicates to show up, if there were any.
    tokio::time::sleep(Duration::from_millis(500)).await;
    child.kill().unwrap();
    child.wait().unwrap();

    let got = accepted_keys(&rx);
    for k in &before {
        assert_eq!(got[k], 1, "{k} delivered {} times", got[k]);
    }
    // Before-kill transitions were delivered in their order.
    let order: Vec<String> = rx
        .accepted()
        .iter()
        .map(|g| g.json()["idempotency_key"].as_str().unwrap().to_string())
        .filter(|k| before.contains(k))
        .collect();
    assert_eq!(order, before);
    // Every payload is a full transition, signed.
    let g = &rx.accepted()[0];
    let j = g.json();
    assert_eq!(j["unit_name"], "it-unit");
    assert_eq!(j["target"], "span-1");
    assert_eq!(j["rule"], "deflection");
    assert_eq!(j["unit"], "mm");
    assert!(j["at_ms"].as_i64().unwrap() >= j["since_ms"].as_i64().unwrap());
    assert!(g
        .header("x-dispwatch-signature")
        .unwrap()
        .starts_with("sha256="));
}
