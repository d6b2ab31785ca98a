//! Retention: raw samples are summarised per wall-clock minute into `rollups` as soon as a
//! minute is complete, deleted once older than the raw retention, and rollups and alarm
//! transitions are deleted once older than the rollup retention.
//!
//! The writer thread calls [`step`] between batches (about once a second). Each step does a
//! bounded amount of work ([`Policy::max_minutes_per_step`] minutes per target), so a batch
//! waits at most one step; samples queue in the writer's channel meanwhile and the tracker
//! never waits. Rolling up is idempotent (a minute is recomputed from its raw rows), so a
//! late batch (written after its minute was summarised, e.g. from the backlog after a full
//! disk) only moves `rolled_until_ms` back and the minute is summarised again.

use rusqlite::{params, Connection, OptionalExtension};

use super::StoreError;

/// A minute, ms.
pub const MINUTE_MS: i64 = 60_000;

/// The minute `t_ms` falls in (floor, also for times before 1970).
pub fn minute_of(t_ms: i64) -> i64 {
    t_ms.div_euclid(MINUTE_MS)
}

/// What to keep and how much to do per step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Policy {
    /// Raw samples older than this are deleted (once summarised), ms.
    pub raw_ms: i64,
    /// Rollups and transitions older than this are deleted, ms.
    pub rollup_ms: i64,
    /// A minute is summarised once it ended this long ago, ms (late frames of the minute
    /// still in the writer's queue get in first).
    pub settle_ms: i64,
    /// Most minutes summarised or deleted per target in one step.
    pub max_minutes_per_step: i64,
}

impl Default for Policy {
    fn default() -> Self {
        Self {
            raw_ms: 7 * 86_400_000,
            rollup_ms: 3650 * 86_400_000,
            settle_ms: 5_000,
            max_minutes_per_step: 5,
        }
    }
}

/// What one step did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StepReport {
    pub minutes_rolled: u64,
    pub raw_deleted: u64,
    pub rollups_deleted: u64,
    pub transitions_deleted: u64,
    /// True when some work is left (call again soon).
    pub more: bool,
}

/// Running min/max/sum/last of one fixed-point column.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ColumnStat {
    pub min: Option<i64>,
    pub max: Option<i64>,
    pub sum: i128,
    pub n: u64,
    pub last: Option<i64>,
}

impl ColumnStat {
    /// Adds a value (NULL is skipped: NaN and unscaled samples do not count).
    pub fn add(&mut self, v: Option<i64>) {
        if let Some(v) = v {
            self.min = Some(self.min.map_or(v, |m| m.min(v)));
            self.max = Some(self.max.map_or(v, |m| m.max(v)));
            self.sum += i128::from(v);
            self.n += 1;
            self.last = Some(v);
        }
    }

    /// Folds another stat of later samples into this one.
    pub fn merge(&mut self, later: &ColumnStat) {
        if later.n == 0 {
            return;
        }
        self.min = Some(
            self.min
                .map_or(later.min.unwrap_or(0), |m| m.min(later.min.unwrap_or(m))),
        );
        self.max = Some(
            self.max
                .map_or(later.max.unwrap_or(0), |m| m.max(later.max.unwrap_or(m))),
        );
        self.sum += later.sum;
        self.n += later.n;
        self.last = later.last;
    }

    /// The mean, rounded to the column's unit.
    pub fn mean(&self) -> Option<i64> {
        (self.n > 0).then(|| {
            let n = i128::from(self.n);
            // Round half away from zero.
            let q = if self.sum >= 0 {
                (2 * self.sum + n) / (2 * n)
            } else {
                -((-2 * self.sum + n) / (2 * n))
            };
            i64::try_from(q).unwrap_or(0)
        })
    }
}

/// One target's summary of a stretch of samples (a minute in the table).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Rollup {
    /// Start of the stretch, ms.
    pub start_ms: i64,
    pub count: u64,
    pub ok_count: u64,
    pub last_t_ms: i64,
    pub dx_upx: ColumnStat,
    pub dy_upx: ColumnStat,
    pub dx_nm: ColumnStat,
    pub dy_nm: ColumnStat,
}

/// The columns of a raw sample a rollup needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RawValues {
    pub t_ms: i64,
    pub status: u8,
    pub dx_upx: Option<i64>,
    pub dy_upx: Option<i64>,
    pub dx_nm: Option<i64>,
    pub dy_nm: Option<i64>,
}

impl Rollup {
    pub fn add(&mut self, r: &RawValues) {
        self.count += 1;
        self.ok_count += u64::from(r.status == 0);
        self.last_t_ms = self.last_t_ms.max(r.t_ms);
        self.dx_upx.add(r.dx_upx);
        self.dy_upx.add(r.dy_upx);
        self.dx_nm.add(r.dx_nm);
        self.dy_nm.add(r.dy_nm);
    }

