//! The recent history of every target, in memory until the storage issue lands: a task
//! subscribed to the sample stream keeps the last [`History::capacity`] samples per target,
//! and queries are downsampled keeping each bucket's extremes, so peaks survive.
//!
//! Memory is fixed by `[server] history_samples`: each window is allocated once at exactly
//! that capacity (a `VecDeque` grown by pushes would double to the next power of two, and
//! its ring would then walk through, and keep resident, up to twice the configured window:
//! issue #21), and a kept sample is a compact 56-byte [`Kept`], not the 80-byte
//! [`HistoryPoint`] the endpoint returns.

use std::collections::{HashMap, VecDeque};
use std::sync::Mutex;

use serde::Serialize;

use crate::pipeline::{Handle, Sample, StreamItem};

/// One stored sample (what the history endpoint returns per point).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct HistoryPoint {
    /// Wall clock of the frame, ms since the Unix epoch.
    pub t_ms: i64,
    pub frame_index: u64,
    pub dx_px: f64,
    pub dy_px: f64,
    pub dx_mm: Option<f64>,
    pub dy_mm: Option<f64>,
    /// `ok`, `suspect` or `lost`.
    pub status: &'static str,
}

impl From<&Sample> for HistoryPoint {
    fn from(s: &Sample) -> Self {
        Self {
            t_ms: s.wall_time_ms,
            frame_index: s.frame_index,
            dx_px: s.dx_px,
            dy_px: s.dy_px,
            dx_mm: s.dx_mm,
            dy_mm: s.dy_mm,
            status: s.status.name(),
        }
    }
}

/// One sample as kept in a window (56 bytes): a missing mm value is NaN, the status its
/// enum (a JSON reply has no NaN either: serde_json writes it as `null`).
#[derive(Clone, Copy, Debug)]
struct Kept {
    t_ms: i64,
    frame_index: u64,
    dx_px: f64,
    dy_px: f64,
    dx_mm: f64,
    dy_mm: f64,
    status: crate::track::Status,
}

impl From<&Sample> for Kept {
    fn from(s: &Sample) -> Self {
        Self {
            t_ms: s.wall_time_ms,
            frame_index: s.frame_index,
            dx_px: s.dx_px,
            dy_px: s.dy_px,
            dx_mm: s.dx_mm.unwrap_or(f64::NAN),
            dy_mm: s.dy_mm.unwrap_or(f64::NAN),
            status: s.status,
        }
    }
}

impl From<&Kept> for HistoryPoint {
    fn from(k: &Kept) -> Self {
        let some = |v: f64| (!v.is_nan()).then_some(v);
        Self {
            t_ms: k.t_ms,
            frame_index: k.frame_index,
            dx_px: k.dx_px,
            dy_px: k.dy_px,
            dx_mm: some(k.dx_mm),
            dy_mm: some(k.dy_mm),
            status: k.status.name(),
        }
    }
}

/// Bounded per-target windows, keyed by target name.
pub struct History {
    capacity: usize,
    windows: Mutex<HashMap<String, VecDeque<Kept>>>,
}

