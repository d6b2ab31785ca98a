//! SIGKILL while writing: the real binary runs `run --config` on a fast synthetic scene and
//! is killed mid-stream five times. After each kill the history file must pass
//! `PRAGMA integrity_check`, hold every earlier run unchanged, and hold the killed run's
//! frames in order with no gap (only the unflushed tail may be missing).

#![allow(clippy::unwrap_used)]

mod config_toml;

use config_toml::ConfigToml;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rusqlite::Connection;

const BIN: &str = env!("CARGO_BIN_EXE_dispwatch");

fn config(dir: &std::path::Path) -> String {
    ConfigToml::synthetic(320, 240)
        .source("fps", 200.0)
        .fast()
        .sine(1.0, 2.0)
        .source("noise_sigma", 1.0)
        .source("seed", 3)
        .target("left", [40, 80, 64, 64])
        .target("right", [200, 80, 64, 64])
        .set("pipeline", "drop_policy", "block")
        .listen("127.0.0.1:0")
        .storage(dir)
        .set("storage", "batch_ms", 50)
        .text()
}

/// Samples of `run` per target, or None while the file is not readable yet.
fn samples_of_run(db: &std::path::Path, run: i64) -> Option<i64> {
    let c = Connection::open_with_flags(db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY).ok()?;
    c.query_row("SELECT count(*) FROM samples WHERE run = ?1", [run], |r| {
        r.get(0)
    })
    .ok()
}

#[test]
fn sigkill_loses_at_most_the_last_batch_and_leaves_a_sound_file() {
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("state");
    let cfg = dir.path().join("kill.toml");
    std::fs::write(&cfg, config(&store_dir)).unwrap();
    let db = store_dir.join("history.sqlite");
    // (run, target) -> rows seen after that run was killed.
    let mut seen: Vec<(i64, i64, i64)> = Vec::new();
    for round in 1..=5i64 {
        let mut child = Command::new(BIN)
            .args(["run", "--config"])
            .arg(&cfg)
            .env("RUST_LOG", "warn")
            .env_remove("NOTIFY_SOCKET")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        while samples_of_run(&db, round).unwrap_or(0) == 0 {
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "round {round}: nothing written"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        // Kill at an arbitrary point of the batch cycle.
        std::thread::sleep(Duration::from_millis(120 + (round as u64 * 263) % 500));
        child.kill().unwrap();
        child.wait().unwrap();

        let c = Connection::open(&db).unwrap();
        let check: String = c
            .query_row("PRAGMA integrity_check", [], |r| r.get(0))
            .unwrap();
        assert_eq!(check, "ok", "round {round}");
        // Earlier runs are exactly as they were.
        for &(run, target, n) in &seen {
            let now: i64 = c
                .query_row(
                    "SELECT count(*) FROM samples WHERE run = ?1 AND target = ?2",
                    [run, target],
                    |r| r.get(0),
                )
                .unwrap();
            assert_eq!(now, n, "round {round}: run {run} target {target} changed");
        }
        // This run: frames strictly increasing by one per target, the same frames for
        // every target (a batch is committed whole or not at all).
        let mut per_target: Vec<Vec<i64>> = Vec::new();
        for target in [1i64, 2] {
            let mut st = c
                .prepare(
                    "SELECT frame FROM samples WHERE run = ?1 AND target = ?2 ORDER BY t_ms, frame",
                )
                .unwrap();
            let frames: Vec<i64> = st
                .query_map([round, target], |r| r.get(0))
                .unwrap()
                .map(Result::unwrap)
                .collect();
            assert!(frames.len() > 1, "round {round}: {} rows", frames.len());
            if let Some(w) = frames.windows(2).find(|w| w[1] != w[0] + 1) {
                panic!(
                    "round {round} target {target}: frame {} follows {}",
                    w[1], w[0]
                );
            }
            seen.push((round, target, frames.len() as i64));
            per_target.push(frames);
        }
        assert_eq!(per_target[0], per_target[1], "round {round}");
        eprintln!(
            "round {round}: frames {}..={} kept",
            per_target[0][0],
            per_target[0][per_target[0].len() - 1]
        );
        let runs: i64 = c
            .query_row("SELECT count(*) FROM runs", [], |r| r.get(0))
            .unwrap();
        assert_eq!(runs, round);
    }
}
