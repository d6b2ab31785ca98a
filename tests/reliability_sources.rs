//! Source faults and bad frames (issue #8): every failure is marked down with its reason
//! within 2 s, recovers by itself within 5 s of the input returning, and invalid frames are
//! counted and never reach the tracker. Also 100 fail/recover cycles without growth of open
//! files or memory.
//!
//! Pass criteria are the issue's figures (2 s down, 5 s up); the configs make the expected
//! times a fraction of them (stall 0.5 s, retries from 0.05 s capped at 1 s), which is the
//! slack for a loaded CI machine. Tests here run one at a time (`SERIAL`): the cycle test
//! counts the process's descriptors.

#![allow(clippy::unwrap_used)]

mod child;

mod frames;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::Request;
use dispwatch::capture::{CapturedFrame, FrameSource, SourceError, SourceInfo};
use dispwatch::config::{Config, Pace, ReplayConfig, SourceConfig};
use dispwatch::pipeline::{
    self, open_source, Handle, PipelineOptions, SourceState, SourceStatus, StreamItem,
};
use dispwatch::track::Frame;
use frames::{scene_frames, write_frames};
use tower::ServiceExt;

static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// The issue's bounds.
const DOWN_WITHIN: Duration = Duration::from_secs(2);
const UP_WITHIN: Duration = Duration::from_secs(5);
/// Generous bound for things with no figure in the issue; never a timing assertion.
const PATIENCE: Duration = Duration::from_secs(30);

const FAST_FAULTS: &str =
    "[pipeline]\nstall_timeout_s = 0.5\nretry_initial_s = 0.05\nretry_max_s = 1.0\n";

fn config(w: u32, h: u32, extra: &str) -> Config {
    let text = format!(
        r#"
[source]
kind = "synthetic"
width_px = {w}
height_px = {h}
pace = "fast"
amplitude_px = 2.0
frequency_hz = 1.5

[[target]]
name = "a"
roi = [20, 20, 40, 40]

[[target]]
name = "b"
roi = [90, 50, 40, 40]

{extra}
"#
    );
    Config::parse(&text, "test").unwrap()
}

/// Waits for `want`, failing when it takes longer than `limit`; returns the status and the
/// time it took.
async fn state_within(h: &Handle, want: SourceState, limit: Duration) -> (SourceStatus, Duration) {
    let t0 = Instant::now();
    let mut rx = h.watch_source();
    let got = tokio::time::timeout(limit, rx.wait_for(|s| s.state == want))
        .await
        .unwrap_or_else(|_| {
            panic!(
                "source not {want:?} within {limit:?}: {:?}",
                h.source_status()
            )
        })
        .unwrap()
        .clone();
    (got, t0.elapsed())
}

async fn health(h: &Handle, cfg: &Config) -> (u16, serde_json::Value) {
    let state = dispwatch::api::ApiState::new(h.clone(), &cfg.server, None);
    let resp = dispwatch::api::app(state)
        .oneshot(Request::get("/api/v1/health").body(Body::empty()).unwrap())
        .await
        .unwrap();
    let code = resp.status().as_u16();
    let body = axum::body::to_bytes(resp.into_body(), 1 << 20)
        .await
        .unwrap();
    (code, serde_json::from_slice(&body).unwrap())
}

fn replay(cfg: &mut Config, path: PathBuf, fps: f64, pace: Pace, looping: bool) {
    cfg.source = SourceConfig::Replay(ReplayConfig {
        path,
        fps: Some(fps),
        pace,
        looping,
        coding: "auto".into(),
    });
}

