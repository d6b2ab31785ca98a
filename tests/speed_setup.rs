//! Target setup never costs a frame (issue #19): the tracker is set up off the tracker thread,
//! frames that arrive before the first one is ready are tracked once it is, and a reload keeps
//! the old targets tracking until the new ones swap in. The slow setup is a large region
//! (512x512) whose setup is further delayed by the pipeline's test hook, so that it spans
//! several ring lengths whatever this machine's speed; the frame rate leaves the tracker five
//! times the time it needs a frame; the ring is small and its policy drop-oldest, so setup on
//! the tracker thread would drop frames.

#![allow(clippy::unwrap_used)]

use std::path::PathBuf;
use std::time::Duration;

use dispwatch::capture::replay::MemoryReplay;
use dispwatch::capture::synthetic::SyntheticScene;
use dispwatch::config::{Config, Pace, ReplayConfig, SourceConfig};
use dispwatch::pipeline::{self, Handle, PipelineOptions, SampleBatch, StreamItem};
use dispwatch::track::{Frame, Roi};

/// Generous bound for things that happen within milliseconds; never a timing assertion.
const PATIENCE: Duration = Duration::from_secs(60);

/// The replays' highest frame rate (see [`pacing`]).
const MAX_FPS: f64 = 40.0;

const RING: usize = 2;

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

/// The replays' frame period and the setup delay, from this machine's own tracking time
/// (best of 3) for `cfg`'s targets on `frames`. Tracking a frame takes at most a fifth of the
/// period, so the tracker keeps up with the frames held during the setup with room for a
/// loaded machine (2 cores, the other test beside it); the setup is slowed by a delay
/// ([`PipelineOptions::setup_delay`]) to span 3 x (ring + 2) periods on top of its own time,
/// so setup on the tracker thread would certainly overflow the drop-oldest ring. Neither
/// depends on how fast this machine sets up a region compared with tracking it.
fn pacing(cfg: &Config, frames: &[Frame]) -> (f64, PipelineOptions) {
    let rois: Vec<Roi> = cfg.targets.iter().map(|t| t.roi()).collect();
    let params = cfg.track_params();
    let mut tracker = dispwatch::track::Tracker::new(&frames[0], &rois, None, &params).unwrap();
    let track_s = (1..=3)
        .map(|i| {
            let t0 = std::time::Instant::now();
            tracker.track(&frames[i % frames.len()]).unwrap();
            t0.elapsed().as_secs_f64()
        })
        .fold(f64::MAX, f64::min);
    let period = (5.0 * track_s).max(1.0 / MAX_FPS);
    let delay = Duration::from_secs_f64(3.0 * (RING + 2) as f64 * period);
    eprintln!(
        "tracking {:.2} ms a frame: replay at {:.1} frames/s, setup delayed {delay:?}",
        track_s * 1e3,
        1.0 / period
    );
    let opts = PipelineOptions {
        setup_delay: delay,
        ..Default::default()
    };
    (1.0 / period, opts)
}

/// Ends the test process if `what` has not finished within [`PATIENCE`]: a dropped frame
/// would leave the test waiting for a batch that never comes, and a hang is worse than a
/// failure. The pipeline's counters are printed, so a drop and a hang tell apart. Drop the
/// returned guard when done.
fn watchdog(what: &'static str, h: &Handle) -> std::sync::mpsc::Sender<()> {
    let (tx, rx) = std::sync::mpsc::channel::<()>();
    let h = h.clone();
    std::thread::spawn(move || {
        if let Err(std::sync::mpsc::RecvTimeoutError::Timeout) = rx.recv_timeout(PATIENCE) {
            eprintln!(
                "{what}: not done within {PATIENCE:?} (a frame was dropped?): failing; {:?}",
                h.counters()
            );
            std::process::exit(101);
        }
    });
    tx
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
        fps: Some(MAX_FPS),
        pace: Pace::Realtime,
        looping: false,
        coding: "auto".into(),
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
    let (fps, opts) = pacing(&cfg, &frames);
    let src = MemoryReplay::new(frames, fps, Pace::Realtime, Some(total));
    let p = pipeline::prepare(&cfg, Box::new(src), opts).unwrap();
    let mut sub = p.handle().subscribe();
    let h = p.start().unwrap();
    let guard = watchdog("a_slow_setup_at_start_drops_no_frame", &h);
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
    drop(guard);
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
    let (fps, opts) = pacing(&config(&format!("{SMALL}\n{BIG}")), &frames);
    let src = MemoryReplay::new(frames, fps, Pace::Realtime, Some(total));
    let p = pipeline::prepare(&old, Box::new(src), opts).unwrap();
    let mut sub = p.handle().subscribe();
    let h = p.start().unwrap();
    let guard = watchdog(
        "a_reload_swaps_targets_without_drops_and_old_targets_track_until_then",
        &h,
    );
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
    drop(guard);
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
