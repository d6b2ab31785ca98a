//! Store tests: batching, reopening, retention into rollups, queries, transitions.

use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use super::*;
use crate::pipeline::{Sample, SampleBatch};
use crate::track::Status;

const T0: i64 = 1_700_000_040_000; // a minute boundary

pub(crate) fn batch(frame: u64, t_ms: i64, values: &[(f64, Status)]) -> Arc<SampleBatch> {
    let samples = values
        .iter()
        .enumerate()
        .map(|(i, &(dx, status))| Sample {
            frame_index: frame,
            source_time_s: frame as f64 / 60.0,
            wall_time_ms: t_ms,
            target: i,
            name: ["a", "b", "c"][i % 3].into(),
            dx_px: dx,
            dy_px: -dx,
            dx_mm: Some(dx * 0.5),
            dy_mm: Some(-dx * 0.5),
            status,
            quality: Default::default(),
        })
        .collect();
    Arc::new(SampleBatch::new(frame, frame as f64 / 60.0, t_ms, samples))
}

fn virtual_clock(start: i64) -> (Clock, Arc<AtomicI64>) {
    let t = Arc::new(AtomicI64::new(start));
    let c = t.clone();
    (Arc::new(move || c.load(Ordering::Relaxed)), t)
}

fn options(dir: &std::path::Path) -> StoreOptions {
    let mut o = StoreOptions::new(dir.join(HISTORY_FILE));
    o.clock = virtual_clock(T0).0;
    // Retention only when a test runs it.
    o.retention_every = Duration::from_secs(3600);
    o
}

