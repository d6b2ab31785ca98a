//! Mode history: one row per target, mode and vibration update, in `history.sqlite`.
//!
//! The table is made by [`create`] whenever the schema is opened for writing (`CREATE TABLE
//! IF NOT EXISTS`: it needs no schema version of its own). Updates come every `[vibration]
//! update_s`, so a recorder thread with its own connection writes them (one transaction per
//! update; WAL lets it share the file with the sample writer, the busy timeout orders the
//! two) and deletes rows older than `[storage] rollup_retention_days`, like the rollups.
//!
//! `mode` numbers a target's modes of one update by frequency, lowest first (mode 0 is the
//! lowest mode found), so a mode keeps its number when amplitudes change.

use std::sync::Arc;
use std::thread::JoinHandle;

use rusqlite::{params, Connection};
use serde::Serialize;

use super::{schema, StoreError, StoreHandle};
use crate::modal::{ModalHandle, ModalUpdate};

/// The table and its index (idempotent).
pub const CREATE: &str = "
CREATE TABLE IF NOT EXISTS modes (
    wall_time_ms INTEGER NOT NULL,
    source_time_s REAL NOT NULL,
    target TEXT NOT NULL,
    mode INTEGER NOT NULL,
    frequency_hz REAL,
    frequency_sd_hz REAL,
    damping REAL,
    damping_sd REAL,
    damping_method TEXT NOT NULL,
    amplitude_rms REAL,
    axis TEXT NOT NULL,
    snr REAL,
    unit TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS modes_target_time ON modes (target, wall_time_ms);
";

/// Makes the mode table if the file lacks it.
pub fn create(conn: &Connection) -> Result<(), StoreError> {
    conn.execute_batch(CREATE)
        .map_err(StoreError::sql("create the mode table"))
}

/// One stored mode.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ModeRow {
    pub wall_time_ms: i64,
    pub source_time_s: f64,
    pub target: String,
    /// Rank by frequency within its update, 0 = lowest.
    pub mode: i64,
    pub frequency_hz: Option<f64>,
    pub frequency_sd_hz: Option<f64>,
    pub damping: Option<f64>,
    pub damping_sd: Option<f64>,
    pub damping_method: String,
    pub amplitude_rms: Option<f64>,
    pub axis: String,
    pub snr: Option<f64>,
    pub unit: String,
}

