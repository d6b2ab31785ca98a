//! Alarm state across a crash (issue #21, item 3): a level firing before a SIGKILL goes on
//! firing after the restart (no second `firing` for it), and when the condition is gone
//! after a restart the old firing gets its `resolved` (same fingerprint).

#![allow(clippy::unwrap_used)]

mod child;
mod receiver;

use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use child::{free_port, spawn};
use receiver::Receiver;

const PATIENCE: Duration = Duration::from_secs(90);

/// A 1 mm sine (2 px at 0.5 mm/px) against a 0.5 mm trigger: it fires once, then the long
/// clear hold keeps it firing. `amplitude_px = 0` makes the condition go away.
fn config(url: &str, storage: &Path, listen: SocketAddr, amplitude_px: f64) -> String {
    format!(
        r#"
[source]
kind = "synthetic"
width_px = 320
height_px = 240
fps = 50.0
pace = "realtime"
amplitude_px = {amplitude_px:.1}
frequency_hz = 1.0
direction_deg = 90.0
seed = 3

[scale]
mm_per_px = 0.5

[[target]]
name = "a"
roi = [40, 40, 64, 64]

[server]
listen = "{listen}"

[storage]
path = "{}"

[[alarm]]
id = "deflection"
kind = "abs"
target = "a"
warning = {{ trigger_mm = 0.5, clear_mm = 0.3 }}
fire_hold_s = 0.02
clear_hold_s = 1.0
"#,
        storage.display()
    ) + &child::webhook_toml(url)
}

/// Every transition the receiver accepted, as (phase, fingerprint, idempotency key).
fn accepted(rx: &Receiver) -> Vec<(String, String, String)> {
    let mut out = Vec::new();
    for g in rx.accepted() {
        let v = g.json();
        let list = match v.get("transitions") {
            Some(serde_json::Value::Array(a)) => a.clone(),
            _ => vec![v.clone()],
        };
        for t in list {
            out.push((
                t["phase"].as_str().unwrap_or("?").to_string(),
                t["fingerprint"].as_str().unwrap_or("?").to_string(),
                t["idempotency_key"].as_str().unwrap_or("?").to_string(),
            ));
        }
    }
    out
}

/// Distinct transitions of `phase` the receiver accepted: delivery is at least once, so a
/// kill between the receiver's 200 and the outbox's record of it redelivers the same
/// transition (same idempotency key) after the restart, which is not a second firing.
fn count(rx: &Receiver, phase: &str) -> usize {
    accepted(rx)
        .iter()
        .filter(|t| t.0 == phase)
        .map(|t| t.2.clone())
        .collect::<std::collections::HashSet<_>>()
        .len()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_firing_level_survives_sigkill_and_is_resolved_once_the_condition_is_gone() {
    let rx = Receiver::start(200).await;
    let dir = tempfile::tempdir().unwrap();
    let storage = dir.path().join("state");
    let cfg = dir.path().join("alarm.toml");
    let listen = free_port();
    std::fs::write(&cfg, config(&rx.url(), &storage, listen, 2.0)).unwrap();

    // Run 1: the level fires and the firing is delivered; then SIGKILL.
    let mut first = spawn(&[], &cfg);
    let fired = rx.wait_for(PATIENCE, |_| count(&rx, "firing") >= 1).await;
    assert!(fired, "never fired: {:?}", accepted(&rx));
    first.kill().unwrap();
    first.wait().unwrap();
    let before = accepted(&rx);
    assert_eq!(count(&rx, "firing"), 1, "{before:?}");
    assert_eq!(count(&rx, "resolved"), 0, "{before:?}");
    let fingerprint = before[0].1.clone();

    // Run 2, same condition: the level is firing (health says so) and no second firing
    // is sent while it runs for a few seconds of frames.
    let mut second = spawn(&[], &cfg);
    let h = child::wait_health(listen, "tracking after the restart", PATIENCE, |h| {
        h["ring"]["tracked"].as_u64() >= Some(150)
    })
    .await;
    let firing_now = h["alarms"]["firing"].as_u64();
    second.kill().unwrap();
    second.wait().unwrap();
    let after = accepted(&rx);
    assert_eq!(
        firing_now,
        Some(1),
        "the level is not firing after the restart: {h}"
    );
    assert_eq!(
        count(&rx, "firing"),
        1,
        "a second firing after the restart: {after:?}"
    );

    // Run 3, condition gone (no motion): the old firing gets its resolved.
    std::fs::write(&cfg, config(&rx.url(), &storage, listen, 0.0)).unwrap();
    let mut third = spawn(&[], &cfg);
    let resolved = rx.wait_for(PATIENCE, |_| count(&rx, "resolved") >= 1).await;
    third.kill().unwrap();
    third.wait().unwrap();
    let all = accepted(&rx);
    assert!(resolved, "the old firing was never resolved: {all:?}");
    assert_eq!(count(&rx, "firing"), 1, "{all:?}");
    let r = all.iter().find(|t| t.0 == "resolved").unwrap();
    assert_eq!(r.1, fingerprint, "resolved for another level: {all:?}");
    assert!(r.2.starts_with(&fingerprint), "{all:?}");
}
