//! Reads for the API: one target's history over a time range, and alarm transitions.
//!
//! A history comes back raw (every sample; the API downsamples keeping extremes) while the
//! range holds at most [`raw_budget`] samples and all of them are still raw. Beyond that
//! (long ranges, or ranges reaching past the raw retention) it comes from the minute rollups
//! (plus the minutes not summarised yet, summarised on the fly), merged into at most
//! `max_points` envelopes (min, max, mean, counts), so a day of 60 Hz samples costs 1,440
//! rows instead of 5 million.

use rusqlite::{params, Connection, OptionalExtension};
use serde::Serialize;

use super::retention::{self, minute_of, ColumnStat, Rollup, MINUTE_MS};
use super::schema::{from_fixed, NM_PER_MM, UPX_PER_PX};
use super::StoreError;
use crate::alarm::transition::{Level, Phase};
use crate::alarm::Transition;

/// One stored sample, as the history endpoint returns it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RawPoint {
    /// Wall clock of the frame, ms since the Unix epoch.
    pub t_ms: i64,
    /// Frame index within its run (indices restart when the daemon restarts).
    pub frame_index: u64,
    /// The run (daemon start) the sample belongs to.
    pub run: i64,
    pub dx_px: f64,
    pub dy_px: f64,
    pub dx_mm: Option<f64>,
    pub dy_mm: Option<f64>,
    /// `ok`, `suspect` or `lost`.
    pub status: &'static str,
}

/// A stretch of samples (one minute or more) summarised.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RollupPoint {
    /// Start of the stretch (a minute boundary), ms since the Unix epoch.
    pub t_ms: i64,
    /// Time of its last sample, ms.
    pub last_t_ms: i64,
    /// Samples summarised, and how many of them were `ok`.
    pub count: u64,
    pub ok_count: u64,
    /// Means, px and mm.
    pub dx_px: Option<f64>,
    pub dy_px: Option<f64>,
    pub dx_mm: Option<f64>,
    pub dy_mm: Option<f64>,
    pub dx_px_min: Option<f64>,
    pub dx_px_max: Option<f64>,
    pub dy_px_min: Option<f64>,
    pub dy_px_max: Option<f64>,
    pub dx_mm_min: Option<f64>,
    pub dx_mm_max: Option<f64>,
    pub dy_mm_min: Option<f64>,
    pub dy_mm_max: Option<f64>,
    /// `ok` when every sample was ok, `lost` when none was, `suspect` otherwise.
    pub status: &'static str,
}

/// A history answer.
#[derive(Clone, Debug, PartialEq)]
pub enum History {
    /// Every sample in the range, in time order.
    Raw(Vec<RawPoint>),
    /// At most `max_points` envelopes of one minute or more, in time order.
    Minute(Vec<RollupPoint>),
}

impl History {
    pub fn len(&self) -> usize {
        match self {
            History::Raw(v) => v.len(),
            History::Minute(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// `raw` or `minute`.
    pub fn resolution(&self) -> &'static str {
        match self {
            History::Raw(_) => "raw",
            History::Minute(_) => "minute",
        }
    }
}

/// Most raw samples read for one answer (a query that may return `max_points` of them reads
/// at least four times that many, so downsampling has something to choose from).
pub fn raw_budget(max_points: usize) -> u64 {
    (4 * max_points as u64).max(100_000)
}

fn status_name(code: u8) -> &'static str {
    match code {
        0 => "ok",
        1 => "suspect",
        _ => "lost",
    }
}

/// The row id of target `name`.
pub fn target_id(conn: &Connection, name: &str) -> Result<Option<i64>, StoreError> {
    conn.prepare_cached("SELECT id FROM targets WHERE name = ?1")
        .and_then(|mut s| s.query_row([name], |r| r.get(0)).optional())
        .map_err(StoreError::sql("find the target"))
}

/// The history of target `name` over `from_ms..=to_ms`: raw when small and still raw,
/// minute envelopes otherwise (see the module doc). An unknown target has an empty history.
pub fn history(
    conn: &Connection,
    name: &str,
    from_ms: i64,
    to_ms: i64,
    max_points: usize,
) -> Result<History, StoreError> {
    let Some(tid) = target_id(conn, name)? else {
        return Ok(History::Raw(Vec::new()));
    };
    if from_ms > to_ms {
        return Ok(History::Raw(Vec::new()));
    }
    let rolled: Option<i64> = conn
        .query_row(
            "SELECT rolled_until_ms FROM targets WHERE id = ?1",
            [tid],
            |r| r.get(0),
        )
        .map_err(StoreError::sql("read the rollup progress"))?;
    let budget = raw_budget(max_points);
    let summarised: i64 = conn
        .query_row(
            "SELECT coalesce(sum(count), 0) FROM rollups
             WHERE target = ?1 AND minute BETWEEN ?2 AND ?3",
            params![tid, minute_of(from_ms), minute_of(to_ms)],
            |r| r.get(0),
        )
        .map_err(StoreError::sql("count rolled-up samples"))?;
    let tail_from = from_ms.max(rolled.unwrap_or(i64::MIN));
    let tail: i64 = if tail_from <= to_ms {
        conn.query_row(
            "SELECT count(*) FROM (SELECT 1 FROM samples
             WHERE target = ?1 AND t_ms BETWEEN ?2 AND ?3 LIMIT ?4)",
            params![tid, tail_from, to_ms, budget as i64 + 1],
            |r| r.get(0),
        )
        .map_err(StoreError::sql("count raw samples"))?
    } else {
        0
    };
    // Raw rows were deleted before the oldest one left where rollups exist.
    let oldest_raw = retention::first_at_or_after(conn, tid, i64::MIN)?;
    let raw_complete = match oldest_raw {
        Some(o) if from_ms >= o => true,
        Some(o) => !rollups_between(conn, tid, from_ms, o.min(to_ms))?,
        None => summarised == 0,
    };
    if raw_complete && (summarised + tail) as u64 <= budget {
        return raw_points(conn, tid, from_ms, to_ms).map(History::Raw);
    }
    let mut minutes = stored_rollups(conn, tid, from_ms, to_ms, rolled)?;
    if tail_from <= to_ms {
        let rows = retention::raw_values(conn, tid, tail_from, to_ms.saturating_add(1))?;
        minutes.extend(retention::aggregate_minutes(rows));
    }
    Ok(History::Minute(
        merge(&minutes, max_points).iter().map(point).collect(),
    ))
}

