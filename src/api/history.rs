//! The recent history of every target, in memory until the storage issue lands: a task
//! subscribed to the sample stream keeps the last [`History::capacity`] samples per target,
//! and queries are downsampled keeping each bucket's extremes, so peaks survive.
//!
//! Memory is fixed by `[server] history_samples`: each window is allocated once at exactly
//! that capacity (a `VecDeque` grown by pushes would double to the next power of two, and
//! its ring would then walk through, and keep resident, up to twice the configured window:
//! issue #21), and a kept sample is a compact 28-byte [`Kept`] (offsets from a per-window
//! base, `f32` values), not the 80-byte [`HistoryPoint`] the endpoint returns.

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

/// One sample as kept in a window (28 bytes): the time and frame index as offsets from the
/// window's base ([`Window`]), the four values as `f32` (a relative precision of 6e-8: below
/// 2000 px a step under 1.3e-4 px, far under any tracker's noise; the store keeps the `f64`
/// values), a missing mm value NaN, the status its enum (a JSON reply has no NaN either:
/// serde_json writes it as `null`).
#[derive(Clone, Copy, Debug)]
struct Kept {
    dt_ms: u32,
    dframe: u32,
    dx_px: f32,
    dy_px: f32,
    dx_mm: f32,
    dy_mm: f32,
    status: crate::track::Status,
}

/// `v` as the `f64` with the shortest decimal form that reads back as `v` (what the
/// endpoint returns: `0.123`, not the `0.12300000339746475` a plain widening gives).
fn widen(v: f32) -> f64 {
    if !v.is_finite() || v == v.trunc() {
        return v as f64;
    }
    let mut b = [0u8; 32];
    let mut w = std::io::Cursor::new(&mut b[..]);
    use std::io::Write;
    // `{}` of an f32 is its shortest round-trip decimal form; it always fits in 32 bytes
    // for a finite value that is not an integer (at most 9 significant digits, plus sign,
    // point and zeros down to 1e-7; smaller values use exponent form via `{:e}`).
    let text = if v.abs() >= 1e-5 {
        write!(w, "{v}")
    } else {
        write!(w, "{v:e}")
    };
    let n = w.position() as usize;
    text.ok()
        .and_then(|_| std::str::from_utf8(&b[..n]).ok()?.parse().ok())
        .unwrap_or(v as f64)
}

/// The kept samples of one target: offsets from a base time and frame index.
struct Window {
    t0_ms: i64,
    frame0: u64,
    q: VecDeque<Kept>,
}

impl Window {
    fn with_capacity(capacity: usize) -> Self {
        Self {
            t0_ms: 0,
            frame0: 0,
            q: VecDeque::with_capacity(capacity),
        }
    }

    fn t_ms(&self, k: &Kept) -> i64 {
        self.t0_ms + k.dt_ms as i64
    }

    /// `s`'s offsets from the base, when they fit.
    fn offsets(&self, t_ms: i64, frame: u64) -> Option<(u32, u32)> {
        let dt = u32::try_from(t_ms.checked_sub(self.t0_ms)?).ok()?;
        let df = u32::try_from(frame.checked_sub(self.frame0)?).ok()?;
        Some((dt, df))
    }

    /// Appends `s`, dropping the oldest sample when `capacity` are kept. When `s` is earlier
    /// than the base (the wall clock stepped back, the frame counter restarted) or more than
    /// 2^32 ms (49.7 days) or 2^32 frames past it, the base moves to the smallest time and
    /// index of the window and `s`; samples that still do not fit (a window spanning more
    /// than 49.7 days or 2^32 frames) are dropped oldest first, the only samples a window
    /// drops besides the count bound.
    fn push(&mut self, s: &Sample, capacity: usize) {
        if self.q.len() >= capacity {
            self.q.pop_front();
        }
        let frame = s.frame_index;
        if self.q.is_empty() {
            self.t0_ms = s.wall_time_ms;
            self.frame0 = frame;
        }
        let (dt_ms, dframe) = match self.offsets(s.wall_time_ms, frame) {
            Some(o) => o,
            None => {
                self.rebase(s.wall_time_ms, frame);
                // The new sample is inside the new base's reach by construction.
                self.offsets(s.wall_time_ms, frame).unwrap_or((0, 0))
            }
        };
        self.q.push_back(Kept {
            dt_ms,
            dframe,
            dx_px: s.dx_px as f32,
            dy_px: s.dy_px as f32,
            dx_mm: s.dx_mm.map_or(f32::NAN, |v| v as f32),
            dy_mm: s.dy_mm.map_or(f32::NAN, |v| v as f32),
            status: s.status,
        });
    }

