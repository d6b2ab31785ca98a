//! Rows for `dispwatch export`: every raw sample of one target in a time range, read one at
//! a time (a month of samples never sits in memory), or one summary per minute.

use rusqlite::{params, Connection};

use super::query::{self, RollupPoint};
use super::retention::{self, MINUTE_MS};
use super::schema::{
    from_fixed, DOUBTS_SINCE_VERSION, E3, E4, NM_PER_MM, SIGMA_SINCE_VERSION, UPX_PER_PX, US_PER_S,
};
use super::StoreError;

/// One stored sample with every column the analyze CSV has.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportRow {
    pub t_ms: i64,
    pub run: i64,
    pub frame: u64,
    pub time_s: f64,
    /// The target's index in the config's `[[target]]` list.
    pub target: i64,
    pub dx_px: Option<f64>,
    pub dy_px: Option<f64>,
    pub dx_mm: Option<f64>,
    pub dy_mm: Option<f64>,
    /// `ok`, `suspect` or `lost`.
    pub status: &'static str,
    pub zncc: Option<f64>,
    pub inliers: u32,
    pub points: u32,
    pub residual: Option<f64>,
    pub crosscheck_px: Option<f64>,
    pub fb_px: Option<f64>,
    pub reacquired: bool,
    /// Standard error of the displacement, px; `None` in rows of files older than schema 2.
    pub sigma_px: Option<f64>,
    /// Why the sample is not ok; `None` in rows of files older than schema 3.
    pub doubts: Option<crate::track::Doubts>,
}

/// A target of the file: row id, config index, name.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StoredTarget {
    pub id: i64,
    pub index: i64,
    pub name: String,
}

/// Every target in the file, by config index.
pub fn targets(conn: &Connection) -> Result<Vec<StoredTarget>, StoreError> {
    let mut st = conn
        .prepare("SELECT id, idx, name FROM targets ORDER BY idx, id")
        .map_err(StoreError::sql("list targets"))?;
    let rows = st
        .query_map([], |r| {
            Ok(StoredTarget {
                id: r.get(0)?,
                index: r.get(1)?,
                name: r.get(2)?,
            })
        })
        .map_err(StoreError::sql("list targets"))?;
    rows.collect::<Result<_, _>>()
        .map_err(StoreError::sql("list targets"))
}

/// The target called `key`, else the one whose config index is `key`.
pub fn find_target(
    conn: &Connection,
    key: &str,
    path: &std::path::Path,
) -> Result<StoredTarget, StoreError> {
    let all = targets(conn)?;
    let by_name = all.iter().find(|t| t.name == key);
    let by_index = || {
        key.parse::<i64>()
            .ok()
            .and_then(|i| all.iter().find(|t| t.index == i))
    };
    by_name
        .or_else(by_index)
        .cloned()
        .ok_or_else(|| StoreError::UnknownTarget {
            target: key.to_string(),
            path: path.to_path_buf(),
            known: if all.is_empty() {
                "(none)".to_string()
            } else {
                all.iter()
                    .map(|t| format!("{} (index {})", t.name, t.index))
                    .collect::<Vec<_>>()
                    .join(", ")
            },
        })
}

