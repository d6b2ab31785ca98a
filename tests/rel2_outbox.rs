//! Alarms across a full disk and a crash (issue #21, item 2): the disk is full (a file-size
//! limit through `prlimit`) and the webhook receiver answers 500, so transitions go to the
//! outbox's memory; space returns while the receiver still fails, and the outbox must put
//! them on disk at once (state `disk` again); then SIGKILL, a restart, the receiver healthy:
//! every transition of the first run arrives.

#![allow(clippy::unwrap_used)]

mod child;
mod receiver;

use std::collections::BTreeSet;

use std::net::SocketAddr;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use child::{free_port, health, spawn};
use receiver::Receiver;

const PATIENCE: Duration = Duration::from_secs(90);
/// Bytes any one file may grow to while the "disk" is full: the outbox's log passes it
/// after a dozen transitions.
const LIMIT_BYTES: u64 = 64 * 1024;

fn config(url: &str, storage: &Path, listen: SocketAddr) -> String {
    format!(
        r#"
[source]
kind = "synthetic"
width_px = 320
height_px = 240
fps = 100.0
pace = "realtime"
amplitude_px = 2.0
frequency_hz = 2.0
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
batch_ms = 50
retry_s = 0.2
"#,
        storage.display()
    ) + &child::fast_alarm_toml("a", url)
}

fn transitions_total(addr: SocketAddr) -> Option<u64> {
    let m = child::get(addr, "/metrics")?;
    m.lines()
        .find(|l| l.starts_with("dispwatch_alarm_transitions_total"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_millis() as i64
}

/// Idempotency keys of `transitions` in every body the receiver accepted whose transition
/// happened before `before_ms`.
fn accepted_keys(rx: &Receiver, before_ms: i64) -> BTreeSet<String> {
    let mut keys = BTreeSet::new();
    for g in rx.accepted() {
        let v = g.json();
        let list = match v.get("transitions") {
            Some(serde_json::Value::Array(a)) => a.clone(),
            _ => vec![v.clone()],
        };
        for t in list {
            if t["at_ms"].as_i64().is_some_and(|at| at < before_ms) {
                if let Some(k) = t["idempotency_key"].as_str() {
                    keys.insert(k.to_string());
                }
            }
        }
    }
    keys
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn memory_entries_reach_disk_before_a_crash_and_are_all_delivered() {
    if Command::new("prlimit").arg("--version").output().is_err() {
        assert!(
            std::env::var_os("CI").is_none(),
            "prlimit (util-linux) is required under CI"
        );
        eprintln!("skipped: prlimit (util-linux) is not installed");
        return;
    }
    let rx = Receiver::start(500).await;
    let dir = tempfile::tempdir().unwrap();
    let storage = dir.path().join("state");
    let cfg = dir.path().join("outbox.toml");
    let listen = free_port();
    std::fs::write(&cfg, config(&rx.url(), &storage, listen)).unwrap();

    let fsize = format!("--fsize={LIMIT_BYTES}:unlimited");
    let mut first = spawn(&["prlimit", &fsize, "--"], &cfg);
    let pid = first.id().to_string();

    // The outbox's file refuses writes: transitions go to memory.
    let h = child::wait_health(listen, "outbox in memory", PATIENCE, |h| {
        h["alarms"]["outbox"]["state"] == "memory"
            && h["alarms"]["outbox"]["write_errors"].as_u64() >= Some(3)
    })
    .await;
    assert!(
        first.try_wait().unwrap().is_none(),
        "died at the limit: {h}"
    );

    // Space returns; the receiver still answers 500. The outbox must be on disk again, and
    // health must say so, without a single delivery.
    let ok = Command::new("prlimit")
        .args(["--pid", &pid, "--fsize=unlimited"])
        .status()
        .unwrap();
    assert!(ok.success());
    let h = child::wait_health(
        listen,
        "outbox back on disk while the receiver fails",
        PATIENCE,
        |h| h["alarms"]["outbox"]["state"] == "disk",
    )
    .await;
    assert!(rx.accepted().is_empty(), "nothing was delivered yet: {h}");

    // Crash.
    let made = transitions_total(listen).unwrap();
    first.kill().unwrap();
    first.wait().unwrap();
    let killed_ms = now_ms();
    assert!(made >= 3, "only {made} transitions before the crash");

    // Restart with a healthy receiver: every transition of the first run arrives.
    rx.set(200);
    let mut second = spawn(&[], &cfg);
    let delivered = rx
        .wait_for(PATIENCE, |_| {
            accepted_keys(&rx, killed_ms).len() as u64 >= made
        })
        .await;
    let got = accepted_keys(&rx, killed_ms);
    let h = health(listen);
    second.kill().unwrap();
    second.wait().unwrap();
    assert!(
        delivered,
        "{} of {made} transitions of the first run delivered after the restart: {got:?}, {h:?}",
        got.len()
    );
}
