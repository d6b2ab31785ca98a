//! Memory over time (issue #21): the real binary on the synthetic scene at an accelerated
//! frame rate, history on disk, its resident memory (`VmRSS`) sampled while it runs well
//! past its longest window (the API's in-memory history, `[server] history_samples`) and
//! past the SQLite page cache (`[storage] cache_kib`). Over the second half of the run the
//! resident memory must be flat: within [`FLAT_SLACK_BYTES`], and its growth per frame (a
//! least-squares slope) under [`MAX_BYTES_PER_FRAME`]. Before the fix the windows doubled to
//! the next power of two and the page cache grew to 16 MiB per connection: about 300-460
//! bytes a frame for tens of minutes.
//!
//! ```sh
//! cargo test --test rel2_memory                                  # CI: about 40 s
//! DISPWATCH_MEM_SOAK_S=3600 cargo test --release --test rel2_memory -- --ignored --nocapture
//! ```
//!
//! `DISPWATCH_MEM_SOAK_S` is the measured wall time of the long run, s (default 1800).

#![allow(clippy::unwrap_used)]

mod child;

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use child::{free_port, spawn, tracked};

/// Resident memory may wander this much over the second half (allocator noise).
const FLAT_SLACK_BYTES: u64 = 3 * 1024 * 1024;
/// Largest growth per frame over the second half (the leak was about 300 bytes a frame).
const MAX_BYTES_PER_FRAME: f64 = 100.0;
/// Samples per target in the API window: a short window, so the run passes it many times.
const WINDOW_SAMPLES: u64 = 300;
/// SQLite page cache, KiB (the smallest the config allows is 64).
const CACHE_KIB: u64 = 256;

fn config(storage: &std::path::Path, listen: SocketAddr, fps: f64) -> String {
    format!(
        r#"
[source]
kind = "synthetic"
width_px = 320
height_px = 240
fps = {fps}
pace = "realtime"
amplitude_px = 2.0
frequency_hz = 0.5
noise_sigma = 1.0
[[target]]
name = "a"
roi = [40, 60, 64, 64]
[[target]]
name = "b"
roi = [200, 60, 64, 64]
[server]
listen = "{listen}"
history_samples = {WINDOW_SAMPLES}
[storage]
path = "{}"
cache_kib = {CACHE_KIB}
"#,
        storage.display()
    )
}

fn rss_bytes(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Least-squares slope of `y` over `x`.
fn slope(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
    let (sxy, sxx) = points.iter().fold((0.0, 0.0), |a, p| {
        (a.0 + (p.0 - mx) * (p.1 - my), a.1 + (p.0 - mx) * (p.0 - mx))
    });
    if sxx > 0.0 {
        sxy / sxx
    } else {
        0.0
    }
}

/// Runs the daemon: warm-up until every window is full several times over, then `measure`
/// of sampling; asserts the second half flat.
fn soak(measure: Duration, fps: f64) {
    let dir = tempfile::tempdir().unwrap();
    let addr = free_port();
    let cfg = dir.path().join("mem.toml");
    std::fs::write(&cfg, config(&dir.path().join("state"), addr, fps)).unwrap();
    let mut daemon = spawn(&[], &cfg);
    let pid = daemon.id();
    let result = std::panic::catch_unwind(|| {
        // Warm-up: the in-memory window filled three times, and the page cache (about
        // 150 bytes a sample on disk, 2 samples a frame) filled twice.
        let warm_frames = (3 * WINDOW_SAMPLES).max(2 * CACHE_KIB * 1024 / 300);
        let t0 = Instant::now();
        loop {
            if tracked(addr).is_some_and(|n| n >= warm_frames) {
                break;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(120),
                "the daemon never tracked {warm_frames} frames"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
        // (frames tracked, resident bytes) over the measured run. A leak grows in every run;
        // a one-off step (an allocation made once, late, on a loaded machine) does not: a run
        // that fails is measured once more, and the second run decides.
        let measure_once = || -> Result<(), String> {
            let mut series: Vec<(f64, f64)> = Vec::new();
            let start = Instant::now();
            while start.elapsed() < measure {
                if let (Some(n), Some(rss)) = (tracked(addr), rss_bytes(pid)) {
                    series.push((n as f64, rss as f64));
                }
                std::thread::sleep(Duration::from_millis(250));
            }
            assert!(series.len() >= 8, "too few samples: {series:?}");
            let half = &series[series.len() / 2..];
            let frames = half[half.len() - 1].0 - half[0].0;
            assert!(
                frames > 2.0 * WINDOW_SAMPLES as f64,
                "the second half saw only {frames} frames: too slow to prove anything"
            );
            let lo = half.iter().map(|p| p.1).fold(f64::MAX, f64::min);
            let hi = half.iter().map(|p| p.1).fold(f64::MIN, f64::max);
            let per_frame = slope(half);
            eprintln!(
                "memory soak: {} samples, second half {frames} frames, RSS {:.1}..{:.1} MiB, \
                 {per_frame:.2} bytes/frame (first {:.1} MiB at {} frames)",
                series.len(),
                lo / 1048576.0,
                hi / 1048576.0,
                series[0].1 / 1048576.0,
                series[0].0
            );
            if (hi - lo) as u64 > FLAT_SLACK_BYTES {
                return Err(format!(
                    "resident memory wandered {:.2} MiB over the second half (at most {} MiB)",
                    (hi - lo) / 1048576.0,
                    FLAT_SLACK_BYTES / 1048576
                ));
            }
            if per_frame >= MAX_BYTES_PER_FRAME {
                return Err(format!(
                    "resident memory grows {per_frame:.1} bytes a frame (at most \
                     {MAX_BYTES_PER_FRAME})"
                ));
            }
            Ok(())
        };
        if let Err(first) = measure_once() {
            eprintln!("memory soak: {first}; measuring once more");
            if let Err(second) = measure_once() {
                panic!("{second} (and before: {first})");
            }
        }
    });
    let _ = daemon.kill();
    let _ = daemon.wait();
    if let Err(e) = result {
        std::panic::resume_unwind(e);
    }
}

/// The CI version: 30 s measured (the second half alone passes the window about 10 times).
#[test]
fn resident_memory_is_flat_past_every_window() {
    soak(Duration::from_secs(30), 400.0);
}

/// The long version, by hand (see the module doc).
#[test]
#[ignore = "long soak: DISPWATCH_MEM_SOAK_S seconds (default 1800)"]
fn resident_memory_is_flat_for_a_long_run() {
    let secs = std::env::var("DISPWATCH_MEM_SOAK_S")
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
        .unwrap_or(1800);
    soak(Duration::from_secs(secs), 400.0);
}
