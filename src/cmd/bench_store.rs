//! `dispwatch bench store`: the history store's figures for the README.
//!
//! - sustained insert rate: samples/s through the real path (channel -> writer thread ->
//!   batched transactions), 3 targets per frame like the demo, one writer thread;
//! - size on disk per million samples (file after the log is checkpointed);
//! - one-day query: a day of one target at 60 samples/s (5,184,000 rows), rolled up, then
//!   the whole day asked for at 2,000 points (median of repeated queries), and a 10-minute
//!   raw query downsampled to 2,000 points as the API does.

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::pipeline::{Sample, SampleBatch, SampleQuality};
use crate::store::{self, retention, schema, StoreError, StoreOptions};
use crate::track::Status;

/// Samples per second of one target (a 60 frames/s camera).
const RATE_HZ: i64 = 60;
const T0_MS: i64 = 1_700_000_040_000;

/// The measured figures.
#[derive(Clone, Debug)]
pub struct StoreFigures {
    pub insert_samples: u64,
    pub insert_samples_per_s: f64,
    pub bytes_per_million: f64,
    pub day_rows: u64,
    pub day_insert_samples_per_s: f64,
    pub rollup_s: f64,
    pub day_query_ms: f64,
    pub day_query_points: usize,
    pub raw_query_ms: f64,
    pub raw_query_points: usize,
}

/// A frame of `targets` samples at 60 Hz with sine motion and typical quality figures.
pub fn frame_batch(frame: u64, targets: usize) -> Arc<SampleBatch> {
    let t_ms = T0_MS + (frame as i64 * 1000) / RATE_HZ;
    let s = frame as f64 / RATE_HZ as f64;
    let samples = (0..targets)
        .map(|i| {
            let dx = 0.8 * (s * 1.3 + i as f64).sin() + 0.01 * ((frame * 7919) % 13) as f64;
            let dy = 2.0 * (s * 0.5 + i as f64).cos();
            Sample {
                frame_index: frame,
                source_time_s: s,
                wall_time_ms: t_ms,
                target: i,
                name: Arc::from(format!("t{i}")),
                dx_px: dx,
                dy_px: dy,
                dx_mm: Some(dx * 0.5),
                dy_mm: Some(dy * 0.5),
                status: Status::Ok,
                quality: SampleQuality {
                    inliers: 15,
                    points: 16,
                    zncc: 0.987,
                    residual: 2.13,
                    fb_error_px: f32::NAN,
                    crosscheck_px: f32::NAN,
                    ..Default::default()
                },
            }
        })
        .collect();
    Arc::new(SampleBatch::new(frame, s, t_ms, samples))
}

