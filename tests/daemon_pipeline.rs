//! The pipeline end to end on in-memory, folder and scripted sources: exact counters under a
//! slow tracker, the ring's bound, the stream's lag, failures that come back, reload, and
//! equality with the tracker driven directly.

#![allow(clippy::unwrap_used)]

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::Arc;
use std::time::Duration;

use dispwatch::capture::replay::MemoryReplay;
use dispwatch::capture::synthetic::SyntheticScene;
use dispwatch::capture::{CapturedFrame, FrameSource, SourceError, SourceInfo};
use dispwatch::config::{Config, Pace};
use dispwatch::pipeline::open_source;
use dispwatch::pipeline::{self, Handle, PipelineOptions, SourceState, StreamItem};
use dispwatch::track::{Frame, Roi, Tracker};

/// Generous bound for things that happen within milliseconds; never a timing assertion.
const PATIENCE: Duration = Duration::from_secs(20);

fn config(extra: &str) -> Config {
    let text = format!(
        r#"
[source]
kind = "synthetic"
width_px = 320
height_px = 240
pace = "fast"

[[target]]
name = "a"
roi = [40, 40, 64, 64]

[[target]]
name = "b"
roi = [180, 40, 64, 64]

[[target]]
name = "c"
roi = [40, 150, 64, 64]

[[target]]
name = "d"
roi = [180, 150, 64, 64]

{extra}
"#
    );
    Config::parse(&text, "test").unwrap()
}

fn scene_frames(cfg: &Config, n: u64) -> Vec<Frame> {
    let dispwatch::config::SourceConfig::Synthetic(s) = &cfg.source else {
        unreachable!()
    };
    let rois: Vec<Roi> = cfg.targets.iter().map(|t| t.roi()).collect();
    let mut scene = SyntheticScene::new(s, &rois, cfg.reference(), None);
    (0..n).map(|i| scene.render(i)).collect()
}

async fn wait_state(h: &Handle, want: SourceState) -> dispwatch::pipeline::SourceStatus {
    wait_state_on(h, h.watch_source(), want).await
}

/// As [`wait_state`] on a receiver taken before the change was caused: a state that lasts
/// only until the next retry is then seen even when this task is scheduled late.
async fn wait_state_on(
    h: &Handle,
    mut rx: tokio::sync::watch::Receiver<dispwatch::pipeline::SourceStatus>,
    want: SourceState,
) -> dispwatch::pipeline::SourceStatus {
    let got = tokio::time::timeout(PATIENCE, rx.wait_for(|s| s.state == want))
        .await
        .unwrap_or_else(|_| panic!("source never became {want:?}: {:?}", h.source_status()))
        .unwrap()
        .clone();
    got
}

#[test]
fn slow_tracker_drops_oldest_and_the_books_balance() {
    let cfg = config("[pipeline]\nring_capacity = 4\ndrop_policy = \"drop-oldest\"\n");
    let frames = scene_frames(&cfg, 8);
    // 4000 frames/s paced against a tracker of at least 2 ms a frame: 8x too slow.
    let src = MemoryReplay::new(frames, 4000.0, Pace::Realtime, Some(800));
    let h = pipeline::start_with(
        &cfg,
        Box::new(src),
        PipelineOptions {
            throttle: Duration::from_millis(2),
            ..Default::default()
        },
    )
    .unwrap();
    let mut snapshots = 0;
    while h.source_status().state != SourceState::Ended || h.counters().in_flight > 0 {
        let c = h.counters();
        assert!(c.ring_len <= 4, "{c:?}");
        assert_eq!(c.produced, c.tracked + c.dropped + c.in_flight, "{c:?}");
        snapshots += 1;
        std::thread::sleep(Duration::from_micros(200));
    }
    let c = h.counters();
    assert!(snapshots > 0);
    assert_eq!(c.produced, 800);
    assert_eq!(c.produced, c.tracked + c.dropped);
    assert!(
        c.dropped > 0,
        "a 2 ms tracker behind a free-running source must drop: {c:?}"
    );
    assert!(c.ring_high_water <= 4 && c.ring_high_water >= 1, "{c:?}");
    assert!(h.shutdown_blocking(PATIENCE).clean);
}

