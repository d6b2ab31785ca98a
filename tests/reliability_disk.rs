//! A full disk, made real with a file-size limit (RLIMIT_FSIZE through `prlimit`) on the
//! real binary: the history store turns degraded with the reason, the stream and the alarm
//! webhooks go on, and when the limit is lifted (`prlimit --pid`) writing resumes by itself
//! with nothing already written lost.

#![allow(clippy::unwrap_used)]

mod child;
mod receiver;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use child::{free_port, health, spawn};
use receiver::Receiver;
use rusqlite::{Connection, OpenFlags};
use serde_json::Value;

const PATIENCE: Duration = Duration::from_secs(60);
/// Bytes any one file of the daemon may grow to while the "disk" is full.
const LIMIT_BYTES: u64 = 400 * 1024;

fn config(url: &str, storage: &Path, listen: std::net::SocketAddr) -> String {
    format!(
        r#"
[source]
kind = "synthetic"
width_px = 320
height_px = 240
fps = 300.0
pace = "realtime"
amplitude_px = 2.0
frequency_hz = 2.0
direction_deg = 90.0
seed = 9

[scale]
mm_per_px = 0.5

[[target]]
name = "a"
roi = [40, 40, 64, 64]

[[target]]
name = "b"
roi = [180, 120, 64, 64]

[pipeline]
drop_policy = "block"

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

async fn wait_health(
    addr: std::net::SocketAddr,
    what: &str,
    pred: impl Fn(&Value) -> bool,
) -> Value {
    child::wait_health(addr, what, PATIENCE, pred).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_degrades_storage_only_and_recovers_by_itself() {
    if !child::require_tool("prlimit") {
        return;
    }
    let rx = Receiver::start(200).await;
    let dir = tempfile::tempdir().unwrap();
    let storage = dir.path().join("state");
    let cfg = dir.path().join("disk.toml");
    let listen = free_port();
    std::fs::write(&cfg, config(&rx.url(), &storage, listen)).unwrap();

    // Soft limit only (hard unlimited), so lifting it needs no privilege.
    let fsize = format!("--fsize={LIMIT_BYTES}:unlimited");
    let mut child = spawn(&["prlimit", &fsize, "--"], &cfg);
    let pid = child.id().to_string();

    // The history file hits the limit: degraded, with the reason.
    let h = wait_health(listen, "degraded", |h| h["storage"]["state"] == "degraded").await;
    assert!(
        child.try_wait().unwrap().is_none(),
        "the daemon died at the limit"
    );
    let reason = h["storage"]["reason"].as_str().unwrap_or("").to_lowercase();
    assert!(!reason.is_empty(), "{h}");
    let written_at_full = h["storage"]["samples_written"].as_u64().unwrap();
    assert!(written_at_full > 0, "{h}");
    assert_eq!(h["status"], "degraded", "health tells: {h}");

    // While the disk is full, tracking and alarm delivery go on. (Storage may come back for
    // a moment when SQLite checkpoints its log below the limit, and fail again.)
    let tracked0 = h["ring"]["tracked"].as_u64().unwrap();
    let alerts0 = rx.accepted().len();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let h = health(listen).unwrap();
    assert!(
        h["ring"]["tracked"].as_u64().unwrap() > tracked0 + 100,
        "tracking stalled: {h}"
    );
    assert!(
        rx.wait_for(PATIENCE, |g| g.len() > alerts0 + 2).await,
        "no alarm delivered while the disk was full"
    );

    // Room again: writing resumes by itself and the backlog drains.
    let ok = Command::new("prlimit")
        .args(["--pid", &pid, "--fsize=unlimited"])
        .status()
        .unwrap();
    assert!(ok.success());
    let h = wait_health(listen, "recovered", |h| {
        h["storage"]["state"] == "ok"
            && h["storage"]["backlog_samples"] == 0
            && h["alarms"]["outbox"]["state"] == "disk"
            && h["status"] == "ok"
    })
    .await;
    assert!(
        h["storage"]["samples_written"].as_u64().unwrap() > written_at_full,
        "{h}"
    );
    assert_eq!(h["storage"]["dropped_samples"], 0, "{h}");
    child.kill().unwrap();
    child.wait().unwrap();

    // Nothing written before or during the full disk is lost, and the file is sound.
    let db = Connection::open_with_flags(
        storage.join("history.sqlite"),
        OpenFlags::SQLITE_OPEN_READ_ONLY,
    )
    .unwrap();
    let check: String = db
        .query_row("PRAGMA integrity_check", [], |r| r.get(0))
        .unwrap();
    assert_eq!(check, "ok");
    let (n, lo, hi): (i64, i64, i64) = db
        .query_row(
            "SELECT COUNT(*), MIN(frame), MAX(frame) FROM samples \
             WHERE target = (SELECT MIN(target) FROM samples)",
            [],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
        )
        .unwrap();
    assert_eq!(n, hi - lo + 1, "gaps in frames {lo}..={hi}: {n} rows");
    assert!(
        (2 * n) as u64 >= written_at_full,
        "{n} rows per target < {written_at_full}/2"
    );
}