    /// Moves the base so that a sample at (`t_ms`, `frame`) fits, dropping the oldest samples
    /// that cannot be expressed from a base that also reaches it.
    fn rebase(&mut self, t_ms: i64, frame: u64) {
        let reach = |a: i64, b: i64| (a - b).unsigned_abs() <= u32::MAX as u64;
        let reach_f = |a: u64, b: u64| a.abs_diff(b) <= u32::MAX as u64;
        // Oldest first: drop what cannot share a base with the new sample.
        while let Some(k) = self.q.front() {
            let (kt, kf) = (self.t0_ms + k.dt_ms as i64, self.frame0 + k.dframe as u64);
            if reach(kt, t_ms) && reach_f(kf, frame) {
                break;
            }
            self.q.pop_front();
        }
        let (t0, f0) = self.q.iter().fold((t_ms, frame), |(t, f), k| {
            (
                t.min(self.t0_ms + k.dt_ms as i64),
                f.min(self.frame0 + k.dframe as u64),
            )
        });
        let (old_t0, old_f0) = (self.t0_ms, self.frame0);
        for k in self.q.iter_mut() {
            let (kt, kf) = (old_t0 + k.dt_ms as i64, old_f0 + k.dframe as u64);
            k.dt_ms = (kt - t0) as u32;
            k.dframe = (kf - f0) as u32;
        }
        self.t0_ms = t0;
        self.frame0 = f0;
    }

    fn point(&self, k: &Kept) -> HistoryPoint {
        let some = |v: f32| (!v.is_nan()).then(|| widen(v));
        HistoryPoint {
            t_ms: self.t_ms(k),
            frame_index: self.frame0 + k.dframe as u64,
            dx_px: widen(k.dx_px),
            dy_px: widen(k.dy_px),
            dx_mm: some(k.dx_mm),
            dy_mm: some(k.dy_mm),
            status: k.status.name(),
        }
    }
}