#[test]
fn block_policy_tracks_every_frame() {
    let cfg = config("[pipeline]\nring_capacity = 2\ndrop_policy = \"block\"\n");
    let frames = scene_frames(&cfg, 4);
    let src = MemoryReplay::new(frames, 1000.0, Pace::Fast, Some(200));
    let p = pipeline::prepare(
        &cfg,
        Box::new(src),
        PipelineOptions {
            throttle: Duration::from_micros(300),
            ..Default::default()
        },
    )
    .unwrap();
    let mut sub = p.handle().subscribe();
    let h = p.start().unwrap();
    let mut seen = Vec::new();
    while seen.len() < 200 {
        match sub.blocking_recv() {
            Some(StreamItem::Batch(b)) => {
                assert_eq!(b.samples.len(), 4);
                seen.push(b.frame_index);
            }
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(seen, (0..200).collect::<Vec<_>>());
    assert!(h.wait_drained_blocking(PATIENCE));
    let c = h.counters();
    assert_eq!((c.produced, c.tracked, c.dropped), (200, 200, 0));
    h.shutdown_blocking(PATIENCE);
}

/// The daemon's samples are exactly what the tracker gives when driven directly on the
/// same frames (same parameters, regions, reference): the pipeline adds no arithmetic.
#[test]
fn daemon_equals_the_tracker_driven_directly_on_a_replayed_folder() {
    let dir = tempfile::tempdir().unwrap();
    let mut base = config("");
    base.reference_roi = Some([260, 100, 48, 48]);
    let frames = scene_frames(&base, 24);
    for (i, f) in frames.iter().enumerate() {
        let dispwatch::track::FramePixels::U8(d) = f.pixels() else {
            unreachable!()
        };
        image::GrayImage::from_raw(320, 240, d.clone())
            .unwrap()
            .save(dir.path().join(format!("f{i:04}.png")))
            .unwrap();
    }
    let text = format!(
        r#"
reference_roi = [260, 100, 48, 48]
[source]
kind = "replay"
path = "{}"
pace = "fast"
[scale]
mm_per_px_x = 0.5
mm_per_px_y = 0.25
[[target]]
name = "a"
roi = [40, 40, 64, 64]
[[target]]
name = "b"
roi = [180, 150, 64, 64]
[pipeline]
drop_policy = "block"
"#,
        dir.path().display()
    );
    let cfg = Config::parse(&text, "test").unwrap();
    let p = pipeline::prepare(&cfg, open_source(&cfg), PipelineOptions::default()).unwrap();
    let mut sub = p.handle().subscribe();
    let h = p.start().unwrap();
    let mut got = Vec::new();
    while got.len() < 24 {
        match sub.blocking_recv() {
            Some(StreamItem::Batch(b)) => got.push(b),
            other => panic!("unexpected {other:?}"),
        }
    }
    let files = dispwatch::capture::files::list_frame_files(dir.path()).unwrap();
    let loaded: Vec<Frame> = files
        .iter()
        .map(|p| dispwatch::capture::files::load_frame(p).unwrap())
        .collect();
    let rois: Vec<Roi> = cfg.targets.iter().map(|t| t.roi()).collect();
    let mut direct = Tracker::new(&loaded[0], &rois, cfg.reference(), &cfg.track_params()).unwrap();
    for (i, (frame, batch)) in loaded.iter().zip(&got).enumerate() {
        let want = direct.track(frame).unwrap();
        assert_eq!(batch.frame_index, i as u64);
        assert!((batch.source_time_s - i as f64 / 30.0).abs() < 1e-9);
        for (w, s) in want.iter().zip(&batch.samples) {
            assert_eq!(s.target, w.target);
            assert_eq!(s.dx_px.to_bits(), w.dx_px.to_bits(), "frame {i}");
            assert_eq!(s.dy_px.to_bits(), w.dy_px.to_bits(), "frame {i}");
            assert_eq!(s.status, w.status);
            assert_eq!(s.dx_mm, Some(w.dx_px * 0.5));
            assert_eq!(s.dy_mm, Some(w.dy_px * 0.25));
            let mut q: dispwatch::pipeline::SampleQuality = w.raw.quality.into();
            // The sample's sigma and rotation include the camera's share (tracker level).
            q.sigma_px = w.sigma_px as f32;
            q.rot_deg = w.rot_deg as f32;
            // sigma_mm: sigma_px at the target's scale (RMS of the x and y factors).
            let mm = s.quality.sigma_mm.unwrap();
            let want_mm = w.sigma_px * ((0.5f64 * 0.5 + 0.25 * 0.25) / 2.0).sqrt();
            assert!(
                (mm as f64 - want_mm).abs() <= 1e-6 * want_mm.max(1e-9),
                "{mm} {want_mm}"
            );
            q.sigma_mm = s.quality.sigma_mm;
            assert_eq!(s.quality, q);
        }
    }
    // The latest-value watches hold the last frame's samples.
    let last = h.watch_target("b").unwrap().borrow().clone().unwrap();
    assert_eq!(last.frame_index, 23);
    assert_eq!(&*last.name, "b");
    assert!(h.wait_drained_blocking(PATIENCE));
    h.shutdown_blocking(PATIENCE);
}

#[test]
fn a_subscriber_that_falls_behind_is_told_and_counted() {
    let cfg = config("[pipeline]\nbroadcast_capacity = 4\ndrop_policy = \"block\"\n");
    let frames = scene_frames(&cfg, 2);
    let p = pipeline::prepare(
        &cfg,
        Box::new(MemoryReplay::new(frames, 1000.0, Pace::Fast, Some(50))),
        PipelineOptions::default(),
    )
    .unwrap();
    let mut sub = p.handle().subscribe();
    let h = p.start().unwrap();
    assert!(h.wait_drained_blocking(PATIENCE));
    let mut lagged = 0;
    let mut batches = 0;
    loop {
        match sub.try_recv() {
            Ok(Some(StreamItem::Lagged(n))) => lagged += n,
            Ok(Some(StreamItem::Batch(_))) => batches += 1,
            Ok(None) | Err(()) => break,
        }
    }
    assert_eq!(batches, 4, "the stream keeps its capacity");
    assert_eq!(lagged + batches, 50);
    assert_eq!(h.counters().lagged, lagged);
    h.shutdown_blocking(PATIENCE);
}

/// A camera-like source whose failure the test switches on and off.
struct Flaky {
    broken: Arc<AtomicBool>,
    panics: Arc<AtomicU32>,
    index: u64,
    frame: Arc<Frame>,
}

impl FrameSource for Flaky {
    fn describe(&self) -> String {
        "flaky camera".into()
    }
    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        if self.broken.load(Ordering::SeqCst) {
            return Err(SourceError::Open {
                what: self.describe(),
                reason: "no such device (unplugged?)".into(),
            });
        }
        Ok(SourceInfo {
            width: self.frame.width(),
            height: self.frame.height(),
            fps: Some(200.0),
            pace: Pace::Realtime,
            coding: dispwatch::capture::Coding::Raw,
        })
    }
    fn next_frame(&mut self, _t: Duration) -> Result<Option<CapturedFrame>, SourceError> {
        if self.panics.load(Ordering::SeqCst) > 0 {
            self.panics.fetch_sub(1, Ordering::SeqCst);
            panic!("driver bug");
        }
        if self.broken.load(Ordering::SeqCst) {
            return Err(SourceError::Read {
                what: self.describe(),
                reason: "device gone (ENODEV: unplugged?)".into(),
            });
        }
        self.index += 1;
        Ok(Some(CapturedFrame {
            frame: self.frame.clone(),
            source_time_s: self.index as f64 / 200.0,
        }))
    }
    fn close(&mut self) {}
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failed_source_is_down_with_the_reason_and_comes_back() {
    // (The first retry comes 0.3 s after a failure: with 0.005 s a panicking driver was back
    // Up before a loaded CI machine scheduled this test to see it Down, and the test failed.)
    let cfg = config("[pipeline]\nretry_initial_s = 0.3\nretry_max_s = 0.6\n");
    let broken = Arc::new(AtomicBool::new(false));
    let panics = Arc::new(AtomicU32::new(0));
    let frame = Arc::new(scene_frames(&cfg, 1).remove(0));
    let src = Flaky {
        broken: broken.clone(),
        panics: panics.clone(),
        index: 0,
        frame,
    };
    let h = pipeline::start_with(&cfg, Box::new(src), PipelineOptions::default()).unwrap();
    wait_state(&h, SourceState::Up).await;
    let rx = h.watch_source();
    broken.store(true, Ordering::SeqCst);
    let down = wait_state_on(&h, rx, SourceState::Down).await;
    assert!(down.reason.unwrap().contains("unplugged"));
    let beats = h.heartbeat();
    // While the camera is lost the tracker loop keeps beating (the watchdog stays fed).
    let t0 = std::time::Instant::now();
    while h.heartbeat() < beats + 2 {
        assert!(t0.elapsed() < PATIENCE, "the tracker loop stopped beating");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let before = h.counters().produced;
    broken.store(false, Ordering::SeqCst);
    let up = wait_state(&h, SourceState::Up).await;
    assert!(up.restarts >= 1, "{up:?}");
    assert!(up.reason.is_none());
    // A panicking driver is a failure like any other.
    let rx = h.watch_source();
    panics.store(1, Ordering::SeqCst);
    let down = wait_state_on(&h, rx, SourceState::Down).await;
    assert!(down.reason.unwrap().contains("panicked: driver bug"));
    wait_state(&h, SourceState::Up).await;
    let t0 = std::time::Instant::now();
    while h.counters().produced <= before + 5 {
        assert!(t0.elapsed() < PATIENCE, "no frames after recovery");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let report = h.shutdown(PATIENCE).await;
    assert!(report.clean);
    let c = report.counters;
    assert_eq!(c.produced, c.tracked + c.dropped);
}

/// A source that stops delivering without an error (a hung camera, a stuck ffmpeg).
struct Silent {
    delivered: bool,
    frame: Arc<Frame>,
}

impl FrameSource for Silent {
    fn describe(&self) -> String {
        "silent camera".into()
    }
    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        self.delivered = false;
        Ok(SourceInfo {
            width: 320,
            height: 240,
            fps: None,
            pace: Pace::Fast,
            coding: dispwatch::capture::Coding::Raw,
        })
    }
    fn next_frame(&mut self, t: Duration) -> Result<Option<CapturedFrame>, SourceError> {
        if !self.delivered {
            self.delivered = true;
            return Ok(Some(CapturedFrame {
                frame: self.frame.clone(),
                source_time_s: 0.0,
            }));
        }
        std::thread::sleep(t);
        Err(SourceError::Stalled {
            what: self.describe(),
            seconds: t.as_secs_f64(),
        })
    }
    fn close(&mut self) {}
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_frame_for_the_stall_timeout_marks_the_source_down() {
    let cfg = config("[pipeline]\nstall_timeout_s = 0.05\nretry_initial_s = 0.005\n");
    let frame = Arc::new(scene_frames(&cfg, 1).remove(0));
    let h = pipeline::start_with(
        &cfg,
        Box::new(Silent {
            delivered: false,
            frame,
        }),
        PipelineOptions::default(),
    )
    .unwrap();
    let down = wait_state(&h, SourceState::Down).await;
    assert!(down.reason.unwrap().contains("no frame for"));
    // ... and it is reopened (each reopen delivers one frame again).
    let t0 = std::time::Instant::now();
    while h.counters().produced < 3 {
        assert!(t0.elapsed() < PATIENCE);
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    h.shutdown(PATIENCE).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replayed_folder_that_vanishes_is_down_and_returns() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("frames");
    let write = |folder: &std::path::Path| {
        std::fs::create_dir_all(folder).unwrap();
        for i in 0..3 {
            image::GrayImage::from_pixel(320, 240, image::Luma([i * 40]))
                .save(folder.join(format!("{i}.png")))
                .unwrap();
        }
    };
    write(&folder);
    let mut cfg =
        config("[pipeline]\nretry_initial_s = 0.005\nretry_max_s = 0.01\nstall_timeout_s = 0.5\n");
    cfg.source = dispwatch::config::SourceConfig::Replay(dispwatch::config::ReplayConfig {
        path: folder.clone(),
        fps: Some(500.0),
        pace: Pace::Realtime,
        looping: true,
        coding: "auto".into(),
    });
    let h = pipeline::start(&cfg).unwrap();
    wait_state(&h, SourceState::Up).await;
    std::fs::remove_dir_all(&folder).unwrap();
    let down = wait_state(&h, SourceState::Down).await;
    assert!(down.reason.unwrap().contains("frames"), "names the path");
    write(&folder);
    wait_state(&h, SourceState::Up).await;
    h.shutdown(PATIENCE).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reload_keeps_the_source_unless_it_changed() {
    let cfg = config("[pipeline]\ndrop_policy = \"block\"\n");
    let frames = scene_frames(&cfg, 2);
    let h = pipeline::start_with(
        &cfg,
        Box::new(MemoryReplay::new(frames, 100.0, Pace::Realtime, None)),
        PipelineOptions::default(),
    )
    .unwrap();
    wait_state(&h, SourceState::Up).await;
    let keep = h.watch_target("a").unwrap();
    let mut new = cfg.clone();
    new.targets.truncate(2);
    new.targets[1].name = "b2".into();
    new.tracker.window_px = Some(15);
    new.pipeline.ring_capacity = 3;
    // Synthetic targets are drawn by the source: switch the kind so the comparison is about
    // the tracking keys only.
    let r = h.reload(new.clone());
    let r = r.unwrap();
    assert!(r.source_restarted, "a synthetic scene redraws its targets");
    assert_eq!(r.needs_restart, vec!["pipeline.ring_capacity"]);
    assert_eq!(h.targets(), vec!["a", "b2"]);
    assert!(h.watch_target("b2").is_some());
    assert!(h.watch_target("c").is_none());
    // The watch of a kept name stays the same channel.
    assert!(keep.has_changed().is_ok());
    let mut sub = h.subscribe();
    let b = loop {
        match sub.recv().await {
            Some(StreamItem::Batch(b)) if b.samples.len() == 2 => break b,
            Some(_) => continue,
            None => panic!("stream ended"),
        }
    };
    assert_eq!(&*b.samples[1].name, "b2");
    h.shutdown(PATIENCE).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reload_of_tracking_keys_only_keeps_a_replay_source() {
    let dir = tempfile::tempdir().unwrap();
    for i in 0..3 {
        image::GrayImage::from_pixel(320, 240, image::Luma([i * 40]))
            .save(dir.path().join(format!("{i}.png")))
            .unwrap();
    }
    let mut cfg = config("");
    cfg.source = dispwatch::config::SourceConfig::Replay(dispwatch::config::ReplayConfig {
        path: dir.path().to_path_buf(),
        fps: Some(200.0),
        pace: Pace::Realtime,
        looping: true,
        coding: "auto".into(),
    });
    let h = pipeline::start(&cfg).unwrap();
    wait_state(&h, SourceState::Up).await;
    let mut new = cfg.clone();
    new.targets[0].roi = [50, 50, 40, 40];
    new.scale.mm_per_px = Some(2.0);
    let r = h.reload(new).unwrap();
    assert!(!r.source_restarted);
    assert!(r.needs_restart.is_empty());
    assert_eq!(h.source_status().state, SourceState::Up);
    h.shutdown(PATIENCE).await;
}

/// The synthetic scene's known motion comes back through the daemon. The demo scene shifts its
/// patches with Keys cubic interpolation, which blurs a little differently at each sub-pixel
/// phase, so the tolerance is that of the scene; the tracker's own accuracy is measured on
/// exact Fourier shifts (`dispwatch bench accuracy`).
#[test]
fn synthetic_motion_comes_back_through_the_daemon() {
    let cfg = Config::parse(
        &dispwatch::config::DEMO_TOML
            .replace("pace = \"realtime\"", "pace = \"fast\"")
            .replace("drop_policy = \"drop-oldest\"", "drop_policy = \"block\""),
        "demo",
    )
    .unwrap();
    let dispwatch::config::SourceConfig::Synthetic(s) = &cfg.source else {
        unreachable!()
    };
    let rois: Vec<Roi> = cfg.targets.iter().map(|t| t.roi()).collect();
    let scene = SyntheticScene::new(s, &rois, cfg.reference(), cfg.scale.factors());
    let p = pipeline::prepare(&cfg, open_source(&cfg), PipelineOptions::default()).unwrap();
    let mut sub = p.handle().subscribe();
    let h = p.start().unwrap();
    let mut n = 0;
    let mut worst = 0.0f64;
    while n < 90 {
        let Some(StreamItem::Batch(b)) = sub.blocking_recv() else {
            panic!("stream ended")
        };
        for smp in &b.samples {
            let (tx, ty) = scene.motion_px(smp.target, b.source_time_s);
            assert_eq!(smp.status, dispwatch::track::Status::Ok, "{smp:?}");
            worst = worst.max((smp.dx_px - tx).abs().max((smp.dy_px - ty).abs()));
            assert!(
                (smp.dx_px - tx).abs() < 0.03 && (smp.dy_px - ty).abs() < 0.03,
                "{smp:?} vs ({tx}, {ty})"
            );
        }
        n += 1;
    }
    eprintln!("worst error through the daemon: {worst:.4} px");
    h.shutdown_blocking(PATIENCE);
}

/// Feature points are chosen again after `reselect_after_lost_frames` lost frames in a row;
/// the count follows the rule exactly for whatever statuses the tracker gives.
#[test]
fn lost_targets_trigger_reselection_by_the_rule() {
    let cfg = config("[pipeline]\ndrop_policy = \"block\"\nreselect_after_lost_frames = 5\n");
    // Half of the frames are blank: nothing can be tracked there.
    let mut frames = scene_frames(&cfg, 10);
    for f in frames.iter_mut().skip(5) {
        *f = Frame::from_u8(320, 240, vec![128; 320 * 240]).unwrap();
    }
    let p = pipeline::prepare(
        &cfg,
        Box::new(MemoryReplay::new(frames, 1000.0, Pace::Fast, Some(60))),
        PipelineOptions::default(),
    )
    .unwrap();
    let mut sub = p.handle().subscribe();
    let h = p.start().unwrap();
    assert!(h.wait_drained_blocking(PATIENCE));
    let mut runs = [0u32; 4];
    let mut want = 0;
    while let Ok(Some(item)) = sub.try_recv() {
        let StreamItem::Batch(b) = item else {
            panic!("lagged with a 1024 stream")
        };
        let mut again = false;
        for s in &b.samples {
            let r = &mut runs[s.target];
            *r = if s.status == dispwatch::track::Status::Lost {
                *r + 1
            } else {
                0
            };
            again |= *r >= 5;
        }
        if again {
            want += 1;
            runs = [0; 4];
        }
    }
    let c = h.counters();
    assert_eq!(c.reselections, want, "{c:?}");
    assert_eq!(c.produced, 60);
    h.shutdown_blocking(PATIENCE);
}

/// `frames` with the rectangle `xs` x `ys` flat grey (no texture: a region in the dark).
fn flatten(frames: &mut [Frame], xs: std::ops::Range<usize>, ys: std::ops::Range<usize>) {
    for f in frames {
        let (w, h) = (f.width(), f.height());
        let mut px: Vec<u8> = (0..w * h)
            .map(|i| f.get(i % w, i / w).round().clamp(0.0, 255.0) as u8)
            .collect();
        for y in ys.clone() {
            for x in xs.clone() {
                px[y * w + x] = 90;
            }
        }
        *f = Frame::from_u8(w, h, px).unwrap();
    }
}

/// A target whose region has no texture when the daemon starts (in the dark at night) is set
/// aside: the other targets are tracked from the first frame, its samples are lost and the
/// status says why, and once its region has texture it is set up and tracked.
#[test]
fn a_target_bare_at_start_is_set_aside_and_tracked_once_it_has_texture() {
    /// Runs `total` frames whose target b region is flat grey before frame `lit`; the
    /// batches in order and the tracker's last error once drained.
    fn run(total: u64, lit: usize) -> (Vec<Arc<dispwatch::pipeline::SampleBatch>>, Option<String>) {
        let cfg = config("[pipeline]\ndrop_policy = \"block\"\n");
        let mut frames = scene_frames(&cfg, total);
        flatten(&mut frames[..lit], 150..270, 20..124);
        let p = pipeline::prepare(
            &cfg,
            Box::new(MemoryReplay::new(frames, 1000.0, Pace::Fast, Some(total))),
            PipelineOptions::default(),
        )
        .unwrap();
        let mut sub = p.handle().subscribe();
        let h = p.start().unwrap();
        assert!(h.wait_drained_blocking(PATIENCE));
        let mut batches = Vec::new();
        while let Ok(Some(item)) = sub.try_recv() {
            let StreamItem::Batch(b) = item else {
                panic!("lagged with a 1024 stream")
            };
            batches.push(b);
        }
        let e = h.tracker_error();
        h.shutdown_blocking(PATIENCE);
        (batches, e)
    }
    use dispwatch::track::Status;
    // Never lit: the status says which target is lost and why.
    let (batches, e) = run(30, 30);
    assert_eq!(batches.len(), 30);
    let e = e.expect("no status for the set-aside target");
    assert!(
        e.contains("target 'b'") && e.contains("too little texture"),
        "{e}"
    );
    // Lit at frame 70: every frame is tracked, b from the first try after the light (every 64).
    let (batches, e) = run(200, 70);
    let frames: Vec<u64> = batches.iter().map(|b| b.frame_index).collect();
    assert_eq!(frames, (0..200).collect::<Vec<_>>());
    let mut first_b = None;
    for b in &batches {
        assert_eq!(b.samples.len(), 4);
        for s in &b.samples {
            if s.target != 1 {
                assert_ne!(s.status, Status::Lost, "{s:?}");
            } else if b.frame_index < 70 {
                assert_eq!(s.status, Status::Lost, "{s:?}");
            } else if s.status != Status::Lost && first_b.is_none() {
                first_b = Some(b.frame_index);
            }
        }
    }
    let first_b = first_b.expect("b was never set up");
    assert!(first_b <= 70 + 64, "b set up only on frame {first_b}");
    assert_eq!(e, None);
}

/// A reference region without texture (in the dark) fails the setup: the setups that fail in
/// a row wait longer and longer (up to 63 frames) instead of one per frame all night, every
/// frame is still accounted for, and once the region has texture tracking starts.
#[test]
fn failed_setups_back_off_and_tracking_starts_once_the_scene_allows() {
    let cfg =
        config("[pipeline]\ndrop_policy = \"block\"\n\n[[reference]]\nroi = [254, 60, 60, 120]\n");
    let mut frames = scene_frames(&cfg, 300);
    flatten(&mut frames[..150], 250..320, 30..210);
    let p = pipeline::prepare(
        &cfg,
        Box::new(MemoryReplay::new(frames, 100.0, Pace::Realtime, Some(300))),
        PipelineOptions::default(),
    )
    .unwrap();
    let mut sub = p.handle().subscribe();
    let h = p.start().unwrap();
    assert!(h.wait_drained_blocking(PATIENCE));
    let mut first = None;
    let mut n = 0u64;
    while let Ok(Some(item)) = sub.try_recv() {
        let StreamItem::Batch(b) = item else {
            panic!("lagged with a 1024 stream")
        };
        first.get_or_insert(b.frame_index);
        n += 1;
    }
    let c = h.counters();
    let first =
        first.unwrap_or_else(|| panic!("tracking never started: {c:?} {:?}", h.tracker_error()));
    // (At the camera's pace: in a fast replay one held setup would hold every frame.)
    assert!(
        (150..=150 + 64 + 40).contains(&first),
        "first tracked frame {first}"
    );
    // Every frame from the first tracked one on has its batch; the others are errors.
    assert_eq!(n, 300 - first, "{c:?}");
    assert_eq!(c.produced, 300);
    assert_eq!(c.tracked, 300, "{c:?}");
    assert!(c.tracker_errors >= first, "{c:?}");
    // Waits 0, 1, 3, 7, 15, 31, 63, 63 ...: 9 failed setups cover 150 frames; one a frame
    // would be 150.
    assert!(c.setups <= 12, "{c:?}");
    h.shutdown_blocking(PATIENCE);
}
