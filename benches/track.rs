//! Criterion benchmarks of the tracker: time per frame with frames already in memory, one
//! thread, at 1080p and 4K with 16 and 100 points (the same scenes as `dispwatch bench speed`);
//! and target setup (`Tracker::new` on one square region of a textured 1080p frame):
//! `setup/<side>` as shipped (FFT alias search), `setup_direct/<side>` with the old direct
//! search forced, for comparison (issue #19).

#![allow(clippy::unwrap_used)]

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use dispwatch::cmd::bench_speed::{cases, frames_for, setup_scene, SETUP_SIDES_PX};
use dispwatch::track::template::{force_auto_algorithm, Algorithm};
use dispwatch::track::{TrackParams, Tracker};

fn track(c: &mut Criterion) {
    let mut group = c.benchmark_group("track");
    group.sample_size(20);
    for case in cases() {
        let frames = frames_for(&case, 40);
        let params = TrackParams {
            max_points: case.points_per_target,
            ..TrackParams::default()
        };
        group.throughput(Throughput::Elements(frames.len() as u64 - 1));
        group.bench_function(&case.name, |b| {
            let mut out = Vec::new();
            // A fresh tracker (built outside the timing) replays the same motion each time.
            b.iter_batched(
                || Tracker::new(&frames[0], &case.rois, None, &params).unwrap(),
                |mut t| {
                    for f in &frames[1..] {
                        t.track_into(f, &mut out).unwrap();
                    }
                },
                BatchSize::LargeInput,
            )
        });
    }
    group.finish();
}

fn setup(c: &mut Criterion) {
    let params = TrackParams::default();
    for (group_name, algorithm) in [
        ("setup", Algorithm::Auto),
        ("setup_direct", Algorithm::Direct),
    ] {
        let mut group = c.benchmark_group(group_name);
        group.sample_size(10);
        for side in SETUP_SIDES_PX {
            let (frame, roi) = setup_scene(side);
            force_auto_algorithm(algorithm);
            group.bench_function(side.to_string(), |b| {
                b.iter(|| Tracker::new(&frame, std::slice::from_ref(&roi), None, &params).unwrap())
            });
        }
        group.finish();
    }
    force_auto_algorithm(Algorithm::Auto);
}

criterion_group!(benches, track, setup);
criterion_main!(benches);