/// Bounded per-target windows, keyed by target name.
pub struct History {
    capacity: usize,
    windows: Mutex<HashMap<String, Window>>,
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
            // Allocated once at exactly the bound; the pop in `Window::push` keeps it from
            // growing.
            None => w
                .entry(s.name.to_string())
                .or_insert_with(|| Window::with_capacity(self.capacity)),
        };
        q.push(s, self.capacity);
    }

    /// Bytes held by the windows' buffers (their allocated capacity, the memory bound).
    pub fn allocated_bytes(&self) -> usize {
        let w = self.windows.lock().unwrap_or_else(|p| p.into_inner());
        w.values()
            .map(|q| q.q.capacity() * std::mem::size_of::<Kept>())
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
        let Some(win) = w.get(name) else {
            return Vec::new();
        };
        let q = &win.q;
        // Time stamps only grow within a window, so the range is one contiguous run.
        let start = q.partition_point(|p| win.t_ms(p) < from_ms);
        let end = q.partition_point(|p| win.t_ms(p) <= to_ms);
        if start >= end {
            return Vec::new();
        }
        let (a, b) = q.as_slices();
        let run: Vec<Kept> = a
            .iter()
            .chain(b)
            .skip(start)
            .take(end - start)
            .copied()
            .collect();
        // Downsampled on the kept values (the same extremes), widened after.
        let kept = downsample(&run, max_points, |p| (p.dx_px as f64, p.dy_px as f64));
        kept.iter().map(|k| win.point(k)).collect()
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
        assert_eq!(std::mem::size_of::<Kept>(), 28);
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

    fn sample(frame_index: u64, wall_time_ms: i64, dx_px: f64) -> Sample {
        Sample {
            frame_index,
            source_time_s: 0.0,
            wall_time_ms,
            target: 0,
            name: "a".into(),
            dx_px,
            dy_px: -dx_px,
            dx_mm: Some(dx_px * 0.05),
            dy_mm: None,
            status: crate::track::Status::Suspect,
            quality: Default::default(),
        }
    }

    #[test]
    fn kept_values_come_back_at_their_shortest_f32_form() {
        let h = History::new(10);
        let vals = [0.123456789, -1234.56789, 3.0, 1e-7, -0.0, 0.5];
        for (i, v) in vals.iter().enumerate() {
            h.push(&sample(
                1_000_000_000_000 + i as u64,
                1_700_000_000_000 + i as i64,
                *v,
            ));
        }
        let got = h.query("a", i64::MIN, i64::MAX, 100);
        assert_eq!(got.len(), vals.len());
        for (p, v) in got.iter().zip(vals) {
            // Within f32's relative precision, and printed short.
            assert!((p.dx_px - v).abs() <= v.abs() * 1e-7, "{} vs {v}", p.dx_px);
            assert_eq!(p.dx_px, (v as f32).to_string().parse::<f64>().unwrap());
            assert_eq!(p.dy_px, -p.dx_px);
            assert!((p.dx_mm.unwrap() - v * 0.05).abs() <= v.abs() * 1e-8);
            assert_eq!(p.dy_mm, None);
            assert_eq!(p.status, "suspect");
        }
        assert_eq!(got[0].dx_px, 0.12345679);
        assert_eq!(got[0].t_ms, 1_700_000_000_000);
        assert_eq!(got[5].frame_index, 1_000_000_000_005);
        assert!(widen(f32::NAN).is_nan());
        assert_eq!(widen(1e-30), 1e-30);
    }

    #[test]
    fn time_and_frame_offsets_rebase_without_losing_samples() {
        let h = History::new(100);
        let day = 86_400_000i64;
        // 40 days from the base: fits in the 49.7 days a u32 of ms reaches.
        h.push(&sample(5, 0, 1.0));
        h.push(&sample(6, 40 * day, 2.0));
        let all = h.query("a", i64::MIN, i64::MAX, 100);
        assert_eq!(all.iter().map(|p| p.dx_px).collect::<Vec<_>>(), [1.0, 2.0]);
        // 70 days: the base moves; the sample of day 0 cannot share one with it (the window
        // would span more than 49.7 days) and goes.
        h.push(&sample(7, 70 * day, 3.0));
        // The frame counter restarts (a new source) and the clock steps back a little: the
        // base moves down, nothing is lost.
        h.push(&sample(0, 70 * day - 5, 4.0));
        let all = h.query("a", i64::MIN, i64::MAX, 100);
        assert_eq!(
            all.iter()
                .map(|p| (p.frame_index, p.t_ms, p.dx_px))
                .collect::<Vec<_>>(),
            [
                (6, 40 * day, 2.0),
                (7, 70 * day, 3.0),
                (0, 70 * day - 5, 4.0)
            ]
        );
        h.push(&sample(8, 100 * day, 5.0));
        let all = h.query("a", i64::MIN, i64::MAX, 100);
        assert_eq!(
            all.iter().map(|p| p.dx_px).collect::<Vec<_>>(),
            [3.0, 4.0, 5.0]
        );
        // 2^33 frames on: no kept sample shares a base with it.
        h.push(&sample(8 + (1 << 33), 100 * day + 1, 6.0));
        let all = h.query("a", i64::MIN, i64::MAX, 100);
        assert_eq!(
            all.iter()
                .map(|p| (p.frame_index, p.dx_px))
                .collect::<Vec<_>>(),
            [(8 + (1 << 33), 6.0)]
        );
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