/// Feeds `frames` frames of `targets` targets through a store at `path`; returns the store
/// (closed) and the elapsed time.
fn fill(path: &Path, frames: u64, targets: usize) -> Result<Duration, StoreError> {
    let mut o = StoreOptions::new(path.to_path_buf());
    o.retention_every = Duration::from_secs(3600 * 24);
    // Room for a whole chunk: the producer must not be the one dropping.
    o.channel_capacity = 1 << 16;
    let st = store::start(o)?;
    // Make the batches first: the figure is the writer's, not the sample builder's.
    let chunk = 20_000u64;
    let mut elapsed = Duration::ZERO;
    let mut f = 0;
    while f < frames {
        let n = chunk.min(frames - f);
        let batches: Vec<_> = (f..f + n).map(|i| frame_batch(i, targets)).collect();
        let t = Instant::now();
        for b in batches {
            st.record_batch(b);
        }
        st.flush_blocking(Duration::from_secs(600));
        elapsed += t.elapsed();
        f += n;
    }
    let s = st.stats();
    if s.dropped_channel_batches > 0 || s.state != store::StoreState::Ok {
        return Err(StoreError::Open {
            path: path.to_path_buf(),
            reason: format!("benchmark run lost data: {s:?}"),
        });
    }
    st.close(Duration::from_secs(600));
    Ok(elapsed)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Runs the benchmark in `dir`; `quick` uses an hour instead of a day and fewer samples.
pub fn measure(dir: &Path, quick: bool) -> Result<StoreFigures, StoreError> {
    // 1. Insert rate and size, 3 targets.
    let ins = dir.join("insert.sqlite");
    let frames: u64 = if quick { 100_000 } else { 1_000_000 };
    let took = fill(&ins, frames, 3)?;
    let samples = frames * 3;
    let bytes = std::fs::metadata(&ins).map(|m| m.len()).unwrap_or(0);

    // 2. A day of one target, rolled up.
    let day = dir.join("day.sqlite");
    let day_frames: u64 = if quick { 3600 * 60 } else { 86_400 * 60 };
    let day_took = fill(&day, day_frames, 1)?;
    let conn = schema::open_rw(&day)?;
    let policy = retention::Policy {
        raw_ms: 3650 * 86_400_000,
        max_minutes_per_step: 100,
        ..Default::default()
    };
    let t = Instant::now();
    let end = T0_MS + (day_frames as i64 * 1000) / RATE_HZ + 60_000;
    while retention::step(&conn, &policy, end)?.more {}
    let rollup_s = t.elapsed().as_secs_f64();
    drop(conn);
    let conn = schema::open_ro(&day)?;
    let mut times = Vec::new();
    let mut day_points = 0;
    for _ in 0..21 {
        let t = Instant::now();
        let h = store::query::history(&conn, "t0", T0_MS, end, 2000)?;
        times.push(t.elapsed().as_secs_f64() * 1000.0);
        day_points = h.len();
    }
    let mut raw_times = Vec::new();
    let mut raw_points = 0;
    for _ in 0..11 {
        let t = Instant::now();
        let h = store::query::history(&conn, "t0", T0_MS, T0_MS + 600_000, 2000)?;
        if let store::History::Raw(r) = h {
            raw_points = crate::api::downsample(&r, 2000, |p| (p.dx_px, p.dy_px)).len();
        }
        raw_times.push(t.elapsed().as_secs_f64() * 1000.0);
    }
    Ok(StoreFigures {
        insert_samples: samples,
        insert_samples_per_s: samples as f64 / took.as_secs_f64(),
        bytes_per_million: bytes as f64 * 1e6 / samples as f64,
        day_rows: day_frames,
        day_insert_samples_per_s: day_frames as f64 / day_took.as_secs_f64(),
        rollup_s,
        day_query_ms: median(times),
        day_query_points: day_points,
        raw_query_ms: median(raw_times),
        raw_query_points: raw_points,
    })
}

/// The figures as a table.
pub fn run(quick: bool) -> Result<String, StoreError> {
    let dir = tempfile_dir()?;
    let f = measure(&dir, quick);
    let _ = std::fs::remove_dir_all(&dir);
    let f = f?;
    Ok(format!(
        "history store ({} build)\n\
         insert, 3 targets/frame, one writer thread: {:.0} samples/s ({} samples)\n\
         size on disk: {:.1} MB per million samples\n\
         insert, 1 target ({} rows): {:.0} samples/s; rolling up took {:.1} s\n\
         query of the whole range ({} rows) at 2000 points: {:.2} ms median ({} minute envelopes)\n\
         query of 10 minutes raw (36000 rows) downsampled to 2000 points: {:.2} ms median ({} points)\n",
        if cfg!(debug_assertions) { "debug" } else { "release" },
        f.insert_samples_per_s,
        f.insert_samples,
        f.bytes_per_million / 1e6,
        f.day_rows,
        f.day_insert_samples_per_s,
        f.rollup_s,
        f.day_rows,
        f.day_query_ms,
        f.day_query_points,
        f.raw_query_ms,
        f.raw_query_points,
    ))
}

fn tempfile_dir() -> Result<std::path::PathBuf, StoreError> {
    let dir = std::env::temp_dir().join(format!("dispwatch-bench-store-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| StoreError::Folder {
        path: dir.clone(),
        reason: e.to_string(),
    })?;
    Ok(dir)
}