    /// Folds the summary of later samples into this one.
    pub fn merge(&mut self, later: &Rollup) {
        self.count += later.count;
        self.ok_count += later.ok_count;
        self.last_t_ms = self.last_t_ms.max(later.last_t_ms);
        self.dx_upx.merge(&later.dx_upx);
        self.dy_upx.merge(&later.dy_upx);
        self.dx_nm.merge(&later.dx_nm);
        self.dy_nm.merge(&later.dy_nm);
    }
}

/// Summarises raw rows (in time order) per minute.
pub fn aggregate_minutes(rows: impl IntoIterator<Item = RawValues>) -> Vec<Rollup> {
    let mut out: Vec<Rollup> = Vec::new();
    for r in rows {
        let start = minute_of(r.t_ms) * MINUTE_MS;
        match out.last_mut() {
            Some(last) if last.start_ms == start => last.add(&r),
            _ => {
                let mut m = Rollup {
                    start_ms: start,
                    ..Default::default()
                };
                m.add(&r);
                out.push(m);
            }
        }
    }
    out
}

/// The raw rows of one target with `from_ms <= t_ms < to_ms`, in time order.
pub fn raw_values(
    conn: &Connection,
    target: i64,
    from_ms: i64,
    to_ms: i64,
) -> Result<Vec<RawValues>, StoreError> {
    let mut st = conn
        .prepare_cached(
            "SELECT t_ms, status, dx_upx, dy_upx, dx_nm, dy_nm FROM samples
             WHERE target = ?1 AND t_ms >= ?2 AND t_ms < ?3 ORDER BY t_ms",
        )
        .map_err(StoreError::sql("prepare the raw read"))?;
    let rows = st
        .query_map(params![target, from_ms, to_ms], |r| {
            Ok(RawValues {
                t_ms: r.get(0)?,
                status: r.get(1)?,
                dx_upx: r.get(2)?,
                dy_upx: r.get(3)?,
                dx_nm: r.get(4)?,
                dy_nm: r.get(5)?,
            })
        })
        .map_err(StoreError::sql("read raw samples"))?;
    rows.collect::<Result<Vec<_>, _>>()
        .map_err(StoreError::sql("read raw samples"))
}

/// The first raw sample time of `target` at or after `from_ms`.
pub fn first_at_or_after(
    conn: &Connection,
    target: i64,
    from_ms: i64,
) -> Result<Option<i64>, StoreError> {
    conn.prepare_cached(
        "SELECT t_ms FROM samples WHERE target = ?1 AND t_ms >= ?2 ORDER BY t_ms LIMIT 1",
    )
    .and_then(|mut s| {
        s.query_row(params![target, from_ms], |r| r.get(0))
            .optional()
    })
    .map_err(StoreError::sql("find the first sample"))
}

fn write_rollup(conn: &Connection, target: i64, m: &Rollup) -> Result<(), StoreError> {
    let c = |s: &ColumnStat| [s.min, s.max, s.mean(), s.last];
    let (x, y, xm, ym) = (c(&m.dx_upx), c(&m.dy_upx), c(&m.dx_nm), c(&m.dy_nm));
    conn.prepare_cached(
        "INSERT OR REPLACE INTO rollups VALUES
         (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18, ?19, ?20, ?21)",
    )
    .and_then(|mut s| {
        s.execute(params![
            target,
            minute_of(m.start_ms),
            m.count as i64,
            m.ok_count as i64,
            m.last_t_ms,
            x[0], x[1], x[2], x[3],
            y[0], y[1], y[2], y[3],
            xm[0], xm[1], xm[2], xm[3],
            ym[0], ym[1], ym[2], ym[3],
        ])
    })
    .map(drop)
    .map_err(StoreError::sql("write a rollup"))
}