fn wait_until(what: &str, mut f: impl FnMut() -> bool) {
    let t0 = std::time::Instant::now();
    while !f() {
        assert!(t0.elapsed() < Duration::from_secs(20), "timed out: {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn count(conn: &rusqlite::Connection, sql: &str) -> i64 {
    conn.query_row(sql, [], |r| r.get(0)).unwrap()
}

#[test]
fn batches_commit_by_sample_count_in_one_transaction() {
    let dir = tempfile::tempdir().unwrap();
    let mut o = options(dir.path());
    o.batch = Duration::from_secs(3600);
    o.batch_max_samples = 10;
    let store = start(o).unwrap();
    let three = [(0.0, Status::Ok); 3];
    for f in 0..5 {
        assert!(store.record_batch(batch(f, T0 + f as i64 * 16, &three)));
    }
    // The 4th batch brings 12 samples >= 10: one commit of 12; the 5th waits.
    wait_until("first commit", || store.stats().samples_written == 12);
    assert_eq!(store.stats().commits, 1);
    assert_eq!(store.stats().state, StoreState::Ok);
    assert!(store.flush_blocking(Duration::from_secs(10)));
    let s = store.stats();
    assert_eq!((s.samples_written, s.commits), (15, 2));
    assert!(store.close(Duration::from_secs(10)));
}

#[test]
fn samples_survive_a_reopen_in_order() {
    let dir = tempfile::tempdir().unwrap();
    for round in 0..2 {
        let store = start(options(dir.path())).unwrap();
        for f in 0..200u64 {
            store.record_batch(batch(f, T0 + f as i64 * 16, &[(f as f64, Status::Ok); 2]));
        }
        assert!(store.flush_blocking(Duration::from_secs(10)));
        assert_eq!(store.stats().run, round + 1);
        assert!(store.close(Duration::from_secs(10)));
    }
    let c = schema::open_ro(&dir.path().join(HISTORY_FILE)).unwrap();
    assert_eq!(count(&c, "SELECT count(*) FROM samples"), 800);
    assert_eq!(count(&c, "SELECT count(*) FROM runs"), 2);
    let mut st = c
        .prepare("SELECT frame, dx_upx FROM samples WHERE target = 1 AND run = 2 ORDER BY t_ms")
        .unwrap();
    let rows: Vec<(i64, i64)> = st
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert_eq!(rows.len(), 200);
    assert!(rows.iter().enumerate().all(|(i, r)| r.0 == i as i64));
    assert_eq!(rows[7].1, 7_000_000, "dx stored in micro-pixels");
}

/// Writes `values` (one target) at `t_ms` and returns the closed store's file.
fn write_series(dir: &std::path::Path, series: &[(i64, f64, Status)]) -> std::path::PathBuf {
    let store = start(options(dir)).unwrap();
    for (f, &(t, dx, st)) in series.iter().enumerate() {
        store.record_batch(batch(f as u64, t, &[(dx, st)]));
        if f % 2000 == 1999 {
            // Stay within the channel's capacity: a full channel drops (and counts).
            assert!(store.flush_blocking(Duration::from_secs(10)));
        }
    }
    assert!(store.flush_blocking(Duration::from_secs(10)));
    assert_eq!(store.stats().dropped_channel_batches, 0);
    assert!(store.close(Duration::from_secs(10)));
    dir.join(HISTORY_FILE)
}

#[test]
fn retention_rolls_minutes_up_then_deletes_raw_then_rollups() {
    let dir = tempfile::tempdir().unwrap();
    let series = [
        (T0, 1.0, Status::Ok),
        (T0 + 10_000, 3.0, Status::Suspect),
        (T0 + 59_999, 2.0, Status::Ok),
        (T0 + 60_000, -5.0, Status::Lost),
        (T0 + 61_000, 10.0, Status::Ok),
    ];
    let path = write_series(dir.path(), &series);
    let c = schema::open_rw(&path).unwrap();
    let policy = retention::Policy {
        raw_ms: 7 * 86_400_000,
        rollup_ms: 30 * 86_400_000,
        ..Default::default()
    };
    // Minute 2 is not complete yet at T0 + 121 s (settle 5 s): only minute 1 rolls up.
    let r = retention::step(&c, &policy, T0 + 121_000).unwrap();
    assert_eq!(r.minutes_rolled, 1);
    let r = retention::step(&c, &policy, T0 + 126_000).unwrap();
    assert_eq!((r.minutes_rolled, r.raw_deleted), (1, 0));
    let m: (i64, i64, i64, i64, i64, i64, i64, i64) = c
        .query_row(
            "SELECT count, ok_count, dx_min_upx, dx_max_upx, dx_mean_upx, dx_last_upx,
                dy_min_upx, dx_max_nm FROM rollups WHERE minute = ?1",
            [T0 / 60_000],
            |r| {
                Ok((
                    r.get(0)?,
                    r.get(1)?,
                    r.get(2)?,
                    r.get(3)?,
                    r.get(4)?,
                    r.get(5)?,
                    r.get(6)?,
                    r.get(7)?,
                ))
            },
        )
        .unwrap();
    assert_eq!(
        m,
        (3, 2, 1_000_000, 3_000_000, 2_000_000, 2_000_000, -3_000_000, 1_500_000)
    );
    let (n, ok, mean): (i64, i64, i64) = c
        .query_row(
            "SELECT count, ok_count, dx_mean_upx FROM rollups WHERE minute = ?1",
            [T0 / 60_000 + 1],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
        )
        .unwrap();
    assert_eq!((n, ok, mean), (2, 1, 2_500_000));

    // Eight days on: raw rows go, rollups stay and answer the query.
    let r = retention::step(&c, &policy, T0 + 8 * 86_400_000).unwrap();
    assert_eq!(r.raw_deleted, 5);
    assert_eq!(count(&c, "SELECT count(*) FROM samples"), 0);
    match query::history(&c, "a", i64::MIN, i64::MAX, 100).unwrap() {
        History::Minute(p) => {
            assert_eq!(p.len(), 2);
            assert_eq!((p[0].count, p[0].ok_count, p[0].status), (3, 2, "suspect"));
            assert_eq!(p[1].dx_px_min, Some(-5.0));
            assert_eq!(p[1].dx_px_max, Some(10.0));
            assert_eq!(p[1].dx_mm_max, Some(5.0));
        }
        other => panic!("expected rollups, got {other:?}"),
    }
    // A month on: rollups go too.
    let r = retention::step(&c, &policy, T0 + 31 * 86_400_000).unwrap();
    assert_eq!(r.rollups_deleted, 2);
}

#[test]
fn a_late_sample_makes_its_minute_roll_up_again() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_series(
        dir.path(),
        &[(T0, 1.0, Status::Ok), (T0 + 70_000, 1.0, Status::Ok)],
    );
    let c = schema::open_rw(&path).unwrap();
    let policy = retention::Policy::default();
    retention::step(&c, &policy, T0 + 200_000).unwrap();
    let n = |c: &rusqlite::Connection| {
        count(
            c,
            &format!("SELECT count FROM rollups WHERE minute = {}", T0 / 60_000),
        )
    };
    assert_eq!(n(&c), 1);
    drop(c);
    // From the backlog, say: written after its minute was summarised.
    write_series(dir.path(), &[(T0 + 30_000, 9.0, Status::Ok)]);
    let c = schema::open_rw(&path).unwrap();
    retention::step(&c, &policy, T0 + 200_000).unwrap();
    assert_eq!(n(&c), 2);
}

#[test]
fn long_ranges_come_from_rollups_short_ones_raw() {
    let dir = tempfile::tempdir().unwrap();
    // 3 hours at 20 samples/s = 216,000 samples (over the raw budget), with two spikes.
    let mut series = Vec::new();
    for i in 0..216_000i64 {
        let dx = match i {
            100_000 => 50.0,
            150_000 => -40.0,
            _ => (i as f64 * 0.001).sin(),
        };
        series.push((T0 + i * 50, dx, Status::Ok));
    }
    let path = write_series(dir.path(), &series);
    let c = schema::open_rw(&path).unwrap();
    let policy = retention::Policy {
        max_minutes_per_step: 1000,
        ..Default::default()
    };
    while retention::step(&c, &policy, T0 + 3 * 3_600_000 + 60_000)
        .unwrap()
        .more
    {}
    let h = query::history(&c, "a", i64::MIN, i64::MAX, 40).unwrap();
    let History::Minute(p) = h else {
        panic!("expected rollups");
    };
    assert!(p.len() <= 40 && p.len() >= 30, "{}", p.len());
    assert_eq!(p.iter().map(|p| p.count).sum::<u64>(), 216_000);
    let max = p
        .iter()
        .filter_map(|p| p.dx_px_max)
        .fold(f64::MIN, f64::max);
    let min = p
        .iter()
        .filter_map(|p| p.dx_px_min)
        .fold(f64::MAX, f64::min);
    assert_eq!((max, min), (50.0, -40.0), "extremes survive the envelopes");
    assert!(p.windows(2).all(|w| w[0].t_ms < w[1].t_ms));
    // Ten minutes: raw, every sample.
    let h = query::history(&c, "a", T0, T0 + 600_000 - 1, 40).unwrap();
    let History::Raw(r) = h else {
        panic!("expected raw samples");
    };
    assert_eq!(r.len(), 12_000);
    assert!(r.windows(2).all(|w| w[0].t_ms < w[1].t_ms));
    assert!(query::history(&c, "nope", i64::MIN, i64::MAX, 40)
        .unwrap()
        .is_empty());
}

#[test]
fn merged_envelopes_keep_counts_and_extremes() {
    let rows: Vec<retention::RawValues> = (0..10_000)
        .map(|i| retention::RawValues {
            t_ms: i * 1000,
            status: u8::from(i % 7 == 0),
            dx_upx: Some(if i == 4321 { 99 } else { i % 13 }),
            dy_upx: Some(if i == 777 { -99 } else { 0 }),
            dx_nm: None,
            dy_nm: None,
        })
        .collect();
    let minutes = retention::aggregate_minutes(rows);
    for max in [1, 3, 10, 100, 1000] {
        let m = query::merge(&minutes, max);
        assert!(m.len() <= max);
        assert_eq!(m.iter().map(|r| r.count).sum::<u64>(), 10_000);
        assert_eq!(m.iter().filter_map(|r| r.dx_upx.max).max(), Some(99));
        assert_eq!(m.iter().filter_map(|r| r.dy_upx.min).min(), Some(-99));
    }
}

#[test]
fn transitions_are_stored_and_read_back_newest_first() {
    use crate::alarm::{Level, Phase, Transition};
    let dir = tempfile::tempdir().unwrap();
    let store = start(options(dir.path())).unwrap();
    for (i, phase) in [Phase::Firing, Phase::Resolved].into_iter().enumerate() {
        store.record_transition(&Transition {
            target: "a".into(),
            rule: "deflection".into(),
            kind: "abs".into(),
            level: Level::Alarm,
            phase,
            value: 2.5,
            threshold: 2.0,
            unit: "mm".into(),
            since_ms: T0,
            at_ms: T0 + i as i64,
            fingerprint: "fp".into(),
            idempotency_key: format!("k{i}"),
            unit_name: "u".into(),
        });
    }
    assert!(store.flush_blocking(Duration::from_secs(10)));
    let t = store.transitions(i64::MIN, i64::MAX, 10).unwrap();
    assert_eq!(t.len(), 2);
    assert_eq!(t[0].phase, Phase::Resolved);
    assert_eq!(t[1].value, 2.5);
    assert_eq!(store.stats().transitions_written, 2);
}

#[test]
fn a_full_database_degrades_keeps_the_backlog_and_recovers() {
    let dir = tempfile::tempdir().unwrap();
    let mut o = options(dir.path());
    o.retry = Duration::from_millis(20);
    let store = start(o).unwrap();
    store.record_batch(batch(0, T0, &[(0.0, Status::Ok)]));
    assert!(store.flush_blocking(Duration::from_secs(10)));
    // The file as it is now is all it may be.
    let pages: u64 = {
        let c = schema::open_ro(&dir.path().join(HISTORY_FILE)).unwrap();
        count(&c, "PRAGMA page_count") as u64
    };
    store.set_page_limit(Some(pages));
    let mut f = 1;
    wait_until("degraded", || {
        for _ in 0..200 {
            store.record_batch(batch(f, T0 + f as i64, &[(f as f64, Status::Ok); 3]));
            f += 1;
        }
        store.flush_blocking(Duration::from_secs(10));
        store.state() == StoreState::Degraded
    });
    let s = store.stats();
    assert!(s.reason.as_deref().unwrap_or("").contains("full"), "{s:?}");
    assert!(s.backlog_samples > 0);
    let written_before = s.samples_written;
    store.set_page_limit(None);
    wait_until("recovered", || {
        store.flush_blocking(Duration::from_secs(10));
        store.state() == StoreState::Ok && store.stats().backlog_samples == 0
    });
    let s = store.stats();
    assert_eq!(s.dropped_backlog_samples, 0);
    assert_eq!(s.samples_written, 1 + (f - 1) * 3);
    assert!(s.samples_written > written_before);
    let c = schema::open_ro(&dir.path().join(HISTORY_FILE)).unwrap();
    assert_eq!(
        count(&c, "SELECT count(*) FROM samples") as u64,
        s.samples_written
    );
}

#[test]
fn a_folder_that_cannot_be_created_is_degraded_not_fatal() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("not-a-folder");
    std::fs::write(&file, b"x").unwrap();
    let mut o = options(dir.path());
    o.path = file.join(HISTORY_FILE);
    let store = start(o).unwrap();
    store.record_batch(batch(0, T0, &[(0.0, Status::Ok)]));
    wait_until("degraded", || store.state() == StoreState::Degraded);
    assert!(store.stats().reason.is_some());
    assert!(
        store.history("a", 0, 1, 10).is_err(),
        "queries report the failure"
    );
    assert!(store.close(Duration::from_secs(10)));
}

