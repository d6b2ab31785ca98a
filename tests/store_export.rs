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
