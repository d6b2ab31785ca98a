//! The live vibration analysis: what one update costs, and that it does not delay a sample.
//!
//! - cost (printed): one target's update (`vibration::resample` + `vibration::analyze` of its
//!   window, what `modal` runs per target every `update_s`) on a two-mode record with noise,
//!   for several windows and rates, median and max of 30 runs; and `shared_modes` over 3
//!   targets.
//! - latency (printed): the pipeline at 1080p with 4 targets, paced at 60 frames/s for 20 s,
//!   without and with the analysis (`window_s = 10`, `update_s = 0.5`: 20 analyses of 4
//!   targets a second, far more often than the default 5 s), alternated twice: arrival ->
//!   broadcast (the tracker's latency) and arrival -> a subscriber thread, median / p99 / max,
//!   and the drops (must be 0).
//!
//! Run: `cargo bench --bench modal`.

#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use dispwatch::capture::replay::MemoryReplay;
use dispwatch::capture::synthetic::SyntheticScene;
use dispwatch::config::{Config, Pace, SyntheticConfig};
use dispwatch::modal::ModalHandle;
use dispwatch::pipeline::{self, PipelineOptions, StreamItem};
use dispwatch::track::rng::SplitMix64;
use dispwatch::track::{Frame, Roi};
use dispwatch::vibration::settings::VibrationSection;
use dispwatch::vibration::{self, Observation};

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// `seconds` of a 1.8 Hz (1 px) + 5.2 Hz (0.3 px) response with 0.02 px noise at `rate_hz`,
/// one sample in 200 lost.
fn record(seconds: f64, rate_hz: f64, seed: u64) -> Vec<Observation> {
    let mut g = SplitMix64::new(seed);
    let n = (seconds * rate_hz) as usize;
    (0..n)
        .map(|k| {
            let t = k as f64 / rate_hz;
            let w = std::f64::consts::TAU;
            let noise = 0.02 * (g.next_f64() - 0.5) * 3.46;
            let dy = (w * 1.8 * t).sin() + 0.3 * (w * 5.2 * t + 1.0).sin() + noise;
            Observation {
                time_s: t,
                dx: 0.1 * dy,
                dy,
                usable: k % 200 != 199,
            }
        })
        .collect()
}