#[test]
fn transitions_waiting_for_a_full_disk_are_bounded_and_the_drops_counted() {
    use crate::alarm::{Level, Phase, Transition};
    let dir = tempfile::tempdir().unwrap();
    let mut o = options(dir.path());
    o.retry = Duration::from_millis(20);
    o.backlog_max_transitions = 10;
    let store = start(o).unwrap();
    store.record_batch(batch(0, T0, &[(0.0, Status::Ok)]));
    assert!(store.flush_blocking(Duration::from_secs(10)));
    let pages: u64 = {
        let c = schema::open_ro(&dir.path().join(HISTORY_FILE)).unwrap();
        count(&c, "PRAGMA page_count") as u64
    };
    store.set_page_limit(Some(pages));
    let mut f = 1;
    wait_until("degraded", || {
        for _ in 0..200 {
            store.record_batch(batch(f, T0 + f as i64, &[(f as f64, Status::Ok); 3]));
            f += 1;
        }
        store.flush_blocking(Duration::from_secs(10));
        store.state() == StoreState::Degraded
    });
    for i in 0..50 {
        store.record_transition(&Transition {
            target: "a".into(),
            rule: "deflection".into(),
            kind: "abs".into(),
            level: Level::Alarm,
            phase: Phase::Firing,
            value: 2.5,
            threshold: 2.0,
            unit: "mm".into(),
            since_ms: T0,
            at_ms: T0 + i,
            fingerprint: "fp".into(),
            idempotency_key: format!("k{i}"),
            unit_name: "u".into(),
        });
    }
    store.flush_blocking(Duration::from_secs(10));
    assert_eq!(store.stats().dropped_backlog_transitions, 40);
    store.set_page_limit(None);
    wait_until("recovered", || {
        store.flush_blocking(Duration::from_secs(10));
        store.state() == StoreState::Ok && store.stats().backlog_samples == 0
    });
    let s = store.stats();
    assert_eq!(
        (s.transitions_written, s.dropped_backlog_transitions),
        (10, 40)
    );
    let t = store.transitions(i64::MIN, i64::MAX, 100).unwrap();
    let keys: Vec<&str> = t.iter().map(|t| t.idempotency_key.as_str()).collect();
    assert_eq!(keys.first(), Some(&"k49"), "the newest are kept: {keys:?}");
    assert_eq!(keys.last(), Some(&"k40"), "{keys:?}");
}

