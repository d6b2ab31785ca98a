//! Target setup never costs a frame (issue #19): the tracker is set up off the tracker thread,
//! frames that arrive before the first one is ready are tracked once it is, and a reload keeps
//! the old targets tracking until the new ones swap in. The slow setup is a large region
//! (512x512: its setup takes many frame periods in a test build), the ring is small and its
//! policy drop-oldest, so setup on the tracker thread would drop frames.

#![allow(clippy::unwrap_used)]

use std::path::PathBuf;
use std::time::Duration;

use dispwatch::capture::replay::MemoryReplay;
use dispwatch::capture::synthetic::SyntheticScene;
use dispwatch::config::{Config, Pace, ReplayConfig, SourceConfig};
use dispwatch::pipeline::{self, PipelineOptions, SampleBatch, StreamItem};
use dispwatch::track::{Frame, Roi};

/// Generous bound for things that happen within milliseconds; never a timing assertion.
const PATIENCE: Duration = Duration::from_secs(60);

/// Frames per second of the replays: slow enough for a test build's tracker on a busy
/// machine, fast enough that a 512x512 setup spans several frames.
const FPS: f64 = 40.0;

const RING: usize = 4;

const SMALL: &str = "[[target]]\nname = \"a\"\nroi = [40, 40, 96, 96]\n";
const BIG: &str = "[[target]]\nname = \"big\"\nroi = [400, 200, 512, 512]\n";

fn config(targets: &str) -> Config {
    let text = format!(
        r#"
[source]
kind = "synthetic"
width_px = 1024
height_px = 768
pace = "fast"
amplitude_px = 0.5

{targets}

[pipeline]
ring_capacity = {RING}
drop_policy = "drop-oldest"
"#
    );
    Config::parse(&text, "test").unwrap()
}

/// Frames of the scene drawn for `cfg`'s targets.
fn scene_frames(cfg: &Config, n: u64) -> Vec<Frame> {
    let SourceConfig::Synthetic(s) = &cfg.source else {
        unreachable!()
    };
    let rois: Vec<Roi> = cfg.targets.iter().map(|t| t.roi()).collect();
    let mut scene = SyntheticScene::new(s, &rois, cfg.reference(), None);
    (0..n).map(|i| scene.render(i)).collect()
}

/// The pipeline runs on a custom in-memory source; a replay kind in the config keeps a reload
/// from reopening the (synthetic) source the config would name.
fn as_replay(mut cfg: Config) -> Config {
    cfg.source = SourceConfig::Replay(ReplayConfig {
        path: PathBuf::from("unused-frames"),
        fps: Some(FPS),
        pace: Pace::Realtime,
        looping: false,
    });
    cfg
}

fn names(b: &SampleBatch) -> Vec<&str> {
    b.samples.iter().map(|s| &*s.name).collect()
}

#[test]
fn a_slow_setup_at_start_drops_no_frame() {
    let total = 80;
    let cfg = config(BIG);
    let frames = scene_frames(&cfg, 4);
    let src = MemoryReplay::new(frames, FPS, Pace::Realtime, Some(total));
    let p = pipeline::prepare(&cfg, Box::new(src), PipelineOptions::default()).unwrap();
    let mut sub = p.handle().subscribe();
    let h = p.start().unwrap();
    let mut seen = Vec::new();
    let mut produced_at_first = None;
    while seen.len() < total as usize {
        match sub.blocking_recv() {
            Some(StreamItem::Batch(b)) => {
                produced_at_first.get_or_insert(h.counters().produced);
                assert_eq!(names(&b), ["big"], "frame {}", b.frame_index);
                seen.push(b.frame_index);
            }
            other => panic!("unexpected {other:?} after {} batches", seen.len()),
        }
    }
    assert!(h.wait_drained_blocking(PATIENCE));
    let c = h.counters();
    // The test means something only if frames piled up beyond the ring during the setup.
    let piled = produced_at_first.unwrap();
    assert!(
        piled > RING as u64 + 1,
        "the setup took only {piled} frames: too fast to test anything (make the region larger)"
    );
    assert_eq!(seen, (0..total).collect::<Vec<_>>());
    assert_eq!(
        (c.produced, c.tracked, c.dropped),
        (total, total, 0),
        "{c:?}"
    );
    assert_eq!(c.tracker_errors, 0, "{:?}", h.tracker_error());
    assert!(h.shutdown_blocking(PATIENCE).clean);
}

#[test]
fn a_reload_swaps_targets_without_drops_and_old_targets_track_until_then() {
    let total: u64 = 200;
    let old = as_replay(config(SMALL));
    let new = as_replay(config(&format!("{SMALL}\n{BIG}")));
    let frames = scene_frames(&config(&format!("{SMALL}\n{BIG}")), 4);
    let src = MemoryReplay::new(frames, FPS, Pace::Realtime, Some(total));
    let p = pipeline::prepare(&old, Box::new(src), PipelineOptions::default()).unwrap();
    let mut sub = p.handle().subscribe();
    let h = p.start().unwrap();
    let mut batches = Vec::new();
    let mut reloaded_after = None;
    while batches.len() < total as usize {
        match sub.blocking_recv() {
            Some(StreamItem::Batch(b)) => {
                if batches.len() == 30 {
                    let r = h.reload(new.clone()).unwrap();
                    assert!(!r.source_restarted);
                    reloaded_after = Some(b.frame_index);
                }
                batches.push(b);
            }
            other => panic!("unexpected {other:?} after {} batches", batches.len()),
        }
    }
    assert!(h.wait_drained_blocking(PATIENCE));
    let c = h.counters();
    assert_eq!(
        (c.produced, c.tracked, c.dropped),
        (total, total, 0),
        "{c:?}"
    );
    let indices: Vec<u64> = batches.iter().map(|b| b.frame_index).collect();
    assert_eq!(
        indices,
        (0..total).collect::<Vec<_>>(),
        "every frame, in order"
    );
    // Old targets until one swap, new ones after it.
    let swap = batches
        .iter()
        .position(|b| names(b) == ["a", "big"])
        .expect("the reloaded targets never swapped in");
    assert!(batches[..swap].iter().all(|b| names(b) == ["a"]));
    assert!(batches[swap..].iter().all(|b| names(b) == ["a", "big"]));
    let reloaded_after = reloaded_after.unwrap();
    let old_after_reload = swap as u64 - (reloaded_after + 1);
    assert!(
        old_after_reload > RING as u64 + 1,
        "only {old_after_reload} frames tracked with the old targets after the reload: the \
         setup was too fast to test anything (make the region larger)"
    );
    // The kept target carries on: no jump at the swap (the scene moves it by < 0.5 px).
    let before = &batches[swap - 1].samples[0];
    let after = &batches[swap].samples[0];
    let jump = (after.dx_px - before.dx_px).hypot(after.dy_px - before.dy_px);
    assert!(jump < 0.5, "target a jumped {jump} px at the swap");
    assert!(h.shutdown_blocking(PATIENCE).clean);
}