impl History {
    /// Keeps at most `capacity` samples per target (oldest dropped first).
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            windows: Mutex::new(HashMap::new()),
        }
    }

    /// Samples kept per target at most.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn push(&self, s: &Sample) {
        let mut w = self.windows.lock().unwrap_or_else(|p| p.into_inner());
        let q = match w.get_mut(&*s.name) {
            Some(q) => q,
            // Allocated once at exactly the bound; the pop below keeps it from growing.
            None => w
                .entry(s.name.to_string())
                .or_insert_with(|| VecDeque::with_capacity(self.capacity)),
        };
        if q.len() >= self.capacity {
            q.pop_front();
        }
        q.push_back(Kept::from(s));
    }

    /// Bytes held by the windows' buffers (their allocated capacity, the memory bound).
    pub fn allocated_bytes(&self) -> usize {
        let w = self.windows.lock().unwrap_or_else(|p| p.into_inner());
        w.values()
            .map(|q| q.capacity() * std::mem::size_of::<Kept>())
            .sum()
    }

    /// The samples of `name` with `from_ms <= t_ms <= to_ms`, at most `max_points` of them.
    pub fn query(
        &self,
        name: &str,
        from_ms: i64,
        to_ms: i64,
        max_points: usize,
    ) -> Vec<HistoryPoint> {
        let w = self.windows.lock().unwrap_or_else(|p| p.into_inner());
        let Some(q) = w.get(name) else {
            return Vec::new();
        };
        // Time stamps only grow within a window, so the range is one contiguous run.
        let start = q.partition_point(|p| p.t_ms < from_ms);
        let end = q.partition_point(|p| p.t_ms <= to_ms);
        if start >= end {
            return Vec::new();
        }
        let (a, b) = q.as_slices();
        let run: Vec<HistoryPoint> = a
            .iter()
            .chain(b)
            .skip(start)
            .take(end - start)
            .map(HistoryPoint::from)
            .collect();
        drop(w);
        downsample(&run, max_points, |p| (p.dx_px, p.dy_px))
    }

    /// Fills the windows from the pipeline's stream until it ends. Lag only loses history
    /// (counted by the pipeline), it never stops the task.
    pub async fn follow(self: std::sync::Arc<Self>, handle: Handle) {
        let mut sub = handle.subscribe();
        while let Some(item) = sub.recv().await {
            if let StreamItem::Batch(b) = item {
                for s in &b.samples {
                    self.push(s);
                }
            }
        }
    }
}