/// Every row of target `key` as `dispwatch export` reads it.
fn exported(path: &std::path::Path, key: &str) -> Vec<export::ExportRow> {
    let c = schema::open_ro(path).unwrap();
    let t = export::find_target(&c, key, path).unwrap();
    let mut rows = Vec::new();
    export::for_each(&c, &t, i64::MIN, i64::MAX, |r| {
        rows.push(r.clone());
        Ok::<(), ()>(())
    })
    .unwrap()
    .unwrap();
    rows
}

#[test]
fn a_schema_1_file_stays_readable_and_gains_the_sigma_and_doubts_columns() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(HISTORY_FILE);
    {
        // A file as the previous version wrote it: schema 1, one sample, no sigma column.
        let c = rusqlite::Connection::open(&path).unwrap();
        c.execute_batch(&format!(
            "{}\nPRAGMA user_version = 1;",
            schema::MIGRATIONS[0]
        ))
        .unwrap();
        c.execute_batch(
            "INSERT INTO runs (started_ms, version) VALUES (1, '0.0.9');
             INSERT INTO targets (id, name, idx) VALUES (1, 'a', 0);
             INSERT INTO samples VALUES (1, 1700000000000, 1, 0, 0, 1500000, -1500000,
                 750000, -750000, 0, 9876, 9, 12, 1234, NULL, 125, 0);",
        )
        .unwrap();
    }
    // Read-only (export, the API) on the old file: never migrated, sigma is missing.
    let old = exported(&path, "a");
    assert_eq!(old.len(), 1);
    assert_eq!(old[0].dx_px, Some(1.5));
    assert_eq!(old[0].sigma_px, None);
    assert_eq!(old[0].doubts, None);
    // The writer migrates it and stores sigma_px and the doubts from then on.
    let store = start(options(dir.path())).unwrap();
    let mut b = (*batch(1, T0, &[(2.0, Status::Suspect)])).clone();
    b.samples[0].quality.sigma_px = 0.0312;
    b.samples[0].quality.doubts = crate::track::Doubts::IMPRECISE | crate::track::Doubts::CAMERA;
    assert!(store.record_batch(Arc::new(b)));
    assert!(store.flush_blocking(Duration::from_secs(10)));
    assert!(store.close(Duration::from_secs(10)));
    let c = schema::open_ro(&path).unwrap();
    assert_eq!(schema::version(&c).unwrap(), schema::SCHEMA_VERSION);
    drop(c);
    let rows = exported(&path, "a");
    assert_eq!(rows.len(), 2, "{rows:?}");
    assert_eq!(rows[0].sigma_px, None, "the old row keeps no sigma");
    assert_eq!(rows[0].dx_px, Some(1.5));
    assert_eq!(rows[1].sigma_px, Some(0.0312));
    assert_eq!(rows[0].doubts, None, "the old row has no doubts");
    assert_eq!(
        rows[1].doubts,
        Some(crate::track::Doubts::IMPRECISE | crate::track::Doubts::CAMERA)
    );
    let line = crate::cmd::export::csv_of(&rows[1]);
    let header: Vec<&str> = crate::cmd::analyze::CSV_HEADER.split(',').collect();
    let col = header.iter().position(|h| *h == "sigma_px").unwrap();
    assert_eq!(line.split(',').nth(col), Some("0.03120"), "{line}");
    let col = header.iter().position(|h| *h == "doubts").unwrap();
    assert_eq!(line.split(',').nth(col), Some("imprecise+camera"), "{line}");
}
