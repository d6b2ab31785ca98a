//! History store benchmarks (criterion): inserts through the writer thread, and a range
//! query answered from minute rollups. The README's figures (a full day of 5.2 million rows,
//! size per million samples) come from `dispwatch bench store`, which shares this data.
//!
//! Run: `cargo bench --bench store` (add `-- --quick` for a short run).

#![allow(clippy::unwrap_used)]

use std::time::Duration;

use criterion::{criterion_group, Criterion, Throughput};
use dispwatch::cmd::bench_store::frame_batch;
use dispwatch::store::{self, retention, schema, StoreOptions};

fn insert(c: &mut Criterion) {
    let frames = 10_000u64;
    let batches: Vec<_> = (0..frames).map(|f| frame_batch(f, 3)).collect();
    let mut g = c.benchmark_group("store");
    g.throughput(Throughput::Elements(frames * 3));
    g.sample_size(10);
    g.bench_function("insert_30k_samples", |b| {
        b.iter_with_setup(
            || {
                let dir = tempfile::tempdir().unwrap();
                let mut o = StoreOptions::new(dir.path().join("h.sqlite"));
                o.channel_capacity = 1 << 15;
                (dir, store::start(o).unwrap())
            },
            |(dir, st)| {
                for b in &batches {
                    st.record_batch(b.clone());
                }
                assert!(st.flush_blocking(Duration::from_secs(60)));
                st.close(Duration::from_secs(60));
                drop(dir);
            },
        )
    });
    g.finish();
}

fn query(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("h.sqlite");
    let mut o = StoreOptions::new(path.clone());
    o.channel_capacity = 1 << 16;
    let st = store::start(o).unwrap();
    let frames = 3600 * 60; // an hour at 60 samples/s
    for f in 0..frames {
        st.record_batch(frame_batch(f, 1));
        if f % 20_000 == 19_999 {
            st.flush_blocking(Duration::from_secs(60));
        }
    }
    st.close(Duration::from_secs(60));
    let conn = schema::open_rw(&path).unwrap();
    let policy = retention::Policy {
        raw_ms: 365 * 86_400_000,
        max_minutes_per_step: 1000,
        ..Default::default()
    };
    let end = frame_batch(frames - 1, 1).wall_time_ms + 60_000;
    while retention::step(&conn, &policy, end).unwrap().more {}
    c.bench_function("store/query_hour_2000_points", |b| {
        b.iter(|| store::query::history(&conn, "t0", i64::MIN, i64::MAX, 2000).unwrap())
    });
}

criterion_group!(benches, insert, query);

fn main() {
    benches();
    criterion::Criterion::default()
        .configure_from_args()
        .final_summary();
}