/// At most `max_points` of `points`, in order: the points are cut into `max_points / 4`
/// equal buckets and each bucket keeps the points holding its minimum and maximum of both
/// values (`value` gives them; NaN never wins), so every peak of either value survives.
/// Input no longer than `max_points` comes back whole; `max_points < 4` is treated as 4.
pub fn downsample<T: Copy>(
    points: &[T],
    max_points: usize,
    value: impl Fn(&T) -> (f64, f64),
) -> Vec<T> {
    let max_points = max_points.max(4);
    if points.len() <= max_points {
        return points.to_vec();
    }
    let buckets = max_points / 4;
    let n = points.len();
    let mut out = Vec::with_capacity(buckets * 4);
    let mut keep: Vec<usize> = Vec::with_capacity(4);
    for b in 0..buckets {
        let (lo, hi) = (b * n / buckets, (b + 1) * n / buckets);
        // Indices of min x, max x, min y, max y within the bucket, and their values.
        let mut ext = [lo; 4];
        let (x0, y0) = value(&points[lo]);
        let mut val = [x0, x0, y0, y0];
        for (i, p) in points.iter().enumerate().take(hi).skip(lo) {
            let (x, y) = value(p);
            let cand = [x, x, y, y];
            for k in 0..4 {
                let better = if k % 2 == 0 {
                    cand[k] < val[k]
                } else {
                    cand[k] > val[k]
                };
                if better || (val[k].is_nan() && !cand[k].is_nan()) {
                    ext[k] = i;
                    val[k] = cand[k];
                }
            }
        }
        keep.clear();
        keep.extend_from_slice(&ext);
        keep.sort_unstable();
        keep.dedup();
        out.extend(keep.iter().map(|&i| points[i]));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(n: usize) -> Vec<(f64, f64)> {
        (0..n)
            .map(|i| ((i as f64 * 0.01).sin(), (i as f64 * 0.003).cos()))
            .collect()
    }

    #[test]
    fn short_input_is_returned_whole() {
        let s = series(10);
        assert_eq!(downsample(&s, 10, |p| *p), s);
        assert_eq!(downsample(&s, 100, |p| *p), s);
        assert!(downsample::<(f64, f64)>(&[], 5, |p| *p).is_empty());
    }

    #[test]
    fn never_more_than_max_points_and_in_order() {
        let s: Vec<(usize, (f64, f64))> = series(10_007).into_iter().enumerate().collect();
        for max in [4, 5, 7, 100, 999, 10_006] {
            let d = downsample(&s, max, |p| p.1);
            assert!(d.len() <= max, "{} > {max}", d.len());
            assert!(d.len() >= max / 4);
            assert!(
                d.windows(2).all(|w| w[0].0 < w[1].0),
                "order kept, no duplicates"
            );
        }
    }

    #[test]
    fn peaks_survive() {
        let mut s = vec![(0.0, 0.0); 100_000];
        s[31_337] = (9.0, 0.0);
        s[77_777] = (0.0, -5.0);
        s[5] = (-3.0, 4.0);
        let d = downsample(&s, 40, |p| *p);
        assert!(d.contains(&(9.0, 0.0)));
        assert!(d.contains(&(0.0, -5.0)));
        assert!(d.contains(&(-3.0, 4.0)));
        let (mx, mn) = d
            .iter()
            .fold((f64::MIN, f64::MAX), |a, p| (a.0.max(p.0), a.1.min(p.1)));
        assert_eq!((mx, mn), (9.0, -5.0));
    }

    #[test]
    fn nan_never_hides_a_value() {
        let mut s = vec![(f64::NAN, f64::NAN); 1000];
        s[500] = (2.0, 3.0);
        let d = downsample(&s, 4, |p| *p);
        assert!(d.iter().any(|p| p.0 == 2.0));
    }

    #[test]
    fn window_is_bounded_and_queried_by_time() {
        let h = History::new(5);
        for i in 0..8u64 {
            h.push(&Sample {
                frame_index: i,
                source_time_s: 0.0,
                wall_time_ms: 1000 + i as i64 * 10,
                target: 0,
                name: "a".into(),
                dx_px: i as f64,
                dy_px: 0.0,
                dx_mm: None,
                dy_mm: None,
                status: crate::track::Status::Ok,
                quality: Default::default(),
            });
        }
        let all = h.query("a", i64::MIN, i64::MAX, 100);
        assert_eq!(
            all.iter().map(|p| p.frame_index).collect::<Vec<_>>(),
            [3, 4, 5, 6, 7]
        );
        let some = h.query("a", 1040, 1060, 100);
        assert_eq!(
            some.iter().map(|p| p.frame_index).collect::<Vec<_>>(),
            [4, 5, 6]
        );
        assert!(h.query("a", 2000, 3000, 100).is_empty());
        assert!(h.query("nope", i64::MIN, i64::MAX, 100).is_empty());
    }

    /// Issue #21: the window's memory is the configured bound, not the next power of two
    /// a growing `VecDeque` doubles to (which its ring then walks through and keeps
    /// resident), and a kept sample stays compact.
    #[test]
    fn window_memory_is_exactly_the_bound() {
        assert!(std::mem::size_of::<Kept>() <= 56);
        for cap in [5usize, 100, 36_000] {
            let h = History::new(cap);
            for i in 0..(3 * cap as u64) {
                h.push(&Sample {
                    frame_index: i,
                    source_time_s: 0.0,
                    wall_time_ms: i as i64,
                    target: 0,
                    name: "a".into(),
                    dx_px: 0.0,
                    dy_px: 0.0,
                    dx_mm: Some(1.0),
                    dy_mm: None,
                    status: crate::track::Status::Ok,
                    quality: Default::default(),
                });
            }
            assert_eq!(
                h.allocated_bytes(),
                cap * std::mem::size_of::<Kept>(),
                "capacity {cap}"
            );
            let last = h.query("a", i64::MIN, i64::MAX, 100_000);
            assert_eq!(last.len(), cap);
            assert_eq!((last[0].dx_mm, last[0].dy_mm), (Some(1.0), None));
        }
    }

    proptest::proptest! {
        #[test]
        fn downsampling_keeps_extremes_order_and_bound(
            xs in proptest::collection::vec((-1e3f64..1e3, -1e3f64..1e3), 0..3000),
            max in 4usize..500,
        ) {
            let pts: Vec<(usize, (f64, f64))> = xs.iter().copied().enumerate().collect();
            let d = downsample(&pts, max, |p| p.1);
            proptest::prop_assert!(d.len() <= max);
            proptest::prop_assert!(d.windows(2).all(|w| w[0].0 < w[1].0));
            // Every extreme of either value survives.
            let ext = |v: &[(usize, (f64, f64))]| {
                v.iter().fold([f64::MAX, f64::MIN, f64::MAX, f64::MIN], |e, p| {
                    [e[0].min(p.1 .0), e[1].max(p.1 .0), e[2].min(p.1 .1), e[3].max(p.1 .1)]
                })
            };
            proptest::prop_assert_eq!(ext(&d), ext(&pts));
        }
    }
}