/// True when some minute of `from_ms..to_ms` is summarised.
fn rollups_between(
    conn: &Connection,
    tid: i64,
    from_ms: i64,
    to_ms: i64,
) -> Result<bool, StoreError> {
    conn.query_row(
        "SELECT EXISTS (SELECT 1 FROM rollups WHERE target = ?1 AND minute BETWEEN ?2 AND ?3)",
        params![tid, minute_of(from_ms), minute_of(to_ms)],
        |r| r.get(0),
    )
    .map_err(StoreError::sql("look for rollups"))
}

fn raw_points(
    conn: &Connection,
    tid: i64,
    from_ms: i64,
    to_ms: i64,
) -> Result<Vec<RawPoint>, StoreError> {
    let mut st = conn
        .prepare_cached(
            "SELECT t_ms, frame, run, dx_upx, dy_upx, dx_nm, dy_nm, status FROM samples
             WHERE target = ?1 AND t_ms BETWEEN ?2 AND ?3 ORDER BY t_ms, run, frame",
        )
        .map_err(StoreError::sql("prepare the history read"))?;
    let rows = st
        .query_map(params![tid, from_ms, to_ms], |r| {
            Ok(RawPoint {
                t_ms: r.get(0)?,
                frame_index: r.get::<_, i64>(1)? as u64,
                run: r.get(2)?,
                dx_px: from_fixed(r.get(3)?, UPX_PER_PX).unwrap_or(f64::NAN),
                dy_px: from_fixed(r.get(4)?, UPX_PER_PX).unwrap_or(f64::NAN),
                dx_mm: from_fixed(r.get(5)?, NM_PER_MM),
                dy_mm: from_fixed(r.get(6)?, NM_PER_MM),
                status: status_name(r.get(7)?),
            })
        })
        .map_err(StoreError::sql("read the history"))?;
    rows.collect::<Result<_, _>>()
        .map_err(StoreError::sql("read the history"))
}

