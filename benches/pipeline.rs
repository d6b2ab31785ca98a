//! Whole-pipeline benchmarks: in-memory replay -> ring -> tracker thread -> broadcast, with
//! 4 targets.
//!
//! - `pipeline/throughput/{1080p,2160p}`: frames/s as fast as possible (block policy: the
//!   source waits for the tracker, so nothing is dropped), criterion-measured.
//! - latency (printed): frame arrival to its batch on the broadcast, median, p99 and max,
//!   split into the wait in the ring and the tracking, plus the time until a subscriber
//!   thread holds it; the source paced at camera rates up to 1000 frames/s (1080p) and
//!   250 frames/s (2160p) under drop-oldest, and the drops that pacing caused (must be 0).
//!   Set `DISPWATCH_BENCH_LATENCY_ONLY=1` to skip the criterion part.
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
    config_rt(w, h, policy, 0)
}

/// As [`config`], with the capture and tracker threads at `SCHED_FIFO` priority `rt`.
fn config_rt(w: u32, h: u32, policy: &str, rt: u8) -> Config {
    let t = |x: u32, y: u32| format!("[[target]]\nname = \"t{x}_{y}\"\nroi = [{x}, {y}, 96, 96]\n");
    let text = format!(
        "[source]\nkind = \"replay\"\npath = \"mem\"\n{}{}{}{}[pipeline]\nring_capacity = 32\ndrop_policy = \"{policy}\"\nbroadcast_capacity = 4096\nrealtime_priority = {rt}\n",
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

/// Cost of the frozen-frame digest the worker computes for every frame (4 targets).
fn digest(c: &mut Criterion) {
    let cfg = config(1920, 1080, "block");
    let rois: Vec<Roi> = cfg.targets.iter().map(|t| t.roi()).collect();
    let fr = frames(&cfg, 1920, 1080, 1);
    let mut g = c.benchmark_group("pipeline/frame_digest");
    g.throughput(Throughput::Elements(1));
    g.bench_function("1080p, 4 targets", |b| {
        b.iter(|| dispwatch::pipeline::frame_digest(std::hint::black_box(&fr[0]), &rois, &[]))
    });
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

/// Latency figures of one paced run, ms.
struct Latency {
    /// Arrival to the batch on the broadcast (the pipeline's latency).
    publish: Vec<f64>,
    /// Arrival to the tracker taking the frame (waiting in the ring).
    wait: Vec<f64>,
    /// Tracker time per frame.
    track: Vec<f64>,
    /// Arrival to a subscriber thread holding the batch (adds the subscriber's wake-up).
    received: Vec<f64>,
}

fn paced_run(cfg: &Config, fr: &[Frame], fps: f64, seconds: f64) -> (Latency, pipeline::Counters) {
    let n = (fps * seconds) as u64;
    let src = MemoryReplay::new(fr.to_vec(), fps, Pace::Realtime, Some(n));
    let p = pipeline::prepare(cfg, Box::new(src), PipelineOptions::default()).expect("prepare");
    let mut sub = p.handle().subscribe();
    let hd = p.start().expect("start");
    let mut l = Latency {
        publish: Vec::new(),
        wait: Vec::new(),
        track: Vec::new(),
        received: Vec::new(),
    };
    let t0 = Instant::now();
    let mut trace = String::from("frame,arrived_ms,dequeued_ms,published_ms,received_ms\n");
    while let Some(item) = sub.blocking_recv() {
        if let StreamItem::Batch(b) = item {
            let at = |t: Instant| ms(t.saturating_duration_since(t0));
            trace += &format!(
                "{},{:.3},{:.3},{:.3},{:.3}\n",
                b.frame_index,
                at(b.arrived),
                at(b.dequeued),
                at(b.published),
                at(Instant::now())
            );
            l.received.push(ms(b.arrived.elapsed()));
            l.publish.push(ms(b.published - b.arrived));
            l.wait.push(ms(b.dequeued - b.arrived));
            l.track.push(ms(b.published - b.dequeued));
            if b.frame_index + 1 >= n {
                break;
            }
        }
    }
    let c = hd.shutdown_blocking(Duration::from_secs(10)).counters;
    if let Some(dir) = std::env::var_os("DISPWATCH_BENCH_TRACE") {
        let name = format!(
            "{}x{}-{fps}fps-rt{}.csv",
            fr[0].width(),
            fr[0].height(),
            cfg.pipeline.realtime_priority
        );
        let path = std::path::Path::new(&dir).join(name);
        std::fs::write(&path, trace).expect("write trace");
    }
    (l, c)
}

/// This process's page faults and context switches (getrusage), to tell a latency tail caused
/// by memory (faults) from one caused by scheduling (involuntary switches).
#[derive(Clone, Copy)]
struct Usage {
    minflt: i64,
    majflt: i64,
    nvcsw: i64,
    nivcsw: i64,
}

impl Usage {
    fn since(&self, before: &Usage) -> Usage {
        Usage {
            minflt: self.minflt - before.minflt,
            majflt: self.majflt - before.majflt,
            nvcsw: self.nvcsw - before.nvcsw,
            nivcsw: self.nivcsw - before.nivcsw,
        }
    }
}

/// Summed over this process's threads, from /proc (zeros where it is absent).
fn rusage() -> Usage {
    let mut u = Usage {
        minflt: 0,
        majflt: 0,
        nvcsw: 0,
        nivcsw: 0,
    };
    // /proc/self/stat fields 10 and 12 (after the parenthesised name) are minflt and majflt.
    if let Ok(stat) = std::fs::read_to_string("/proc/self/stat") {
        let rest = stat.rsplit(')').next().unwrap_or("");
        let f: Vec<i64> = rest
            .split_whitespace()
            .map(|x| x.parse().unwrap_or(0))
            .collect();
        u.minflt = f.get(7).copied().unwrap_or(0);
        u.majflt = f.get(9).copied().unwrap_or(0);
    }
    for task in std::fs::read_dir("/proc/self/task")
        .into_iter()
        .flatten()
        .flatten()
    {
        let status = std::fs::read_to_string(task.path().join("status")).unwrap_or_default();
        for line in status.lines() {
            let num = |l: &str| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|x| x.parse().ok())
                    .unwrap_or(0)
            };
            if line.starts_with("voluntary_ctxt_switches") {
                u.nvcsw += num(line);
            } else if line.starts_with("nonvoluntary_ctxt_switches") {
                u.nivcsw += num(line);
            }
        }
    }
    u
}

/// Time the hypervisor gave this machine's CPUs to others (`steal` of /proc/stat), ms. On a
/// virtual machine a stolen vCPU stops every thread on it, whatever its priority: the
/// latency tail cannot be shorter than those pauses, so each run prints how much there was.
fn steal_ms() -> f64 {
    let stat = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let ticks: f64 = stat
        .lines()
        .next()
        .and_then(|l| l.split_whitespace().nth(8)?.parse().ok())
        .unwrap_or(0.0);
    ticks * 10.0 // USER_HZ is 100 on Linux
}

/// Pauses of the whole machine, the floor under any latency figure here.
///
/// One thread per CPU spins for `dur`, reading the clock; a gap between two readings is time
/// that CPU gave to something else (another task, the kernel, or, on a virtual machine, the
/// hypervisor, which does not always account it as steal). Where every CPU is stopped at once,
/// no thread of this process can run. Returns (stops longer than 5 ms on all CPUs at once,
/// the longest such stop in ms, the share of instants from which the next 5 ms hold no CPU
/// time on any CPU, and the same share for one CPU, averaged over the CPUs: a frame being
/// tracked on a CPU that stops waits with it). The shares is a lower bound on the share of frames that wait longer than
/// 5 ms, whatever the pipeline does: above 1 %, a 99th percentile within 5 ms is out of reach.
fn machine_pauses(dur: Duration) -> (usize, f64, f64, f64) {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let t0 = Instant::now();
    let threads: Vec<_> = (0..cpus)
        .map(|_| {
            std::thread::spawn(move || {
                let mut gaps = Vec::new();
                let mut last = Instant::now();
                while last - t0 < dur {
                    let t = Instant::now();
                    if t - last > Duration::from_micros(500) {
                        gaps.push((ms(last - t0), ms(t - t0)));
                    }
                    last = t;
                }
                gaps
            })
        })
        .collect();
    let per_cpu: Vec<Vec<(f64, f64)>> = threads.into_iter().map(|h| h.join().unwrap()).collect();
    // Intersect the CPUs' stopped intervals: time when none of them ran this process.
    let mut joint = per_cpu[0].clone();
    for other in &per_cpu[1..] {
        let mut next = Vec::new();
        for &(a0, a1) in &joint {
            for &(b0, b1) in other {
                let (s, e) = (a0.max(b0), a1.min(b1));
                if e > s {
                    next.push((s, e));
                }
            }
        }
        joint = next;
    }
    let (n, longest, share) = over_5ms(&joint, dur);
    let one = per_cpu.iter().map(|g| over_5ms(g, dur).2).sum::<f64>() / per_cpu.len() as f64;
    (n, longest, share, one)
}

/// Stops longer than 5 ms among `gaps`: count, longest, and the share of `dur` they keep
/// beyond their first 5 ms.
fn over_5ms(gaps: &[(f64, f64)], dur: Duration) -> (usize, f64, f64) {
    let long: Vec<f64> = gaps
        .iter()
        .map(|(s, e)| e - s)
        .filter(|&l| l > 5.0)
        .collect();
    let longest = long.iter().copied().fold(0.0, f64::max);
    let blocked_ms: f64 = long.iter().map(|l| l - 5.0).sum();
    (long.len(), longest, blocked_ms / ms(dur))
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn latency_and_overload() {
    let (n, longest, share, one) = machine_pauses(Duration::from_secs(10));
    println!(
        "machine pauses: in 10 s every CPU was stopped at once for more than 5 ms {n} times (longest {longest:.1} ms); \
         {:.2} % of instants are followed by 5 ms in which no CPU runs anything of ours ({:.2} % for a single CPU), \
         so at least that share of frames waits over 5 ms (above 1 %, no pipeline reaches a 5 ms 99th percentile here)",
        share * 100.0,
        one * 100.0
    );
    // The floors (median <= 2 ms, p99 <= 5 ms) are checked at the throughput floors' rates
    // (1000 frames/s at 1080p, 250 at 2160p) and at camera rates below them.
    // Both schedulers: the default one, and SCHED_FIFO for the pipeline threads
    // (`[pipeline] realtime_priority`, skipped with a note where the kernel refuses it).
    let rt_ok = dispwatch::pipeline::priority::raise_current_thread(0).is_ok()
        && std::thread::spawn(|| dispwatch::pipeline::priority::raise_current_thread(10))
            .join()
            .is_ok_and(|r| r.is_ok());
    if !rt_ok {
        println!("latency: SCHED_FIFO refused here (needs CAP_SYS_NICE or RLIMIT_RTPRIO >= 10): default scheduler only");
    }
    let schedulers: &[(u8, &str)] = if rt_ok {
        &[(0, "default scheduler"), (10, "SCHED_FIFO 10")]
    } else {
        &[(0, "default scheduler")]
    };
    for &(rt, sched) in schedulers {
        for (name, w, h, rates) in [
            ("1080p", 1920u32, 1080u32, &[60.0, 250.0, 500.0, 1000.0][..]),
            ("2160p", 3840, 2160, &[30.0, 60.0, 250.0][..]),
        ] {
            let cfg = config_rt(w, h, "drop-oldest", rt);
            let fr = frames(&cfg, w, h, LOOP_FRAMES);
            for &fps in rates {
                // `DISPWATCH_BENCH_ONLY=1080p@60` runs one rate only (both schedulers).
                if let Ok(only) = std::env::var("DISPWATCH_BENCH_ONLY") {
                    if only != format!("{name}@{fps}") {
                        continue;
                    }
                }
                let ru0 = rusage();
                // At least 3 s and 1500 frames, so the p99 rests on 15+ samples.
                let seconds = (1500.0_f64 / fps).max(3.0);
                let steal0 = steal_ms();
                let (mut l, c) = paced_run(&cfg, &fr, fps, seconds);
                let steal = steal_ms() - steal0;
                let ru = rusage().since(&ru0);
                let q = |v: &mut Vec<f64>| {
                    (percentile(v, 0.5), percentile(v, 0.99), percentile(v, 1.0))
                };
                let (pm, p99, pmax) = q(&mut l.publish);
                let (wm, w99, _) = q(&mut l.wait);
                let (tm, t99, _) = q(&mut l.track);
                let (rm, r99, _) = q(&mut l.received);
                println!(
                "latency {name} paced at {fps} frames/s, {sched}, drop-oldest: arrival->broadcast median {pm:.3} ms, p99 {p99:.3} ms, max {pmax:.3} ms \
                 (ring wait median {wm:.3} / p99 {w99:.3}, tracking median {tm:.3} / p99 {t99:.3}; \
                 to a subscriber thread median {rm:.3} / p99 {r99:.3}); produced {} tracked {} dropped {}; \
                 CPU time stolen by the hypervisor during the run {steal:.0} ms; \
                 page faults {} minor / {} major, context switches {} voluntary / {} involuntary",
                c.produced, c.tracked, c.dropped, ru.minflt, ru.majflt, ru.nvcsw, ru.nivcsw
            );
            }
        }
    }
    let cfg = config(1920, 1080, "drop-oldest");
    let fr = frames(&cfg, 1920, 1080, LOOP_FRAMES);
    let src = MemoryReplay::new(fr, 2000.0, Pace::Realtime, None);
    let hd = pipeline::start_with(
        &cfg,
        Box::new(src),
        PipelineOptions {
            throttle: Duration::from_millis(1),
            ..Default::default()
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

criterion_group!(benches, throughput, synthetic_render, digest);

fn main() {
    if std::env::var_os("DISPWATCH_BENCH_LATENCY_ONLY").is_none() {
        benches();
    }
    Criterion::default().configure_from_args().final_summary();
    latency_and_overload();
}
