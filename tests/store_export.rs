//! `dispwatch export` on a history file: the CSV has `analyze`'s columns, JSON parses, times
//! filter, and bad input exits 65 (data) or 74 (output) with a one-line message.

#![allow(clippy::unwrap_used)]

use std::process::Command;
use std::time::Duration;

use dispwatch::cmd::bench_store::frame_batch;
use dispwatch::store::{self, StoreOptions};

const BIN: &str = env!("CARGO_BIN_EXE_dispwatch");

fn history(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("history.sqlite");
    let st = store::start(StoreOptions::new(path.clone())).unwrap();
    for f in 0..600 {
        st.record_batch(frame_batch(f, 2));
    }
    assert!(st.flush_blocking(Duration::from_secs(10)));
    assert!(st.close(Duration::from_secs(10)));
    path
}

fn export(args: &[&str]) -> std::process::Output {
    Command::new(BIN).arg("export").args(args).output().unwrap()
}

#[test]
fn csv_has_the_analyze_columns_and_every_row() {
    let dir = tempfile::tempdir().unwrap();
    let db = history(dir.path());
    let db = db.to_str().unwrap();
    let out = export(&["--db", db, "--target", "t1"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(dispwatch::cmd::analyze::CSV_HEADER));
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 600);
    let cols = dispwatch::cmd::analyze::CSV_HEADER.split(',').count();
    assert!(rows.iter().all(|r| r.split(',').count() == cols));
    assert!(rows[0].starts_with("0,0.000000,1,"), "{}", rows[0]);
    assert!(rows[599].starts_with("599,"), "{}", rows[599]);

    // By index, a time window (frames 60..=119 are the second second), JSON to a file.
    let f = dir.path().join("out.json");
    let out = export(&[
        "--db",
        db,
        "--target",
        "0",
        "--from",
        "2023-11-14T22:14:01Z",
        "--to",
        "1700000041999",
        "--format",
        "json",
        "--out",
        f.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&f).unwrap()).unwrap();
    let a = j.as_array().unwrap();
    assert_eq!(a.len(), 60);
    assert_eq!(a[0]["frame"], 60);
    assert_eq!(a[0]["name"], "t0");
    assert_eq!(a[0]["status"], "ok");
}

/// Five minutes of one target at 60 samples/s; the store's clock says it is a minute later,
/// raw samples are kept two minutes: the first minutes survive only as summaries.
fn history_with_summaries(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("history.sqlite");
    let t0 = 1_700_000_040_000i64;
    // Written while the clock says t0: no minute has ended, nothing is summarised yet.
    let mut o = StoreOptions::new(path.clone());
    o.clock = std::sync::Arc::new(move || t0);
    let st = store::start(o).unwrap();
    // In chunks: the writer's queue is bounded and drops when full.
    for f in 0..5 * 60 * 60 {
        st.record_batch(frame_batch(f, 1));
        if f % 500 == 499 {
            assert!(st.flush_blocking(Duration::from_secs(30)));
        }
    }
    assert!(st.flush_blocking(Duration::from_secs(30)));
    assert!(st.close(Duration::from_secs(10)));
    // Reopened a minute after the last sample.
    let mut o = StoreOptions::new(path.clone());
    o.clock = std::sync::Arc::new(move || t0 + 6 * 60_000);
    o.policy.raw_ms = 2 * 60_000;
    o.policy.max_minutes_per_step = 100;
    o.retention_every = Duration::from_millis(20);
    let st = store::start(o).unwrap();
    // Wait until retention has summarised all five minutes and deleted the old raw samples.
    let t = std::time::Instant::now();
    loop {
        let c = rusqlite::Connection::open(&path).unwrap();
        let (minutes, raw): (i64, i64) = c
            .query_row(
                "SELECT (SELECT count(*) FROM rollups), (SELECT count(*) FROM samples)",
                [],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .unwrap();
        if minutes == 5 && raw < 5 * 3600 {
            break;
        }
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "retention never ran: {minutes} minutes, {raw} raw"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(st.close(Duration::from_secs(10)));
    path
}

#[test]
fn minutes_come_from_summaries_after_the_raw_samples_are_gone() {
    let dir = tempfile::tempdir().unwrap();
    let db = history_with_summaries(dir.path());
    let db = db.to_str().unwrap();
    let out = export(&["--db", db, "--target", "t0", "--minutes"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(dispwatch::cmd::export::MINUTES_HEADER));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 5, "{text}");
    // The raw export has lost the first minutes; the minute export has all of them.
    let raw = export(&["--db", db, "--target", "t0"]);
    let raw_rows = String::from_utf8(raw.stdout).unwrap().lines().count() - 1;
    assert!(raw_rows < 5 * 3600, "{raw_rows}");
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(
            r[0],
            dispwatch::cmd::export::rfc3339(1_700_000_040_000 + i as i64 * 60_000)
        );
        assert_eq!(r[4], "3600", "{r:?}");
        assert_eq!(r[5], "3600");
        assert_eq!(r[6], "ok");
        // dx of frame_batch: 0.8 sin(1.3 s) + a small ripple; mean within min..max.
        let v = |k: usize| r[k].parse::<f64>().unwrap();
        assert!(v(8) <= v(7) && v(7) <= v(9), "{r:?}");
        assert!(v(8) >= -0.81 && v(9) <= 0.93, "{r:?}");
        assert!((v(13) - v(7) * 0.5).abs() < 1e-5, "mm = px * 0.5: {r:?}");
    }
    // JSON, one minute picked by time.
    let out = export(&[
        "--db",
        db,
        "--target",
        "0",
        "--minutes",
        "--format",
        "json",
        "--from",
        "2023-11-14T22:16:30Z",
        "--to",
        "2023-11-14T22:16:40Z",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let a = j.as_array().unwrap();
    assert_eq!(a.len(), 1, "{j}");
    assert_eq!(a[0]["minute"], "2023-11-14T22:16:00.000Z");
    assert_eq!(a[0]["count"], 3600);
    assert_eq!(a[0]["name"], "t0");
}

#[test]
fn bad_input_exits_65_and_bad_output_74_naming_the_value() {
    let dir = tempfile::tempdir().unwrap();
    let db = history(dir.path());
    let db = db.to_str().unwrap();
    for (args, needle) in [
        (
            vec!["--db", db, "--target", "t0", "--from", "yesterday"],
            "\"yesterday\"",
        ),
        (vec!["--db", db, "--target", "nope"], "t0 (index 0)"),
        (
            vec!["--db", "/nonexistent/h.sqlite", "--target", "t0"],
            "/nonexistent/h.sqlite",
        ),
        (
            vec!["--db", db, "--target", "t0", "--from", "5", "--to", "4"],
            "from <= to",
        ),
    ] {
        let out = export(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(65), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
    let out = export(&[
        "--db",
        db,
        "--target",
        "t0",
        "--out",
        "/nonexistent/dir/x.csv",
    ]);
    assert_eq!(out.status.code(), Some(74));
}
