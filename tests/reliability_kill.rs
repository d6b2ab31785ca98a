//! Kill and restart, many times: the real binary writes history at 2,000 samples/s and
//! delivers alarms to a receiver that fails half the rounds; each round ends in SIGKILL at
//! an arbitrary moment. After every kill the history database opens, passes
//! `integrity_check`, keeps every earlier round, and lost at most the last unflushed batch;
//! after the last round every alarm transition that was ever committed arrives.

#![allow(clippy::unwrap_used)]

mod child;
mod config_toml;
mod receiver;

use std::collections::{BTreeSet, HashMap};
use std::net::SocketAddr;
use std::path::Path;
use std::time::{Duration, Instant};

use child::{free_port, spawn, tracked};
use config_toml::ConfigToml;
use receiver::Receiver;
use rusqlite::{Connection, OpenFlags};

const PATIENCE: Duration = Duration::from_secs(60);
const ROUNDS: usize = 8;
const FPS: f64 = 500.0;
const TARGETS: usize = 4;
const BATCH_MS: f64 = 100.0;

fn config(url: &str, storage: &Path, listen: SocketAddr) -> String {
    let mut c = ConfigToml::synthetic(320, 280)
        .top("unit", "kill-unit")
        .realtime(FPS)
        .sine(2.0, 2.0)
        .source("direction_deg", 90.0)
        .source("noise_sigma", 1.0)
        .source("seed", 5)
        .mm_per_px(0.5);
    for i in 0..TARGETS as u32 {
        c = c.target(
            &format!("t{i}"),
            [40 + 140 * (i % 2), 40 + 120 * (i / 2), 64, 64],
        );
    }
    // Block: every frame is tracked, so every frame index must be in the history. The 1 mm
    // sine passes 0.5 mm four times a second: a firing and a resolve each time.
    c.set("pipeline", "drop_policy", "block")
        .listen(listen)
        .storage(storage)
        .set("storage", "batch_ms", BATCH_MS as u64)
        .raw(&child::fast_alarm_toml("t0", url))
        .text()
}

fn open_ro(path: &Path) -> Connection {
    Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_ONLY).unwrap()
}

/// Per run: (rows, distinct frames, first frame, last frame), checking that every target
/// has the same frames and that they are contiguous.
fn runs(db: &Connection) -> Vec<(i64, u64)> {
    let mut st = db
        .prepare(
            "SELECT run, target, COUNT(*), MIN(frame), MAX(frame) FROM samples \
             GROUP BY run, target ORDER BY run, target",
        )
        .unwrap();
    let rows: Vec<(i64, i64, i64, i64, i64)> = st
        .query_map([], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?))
        })
        .unwrap()
        .map(Result::unwrap)
        .collect();
    let mut per_run: HashMap<i64, Vec<(i64, i64, i64)>> = HashMap::new();
    for (run, _target, n, lo, hi) in rows {
        assert_eq!(
            n,
            hi - lo + 1,
            "run {run}: frames {lo}..={hi} have gaps ({n} rows)"
        );
        per_run.entry(run).or_default().push((n, lo, hi));
    }
    let mut out: Vec<(i64, u64)> = per_run
        .into_iter()
        .map(|(run, t)| {
            assert_eq!(t.len(), TARGETS, "run {run}: targets {t:?}");
            assert!(
                t.windows(2).all(|w| w[0] == w[1]),
                "run {run}: targets disagree {t:?}"
            );
            (run, t[0].0 as u64)
        })
        .collect();
    out.sort();
    out
}

fn outbox_keys(storage: &Path) -> Vec<String> {
    let db = open_ro(&storage.join("alarms.sqlite"));
    let mut st = db
        .prepare("SELECT idempotency_key FROM outbox WHERE sink = 'webhook:ops' ORDER BY id")
        .unwrap();
    st.query_map([], |r| r.get::<_, String>(0))
        .unwrap()
        .map(Result::unwrap)
        .collect()
}