/// Calls `f` for every sample of `target` with `from_ms <= t_ms <= to_ms`, in time order;
/// stops at `f`'s first error. Returns the number of rows.
pub fn for_each<E>(
    conn: &Connection,
    target: &StoredTarget,
    from_ms: i64,
    to_ms: i64,
    mut f: impl FnMut(&ExportRow) -> Result<(), E>,
) -> Result<Result<u64, E>, StoreError> {
    // A file of an older schema (opened read-only, never migrated) has no sigma or doubts
    // column.
    let version = super::schema::version(conn)?;
    let sigma = if version >= SIGMA_SINCE_VERSION {
        "sigma_e4"
    } else {
        "NULL"
    };
    let doubts = if version >= DOUBTS_SINCE_VERSION {
        "doubts"
    } else {
        "NULL"
    };
    let mut st = conn
        .prepare(&format!(
            "SELECT t_ms, run, frame, source_time_us, dx_upx, dy_upx, dx_nm, dy_nm, status,
                zncc_e4, inliers, points, residual_e3, crosscheck_e4, fb_e4, reacquired, {sigma},
                {doubts}
             FROM samples WHERE target = ?1 AND t_ms BETWEEN ?2 AND ?3 ORDER BY t_ms, run, frame"
        ))
        .map_err(StoreError::sql("prepare the export"))?;
    let mut rows = st
        .query(params![target.id, from_ms, to_ms])
        .map_err(StoreError::sql("read samples"))?;
    let mut n = 0;
    while let Some(r) = rows.next().map_err(StoreError::sql("read samples"))? {
        let get = |i: usize| -> Result<Option<i64>, StoreError> {
            r.get(i).map_err(StoreError::sql("read a sample"))
        };
        let status: u8 = r.get(8).map_err(StoreError::sql("read a sample"))?;
        let row = ExportRow {
            t_ms: get(0)?.unwrap_or(0),
            run: get(1)?.unwrap_or(0),
            frame: get(2)?.unwrap_or(0) as u64,
            time_s: from_fixed(get(3)?, US_PER_S).unwrap_or(0.0),
            target: target.index,
            dx_px: from_fixed(get(4)?, UPX_PER_PX),
            dy_px: from_fixed(get(5)?, UPX_PER_PX),
            dx_mm: from_fixed(get(6)?, NM_PER_MM),
            dy_mm: from_fixed(get(7)?, NM_PER_MM),
            status: match status {
                0 => "ok",
                1 => "suspect",
                _ => "lost",
            },
            zncc: from_fixed(get(9)?, E4),
            inliers: get(10)?.unwrap_or(0) as u32,
            points: get(11)?.unwrap_or(0) as u32,
            residual: from_fixed(get(12)?, E3),
            crosscheck_px: from_fixed(get(13)?, E4),
            fb_px: from_fixed(get(14)?, E4),
            reacquired: get(15)?.unwrap_or(0) != 0,
            sigma_px: from_fixed(get(16)?, E4),
            doubts: get(17)?.map(|b| crate::track::Doubts::from_bits(b.clamp(0, 0xffff) as u16)),
        };
        if let Err(e) = f(&row) {
            return Ok(Err(e));
        }
        n += 1;
    }
    Ok(Ok(n))
}

/// Calls `f` for every minute of `target` that has samples and overlaps `from_ms..=to_ms`
/// (whole minutes: the first may hold samples from before `from_ms`), in time order:
/// the stored summaries (which outlive the raw samples' retention), then the minutes not yet
/// summarised, computed from the raw samples. Read a day at a time. Returns the minutes.
pub fn for_each_minute<E>(
    conn: &Connection,
    target: &StoredTarget,
    from_ms: i64,
    to_ms: i64,
    mut f: impl FnMut(&RollupPoint) -> Result<(), E>,
) -> Result<Result<u64, E>, StoreError> {
    const DAY_MS: i64 = 86_400_000;
    let bounds: [Option<i64>; 5] = conn
        .query_row(
            "SELECT (SELECT rolled_until_ms FROM targets WHERE id = ?1),
                    (SELECT min(minute) FROM rollups WHERE target = ?1),
                    (SELECT max(last_t_ms) FROM rollups WHERE target = ?1),
                    (SELECT min(t_ms) FROM samples WHERE target = ?1),
                    (SELECT max(t_ms) FROM samples WHERE target = ?1)",
            [target.id],
            |r| Ok([r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?]),
        )
        .map_err(StoreError::sql("find the stored time range"))?;
    let [rolled, first_minute, last_rolled, first_raw, last_raw] = bounds;
    let first = [first_minute.map(|m| m * MINUTE_MS), first_raw]
        .into_iter()
        .flatten()
        .min();
    let last = [last_rolled, last_raw].into_iter().flatten().max();
    let (Some(first), Some(last)) = (first, last) else {
        return Ok(Ok(0));
    };
    // Windows of whole days starting on a minute boundary: no minute straddles two.
    let (from, to) = (from_ms.max(first), to_ms.min(last));
    let mut n = 0;
    let mut w = retention::minute_of(from) * MINUTE_MS;
    while w <= to {
        let w_end = w.saturating_add(DAY_MS - 1).min(to);
        let mut minutes = query::stored_rollups(conn, target.id, w, w_end, rolled)?;
        let tail_from = w.max(rolled.unwrap_or(i64::MIN));
        if tail_from <= w_end {
            let rows = retention::raw_values(conn, target.id, tail_from, w_end.saturating_add(1))?;
            minutes.extend(retention::aggregate_minutes(rows));
        }
        for m in &minutes {
            if let Err(e) = f(&query::point(m)) {
                return Ok(Err(e));
            }
            n += 1;
        }
        if w_end >= to {
            break;
        }
        w = w_end + 1;
    }
    Ok(Ok(n))
}