fn fin(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// The rows of one update (ready targets only), modes ranked by frequency.
pub fn rows_of(u: &ModalUpdate) -> Vec<ModeRow> {
    let mut out = Vec::new();
    for t in &u.targets {
        let Some(s) = &t.spectrum else { continue };
        let mut modes: Vec<_> = s.modes.iter().collect();
        modes.sort_by(|a, b| a.frequency_hz.total_cmp(&b.frequency_hz));
        for (k, m) in modes.into_iter().enumerate() {
            out.push(ModeRow {
                wall_time_ms: t.updated_wall_ms.unwrap_or(u.wall_time_ms),
                source_time_s: u.source_time_s,
                target: t.name.to_string(),
                mode: k as i64,
                frequency_hz: fin(m.frequency_hz),
                frequency_sd_hz: fin(m.frequency_sd_hz),
                damping: fin(m.damping),
                damping_sd: fin(m.damping_sd),
                damping_method: m.damping_method.name().to_string(),
                amplitude_rms: fin(m.amplitude_rms),
                axis: m.axis.name().to_string(),
                snr: fin(m.snr),
                unit: t.unit.to_string(),
            });
        }
    }
    out
}

/// Writes `rows` in one transaction and deletes rows older than `keep_after_ms`.
pub fn insert(conn: &Connection, rows: &[ModeRow], keep_after_ms: i64) -> Result<(), StoreError> {
    let tx = conn
        .unchecked_transaction()
        .map_err(StoreError::sql("begin a mode transaction"))?;
    {
        let mut st = tx
            .prepare_cached(
                "INSERT INTO modes (wall_time_ms, source_time_s, target, mode, frequency_hz, \
                 frequency_sd_hz, damping, damping_sd, damping_method, amplitude_rms, axis, snr, \
                 unit) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13)",
            )
            .map_err(StoreError::sql("prepare the mode insert"))?;
        for r in rows {
            st.execute(params![
                r.wall_time_ms,
                r.source_time_s,
                r.target,
                r.mode,
                r.frequency_hz,
                r.frequency_sd_hz,
                r.damping,
                r.damping_sd,
                r.damping_method,
                r.amplitude_rms,
                r.axis,
                r.snr,
                r.unit
            ])
            .map_err(StoreError::sql("insert a mode"))?;
        }
        tx.execute(
            "DELETE FROM modes WHERE wall_time_ms < ?1",
            params![keep_after_ms],
        )
        .map_err(StoreError::sql("delete old modes"))?;
    }
    tx.commit().map_err(StoreError::sql("commit the modes"))
}

fn has_table(conn: &Connection) -> Result<bool, StoreError> {
    Ok(conn
        .query_row(
            "SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name = 'modes'",
            [],
            |r| r.get::<_, i64>(0),
        )
        .map_err(StoreError::sql("look for the mode table"))?
        > 0)
}

/// Calls `f` for every row of `target` (every target with `None`) with `from_ms <=
/// wall_time_ms <= to_ms`, oldest first, at most `limit`, streaming (an export of years does
/// not sit in memory); stops at `f`'s first error. A file without the table (older than this
/// program) has no rows. Returns the number of rows.
pub fn for_each<E>(
    conn: &Connection,
    target: Option<&str>,
    from_ms: i64,
    to_ms: i64,
    limit: usize,
    mut f: impl FnMut(&ModeRow) -> Result<(), E>,
) -> Result<Result<u64, E>, StoreError> {
    if !has_table(conn)? {
        return Ok(Ok(0));
    }
    let mut st = conn
        .prepare_cached(
            "SELECT wall_time_ms, source_time_s, target, mode, frequency_hz, frequency_sd_hz, \
             damping, damping_sd, damping_method, amplitude_rms, axis, snr, unit FROM modes \
             WHERE (?1 IS NULL OR target = ?1) AND wall_time_ms BETWEEN ?2 AND ?3 \
             ORDER BY wall_time_ms, target, mode LIMIT ?4",
        )
        .map_err(StoreError::sql("prepare the mode query"))?;
    let rows = st
        .query_map(
            params![target, from_ms, to_ms, limit.min(i64::MAX as usize) as i64],
            |r| {
                Ok(ModeRow {
                    wall_time_ms: r.get(0)?,
                    source_time_s: r.get(1)?,
                    target: r.get(2)?,
                    mode: r.get(3)?,
                    frequency_hz: r.get(4)?,
                    frequency_sd_hz: r.get(5)?,
                    damping: r.get(6)?,
                    damping_sd: r.get(7)?,
                    damping_method: r.get(8)?,
                    amplitude_rms: r.get(9)?,
                    axis: r.get(10)?,
                    snr: r.get(11)?,
                    unit: r.get(12)?,
                })
            },
        )
        .map_err(StoreError::sql("query the modes"))?;
    let mut n = 0;
    for r in rows {
        let r = r.map_err(StoreError::sql("read a mode row"))?;
        if let Err(e) = f(&r) {
            return Ok(Err(e));
        }
        n += 1;
    }
    Ok(Ok(n))
}

/// The rows of [`for_each`], collected.
pub fn query(
    conn: &Connection,
    target: Option<&str>,
    from_ms: i64,
    to_ms: i64,
    limit: usize,
) -> Result<Vec<ModeRow>, StoreError> {
    let mut out = Vec::new();
    let done: Result<u64, std::convert::Infallible> =
        for_each(conn, target, from_ms, to_ms, limit, |r| {
            out.push(r.clone());
            Ok(())
        })?;
    let _ = done;
    Ok(out)
}

/// Most rows one history request returns.
pub const HISTORY_LIMIT: usize = 100_000;

impl StoreHandle {
    /// Records every update of `modal` on a thread of its own until the analysis stops.
    /// A failing disk loses those updates (logged, counted in the log only): the samples'
    /// writer, not this, carries the store's state.
    pub fn record_modes(&self, modal: &ModalHandle) -> Result<JoinHandle<()>, StoreError> {
        let mut rx = modal.subscribe();
        let path = self.inner.opts.path.clone();
        let clock = self.inner.opts.clock.clone();
        let keep_ms = self.inner.opts.policy.rollup_ms;
        std::thread::Builder::new()
            .name("dispwatch-store-modes".into())
            .spawn(move || {
                use tokio::sync::broadcast::error::RecvError;
                let mut conn: Option<Connection> = None;
                loop {
                    let u: Arc<ModalUpdate> = match rx.blocking_recv() {
                        Ok(u) => u,
                        Err(RecvError::Lagged(n)) => {
                            tracing::warn!(missed = n, "mode history missed vibration updates");
                            continue;
                        }
                        Err(RecvError::Closed) => break,
                    };
                    let rows = rows_of(&u);
                    if rows.is_empty() {
                        continue;
                    }
                    if conn.is_none() {
                        conn = schema::open_rw(&path)
                            .map_err(|e| tracing::warn!(error = %e, "mode history not written"))
                            .ok();
                    }
                    let Some(c) = conn.as_ref() else { continue };
                    if let Err(e) = insert(c, &rows, clock().saturating_sub(keep_ms)) {
                        tracing::warn!(error = %e, "mode history not written");
                        conn = None;
                    }
                }
            })
            .map_err(|e| StoreError::Thread {
                thread: "mode history",
                reason: e.to_string(),
            })
    }

    /// Stored modes of `target` with `from_ms <= wall_time_ms <= to_ms`, oldest first.
    pub fn mode_history(
        &self,
        target: &str,
        from_ms: i64,
        to_ms: i64,
    ) -> Result<Vec<ModeRow>, StoreError> {
        self.read(|c| query(c, Some(target), from_ms, to_ms, HISTORY_LIMIT))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(t: i64, target: &str, mode: i64, f: f64) -> ModeRow {
        ModeRow {
            wall_time_ms: t,
            source_time_s: t as f64 / 1000.0,
            target: target.into(),
            mode,
            frequency_hz: Some(f),
            frequency_sd_hz: Some(0.01),
            damping: None,
            damping_sd: None,
            damping_method: "none".into(),
            amplitude_rms: Some(0.5),
            axis: "y".into(),
            snr: Some(30.0),
            unit: "mm".into(),
        }
    }

    #[test]
    fn rows_round_trip_and_old_ones_are_deleted() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("h.sqlite");
        let conn = schema::open_rw(&path).unwrap();
        insert(&conn, &[row(1000, "a", 0, 1.5), row(1000, "b", 0, 2.5)], 0).unwrap();
        insert(
            &conn,
            &[row(5000, "a", 0, 1.6), row(5000, "a", 1, 4.0)],
            2000,
        )
        .unwrap();
        let ro = schema::open_ro(&path).unwrap();
        let a = query(&ro, Some("a"), 0, i64::MAX, 100).unwrap();
        assert_eq!(a.len(), 2, "{a:?}");
        assert_eq!(a[0], row(5000, "a", 0, 1.6));
        assert_eq!(a[1].mode, 1);
        assert!(query(&ro, Some("b"), 0, i64::MAX, 100).unwrap().is_empty());
        assert_eq!(query(&ro, None, 0, 4999, 100).unwrap().len(), 0);
    }
}
