//! The database file: connection settings and the versioned schema.
//!
//! The version lives in `PRAGMA user_version`; [`MIGRATIONS`]`[i]` takes a database from
//! version `i` to `i + 1` in one transaction, so a file is always at a whole version. A file
//! newer than this program is refused rather than written to.
//!
//! Values are stored as integers in fixed units, the resolution the CSV export prints
//! (1e-6 px, 1e-6 mm = 1 nm, 1 µs, 1e-4 for correlations): SQLite stores small integers in
//! 1 to 4 bytes where a REAL always takes 8, so a sample takes about half the space.
//! NaN and missing values are NULL (0 bytes).

use std::path::Path;

use rusqlite::{Connection, OpenFlags};

use super::StoreError;

/// The schema this program writes.
pub const SCHEMA_VERSION: i64 = 3;

/// The first schema whose `samples` have `sigma_e4` (sigma_px, 1e-4 px); files before it
/// are read with NULL there.
pub const SIGMA_SINCE_VERSION: i64 = 2;

/// The first schema whose `samples` have `doubts` (why a sample is not ok, one bit per
/// [`crate::track::Doubts`]); files before it are read with NULL there.
pub const DOUBTS_SINCE_VERSION: i64 = 3;

/// Scale of `*_upx` columns (micro-pixels).
pub const UPX_PER_PX: f64 = 1e6;
/// Scale of `*_nm` columns (nanometres).
pub const NM_PER_MM: f64 = 1e6;
/// Scale of `source_time_us`.
pub const US_PER_S: f64 = 1e6;
/// Scale of the `*_e4` columns (zncc, crosscheck_px, fb_px, sigma_px) and `residual_e3`.
pub const E4: f64 = 1e4;
pub const E3: f64 = 1e3;

/// Step `i` takes the schema from version `i` to `i + 1`.
pub(crate) const MIGRATIONS: &[&str] = &[
    // 0 -> 1: samples, minute rollups, alarm transitions, runs, targets.
    r#"
    CREATE TABLE runs (
        id          INTEGER PRIMARY KEY AUTOINCREMENT,
        started_ms  INTEGER NOT NULL,
        version     TEXT NOT NULL
    );
    CREATE TABLE targets (
        id               INTEGER PRIMARY KEY,
        name             TEXT NOT NULL UNIQUE,
        -- index in the config's [[target]] list when last seen (the CSV's `target` column)
        idx              INTEGER NOT NULL,
        -- raw samples before this time (ms) are summarised in `rollups`
        rolled_until_ms  INTEGER
    );
    -- One row per target per frame. Clustered on (target, t_ms): a time range of one target
    -- is one contiguous run of the b-tree. `run` and `frame` make the key unique even when
    -- the wall clock steps back.
    CREATE TABLE samples (
        target          INTEGER NOT NULL,
        t_ms            INTEGER NOT NULL,
        run             INTEGER NOT NULL,
        frame           INTEGER NOT NULL,
        source_time_us  INTEGER NOT NULL,
        dx_upx          INTEGER,
        dy_upx          INTEGER,
        dx_nm           INTEGER,
        dy_nm           INTEGER,
        status          INTEGER NOT NULL,  -- 0 ok, 1 suspect, 2 lost
        zncc_e4         INTEGER,
        inliers         INTEGER NOT NULL,
        points          INTEGER NOT NULL,
        residual_e3     INTEGER,
        crosscheck_e4   INTEGER,
        fb_e4           INTEGER,
        reacquired      INTEGER NOT NULL,
        PRIMARY KEY (target, t_ms, run, frame)
    ) WITHOUT ROWID;
    -- One row per target per wall-clock minute (minute = t_ms div 60000). Statistics over
    -- every sample of the minute with a value; ok_count counts status ok.
    CREATE TABLE rollups (
        target      INTEGER NOT NULL,
        minute      INTEGER NOT NULL,
        count       INTEGER NOT NULL,
        ok_count    INTEGER NOT NULL,
        last_t_ms   INTEGER NOT NULL,
        dx_min_upx  INTEGER, dx_max_upx INTEGER, dx_mean_upx INTEGER, dx_last_upx INTEGER,
        dy_min_upx  INTEGER, dy_max_upx INTEGER, dy_mean_upx INTEGER, dy_last_upx INTEGER,
        dx_min_nm   INTEGER, dx_max_nm  INTEGER, dx_mean_nm  INTEGER, dx_last_nm  INTEGER,
        dy_min_nm   INTEGER, dy_max_nm  INTEGER, dy_mean_nm  INTEGER, dy_last_nm  INTEGER,
        PRIMARY KEY (target, minute)
    ) WITHOUT ROWID;
    CREATE TABLE transitions (
        id               INTEGER PRIMARY KEY,
        at_ms            INTEGER NOT NULL,
        target           TEXT NOT NULL,
        rule             TEXT NOT NULL,
        kind             TEXT NOT NULL,
        level            TEXT NOT NULL,
        phase            TEXT NOT NULL,
        value            REAL,
        threshold        REAL,
        unit             TEXT NOT NULL,
        since_ms         INTEGER NOT NULL,
        fingerprint      TEXT NOT NULL,
        idempotency_key  TEXT NOT NULL UNIQUE,
        unit_name        TEXT NOT NULL
    );
    CREATE INDEX transitions_at ON transitions (at_ms);
    "#,
    // 1 -> 2: the standard error of each sample (issue 18), 1e-4 px; NULL in older rows.
    r#"
    ALTER TABLE samples ADD COLUMN sigma_e4 INTEGER;
    "#,
    // 2 -> 3: why each sample is not ok (one bit per doubt, 0 for ok); NULL in older rows.
    r#"
    ALTER TABLE samples ADD COLUMN doubts INTEGER;
    "#,
];

