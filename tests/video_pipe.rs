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

/// A 0.2 s sine tone as `dir/tone.wav`: a file ffmpeg reads that has no video stream.
fn tone_wav(dir: &Path) -> PathBuf {
    let wav = dir.join("tone.wav");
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
    wav
}

#[test]
fn a_file_without_video_is_an_error_naming_it_and_ffmpeg() {
    if !child::require_tools(&["ffmpeg"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let wav = tone_wav(dir.path());
    let e = VideoFrames::open(&wav).err().unwrap().to_string();
    assert!(e.contains("tone.wav") && e.contains("ffmpeg"), "{e}");
}

/// The in-process decoder (feature `libav`) against the ffmpeg process, frame for frame.
#[cfg(feature = "libav")]
mod libav {
    use super::*;
    use dispwatch::capture::VideoDecoder;
    use dispwatch::track::Frame;

    /// Every item of `video` through `decoder`: the frames, then the error that ended the
    /// stream, if one did.
    fn read_all(video: &Path, decoder: VideoDecoder) -> (Vec<Frame>, Option<String>) {
        let mut v = VideoFrames::open_decoder(video, decoder).unwrap();
        assert_eq!(v.in_process(), decoder != VideoDecoder::Process);
        let (w, h) = (v.info().width, v.info().height);
        let mut frames = Vec::new();
        let mut end = None;
        // A recycled buffer, as analyze hands them back: the frames must not depend on it.
        let mut spare = vec![7u8; 3];
        while let Some(item) = v.next_into(std::mem::take(&mut spare)) {
            match item {
                Ok(f) => {
                    assert_eq!((f.width(), f.height()), (w, h));
                    frames.push(f);
                }
                Err(e) => {
                    end = Some(e.to_string());
                    break;
                }
            }
            spare = vec![200u8; w * h + 5];
        }
        (frames, end)
    }

    /// Largest grey-level difference between libav's frames and the ffmpeg process's; also
    /// checks size, rate and count.
    fn libav_vs_process(video: &Path) -> u8 {
        let p = VideoFrames::open_decoder(video, VideoDecoder::Process).unwrap();
        let l = VideoFrames::open_decoder(video, VideoDecoder::Libav).unwrap();
        assert_eq!(p.info().width, l.info().width);
        assert_eq!(p.info().height, l.info().height);
        let (pf, lf) = (p.fps().unwrap(), l.fps().unwrap());
        assert!((pf - lf).abs() < 1e-6 * pf, "{pf} vs {lf}");
        assert!(l.codec_name().is_some_and(|c| !c.is_empty()));
        let (want, end_p) = read_all(video, VideoDecoder::Process);
        let (got, end_l) = read_all(video, VideoDecoder::Libav);
        assert_eq!((end_p, end_l), (None, None), "{}", video.display());
        assert_eq!(got.len(), want.len(), "{}", video.display());
        assert!(!got.is_empty());
        let mut worst = 0u8;
        for (a, b) in got.iter().zip(&want) {
            for y in 0..a.height() {
                for x in 0..a.width() {
                    worst = worst.max((a.get(x, y) as u8).abs_diff(b.get(x, y) as u8));
                }
            }
        }
        worst
    }

    #[test]
    fn libav_frames_equal_the_process_frames_exactly() {
        if !child::require_tools(&["ffmpeg"]) {
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        // H.264 with B-frames (frame threading reorders), limited and full range; a y4m file
        // (rawvideo); the lossless cases of the process path's own test.
        let cases: [(&str, u32, u32, &[&str]); 9] = [
            (
                "h.mp4",
                160,
                120,
                &[
                    "-c:v", "libx264", "-preset", "veryfast", "-pix_fmt", "yuv420p", "-bf", "3",
                ],
            ),
            (
                "hj.mkv",
                96,
                64,
                &[
                    "-c:v",
                    "libx264",
                    "-pix_fmt",
                    "yuvj420p",
                    "-color_range",
                    "pc",
                ],
            ),
            ("y.y4m", 67, 45, &["-pix_fmt", "yuv420p"]),
            ("a.mkv", 66, 46, &["-c:v", "ffv1", "-pix_fmt", "yuv420p"]),
            ("b.mkv", 64, 48, &["-c:v", "ffv1", "-pix_fmt", "yuv422p"]),
            ("c.mkv", 67, 45, &["-c:v", "ffv1", "-pix_fmt", "yuv444p"]),
            ("d.avi", 64, 48, &["-c:v", "mjpeg", "-pix_fmt", "yuvj420p"]),
            ("e.mkv", 63, 47, &["-c:v", "ffv1", "-pix_fmt", "gray"]),
            ("n.mkv", 64, 48, &["-c:v", "rawvideo", "-pix_fmt", "nv12"]),
        ];
        for (name, w, h, codec) in cases {
            let video = make(dir.path(), name, w, h, 12, codec);
            assert_eq!(libav_vs_process(&video), 0, "{name} {codec:?}");
        }
    }

    #[test]
    fn other_formats_go_through_swscale_within_a_grey_level() {
        if !child::require_tools(&["ffmpeg"]) {
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        for (name, codec) in [
            ("rgb.mkv", &["-c:v", "png", "-pix_fmt", "rgb24"][..]),
            ("p10.mkv", &["-c:v", "ffv1", "-pix_fmt", "yuv420p10le"][..]),
        ] {
            let video = make(dir.path(), name, 64, 48, 3, codec);
            assert!(libav_vs_process(&video) <= 1, "{name}");
        }
    }

    #[test]
    fn truncated_broken_and_non_video_files_are_errors_naming_them() {
        if !child::require_tools(&["ffmpeg"]) {
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        // An mp4 cut in half (its index is at the end): refused at open.
        let mp4 = make(
            dir.path(),
            "cut.mp4",
            64,
            48,
            20,
            &["-c:v", "libx264", "-pix_fmt", "yuv420p"],
        );
        let bytes = std::fs::read(&mp4).unwrap();
        std::fs::write(&mp4, &bytes[..bytes.len() / 2]).unwrap();
        let e = VideoFrames::open_decoder(&mp4, VideoDecoder::Libav)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("cut.mp4") && e.contains("libav"), "{e}");
        // An mp4 with its index first (`+faststart`, as recorders write them) cut at three
        // quarters: the frames that decode, as the ffmpeg process gives them, then an error
        // naming the file (the ffmpeg process ends there without one).
        let fast = make(
            dir.path(),
            "cutfast.mp4",
            160,
            120,
            40,
            &[
                "-c:v",
                "libx264",
                "-pix_fmt",
                "yuv420p",
                "-movflags",
                "+faststart",
            ],
        );
        let bytes = std::fs::read(&fast).unwrap();
        std::fs::write(&fast, &bytes[..bytes.len() * 3 / 4]).unwrap();
        let (want, _) = read_all(&fast, VideoDecoder::Process);
        let (got, end) = read_all(&fast, VideoDecoder::Libav);
        assert!(got.len() >= 10 && got.len() < 40, "{}", got.len());
        let n = got.len().min(want.len());
        assert_eq!(got[..n], want[..n]);
        let end = end.expect("the cut is reported");
        assert!(
            end.contains("cutfast.mp4") && end.contains("libav"),
            "{end}"
        );
        // A y4m cut inside its fifth frame: the four whole frames, as the ffmpeg process gives
        // them, and the end (libavformat takes a partial last frame for the end of the file,
        // in both paths).
        let y4m = make(dir.path(), "cut.y4m", 64, 48, 6, &["-pix_fmt", "yuv420p"]);
        let bytes = std::fs::read(&y4m).unwrap();
        let frame = 6 + 64 * 48 * 3 / 2;
        let header = bytes.len() - 6 * frame;
        std::fs::write(&y4m, &bytes[..header + 4 * frame + frame / 2]).unwrap();
        let (want, _) = read_all(&y4m, VideoDecoder::Process);
        let (got, end) = read_all(&y4m, VideoDecoder::Libav);
        assert_eq!((want.len(), end), (4, None));
        assert_eq!(got, want);
        // Bytes that are no video at all, and an audio file.
        let junk = dir.path().join("junk.mkv");
        std::fs::write(&junk, vec![0x5au8; 10_000]).unwrap();
        let e = VideoFrames::open_decoder(&junk, VideoDecoder::Libav)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("junk.mkv"), "{e}");
        let wav = tone_wav(dir.path());
        let e = VideoFrames::open_decoder(&wav, VideoDecoder::Libav)
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("tone.wav") && e.contains("no video stream"),
            "{e}"
        );
    }

    #[test]
    fn a_rotated_video_is_read_upright_by_the_ffmpeg_process() {
        if !child::require_tools(&["ffmpeg"]) {
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let plain = make(
            dir.path(),
            "plain.mp4",
            64,
            48,
            3,
            &["-c:v", "libx264", "-pix_fmt", "yuv420p"],
        );
        let rotated = dir.path().join("rotated.mp4");
        let st = Command::new("ffmpeg")
            .args(["-v", "error", "-y", "-i"])
            .arg(&plain)
            .args(["-c", "copy", "-metadata:s:v:0", "rotate=90"])
            .arg(&rotated)
            .status()
            .unwrap();
        assert!(st.success());
        let e = VideoFrames::open_decoder(&rotated, VideoDecoder::Libav)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("rotated.mp4") && e.contains("rotated by"), "{e}");
        // Auto falls back to the process, which turns it upright (48 wide).
        let v = VideoFrames::open_decoder(&rotated, VideoDecoder::Auto).unwrap();
        assert!(!v.in_process());
        assert_eq!((v.info().width, v.info().height), (48, 64));
        let (auto, _) = read_all(&rotated, VideoDecoder::Process);
        assert_eq!(auto.len(), 3);
    }

    #[test]
    fn auto_decodes_in_process_and_the_killer_stops_it() {
        if !child::require_tools(&["ffmpeg"]) {
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let video = make(dir.path(), "k.mkv", 64, 48, 10, &["-c:v", "ffv1"]);
        let mut v = VideoFrames::open_decoder(&video, VideoDecoder::Auto).unwrap();
        assert!(v.in_process());
        assert_eq!(v.codec_name(), Some("ffv1".to_string()));
        v.next().unwrap().unwrap();
        v.killer().kill();
        assert!(v.next().is_none());
    }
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
