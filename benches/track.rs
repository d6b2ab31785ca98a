//! Criterion benchmarks of the tracker: time per frame with frames already in memory, one
//! thread, at 1080p and 4K with 16 and 100 points (the same scenes as `dispwatch bench speed`).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use dispwatch::cmd::bench_speed::{cases, frames_for};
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
            b.iter(|| {
                // A fresh tracker replays the same motion each iteration.
                let Ok(mut t) = Tracker::new(&frames[0], &case.rois, None, &params) else {
                    return;
                };
                for f in &frames[1..] {
                    let _ = t.track_into(f, &mut out);
                }
            })
        });
    }
    group.finish();
}

criterion_group!(benches, track);
criterion_main!(benches);
