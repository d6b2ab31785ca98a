//! Video replay through ffmpeg. Skipped, with a message, where ffmpeg is not installed.

#![allow(clippy::unwrap_used)]

mod child;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use dispwatch::capture::VideoFrames;
use dispwatch::config::Config;
use dispwatch::pipeline::{self, StreamItem};

fn pixel(i: u32, x: u32, y: u32) -> u8 {
    ((x * 3 + y * 5 + i * 17) % 251) as u8
}

/// A lossless (FFV1, grey) 10 fps video of `n` frames of 64x48.
fn make_video(dir: &Path, n: u32) -> PathBuf {
    for i in 0..n {
        image::GrayImage::from_fn(64, 48, |x, y| image::Luma([pixel(i, x, y)]))
            .save(dir.join(format!("f{i:04}.png")))
            .unwrap();
    }
    let out = dir.join("clip.mkv");
    let st = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-framerate", "10", "-i"])
        .arg(dir.join("f%04d.png"))
        .args(["-c:v", "ffv1", "-pix_fmt", "gray"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    out
}

#[test]
fn video_frames_decode_exactly_with_the_rate() {
    if !child::require_tools(&["ffmpeg", "ffprobe"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let video = make_video(dir.path(), 12);
    let v = VideoFrames::open(&video).unwrap();
    assert!((v.fps().unwrap() - 10.0).abs() < 1e-6);
    let frames: Vec<_> = v.map(|f| f.unwrap()).collect();
    assert_eq!(frames.len(), 12);
    for (i, f) in frames.iter().enumerate() {
        assert_eq!((f.width(), f.height()), (64, 48));
        assert_eq!(f.get(10, 7), pixel(i as u32, 10, 7) as f32);
        assert_eq!(f.get(63, 47), pixel(i as u32, 63, 47) as f32);
    }
}

#[test]
fn a_killed_decoder_and_a_broken_file_are_errors_naming_ffmpeg() {
    if !child::require_tools(&["ffmpeg", "ffprobe"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let video = make_video(dir.path(), 30);
    let mut v = VideoFrames::open(&video).unwrap();
    v.next().unwrap().unwrap();
    v.killer().kill();
    let rest: Vec<_> = v.collect();
    let e = rest
        .iter()
        .find_map(|r| r.as_ref().err())
        .map(|e| e.to_string());
    assert!(e.as_deref().is_some_and(|e| e.contains("ffmpeg")), "{e:?}");
    let broken = dir.path().join("broken.mp4");
    std::fs::write(&broken, b"this is not a video").unwrap();
    let e = VideoFrames::open(&broken).err().unwrap().to_string();
    assert!(e.contains("ffmpeg") && e.contains("broken.mp4"), "{e}");
}

#[test]
fn the_daemon_replays_a_video_at_its_rate_clock() {
    if !child::require_tools(&["ffmpeg", "ffprobe"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let video = make_video(dir.path(), 15);
    let text = format!(
        "[source]\nkind = \"replay\"\npath = \"{}\"\npace = \"fast\"\n[[target]]\nname = \"t\"\nroi = [8, 8, 32, 32]\n[pipeline]\ndrop_policy = \"block\"\n",
        video.display()
    );
    let cfg = Config::parse(&text, "video").unwrap();
    let p = pipeline::prepare(
        &cfg,
        dispwatch::pipeline::open_source(&cfg),
        Default::default(),
    )
    .unwrap();
    let mut sub = p.handle().subscribe();
    let h = p.start().unwrap();
    let mut times = Vec::new();
    while times.len() < 15 {
        match sub.blocking_recv() {
            Some(StreamItem::Batch(b)) => times.push(b.source_time_s),
            other => panic!("{other:?}"),
        }
    }
    assert!((times[14] - 1.4).abs() < 1e-9, "{times:?}");
    assert!(h.wait_drained_blocking(Duration::from_secs(20)));
    assert_eq!(h.counters().produced, 15);
    h.shutdown_blocking(Duration::from_secs(20));
}