/// One bounded round of retention at wall-clock time `now_ms`, in one transaction.
pub fn step(conn: &Connection, policy: &Policy, now_ms: i64) -> Result<StepReport, StoreError> {
    let tx = conn
        .unchecked_transaction()
        .map_err(StoreError::sql("begin retention"))?;
    let mut rep = StepReport::default();
    let targets: Vec<(i64, Option<i64>)> = {
        let mut st = tx
            .prepare_cached("SELECT id, rolled_until_ms FROM targets ORDER BY id")
            .map_err(StoreError::sql("list targets"))?;
        let rows = st
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
            .map_err(StoreError::sql("list targets"))?;
        rows.collect::<Result<_, _>>()
            .map_err(StoreError::sql("list targets"))?
    };
    // Minutes that ended at least settle_ms ago are complete.
    let limit = minute_of(now_ms - policy.settle_ms) * MINUTE_MS;
    for (target, rolled) in targets {
        // Roll up.
        let mut cur = match rolled {
            Some(t) => t,
            None => match first_at_or_after(&tx, target, i64::MIN)? {
                Some(t) => minute_of(t) * MINUTE_MS,
                None => continue,
            },
        };
        let mut done = 0;
        while cur < limit && done < policy.max_minutes_per_step {
            let Some(first) = first_at_or_after(&tx, target, cur)? else {
                cur = limit;
                break;
            };
            let start = minute_of(first) * MINUTE_MS;
            if start >= limit {
                cur = limit;
                break;
            }
            let rows = raw_values(&tx, target, start, start + MINUTE_MS)?;
            for m in aggregate_minutes(rows) {
                write_rollup(&tx, target, &m)?;
            }
            rep.minutes_rolled += 1;
            done += 1;
            cur = start + MINUTE_MS;
        }
        rep.more |= cur < limit && first_at_or_after(&tx, target, cur)?.is_some_and(|t| t < limit);
        if rolled != Some(cur) {
            tx.execute(
                "UPDATE targets SET rolled_until_ms = ?2 WHERE id = ?1",
                params![target, cur],
            )
            .map_err(StoreError::sql("record the rollup progress"))?;
        }
        // Delete raw rows that are both old enough and summarised.
        let until = (now_ms - policy.raw_ms).min(cur);
        if let Some(oldest) = first_at_or_after(&tx, target, i64::MIN)? {
            if oldest < until {
                let chunk_end = until.min(oldest + policy.max_minutes_per_step * MINUTE_MS);
                rep.raw_deleted +=
                    tx.execute(
                        "DELETE FROM samples WHERE target = ?1 AND t_ms < ?2",
                        params![target, chunk_end],
                    )
                    .map_err(StoreError::sql("delete old samples"))? as u64;
                rep.more |= chunk_end < until;
            }
        }
        rep.rollups_deleted += tx
            .execute(
                "DELETE FROM rollups WHERE target = ?1 AND minute < ?2",
                params![target, minute_of(now_ms - policy.rollup_ms)],
            )
            .map_err(StoreError::sql("delete old rollups"))? as u64;
    }
    rep.transitions_deleted = tx
        .execute(
            "DELETE FROM transitions WHERE at_ms < ?1",
            params![now_ms - policy.rollup_ms],
        )
        .map_err(StoreError::sql("delete old transitions"))? as u64;
    tx.commit().map_err(StoreError::sql("commit retention"))?;
    Ok(rep)
}

/// Marks the minutes from `t_ms` on as to be summarised again (a late write).
pub fn invalidate_from(conn: &Connection, target: i64, t_ms: i64) -> Result<(), StoreError> {
    conn.prepare_cached(
        "UPDATE targets SET rolled_until_ms = ?2 WHERE id = ?1 AND rolled_until_ms > ?2",
    )
    .and_then(|mut s| s.execute(params![target, minute_of(t_ms) * MINUTE_MS]))
    .map(drop)
    .map_err(StoreError::sql("mark rollups stale"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(t_ms: i64, dx: i64, status: u8) -> RawValues {
        RawValues {
            t_ms,
            status,
            dx_upx: Some(dx),
            dy_upx: Some(-dx),
            dx_nm: None,
            dy_nm: None,
        }
    }

    #[test]
    fn minutes_get_min_max_mean_last_and_ok_count() {
        let rows = [
            raw(60_000, 5, 0),
            raw(61_000, -3, 1),
            raw(119_999, 10, 0),
            raw(120_000, 7, 2),
        ];
        let m = aggregate_minutes(rows);
        assert_eq!(m.len(), 2);
        assert_eq!(m[0].start_ms, 60_000);
        assert_eq!((m[0].count, m[0].ok_count), (3, 2));
        assert_eq!(m[0].dx_upx.min, Some(-3));
        assert_eq!(m[0].dx_upx.max, Some(10));
        assert_eq!(m[0].dx_upx.mean(), Some(4));
        assert_eq!(m[0].dx_upx.last, Some(10));
        assert_eq!(m[0].dy_upx.min, Some(-10));
        assert_eq!(m[0].dx_nm.n, 0, "NULLs are not values");
        assert_eq!(m[0].dx_nm.mean(), None);
        assert_eq!((m[1].count, m[1].ok_count, m[1].last_t_ms), (1, 0, 120_000));
    }

    #[test]
    fn merging_equals_aggregating_at_once() {
        let rows: Vec<RawValues> = (0..500)
            .map(|i| raw(i * 700, (i * 37) % 101 - 50, (i % 3) as u8))
            .collect();
        let minutes = aggregate_minutes(rows.iter().copied());
        let mut all = minutes[0];
        for m in &minutes[1..] {
            all.merge(m);
        }
        let mut direct = Rollup::default();
        for r in &rows {
            direct.add(r);
        }
        assert_eq!(all.count, direct.count);
        assert_eq!(all.ok_count, direct.ok_count);
        assert_eq!(all.dx_upx, direct.dx_upx);
        assert_eq!(all.last_t_ms, direct.last_t_ms);
    }

    #[test]
    fn mean_rounds_half_away_from_zero() {
        let mut s = ColumnStat::default();
        s.add(Some(1));
        s.add(Some(2));
        assert_eq!(s.mean(), Some(2));
        let mut s = ColumnStat::default();
        s.add(Some(-1));
        s.add(Some(-2));
        assert_eq!(s.mean(), Some(-2));
    }

    #[test]
    fn negative_times_fall_in_the_right_minute() {
        assert_eq!(minute_of(-1), -1);
        assert_eq!(minute_of(0), 0);
        assert_eq!(minute_of(59_999), 0);
    }
}
