//! Whole-pipeline benchmarks: in-memory replay -> ring -> tracker thread -> broadcast, with
//! 4 targets.
//!
//! - `pipeline/throughput/{1080p,2160p}`: frames/s as fast as possible (block policy: the
//!   source waits for the tracker, so nothing is dropped), criterion-measured.
//! - latency (printed): frame arrival to sample on the broadcast, median and p99, with the
//!   source paced at 1000 frames/s (1080p) and 250 frames/s (2160p) under drop-oldest, and
//!   the drops that pacing caused (must be 0).
//! - overload (printed): tracker slowed to 1 ms/frame behind a 2000 frames/s source: ring
//!   occupancy, RSS at 1 s and 3 s, and the counters adding up.
//!
//! Run: `cargo bench --bench pipeline` (add `-- --quick` for a short run).

#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use criterion::{criterion_group, BenchmarkId, Criterion, Throughput};
use dispwatch::capture::replay::MemoryReplay;
use dispwatch::capture::synthetic::SyntheticScene;
use dispwatch::config::{Config, Pace, SyntheticConfig};
use dispwatch::pipeline::{self, PipelineOptions, StreamItem};
use dispwatch::track::{Frame, Roi};

/// One whole period of the scene's 0.5 Hz sine at 30 frames/s, so the looped replay moves
/// smoothly across the loop point instead of jumping back (which would measure the tracker's
/// re-acquisition, not its steady state).
const LOOP_FRAMES: u64 = 60;

fn config(w: u32, h: u32, policy: &str) -> Config {
    let t = |x: u32, y: u32| format!("[[target]]\nname = \"t{x}_{y}\"\nroi = [{x}, {y}, 96, 96]\n");
    let text = format!(
        "[source]\nkind = \"replay\"\npath = \"mem\"\n{}{}{}{}[pipeline]\nring_capacity = 32\ndrop_policy = \"{policy}\"\nbroadcast_capacity = 4096\n",
        t(w / 5, h / 5),
        t(3 * w / 5, h / 5),
        t(w / 5, 3 * h / 5),
        t(3 * w / 5, 3 * h / 5)
    );
    Config::parse(&text, "bench").expect("bench config")
}

fn frames(cfg: &Config, w: u32, h: u32, n: u64) -> Vec<Frame> {
    let rois: Vec<Roi> = cfg.targets.iter().map(|t| t.roi()).collect();
    let sc = SyntheticConfig {
        width_px: w,
        height_px: h,
        fps: 30.0,
        amplitude_px: 2.0,
        noise_sigma: 1.0,
        ..Default::default()
    };
    let mut scene = SyntheticScene::new(&sc, &rois, None, None);
    (0..n).map(|i| scene.render(i)).collect()
}

/// Runs `n` frames through a fresh pipeline; returns the time from start to the last batch.
fn run_frames(cfg: &Config, fr: &[Frame], n: u64, fps: f64, pace: Pace) -> (Duration, Vec<f64>) {
    let src = MemoryReplay::new(fr.to_vec(), fps, pace, Some(n));
    let t0 = Instant::now();
    let p = pipeline::prepare(cfg, Box::new(src), PipelineOptions::default()).expect("prepare");
    let mut sub = p.handle().subscribe();
    let h = p.start().expect("start");
    let mut lat_us = Vec::with_capacity(n as usize);
    let mut got = 0;
    while got < n {
        match sub.blocking_recv() {
            Some(StreamItem::Batch(b)) => {
                lat_us.push(b.arrived.elapsed().as_secs_f64() * 1e6);
                got += 1;
            }
            Some(StreamItem::Lagged(k)) => got += k,
            None => break,
        }
        if h.source_status().state == pipeline::SourceState::Ended
            && h.counters().in_flight == 0
            && got + h.counters().dropped >= n
        {
            break;
        }
    }
    let el = t0.elapsed();
    let c = h.shutdown_blocking(Duration::from_secs(10)).counters;
    assert_eq!(c.produced, c.tracked + c.dropped + c.in_flight);
    (el, lat_us)
}