/// The stored minutes overlapping `from_ms..=to_ms` that start before `rolled_until`.
pub(super) fn stored_rollups(
    conn: &Connection,
    tid: i64,
    from_ms: i64,
    to_ms: i64,
    rolled_until: Option<i64>,
) -> Result<Vec<Rollup>, StoreError> {
    let Some(until) = rolled_until else {
        return Ok(Vec::new());
    };
    let last_minute = minute_of(to_ms).min(minute_of(until) - 1);
    let mut st = conn
        .prepare_cached(
            "SELECT minute, count, ok_count, last_t_ms,
                dx_min_upx, dx_max_upx, dx_mean_upx, dx_last_upx,
                dy_min_upx, dy_max_upx, dy_mean_upx, dy_last_upx,
                dx_min_nm, dx_max_nm, dx_mean_nm, dx_last_nm,
                dy_min_nm, dy_max_nm, dy_mean_nm, dy_last_nm
             FROM rollups WHERE target = ?1 AND minute BETWEEN ?2 AND ?3 ORDER BY minute",
        )
        .map_err(StoreError::sql("prepare the rollup read"))?;
    let rows = st
        .query_map(params![tid, minute_of(from_ms), last_minute], |r| {
            let count: i64 = r.get(1)?;
            let stat = |i: usize| -> rusqlite::Result<ColumnStat> {
                let mean: Option<i64> = r.get(i + 2)?;
                let n = if mean.is_some() { count as u64 } else { 0 };
                Ok(ColumnStat {
                    min: r.get(i)?,
                    max: r.get(i + 1)?,
                    sum: i128::from(mean.unwrap_or(0)) * i128::from(n),
                    n,
                    last: r.get(i + 3)?,
                })
            };
            Ok(Rollup {
                start_ms: r.get::<_, i64>(0)? * MINUTE_MS,
                count: count as u64,
                ok_count: r.get::<_, i64>(2)? as u64,
                last_t_ms: r.get(3)?,
                dx_upx: stat(4)?,
                dy_upx: stat(8)?,
                dx_nm: stat(12)?,
                dy_nm: stat(16)?,
            })
        })
        .map_err(StoreError::sql("read rollups"))?;
    rows.collect::<Result<_, _>>()
        .map_err(StoreError::sql("read rollups"))
}

/// At most `max_points` (at least 1) summaries: consecutive minutes merged in equal groups.
pub fn merge(minutes: &[Rollup], max_points: usize) -> Vec<Rollup> {
    let max_points = max_points.max(1);
    if minutes.len() <= max_points {
        return minutes.to_vec();
    }
    let n = minutes.len();
    (0..max_points)
        .filter_map(|b| {
            let group = &minutes[b * n / max_points..(b + 1) * n / max_points];
            let (first, rest) = group.split_first()?;
            let mut m = *first;
            for r in rest {
                m.merge(r);
            }
            Some(m)
        })
        .collect()
}

pub(super) fn point(m: &Rollup) -> RollupPoint {
    let px = |v: Option<i64>| from_fixed(v, UPX_PER_PX);
    let mm = |v: Option<i64>| from_fixed(v, NM_PER_MM);
    RollupPoint {
        t_ms: m.start_ms,
        last_t_ms: m.last_t_ms,
        count: m.count,
        ok_count: m.ok_count,
        dx_px: px(m.dx_upx.mean()),
        dy_px: px(m.dy_upx.mean()),
        dx_mm: mm(m.dx_nm.mean()),
        dy_mm: mm(m.dy_nm.mean()),
        dx_px_min: px(m.dx_upx.min),
        dx_px_max: px(m.dx_upx.max),
        dy_px_min: px(m.dy_upx.min),
        dy_px_max: px(m.dy_upx.max),
        dx_mm_min: mm(m.dx_nm.min),
        dx_mm_max: mm(m.dx_nm.max),
        dy_mm_min: mm(m.dy_nm.min),
        dy_mm_max: mm(m.dy_nm.max),
        status: if m.ok_count == m.count {
            "ok"
        } else if m.ok_count == 0 {
            "lost"
        } else {
            "suspect"
        },
    }
}

/// Alarm transitions with `from_ms <= at_ms <= to_ms`, newest first, at most `limit`.
pub fn transitions(
    conn: &Connection,
    from_ms: i64,
    to_ms: i64,
    limit: usize,
) -> Result<Vec<Transition>, StoreError> {
    let mut st = conn
        .prepare_cached(
            "SELECT target, rule, kind, level, phase, value, threshold, unit, since_ms, at_ms,
                fingerprint, idempotency_key, unit_name
             FROM transitions WHERE at_ms BETWEEN ?1 AND ?2 ORDER BY at_ms DESC, id DESC LIMIT ?3",
        )
        .map_err(StoreError::sql("prepare the transition read"))?;
    let rows = st
        .query_map(params![from_ms, to_ms, limit as i64], |r| {
            let level: String = r.get(3)?;
            let phase: String = r.get(4)?;
            Ok(Transition {
                target: r.get(0)?,
                rule: r.get(1)?,
                kind: r.get(2)?,
                level: if level == "alarm" {
                    Level::Alarm
                } else {
                    Level::Warning
                },
                phase: if phase == "resolved" {
                    Phase::Resolved
                } else {
                    Phase::Firing
                },
                value: r.get::<_, Option<f64>>(5)?.unwrap_or(f64::NAN),
                threshold: r.get::<_, Option<f64>>(6)?.unwrap_or(f64::NAN),
                unit: r.get(7)?,
                since_ms: r.get(8)?,
                at_ms: r.get(9)?,
                fingerprint: r.get(10)?,
                idempotency_key: r.get(11)?,
                unit_name: r.get(12)?,
            })
        })
        .map_err(StoreError::sql("read transitions"))?;
    rows.collect::<Result<_, _>>()
        .map_err(StoreError::sql("read transitions"))
}