/// Opens (creating it if needed) and migrates the database at `path` for writing.
pub fn open_rw(path: &Path) -> Result<Connection, StoreError> {
    let conn = Connection::open(path).map_err(|e| StoreError::Open {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    configure(&conn)?;
    // WAL: readers never block the writer; with synchronous=NORMAL a commit is one write()
    // to the log (no fsync), which a killed process cannot undo. Only a power loss can lose
    // the last commits, and the file still opens.
    let mode: String = conn
        .query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0))
        .map_err(StoreError::sql("set WAL mode"))?;
    if !mode.eq_ignore_ascii_case("wal") {
        return Err(StoreError::Open {
            path: path.to_path_buf(),
            reason: format!("journal mode is {mode}, expected wal"),
        });
    }
    conn.execute_batch("PRAGMA synchronous = NORMAL;")
        .map_err(StoreError::sql("set synchronous"))?;
    migrate(&conn, path)?;
    super::audit::ensure(&conn)?;
    Ok(conn)
}

/// Opens an existing database for reading (API queries, export); never creates or migrates.
pub fn open_ro(path: &Path) -> Result<Connection, StoreError> {
    let conn = Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(|e| StoreError::Open {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    configure(&conn)?;
    let v = version(&conn)?;
    if v == 0 {
        return Err(StoreError::Open {
            path: path.to_path_buf(),
            reason: "not a dispwatch history database (schema version 0)".into(),
        });
    }
    if v > SCHEMA_VERSION {
        return Err(StoreError::TooNew {
            path: path.to_path_buf(),
            found: v,
            supported: SCHEMA_VERSION,
        });
    }
    Ok(conn)
}

/// Page cache per connection until [`set_cache_kib`], KiB. SQLite fills its cache as the
/// file grows and keeps it: at 16 MiB per connection (writer and reader) this was most of
/// the daemon's resident growth over its first hour (issue #21). Appends touch only the
/// right edge of the indexes, so 2 MiB (`[storage] cache_kib`) keeps the writer's working
/// set.
pub const CACHE_KIB: i64 = 2048;

/// Bounds the page cache of `conn` to `kib` KiB (the cache is resident memory).
pub fn set_cache_kib(conn: &Connection, kib: u32) -> Result<(), StoreError> {
    conn.execute_batch(&format!("PRAGMA cache_size = -{kib};"))
        .map_err(StoreError::sql("set the cache size"))
}

fn configure(conn: &Connection) -> Result<(), StoreError> {
    conn.busy_timeout(std::time::Duration::from_secs(5))
        .map_err(StoreError::sql("set the busy timeout"))?;
    // temp_store stays on disk: a big sort (an export, a rollup catching up) must not grow
    // the daemon's memory.
    conn.execute_batch(&format!(
        "PRAGMA temp_store = FILE; PRAGMA cache_size = -{CACHE_KIB};"
    ))
    .map_err(StoreError::sql("set the cache"))
}

/// The file's schema version (0 for a new, empty file).
pub fn version(conn: &Connection) -> Result<i64, StoreError> {
    conn.query_row("PRAGMA user_version", [], |r| r.get(0))
        .map_err(StoreError::sql("read the schema version"))
}

/// Applies every migration the file lacks, each in its own transaction.
pub fn migrate(conn: &Connection, path: &Path) -> Result<(), StoreError> {
    let mut v = version(conn)?;
    if v > SCHEMA_VERSION {
        return Err(StoreError::TooNew {
            path: path.to_path_buf(),
            found: v,
            supported: SCHEMA_VERSION,
        });
    }
    while v < SCHEMA_VERSION {
        let step = MIGRATIONS
            .get(usize::try_from(v).unwrap_or(usize::MAX))
            .ok_or(StoreError::TooNew {
                path: path.to_path_buf(),
                found: v,
                supported: SCHEMA_VERSION,
            })?;
        let next = v + 1;
        conn.execute_batch(&format!(
            "BEGIN IMMEDIATE; {step}\nPRAGMA user_version = {next}; COMMIT;"
        ))
        .map_err(|e| {
            let _ = conn.execute_batch("ROLLBACK");
            StoreError::Sql {
                what: "migrate the schema",
                source: e,
            }
        })?;
        tracing::info!(path = %path.display(), from = v, to = next, "history schema migrated");
        v = next;
    }
    super::modes::create(conn)
}

/// Records a new run (one start of the writer) and returns its id: frame indices restart at
/// each run, so `(run, frame)` orders the samples of one target.
pub fn begin_run(conn: &Connection, now_ms: i64) -> Result<i64, StoreError> {
    conn.execute(
        "INSERT INTO runs (started_ms, version) VALUES (?1, ?2)",
        rusqlite::params![now_ms, env!("CARGO_PKG_VERSION")],
    )
    .map_err(StoreError::sql("record the run"))?;
    Ok(conn.last_insert_rowid())
}

/// Value `v` in units of `1/scale`, or NULL for NaN and infinities.
pub fn to_fixed(v: f64, scale: f64) -> Option<i64> {
    let x = (v * scale).round();
    // i64 covers ±9.2e18; anything beyond is not a displacement.
    (x.is_finite() && x.abs() < 9.0e18).then_some(x as i64)
}

/// Inverse of [`to_fixed`].
pub fn from_fixed(v: Option<i64>, scale: f64) -> Option<f64> {
    v.map(|x| x as f64 / scale)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_file_migrates_and_reopens() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("h.sqlite");
        std::fs::write(&p, b"").unwrap();
        {
            let c = open_rw(&p).unwrap();
            assert_eq!(version(&c).unwrap(), SCHEMA_VERSION);
            assert_eq!(begin_run(&c, 5).unwrap(), 1);
        }
        let c = open_rw(&p).unwrap();
        assert_eq!(version(&c).unwrap(), SCHEMA_VERSION);
        assert_eq!(begin_run(&c, 6).unwrap(), 2, "runs survive a reopen");
        let mode: String = c
            .query_row("PRAGMA journal_mode", [], |r| r.get(0))
            .unwrap();
        assert_eq!(mode, "wal");
        drop(c);
        let r = open_ro(&p).unwrap();
        let n: i64 = r
            .query_row("SELECT count(*) FROM runs", [], |r| r.get(0))
            .unwrap();
        assert_eq!(n, 2);
    }

    #[test]
    fn a_newer_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("h.sqlite");
        {
            let c = Connection::open(&p).unwrap();
            c.execute_batch("PRAGMA user_version = 99").unwrap();
        }
        assert!(matches!(
            open_rw(&p),
            Err(StoreError::TooNew { found: 99, .. })
        ));
        assert!(matches!(open_ro(&p), Err(StoreError::TooNew { .. })));
    }

    #[test]
    fn read_only_open_of_a_foreign_file_fails_with_the_reason() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("other.sqlite");
        Connection::open(&p)
            .unwrap()
            .execute_batch("CREATE TABLE x (a)")
            .unwrap();
        let e = open_ro(&p).unwrap_err().to_string();
        assert!(e.contains("not a dispwatch history database"), "{e}");
    }

    #[test]
    fn fixed_point_round_trips_at_the_csv_resolution() {
        for v in [0.0, 1.234_567, -0.000_001, 123.456_789_4] {
            let back = from_fixed(to_fixed(v, UPX_PER_PX), UPX_PER_PX).unwrap();
            assert_eq!(format!("{v:.6}"), format!("{back:.6}"));
        }
        assert_eq!(to_fixed(f64::NAN, E4), None);
        assert_eq!(to_fixed(f64::INFINITY, E4), None);
    }
}
