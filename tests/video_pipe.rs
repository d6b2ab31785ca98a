//! The YUV4MPEG reader of `capture/video.rs` gives the grey levels ffmpeg's own grey
//! conversion (`-pix_fmt gray`, what it read before) gives, for limited-range YUV (the usual
//! video), full-range YUV (MJPEG) and grey sources, frame for frame. Skipped, with a message,
//! where ffmpeg is not installed.

#![allow(clippy::unwrap_used)]

mod child;

use std::path::{Path, PathBuf};
use std::process::Command;

use dispwatch::capture::VideoFrames;

/// A 10 fps `testsrc2` clip of `n` frames, `w` x `h` (odd sizes where the pixel format
/// allows them), in `codec` and `pix_fmt`.
fn make(dir: &Path, name: &str, w: u32, h: u32, n: u32, codec: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let st = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-f", "lavfi", "-i"])
        // testsrc2 makes even sizes only: crop to odd ones.
        .arg(format!(
            "testsrc2=size={}x{}:rate=10,format=rgb24,crop={w}:{h}:0:0",
            w + 1,
            h + 1
        ))
        .args(["-frames:v", &n.to_string()])
        .args(codec)
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success(), "ffmpeg could not write {name}");
    out
}

/// Every frame of `video` as `ffmpeg -pix_fmt gray` gives it.
fn grey_frames(video: &Path, w: usize, h: usize) -> Vec<Vec<u8>> {
    let out = Command::new("ffmpeg")
        .args(["-v", "error", "-nostdin", "-i"])
        .arg(video)
        .args(["-map", "0:v:0", "-f", "rawvideo", "-pix_fmt", "gray", "-"])
        .output()
        .unwrap();
    assert!(out.status.success());
    assert_eq!(out.stdout.len() % (w * h), 0);
    out.stdout.chunks(w * h).map(|c| c.to_vec()).collect()
}

/// The largest grey-level difference between the reader's frames and ffmpeg's grey ones.
fn max_difference(video: &Path, w: usize, h: usize, n: usize) -> u8 {
    let want = grey_frames(video, w, h);
    let v = VideoFrames::open(video).unwrap();
    assert_eq!((v.info().width, v.info().height), (w, h));
    assert!((v.fps().unwrap() - 10.0).abs() < 1e-9);
    let got: Vec<_> = v.map(|f| f.unwrap()).collect();
    assert_eq!((got.len(), want.len()), (n, n));
    let mut worst = 0u8;
    for (f, g) in got.iter().zip(&want) {
        for y in 0..h {
            for x in 0..w {
                let a = f.get(x, y) as u8;
                worst = worst.max(a.abs_diff(g[y * w + x]));
            }
        }
    }
    worst
}

#[test]
fn limited_full_and_grey_sources_read_as_ffmpeg_grey_exactly() {
    if !child::require_tools(&["ffmpeg"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // (file, size, codec and pixel format): limited-range 4:2:0 (what H.264 and most
    // cameras' video is), 4:2:2 and 4:4:4, all lossless so both decodes see the same YUV;
    // full range (MJPEG's yuvj420p: kept as is); grey. Odd sizes where the format has them.
    let cases: [(&str, usize, usize, &[&str]); 5] = [
        ("a.mkv", 66, 46, &["-c:v", "ffv1", "-pix_fmt", "yuv420p"]),
        ("b.mkv", 64, 48, &["-c:v", "ffv1", "-pix_fmt", "yuv422p"]),
        ("c.mkv", 67, 45, &["-c:v", "ffv1", "-pix_fmt", "yuv444p"]),
        ("d.avi", 64, 48, &["-c:v", "mjpeg", "-pix_fmt", "yuvj420p"]),
        ("e.mkv", 63, 47, &["-c:v", "ffv1", "-pix_fmt", "gray"]),
    ];
    for (name, w, h, codec) in cases {
        let video = make(dir.path(), name, w as u32, h as u32, 4, codec);
        assert_eq!(max_difference(&video, w, h, 4), 0, "{name} {codec:?}");
    }
}

#[test]
fn an_rgb_source_is_converted_by_ffmpeg_within_a_grey_level() {
    if !child::require_tools(&["ffmpeg"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let rgb = make(
        dir.path(),
        "f.mkv",
        64,
        48,
        3,
        &["-c:v", "png", "-pix_fmt", "rgb24"],
    );
    assert!(max_difference(&rgb, 64, 48, 3) <= 1);
}

#[test]
fn a_file_without_video_is_an_error_naming_it_and_ffmpeg() {
    if !child::require_tools(&["ffmpeg"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("tone.wav");
    let st = Command::new("ffmpeg")
        .args([
            "-v",
            "error",
            "-y",
            "-f",
            "lavfi",
            "-i",
            "sine=duration=0.2",
        ])
        .arg(&wav)
        .status()
        .unwrap();
    assert!(st.success());
    let e = VideoFrames::open(&wav).err().unwrap().to_string();
    assert!(e.contains("tone.wav") && e.contains("ffmpeg"), "{e}");
}

/// The coding of a video file comes from the codec ffmpeg names (H.264 inter, MJPEG intra,
/// FFV1 raw), and ffprobe says the same before opening (what the daemon builds its tracker
/// for); the frames still decode exactly as before.
#[test]
fn the_coding_is_read_from_the_codec() {
    use dispwatch::capture::source::expected_coding;
    use dispwatch::capture::video::probe_codec_with;
    use dispwatch::capture::Coding;
    if !child::require_tools(&["ffmpeg", "ffprobe"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    for (name, codec, coding) in [
        (
            "a.mp4",
            &["-c:v", "libx264", "-pix_fmt", "yuv420p"][..],
            Coding::Inter,
        ),
        (
            "b.avi",
            &["-c:v", "mjpeg", "-pix_fmt", "yuvj420p"][..],
            Coding::Intra,
        ),
        ("c.mkv", &["-c:v", "ffv1"][..], Coding::Raw),
    ] {
        let video = make(dir.path(), name, 64, 48, 5, codec);
        let v = VideoFrames::open(&video).unwrap();
        assert_eq!(v.coding(), coding, "{name}: {:?}", v.codec_name());
        assert_eq!(v.filter(|f| f.is_ok()).count(), 5, "{name}");
        let probed = probe_codec_with(&video, "ffprobe").unwrap();
        assert_eq!(Coding::of_codec(&probed), coding, "{name}: {probed}");
        let cfg = dispwatch::capture::settings::SourceConfig::Replay(
            dispwatch::capture::settings::ReplayConfig {
                path: video.clone(),
                fps: None,
                pace: Default::default(),
                looping: false,
                coding: "auto".into(),
            },
        );
        assert_eq!(expected_coding(&cfg), coding, "{name}");
    }
    // Without ffprobe: unknown, which the tracker treats as inter-coded.
    let video = make(dir.path(), "d.mkv", 64, 48, 2, &["-c:v", "ffv1"]);
    assert_eq!(probe_codec_with(&video, "ffprobe-missing-x"), None);
    assert!(Coding::Unknown.may_be_inter());
}