/// Every batch of a finite run, in order: `(frame_index, [(dx, dy, status)])`.
type Track = Vec<(u64, Vec<(f64, f64, &'static str)>)>;

async fn run_to_end(cfg: &Config) -> (Track, Handle) {
    let prepared = pipeline::prepare(cfg, open_source(cfg), PipelineOptions::default()).unwrap();
    let mut sub = prepared.handle().subscribe();
    let h = prepared.start().unwrap();
    let h2 = h.clone();
    let drained = tokio::task::spawn_blocking(move || h2.wait_drained_blocking(PATIENCE))
        .await
        .unwrap();
    assert!(drained, "the replay did not end: {:?}", h.source_status());
    let mut out = Vec::new();
    while let Ok(Some(item)) = sub.try_recv() {
        match item {
            StreamItem::Batch(b) => out.push((
                b.frame_index,
                b.samples
                    .iter()
                    .map(|s| (s.dx_px, s.dy_px, s.status.name()))
                    .collect(),
            )),
            StreamItem::Lagged(n) => panic!("lagged {n}"),
        }
    }
    (out, h)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_files_in_a_replayed_folder_are_counted_and_never_reach_the_tracker() {
    let _serial = SERIAL.lock().await;
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(160, 120, "[pipeline]\ndrop_policy = \"block\"\n");
    let frames = scene_frames(&cfg, 12);
    let good = dir.path().join("good");
    let mixed = dir.path().join("mixed");
    write_frames(&good, &frames);
    write_frames(&mixed, &frames);
    // Sorted between the good files (names sort by byte: "003.png" < "003b.png" < "004.png").
    let png = std::fs::read(good.join("003.png")).unwrap();
    std::fs::write(mixed.join("003b.png"), &png[..png.len() / 2]).unwrap();
    std::fs::write(
        mixed.join("005b.jpg"),
        b"\xff\xd8\xff\xe0 definitely not a jpeg",
    )
    .unwrap();
    image::GrayImage::from_pixel(80, 60, image::Luma([128]))
        .save(mixed.join("007b.png"))
        .unwrap();
    image::GrayImage::from_pixel(160, 120, image::Luma([0]))
        .save(mixed.join("009b.png"))
        .unwrap();

    replay(&mut cfg, good, 100.0, Pace::Fast, false);
    let (want, h) = run_to_end(&cfg).await;
    assert_eq!(h.counters().invalid, 0);
    h.shutdown(PATIENCE).await;

    replay(&mut cfg, mixed, 100.0, Pace::Fast, false);
    let (got, h) = run_to_end(&cfg).await;
    let c = h.counters();
    assert_eq!(
        c.invalid, 4,
        "truncated, corrupt, wrong size, all black: {c:?}"
    );
    assert_eq!(
        c.produced, 12,
        "only the good frames entered the ring: {c:?}"
    );
    assert_eq!(c.produced, c.tracked + c.dropped + c.in_flight);
    assert_eq!(c.tracker_errors, 0, "no bad frame reached the tracker");
    let last = h.source_status().last_invalid.unwrap();
    assert!(last.contains("all zeros"), "{last}");
    let (_, doc) = health(&h, &cfg).await;
    assert_eq!(doc["sources"][0]["invalid_frames"], 4);
    assert!(doc["sources"][0]["last_invalid"].is_string());
    h.shutdown(PATIENCE).await;

    assert_eq!(want.len(), 12);
    assert_eq!(got.len(), want.len());
    for ((gi, gs), (wi, ws)) in got.iter().zip(&want) {
        assert_eq!(gi, wi);
        assert_eq!(gs.len(), ws.len());
        for (g, w) in gs.iter().zip(ws) {
            assert!(
                (g.0 - w.0).abs() <= 1e-9 && (g.1 - w.1).abs() <= 1e-9 && g.2 == w.2,
                "frame {gi}: {g:?} != {w:?}"
            );
        }
    }
    // The scene moves, so equality is not the trivial all-zero track.
    assert!(
        want.iter().any(|(_, s)| s[0].0.hypot(s[0].1) > 0.2),
        "{want:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replayed_folder_emptied_mid_run_is_down_then_up_when_refilled() {
    let _serial = SERIAL.lock().await;
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("frames");
    let mut cfg = config(160, 120, FAST_FAULTS);
    let frames = scene_frames(&cfg, 3);
    write_frames(&folder, &frames);
    replay(&mut cfg, folder.clone(), 50.0, Pace::Realtime, true);
    let h = pipeline::start(&cfg).unwrap();
    state_within(&h, SourceState::Up, PATIENCE).await;
    for e in std::fs::read_dir(&folder).unwrap() {
        std::fs::remove_file(e.unwrap().path()).unwrap();
    }
    let (down, _) = state_within(&h, SourceState::Down, DOWN_WITHIN).await;
    let reason = down.reason.unwrap();
    assert!(reason.contains("holds no frame files"), "{reason}");
    let (code, doc) = health(&h, &cfg).await;
    assert_eq!(code, 503);
    assert_eq!(doc["status"], "down");
    assert_eq!(doc["sources"][0]["state"], "down");
    assert!(doc["sources"][0]["reason"]
        .as_str()
        .unwrap()
        .contains("frames"));

    write_frames(&folder, &frames);
    let (up, _) = state_within(&h, SourceState::Up, UP_WITHIN).await;
    assert!(up.restarts >= 1 && up.reason.is_none(), "{up:?}");
    let report = h.shutdown(PATIENCE).await;
    assert!(report.clean);
    let c = report.counters;
    assert_eq!(c.produced, c.tracked + c.dropped);
}

/// A camera-like source that delivers while `on` and then just stops (no error, no frame).
struct Switch {
    on: Arc<AtomicBool>,
    /// Delivers all-zero frames instead of going quiet.
    garbage: Arc<AtomicBool>,
    frame: Arc<Frame>,
    black: Arc<Frame>,
    index: u64,
}

impl FrameSource for Switch {
    fn describe(&self) -> String {
        "switched camera".into()
    }
    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        Ok(SourceInfo {
            width: self.frame.width(),
            height: self.frame.height(),
            fps: Some(100.0),
            pace: Pace::Realtime,
            coding: dispwatch::capture::Coding::Raw,
        })
    }
    fn next_frame(&mut self, t: Duration) -> Result<Option<CapturedFrame>, SourceError> {
        let frame = if self.garbage.load(Ordering::SeqCst) {
            self.black.clone()
        } else if self.on.load(Ordering::SeqCst) {
            self.frame.clone()
        } else {
            std::thread::sleep(t);
            return Err(SourceError::Stalled {
                what: self.describe(),
                seconds: t.as_secs_f64(),
            });
        };
        self.index += 1;
        Ok(Some(CapturedFrame {
            frame,
            source_time_s: self.index as f64 / 100.0,
        }))
    }
    fn close(&mut self) {}
}

fn switch(cfg: &Config) -> (Switch, Arc<AtomicBool>, Arc<AtomicBool>) {
    let on = Arc::new(AtomicBool::new(true));
    let garbage = Arc::new(AtomicBool::new(false));
    let frame = scene_frames(cfg, 1).remove(0);
    let black = Frame::from_u8(
        frame.width(),
        frame.height(),
        vec![0; frame.width() * frame.height()],
    )
    .unwrap();
    let s = Switch {
        on: on.clone(),
        garbage: garbage.clone(),
        frame: Arc::new(frame),
        black: Arc::new(black),
        index: 0,
    };
    (s, on, garbage)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_source_that_stops_delivering_is_down_and_up_again_when_it_resumes() {
    let _serial = SERIAL.lock().await;
    let cfg = config(160, 120, FAST_FAULTS);
    let (src, on, _) = switch(&cfg);
    let h = pipeline::start_with(&cfg, Box::new(src), PipelineOptions::default()).unwrap();
    state_within(&h, SourceState::Up, PATIENCE).await;
    on.store(false, Ordering::SeqCst);
    let (down, _) = state_within(&h, SourceState::Down, DOWN_WITHIN).await;
    let reason = down.reason.unwrap();
    assert!(reason.contains("no frame for"), "{reason}");
    // Reopening a source that opens fine but sends nothing must not report it up.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    assert_eq!(h.source_status().state, SourceState::Down);
    let (code, _) = health(&h, &cfg).await;
    assert_eq!(code, 503);
    let produced = h.counters().produced;
    on.store(true, Ordering::SeqCst);
    let (up, _) = state_within(&h, SourceState::Up, UP_WITHIN).await;
    assert!(up.restarts >= 1, "{up:?}");
    let t0 = Instant::now();
    while h.counters().produced < produced + 5 {
        assert!(t0.elapsed() < PATIENCE, "no frames after recovery");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert!(h.shutdown(PATIENCE).await.clean);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_invalid_frames_for_the_stall_timeout_mark_the_source_down() {
    let _serial = SERIAL.lock().await;
    let cfg = config(160, 120, FAST_FAULTS);
    let (src, _, garbage) = switch(&cfg);
    let h = pipeline::start_with(&cfg, Box::new(src), PipelineOptions::default()).unwrap();
    state_within(&h, SourceState::Up, PATIENCE).await;
    garbage.store(true, Ordering::SeqCst);
    let (down, _) = state_within(&h, SourceState::Down, DOWN_WITHIN).await;
    let reason = down.reason.unwrap();
    assert!(
        reason.contains("no valid frame for") && reason.contains("all zeros"),
        "{reason}"
    );
    let c = h.counters();
    assert!(c.invalid > 0, "{c:?}");
    let tracked_before = c.tracked;
    let invalid_before = c.invalid;
    // Still garbage: more invalid frames, none tracked.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let c = h.counters();
    assert_eq!(c.produced, c.tracked + c.dropped + c.in_flight);
    assert!(c.tracked <= tracked_before + c.ring_capacity as u64);
    garbage.store(false, Ordering::SeqCst);
    state_within(&h, SourceState::Up, UP_WITHIN).await;
    assert!(h.counters().invalid >= invalid_before);
    let m = {
        let state = dispwatch::api::ApiState::new(h.clone(), &cfg.server, None);
        let resp = dispwatch::api::app(state)
            .oneshot(Request::get("/metrics").body(Body::empty()).unwrap())
            .await
            .unwrap();
        let body = axum::body::to_bytes(resp.into_body(), 1 << 20)
            .await
            .unwrap();
        String::from_utf8(body.to_vec()).unwrap()
    };
    let line = m
        .lines()
        .find(|l| l.starts_with("dispwatch_frames_invalid_total "))
        .unwrap();
    let n: f64 = line.split(' ').nth(1).unwrap().parse().unwrap();
    assert!(n >= invalid_before as f64, "{line}");
    assert!(h.shutdown(PATIENCE).await.clean);
}

/// A lossless 20 fps video of the scene, 1 s long.
fn make_video(dir: &Path, cfg: &Config) -> PathBuf {
    let frames = dir.join("src");
    write_frames(&frames, &scene_frames(cfg, 20));
    let out = dir.join("clip.mkv");
    let st = std::process::Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-framerate", "20", "-i"])
        .arg(frames.join("%03d.png"))
        .args(["-c:v", "ffv1", "-pix_fmt", "gray"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    out
}

/// Pids of this process's `ffmpeg` children (from `/proc/*/stat`: comm and parent pid).
fn ffmpeg_children() -> Vec<u32> {
    let me = std::process::id();
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // "pid (comm) state ppid ...": comm may hold spaces, so split at the last ')'.
        let Some((head, rest)) = stat.rsplit_once(')') else {
            continue;
        };
        let comm = head.split_once('(').map(|x| x.1).unwrap_or("");
        let ppid = rest
            .split_whitespace()
            .nth(1)
            .and_then(|p| p.parse::<u32>().ok());
        if comm == "ffmpeg" && ppid == Some(me) {
            out.push(pid);
        }
    }
    out
}

/// Records every state the source passes through (a short down can be over before a
/// `wait_for` started after the fault would look).
fn record_states(h: &Handle) -> Arc<Mutex<Vec<SourceStatus>>> {
    let seen = Arc::new(Mutex::new(Vec::new()));
    let mut rx = h.watch_source();
    let s = seen.clone();
    tokio::spawn(async move {
        loop {
            let st = rx.borrow_and_update().clone();
            s.lock().unwrap().push(st);
            if rx.changed().await.is_err() {
                break;
            }
        }
    });
    seen
}

async fn saw_within(
    seen: &Mutex<Vec<SourceStatus>>,
    from: usize,
    want: SourceState,
    limit: Duration,
) -> SourceStatus {
    let t0 = Instant::now();
    loop {
        if let Some(s) = seen.lock().unwrap()[from..]
            .iter()
            .find(|s| s.state == want)
        {
            return s.clone();
        }
        assert!(
            t0.elapsed() < limit,
            "not {want:?} within {limit:?}: {:?}",
            seen.lock().unwrap().last()
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replayed_video_whose_ffmpeg_is_killed_or_whose_file_is_truncated_recovers() {
    let _serial = SERIAL.lock().await;
    if !child::require_tools(&["ffmpeg", "ffprobe"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(160, 120, FAST_FAULTS);
    let video = make_video(dir.path(), &cfg);
    replay(&mut cfg, video.clone(), 20.0, Pace::Realtime, true);
    let h = pipeline::start(&cfg).unwrap();
    let seen = record_states(&h);
    state_within(&h, SourceState::Up, PATIENCE).await;

    // ffmpeg killed.
    let pids = ffmpeg_children();
    assert_eq!(pids.len(), 1, "one decoder runs: {pids:?}");
    let mark = seen.lock().unwrap().len();
    let st = std::process::Command::new("kill")
        .args(["-KILL", &pids[0].to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let down = saw_within(&seen, mark, SourceState::Down, DOWN_WITHIN).await;
    let reason = down.reason.unwrap();
    assert!(reason.contains("ffmpeg"), "{reason}");
    saw_within(&seen, mark, SourceState::Up, UP_WITHIN).await;
    assert!(
        !ffmpeg_children().contains(&pids[0]),
        "the killed one was reaped"
    );

    // The file truncated to nothing mid-run, then put back.
    let bytes = std::fs::read(&video).unwrap();
    let mark = seen.lock().unwrap().len();
    std::fs::File::create(&video).unwrap();
    let down = saw_within(&seen, mark, SourceState::Down, DOWN_WITHIN).await;
    assert!(down.reason.unwrap().contains("clip.mkv"));
    let mark = seen.lock().unwrap().len();
    let tmp = dir.path().join("clip.part");
    std::fs::write(&tmp, &bytes).unwrap();
    std::fs::rename(&tmp, &video).unwrap();
    saw_within(&seen, mark, SourceState::Up, UP_WITHIN).await;
    let report = h.shutdown(PATIENCE).await;
    assert!(report.clean);
    // No decoder left behind.
    let t0 = Instant::now();
    while !ffmpeg_children().is_empty() {
        assert!(t0.elapsed() < PATIENCE, "ffmpeg left running");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Fails after every few frames, like a camera on a loose cable; holds a real file open while
/// open, so a missing `close` would show as a leaked descriptor.
struct Cycling {
    file: PathBuf,
    held: Option<std::fs::File>,
    frame: Arc<Frame>,
    left: u32,
    index: u64,
    opens: Arc<AtomicU64>,
}

impl FrameSource for Cycling {
    fn describe(&self) -> String {
        "cycling camera".into()
    }
    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        self.held = Some(
            std::fs::File::open(&self.file).map_err(|e| SourceError::Open {
                what: self.describe(),
                reason: e.to_string(),
            })?,
        );
        self.left = 3;
        self.opens.fetch_add(1, Ordering::SeqCst);
        Ok(SourceInfo {
            width: self.frame.width(),
            height: self.frame.height(),
            fps: None,
            pace: Pace::Fast,
            coding: dispwatch::capture::Coding::Raw,
        })
    }
    fn next_frame(&mut self, _t: Duration) -> Result<Option<CapturedFrame>, SourceError> {
        if self.left == 0 {
            return Err(SourceError::Read {
                what: self.describe(),
                reason: "cable pulled".into(),
            });
        }
        self.left -= 1;
        self.index += 1;
        Ok(Some(CapturedFrame {
            frame: self.frame.clone(),
            source_time_s: self.index as f64 / 100.0,
        }))
    }
    fn close(&mut self) {
        self.held = None;
    }
}

fn open_fds() -> usize {
    std::fs::read_dir("/proc/self/fd").unwrap().count()
}

fn rss_bytes() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap();
    let pages: u64 = statm.split_whitespace().nth(1).unwrap().parse().unwrap();
    pages * 4096
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hundred_fail_recover_cycles_grow_neither_files_nor_memory() {
    let _serial = SERIAL.lock().await;
    let cfg = config(
        160,
        120,
        "[pipeline]\nstall_timeout_s = 0.5\nretry_initial_s = 0.001\nretry_max_s = 0.001\n",
    );
    let file = tempfile::NamedTempFile::new().unwrap();
    let opens = Arc::new(AtomicU64::new(0));
    let src = Cycling {
        file: file.path().to_path_buf(),
        held: None,
        frame: Arc::new(scene_frames(&cfg, 1).remove(0)),
        left: 0,
        index: 0,
        opens: opens.clone(),
    };
    let h = pipeline::start_with(&cfg, Box::new(src), PipelineOptions::default()).unwrap();
    let wait_cycles = |n: u64| {
        let h = h.clone();
        let opens = opens.clone();
        async move {
            let t0 = Instant::now();
            while opens.load(Ordering::SeqCst) < n {
                assert!(t0.elapsed() < PATIENCE, "stuck at {:?}", h.source_status());
                tokio::time::sleep(Duration::from_millis(2)).await;
            }
        }
    };
    wait_cycles(10).await;
    let (fds10, rss10) = (open_fds(), rss_bytes());
    wait_cycles(100).await;
    let (fds100, rss100) = (open_fds(), rss_bytes());
    println!("cycle 10: {fds10} fds, {rss10} B RSS; cycle 100: {fds100} fds, {rss100} B RSS");
    let st = h.source_status();
    assert!(st.restarts >= 90, "{st:?}");
    // Slack: a descriptor or two of runtime internals, a few MiB of allocator noise.
    assert!(fds100 <= fds10 + 2, "descriptors grew: {fds10} -> {fds100}");
    assert!(
        rss100 <= rss10 + 8 * 1024 * 1024,
        "memory grew: {rss10} -> {rss100} B"
    );
    let report = h.shutdown(PATIENCE).await;
    assert!(report.clean, "threads alive and stoppable after 100 cycles");
    let c = report.counters;
    assert_eq!(c.produced, c.tracked + c.dropped);
    assert!(c.produced >= 300, "three frames a cycle: {c:?}");
}