fn throughput(c: &mut Criterion) {
    let mut g = c.benchmark_group("pipeline/throughput");
    for (name, w, h) in [("1080p", 1920u32, 1080u32), ("2160p", 3840, 2160)] {
        let cfg = config(w, h, "block");
        let fr = frames(&cfg, w, h, LOOP_FRAMES);
        g.throughput(Throughput::Elements(1));
        g.bench_with_input(BenchmarkId::from_parameter(name), &(), |b, _| {
            b.iter_custom(|iters| run_frames(&cfg, &fr, iters.max(1), 1000.0, Pace::Fast).0)
        });
    }
    g.finish();
}

/// Cost of the demo source: one synthetic 1080p frame with 4 targets, shake and noise.
fn synthetic_render(c: &mut Criterion) {
    let cfg = config(1920, 1080, "block");
    let rois: Vec<Roi> = cfg.targets.iter().map(|t| t.roi()).collect();
    let sc = SyntheticConfig {
        width_px: 1920,
        height_px: 1080,
        shake_px: 1.0,
        noise_sigma: 2.0,
        ..Default::default()
    };
    let mut scene = SyntheticScene::new(&sc, &rois, Some(rois[0]), None);
    let mut i = 0;
    let mut g = c.benchmark_group("synthetic/render");
    g.throughput(Throughput::Elements(1));
    g.bench_function("1080p", |b| {
        b.iter(|| {
            i += 1;
            scene.render(i)
        })
    });
    g.finish();
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1)?.parse::<u64>().ok())
        .map(|pages| pages * 4)
        .unwrap_or(0)
}

fn latency_and_overload() {
    for (name, w, h, fps) in [
        ("1080p", 1920u32, 1080u32, 1000.0),
        ("2160p", 3840, 2160, 250.0),
    ] {
        let cfg = config(w, h, "drop-oldest");
        let fr = frames(&cfg, w, h, LOOP_FRAMES);
        let n = (fps * 3.0) as u64;
        let src = MemoryReplay::new(fr.to_vec(), fps, Pace::Realtime, Some(n));
        let p =
            pipeline::prepare(&cfg, Box::new(src), PipelineOptions::default()).expect("prepare");
        let mut sub = p.handle().subscribe();
        let hd = p.start().expect("start");
        let mut lat = Vec::new();
        while let Some(item) = sub.blocking_recv() {
            if let StreamItem::Batch(b) = item {
                lat.push(b.arrived.elapsed().as_secs_f64() * 1e3);
                if b.frame_index + 1 >= n {
                    break;
                }
            }
        }
        let c = hd.shutdown_blocking(Duration::from_secs(10)).counters;
        println!(
            "latency {name} paced at {fps} frames/s, drop-oldest: median {:.3} ms, p99 {:.3} ms, max {:.3} ms; produced {} tracked {} dropped {}",
            percentile(&mut lat, 0.5),
            percentile(&mut lat, 0.99),
            percentile(&mut lat, 1.0),
            c.produced,
            c.tracked,
            c.dropped
        );
    }
    let cfg = config(1920, 1080, "drop-oldest");
    let fr = frames(&cfg, 1920, 1080, LOOP_FRAMES);
    let src = MemoryReplay::new(fr, 2000.0, Pace::Realtime, None);
    let hd = pipeline::start_with(
        &cfg,
        Box::new(src),
        PipelineOptions {
            throttle: Duration::from_millis(1),
        },
    )
    .expect("start");
    let mut max_len = 0;
    let t0 = Instant::now();
    let mut rss1 = 0;
    while t0.elapsed() < Duration::from_secs(3) {
        let c = hd.counters();
        max_len = max_len.max(c.ring_len);
        assert_eq!(c.produced, c.tracked + c.dropped + c.in_flight);
        if rss1 == 0 && t0.elapsed() >= Duration::from_secs(1) {
            rss1 = rss_kib();
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let rss3 = rss_kib();
    let c = hd.shutdown_blocking(Duration::from_secs(10)).counters;
    println!(
        "overload 1080p, source 2000 frames/s, tracker +1 ms/frame, ring 32: produced {} = tracked {} + dropped {} + in flight {}; ring max {} (high water {}), RSS {} MiB at 1 s, {} MiB at 3 s",
        c.produced,
        c.tracked,
        c.dropped,
        c.in_flight,
        max_len,
        c.ring_high_water,
        rss1 / 1024,
        rss3 / 1024
    );
    assert!(c.ring_high_water <= c.ring_capacity);
    assert_eq!(c.produced, c.tracked + c.dropped + c.in_flight);
}

criterion_group!(benches, throughput, synthetic_render);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    latency_and_overload();
}