fn cost() {
    for (window_s, rate_hz) in [(30.0, 30.0), (60.0, 30.0), (60.0, 60.0), (300.0, 30.0)] {
        let sec = VibrationSection {
            enabled: true,
            window_s,
            ..Default::default()
        };
        let params = sec.analysis_params(rate_hz);
        let obs = record(window_s, rate_hz, 1);
        let mut ms = Vec::new();
        let mut modes = 0;
        for _ in 0..30 {
            let t0 = Instant::now();
            let g = vibration::resample(&obs, rate_hz, params.max_bridge_samples).unwrap();
            let s = vibration::analyze(&g, &params).unwrap();
            ms.push(t0.elapsed().as_secs_f64() * 1e3);
            modes = s.modes.len();
        }
        let (med, max) = (percentile(&mut ms, 0.5), percentile(&mut ms, 1.0));
        println!(
            "cost per target per update: window {window_s} s at {rate_hz} Hz ({} samples, segment {}): median {med:.2} ms, max {max:.2} ms ({modes} modes)",
            obs.len(),
            params.welch.segment_len
        );
    }
    let sec = VibrationSection {
        enabled: true,
        ..Default::default()
    };
    let params = sec.analysis_params(30.0);
    let grids: Vec<_> = (0..3)
        .map(|i| vibration::resample(&record(60.0, 30.0, 10 + i), 30.0, 2).unwrap())
        .collect();
    let spectra: Vec<_> = grids
        .iter()
        .map(|g| vibration::analyze(g, &params).unwrap())
        .collect();
    let refs: Vec<_> = grids.iter().collect();
    let mut ms = Vec::new();
    let mut shared = 0;
    for _ in 0..30 {
        let t0 = Instant::now();
        shared = vibration::shared_modes(&refs, &spectra, &params.welch)
            .unwrap()
            .len();
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    println!(
        "cost of the shared modes of 3 targets (60 s at 30 Hz): median {:.2} ms, max {:.2} ms ({shared} shared)",
        percentile(&mut ms, 0.5),
        percentile(&mut ms, 1.0)
    );
}

const LOOP_FRAMES: u64 = 60;

fn config(vibration: bool) -> Config {
    let (w, h) = (1920u32, 1080u32);
    let t = |x: u32, y: u32| format!("[[target]]\nname = \"t{x}_{y}\"\nroi = [{x}, {y}, 96, 96]\n");
    let v = if vibration {
        "[vibration]\nenabled = true\nwindow_s = 10.0\nupdate_s = 0.5\nmin_frequency_hz = 1.0\n"
    } else {
        ""
    };
    let text = format!(
        "[source]\nkind = \"replay\"\npath = \"mem\"\n{}{}{}{}[pipeline]\nring_capacity = 32\ndrop_policy = \"drop-oldest\"\nbroadcast_capacity = 4096\n{v}",
        t(w / 5, h / 5),
        t(3 * w / 5, h / 5),
        t(w / 5, 3 * h / 5),
        t(3 * w / 5, 3 * h / 5)
    );
    Config::parse(&text, "bench").expect("bench config")
}

fn frames(cfg: &Config) -> Vec<Frame> {
    let rois: Vec<Roi> = cfg.targets.iter().map(|t| t.roi()).collect();
    let sc = SyntheticConfig {
        width_px: 1920,
        height_px: 1080,
        fps: 30.0,
        amplitude_px: 2.0,
        noise_sigma: 1.0,
        ..Default::default()
    };
    let mut scene = SyntheticScene::new(&sc, &rois, None, None);
    (0..LOOP_FRAMES).map(|i| scene.render(i)).collect()
}

fn paced(cfg: &Config, fr: &[Frame], fps: f64, seconds: f64) -> String {
    let n = (fps * seconds) as u64;
    let src = MemoryReplay::new(fr.to_vec(), fps, Pace::Realtime, Some(n));
    let p = pipeline::prepare(cfg, Box::new(src), PipelineOptions::default()).expect("prepare");
    let modal = cfg
        .vibration
        .enabled
        .then(|| ModalHandle::start(&cfg.vibration, p.handle()).unwrap());
    let mut sub = p.handle().subscribe();
    let hd = p.start().expect("start");
    let (mut publish, mut received) = (Vec::new(), Vec::new());
    while let Some(item) = sub.blocking_recv() {
        if let StreamItem::Batch(b) = item {
            received.push(b.arrived.elapsed().as_secs_f64() * 1e3);
            publish.push((b.published - b.arrived).as_secs_f64() * 1e3);
            if b.frame_index + 1 >= n {
                break;
            }
        }
    }
    let c = hd.shutdown_blocking(Duration::from_secs(10)).counters;
    let q = |v: &mut Vec<f64>| (percentile(v, 0.5), percentile(v, 0.99), percentile(v, 1.0));
    let (pm, p99, pmax) = q(&mut publish);
    let (rm, r99, rmax) = q(&mut received);
    let extra = match modal {
        Some(m) => {
            m.join_blocking(Duration::from_secs(5));
            let s = m.stats();
            format!(
                "; analysis: {} updates of 4 targets, last {:.2} ms, max {:.2} ms, {} batches missed",
                s.updates,
                s.last_compute_s * 1e3,
                s.max_compute_s * 1e3,
                s.lagged_batches
            )
        }
        None => String::new(),
    };
    format!(
        "arrival->broadcast median {pm:.3} ms, p99 {p99:.3} ms, max {pmax:.3} ms; arrival->subscriber median {rm:.3} / p99 {r99:.3} / max {rmax:.3} ms; produced {} tracked {} dropped {}{extra}",
        c.produced, c.tracked, c.dropped
    )
}

fn latency() {
    let (off, on) = (config(false), config(true));
    let fr = frames(&off);
    for round in 1..=2 {
        for (name, cfg) in [("without [vibration]", &off), ("with [vibration]", &on)] {
            println!(
                "latency 1080p, 4 targets, paced at 60 frames/s, 20 s, round {round}, {name}: {}",
                paced(cfg, &fr, 60.0, 20.0)
            );
        }
    }
}

fn main() {
    cost();
    if std::env::var_os("DISPWATCH_BENCH_COST_ONLY").is_none() {
        latency();
    }
}