fn stored_transition_keys(db: &Connection) -> BTreeSet<String> {
    let mut st = db
        .prepare("SELECT idempotency_key FROM transitions")
        .unwrap();
    st.query_map([], |r| r.get::<_, String>(0))
        .unwrap()
        .map(Result::unwrap)
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_in_a_loop_loses_at_most_a_batch_and_no_alarm() {
    let rx = Receiver::start(500).await;
    let dir = tempfile::tempdir().unwrap();
    let storage = dir.path().join("state");
    let cfg = dir.path().join("kill.toml");
    let listen = free_port();
    std::fs::write(&cfg, config(&rx.url(), &storage, listen)).unwrap();
    let history = storage.join("history.sqlite");

    // Keys pending in the outbox right after some kill: each must arrive in the end.
    let mut pending_at_kills = BTreeSet::new();
    let mut prev_runs: Vec<(i64, u64)> = Vec::new();
    for round in 0..ROUNDS {
        // Half the rounds the receiver fails, so alerts pile up across kills.
        rx.set(if round % 2 == 0 { 500 } else { 200 });
        let mut child = spawn(&[], &cfg);
        let t0 = Instant::now();
        // Up and writing: the health endpoint counts tracked frames.
        while tracked(listen).unwrap_or(0) < 50 {
            assert!(
                t0.elapsed() < PATIENCE,
                "round {round}: daemon not tracking"
            );
            assert!(child.try_wait().unwrap().is_none(), "round {round}: exited");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        // An arbitrary moment, different every round (0.3 to 1.4 s of writing).
        let hold = Duration::from_millis(300 + (round as u64 * 397) % 1100);
        tokio::time::sleep(hold).await;
        let seen = tracked(listen).unwrap_or(0);
        child.kill().unwrap(); // SIGKILL: no shutdown code runs
        child.wait().unwrap();

        let db = open_ro(&history);
        let check: String = db
            .query_row("PRAGMA integrity_check", [], |r| r.get(0))
            .unwrap();
        assert_eq!(check, "ok", "round {round}");
        let now = runs(&db);
        // Earlier rounds are untouched.
        for r in &prev_runs {
            assert!(now.contains(r), "round {round}: run {r:?} changed: {now:?}");
        }
        assert_eq!(
            now.len(),
            round + 1,
            "round {round}: one run per start: {now:?}"
        );
        // At most one batch lost: frames tracked shortly before the kill are on disk,
        // less what one batch window (plus the time to send the kill) holds.
        let stored = now.last().unwrap().1;
        let slack = (FPS * (BATCH_MS + 150.0) / 1000.0) as u64;
        assert!(
            stored + slack >= seen,
            "round {round}: {stored} frames stored, {seen} were tracked before the kill"
        );
        prev_runs = now;
        pending_at_kills.extend(outbox_keys(&storage));
    }

    // One last start with a healthy receiver: the outbox drains.
    rx.set(200);
    let mut child = spawn(&[], &cfg);
    let t0 = Instant::now();
    while !outbox_keys(&storage).is_empty() || tracked(listen).is_none() {
        assert!(t0.elapsed() < PATIENCE, "outbox never drained");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    child.kill().unwrap();
    child.wait().unwrap();

    let mut got: HashMap<String, usize> = HashMap::new();
    for g in rx.accepted() {
        *got.entry(g.json()["idempotency_key"].as_str().unwrap().to_string())
            .or_insert(0) += 1;
    }
    assert!(
        !pending_at_kills.is_empty(),
        "no alert was ever pending at a kill"
    );
    for k in &pending_at_kills {
        assert!(
            got.contains_key(k),
            "{k} was pending at a kill and never arrived"
        );
    }
    // Every transition the history recorded (it hears them after the outbox has them).
    let stored = stored_transition_keys(&open_ro(&history));
    assert!(stored.len() >= 4, "{} transitions stored", stored.len());
    for k in &stored {
        assert!(
            got.contains_key(k),
            "{k} is in the history but was never delivered"
        );
    }
    // At least once, and duplicates only from a kill between the 2xx and the delete.
    let dups = got.values().filter(|&&n| n > 1).count();
    assert!(dups <= ROUNDS + 1, "{dups} keys delivered more than once");
}
