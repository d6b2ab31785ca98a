//! `dispwatch bench e2e`: what a user of `dispwatch analyze` waits for, whole process, per
//! frame, beside this machine's own floors measured in the same run (issue #19).
//!
//! It writes, in a temporary folder, a 1080p and a 4K folder of binary PGM frames (a textured
//! scene moving by whole pixels) and an H.264 mp4 of the 1080p frames (ffmpeg), then times,
//! each the best of a few runs:
//!
//! - `dispwatch analyze` (this executable, one 256x256 region) on each folder and on the mp4,
//!   whole process (start, setup, reading, tracking, CSV); on the mp4 with the ffmpeg process
//!   (`--decoder process`) and, in a build with the `libav` feature, with libav in-process
//!   (`--decoder libav`), each timed alternately with `ffmpeg -f null` in the same rounds;
//! - the floors: plain reading of the PGM files (open + read into one buffer), and on the
//!   mp4 `ffmpeg -i FILE -f null -` (decoding alone), ffmpeg's YUV4MPEG frames through one
//!   pipe, read and thrown away (what `analyze` asks of ffmpeg, without the tracking), and
//!   for comparison the grey pipe `analyze` used before (`-pix_fmt gray`, a swscale
//!   conversion per frame);
//! - the OpenCV-on-Python baseline `benches/opencv_speed.py` on the same inputs, when the
//!   Python (`$DISPWATCH_PYTHON`, else `python3`) imports cv2; "skipped" otherwise.
//!
//! The ratios are what mean something on a noisy machine: each is of two figures taken
//! minutes apart at most, under the same load.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use crate::track::rng::SplitMix64;

/// What can go wrong in `bench e2e`.
#[derive(Debug, thiserror::Error)]
pub enum BenchE2eError {
    #[error("cannot write {path}: {reason}")]
    Write { path: PathBuf, reason: String },
    #[error("cannot read {path}: {reason}")]
    Read { path: PathBuf, reason: String },
    #[error("`{command}` failed: {reason}")]
    Run { command: String, reason: String },
}

/// The OpenCV-on-Python baseline, written next to the frames at run time.
const OPENCV_SCRIPT: &str = include_str!("../../benches/opencv_speed.py");

/// Side of the tracked region, px (issue #19's case).
const ROI_SIDE_PX: usize = 256;

/// Margin of the drawn scene around the frame, px: the largest shift of the motion.
const SHIFT_MAX_PX: usize = 4;

/// Removes the temporary folder however the bench ends.
struct TempDir(PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A scene of smooth random texture (value noise at three scales), `w` x `h`.
fn textured_canvas(w: usize, h: usize, seed: u64) -> Vec<u8> {
    let mut rng = SplitMix64::new(seed);
    let mut acc = vec![0f32; w * h];
    for (cell, weight) in [(24usize, 0.5f32), (8, 0.3), (3, 0.2)] {
        let (gw, gh) = (w / cell + 2, h / cell + 2);
        let grid: Vec<f32> = (0..gw * gh).map(|_| rng.next_f64() as f32).collect();
        for y in 0..h {
            let fy = y as f32 / cell as f32;
            let (y0, ty) = (fy as usize, fy.fract());
            let row = &mut acc[y * w..(y + 1) * w];
            for (x, a) in row.iter_mut().enumerate() {
                let fx = x as f32 / cell as f32;
                let (x0, tx) = (fx as usize, fx.fract());
                let g = |gx: usize, gy: usize| grid[gy * gw + gx];
                let top = g(x0, y0) * (1.0 - tx) + g(x0 + 1, y0) * tx;
                let bottom = g(x0, y0 + 1) * (1.0 - tx) + g(x0 + 1, y0 + 1) * tx;
                *a += weight * (top * (1.0 - ty) + bottom * ty);
            }
        }
    }
    acc.iter()
        .map(|&v| (30.0 + 195.0 * v).clamp(0.0, 255.0) as u8)
        .collect()
}

/// The whole-pixel shift of frame `k` (a slow circle of radius 3 px).
fn shift(k: usize) -> (usize, usize) {
    let a = k as f64 * std::f64::consts::TAU / 40.0;
    let r = (SHIFT_MAX_PX - 1) as f64;
    (
        (SHIFT_MAX_PX as f64 + r * a.cos()).round() as usize,
        (SHIFT_MAX_PX as f64 + r * a.sin()).round() as usize,
    )
}

/// Writes `n` binary PGM frames of `w` x `h` into `dir` (f00000.pgm, ...).
fn write_pgm_folder(dir: &Path, w: usize, h: usize, n: usize) -> Result<(), BenchE2eError> {
    let werr = |path: &Path, e: std::io::Error| BenchE2eError::Write {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    std::fs::create_dir_all(dir).map_err(|e| werr(dir, e))?;
    let cw = w + 2 * SHIFT_MAX_PX;
    let canvas = textured_canvas(cw, h + 2 * SHIFT_MAX_PX, 19);
    let header = format!("P5\n{w} {h}\n255\n");
    let mut file = Vec::with_capacity(header.len() + w * h);
    for k in 0..n {
        let (sx, sy) = shift(k);
        file.clear();
        file.extend_from_slice(header.as_bytes());
        for y in 0..h {
            let start = (y + sy) * cw + sx;
            file.extend_from_slice(&canvas[start..start + w]);
        }
        let path = dir.join(format!("f{k:05}.pgm"));
        std::fs::write(&path, &file).map_err(|e| werr(&path, e))?;
    }
    Ok(())
}

/// Runs a command to its end with its output discarded; `Err` names it and says why.
fn run_quiet(cmd: &mut Command) -> Result<String, BenchE2eError> {
    let shown = format!("{cmd:?}");
    let out = cmd
        .stdin(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .map_err(|e| BenchE2eError::Run {
            command: shown.clone(),
            reason: e.to_string(),
        })?;
    if !out.status.success() {
        let tail: String = String::from_utf8_lossy(&out.stderr)
            .lines()
            .rev()
            .take(3)
            .collect::<Vec<_>>()
            .join(" / ");
        return Err(BenchE2eError::Run {
            command: shown,
            reason: format!("{}: {tail}", out.status),
        });
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The best wall time of `rounds` runs of `f`, s.
fn best_of<F>(rounds: usize, mut f: F) -> Result<f64, BenchE2eError>
where
    F: FnMut() -> Result<(), BenchE2eError>,
{
    let mut best = f64::INFINITY;
    for _ in 0..rounds.max(1) {
        let t0 = Instant::now();
        f()?;
        best = best.min(t0.elapsed().as_secs_f64());
    }
    Ok(best)
}

/// Plain reading of every file of `dir` into one reused buffer, s.
fn read_files(dir: &Path) -> Result<(), BenchE2eError> {
    let files = crate::capture::files::list_frame_files(dir).map_err(|e| BenchE2eError::Read {
        path: dir.to_path_buf(),
        reason: e.to_string(),
    })?;
    let mut buf = Vec::new();
    for p in &files {
        buf.clear();
        std::fs::File::open(p)
            .and_then(|mut f| f.read_to_end(&mut buf))
            .map_err(|e| BenchE2eError::Read {
                path: p.clone(),
                reason: e.to_string(),
            })?;
    }
    Ok(())
}

/// The grey pipe `analyze` read before (ffmpeg converting every frame to grey in swscale).
const GREY_PIPE_ARGS: &[&str] = &["-map", "0:v:0", "-f", "rawvideo", "-pix_fmt", "gray", "-"];

/// `ffmpeg -i video ARGS` with its output pipe read here into one reused buffer and thrown
/// away: with [`crate::capture::video::OUTPUT_ARGS`], what `analyze` asks of ffmpeg on a
/// video, alone.
fn ffmpeg_pipe(video: &Path, args: &[&str]) -> Result<(), BenchE2eError> {
    let shown = format!("ffmpeg -i {} {}", video.display(), args.join(" "));
    let fail = |reason: String| BenchE2eError::Run {
        command: shown.clone(),
        reason,
    };
    let mut child = Command::new("ffmpeg")
        .args(["-v", "error", "-nostdin", "-i"])
        .arg(video)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|e| fail(e.to_string()))?;
    let mut pipe = child
        .stdout
        .take()
        .ok_or_else(|| fail("no output pipe".into()))?;
    let mut buf = vec![0u8; 1 << 20];
    loop {
        match pipe.read(&mut buf) {
            Ok(0) => break,
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(fail(e.to_string())),
        }
    }
    let status = child.wait().map_err(|e| fail(e.to_string()))?;
    if !status.success() {
        return Err(fail(status.to_string()));
    }
    Ok(())
}

/// Every frame of `video` through the in-process decoder (what `analyze --decoder libav`
/// reads), one recycled buffer.
fn libav_decode(video: &Path) -> Result<(), BenchE2eError> {
    use crate::capture::{VideoDecoder, VideoFrames};
    let fail = |e: crate::capture::CaptureError| BenchE2eError::Read {
        path: video.to_path_buf(),
        reason: e.to_string(),
    };
    let mut v = VideoFrames::open_decoder(video, VideoDecoder::Libav).map_err(fail)?;
    let mut buf = Vec::new();
    while let Some(frame) = v.next_into(std::mem::take(&mut buf)) {
        if let crate::track::FramePixels::U8(b) = frame.map_err(fail)?.into_pixels() {
            buf = b;
        }
    }
    Ok(())
}

fn tool_found(program: &str, arg: &str) -> bool {
    Command::new(program)
        .arg(arg)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

/// The Python that runs the OpenCV baseline, when it imports cv2 and numpy.
fn opencv_python() -> Option<String> {
    let py = std::env::var("DISPWATCH_PYTHON").unwrap_or_else(|_| "python3".into());
    Command::new(&py)
        .args(["-c", "import cv2, numpy"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .ok()
        .filter(|s| s.success())
        .map(|_| py)
}

/// One line of the table.
struct Line {
    input: String,
    frames: usize,
    analyze_s: f64,
    floor_name: &'static str,
    floor_s: Option<f64>,
    opencv_s: Option<f64>,
}

fn ms(total_s: f64, frames: usize) -> f64 {
    total_s * 1e3 / frames.max(1) as f64
}

/// Runs the bench; `quick` is a smoke run (fewer frames, one round).
pub fn run(quick: bool) -> Result<String, BenchE2eError> {
    let (n_hd, n_4k, rounds) = if quick { (20, 10, 1) } else { (120, 60, 3) };
    let root = std::env::temp_dir().join(format!("dispwatch-e2e-{}", std::process::id()));
    let _cleanup = TempDir(root.clone());
    let exe = std::env::current_exe().map_err(|e| BenchE2eError::Run {
        command: "dispwatch".into(),
        reason: format!("cannot find this executable: {e}"),
    })?;
    let ffmpeg = tool_found("ffmpeg", "-version");
    let python = opencv_python();
    let script = root.join("opencv_speed.py");
    let mut lines = Vec::new();
    let mut notes = Vec::new();
    let roi_of = |w: usize, h: usize| {
        format!(
            "{},{},{ROI_SIDE_PX},{ROI_SIDE_PX}",
            w / 2 - ROI_SIDE_PX / 2,
            h / 2 - ROI_SIDE_PX / 2
        )
    };
    let analyze_with = |input: &Path, roi: &str, extra: &[&str]| -> Result<(), BenchE2eError> {
        run_quiet(
            Command::new(&exe)
                .arg("analyze")
                .arg(input)
                .args(["--roi", roi, "--quiet"])
                .args(extra)
                .arg("--out")
                .arg(root.join("out.csv")),
        )
        .map(|_| ())
    };
    let analyze = |input: &Path, roi: &str| analyze_with(input, roi, &[]);
    let opencv = |py: &str, input: &Path, roi: &str| -> Result<(), BenchE2eError> {
        run_quiet(Command::new(py).arg(&script).arg(input).arg(roi)).map(|_| ())
    };
    std::fs::create_dir_all(&root).map_err(|e| BenchE2eError::Write {
        path: root.clone(),
        reason: e.to_string(),
    })?;
    std::fs::write(&script, OPENCV_SCRIPT).map_err(|e| BenchE2eError::Write {
        path: script.clone(),
        reason: e.to_string(),
    })?;
    for (w, h, n, label) in [(1920, 1080, n_hd, "1080p"), (3840, 2160, n_4k, "4K")] {
        let dir = root.join(label);
        write_pgm_folder(&dir, w, h, n)?;
        let roi = roi_of(w, h);
        // One untimed pass each, so every timed run reads from the page cache.
        read_files(&dir)?;
        let floor_s = best_of(rounds, || read_files(&dir))?;
        let analyze_s = best_of(rounds, || analyze(&dir, &roi))?;
        let opencv_s = match &python {
            Some(py) => Some(best_of(rounds, || opencv(py, &dir, &roi))?),
            None => None,
        };
        lines.push(Line {
            input: format!("{w}x{h} PGM folder"),
            frames: n,
            analyze_s,
            floor_name: "read files",
            floor_s: Some(floor_s),
            opencv_s,
        });
        if label == "1080p" {
            if !ffmpeg {
                notes.push("H.264: skipped (ffmpeg not found)".to_string());
                continue;
            }
            let mp4 = root.join("1080p.mp4");
            run_quiet(
                Command::new("ffmpeg")
                    .args(["-v", "error", "-nostdin", "-y", "-framerate", "30", "-i"])
                    .arg(dir.join("f%05d.pgm"))
                    .args([
                        "-c:v", "libx264", "-preset", "veryfast", "-pix_fmt", "yuv420p",
                    ])
                    .arg(&mp4),
            )?;
            let null = || {
                run_quiet(
                    Command::new("ffmpeg")
                        .args(["-v", "error", "-nostdin", "-i"])
                        .arg(&mp4)
                        .args(["-f", "null", "-"]),
                )
                .map(|_| ())
            };
            // `-f null` and the analyze runs by turns, round after round, so that each
            // ratio is of figures taken under the same load.
            let process = ["--decoder", "process"];
            let libav = ["--decoder", "libav"];
            let mut runs: Vec<&[&str]> = vec![&process];
            if crate::capture::VideoDecoder::LIBAV_BUILT {
                runs.push(&libav);
            }
            let (mut null_s, mut analyze_s) = (f64::INFINITY, vec![f64::INFINITY; runs.len()]);
            for _ in 0..rounds.max(1) {
                null_s = null_s.min(best_of(1, null)?);
                for (best, extra) in analyze_s.iter_mut().zip(&runs) {
                    *best = best.min(best_of(1, || analyze_with(&mp4, &roi, extra))?);
                }
            }
            let pipe_s = best_of(rounds, || {
                ffmpeg_pipe(&mp4, crate::capture::video::OUTPUT_ARGS)
            })?;
            let grey_s = best_of(rounds, || ffmpeg_pipe(&mp4, GREY_PIPE_ARGS))?;
            let opencv_s = match &python {
                Some(py) => Some(best_of(rounds, || opencv(py, &mp4, &roi))?),
                None => None,
            };
            if let Some(&libav_s) = analyze_s.get(1) {
                let decode_s = best_of(rounds, || libav_decode(&mp4))?;
                for (floor_name, floor_s) in [
                    ("ffmpeg -f null", null_s),
                    ("libav to grey, in the bench", decode_s),
                ] {
                    lines.push(Line {
                        input: format!("{w}x{h} H.264 mp4, libav in-process"),
                        frames: n,
                        analyze_s: libav_s,
                        floor_name,
                        floor_s: Some(floor_s),
                        opencv_s,
                    });
                }
                notes.push(format!(
                    "libav to grey, in the bench: the frames `analyze --decoder libav` reads, \
                     decoded in this process (no start-up, no tracking): {:.2} ms/frame, {:.2}x \
                     ffmpeg -f null (which includes its own start-up)",
                    ms(decode_s, n),
                    decode_s / null_s
                ));
            }
            let process_s = analyze_s[0];
            for (floor_name, floor_s) in [
                ("ffmpeg -f null", null_s),
                ("ffmpeg y4m pipe (its own)", pipe_s),
                ("ffmpeg grey pipe (before)", grey_s),
            ] {
                lines.push(Line {
                    input: format!("{w}x{h} H.264 mp4, ffmpeg process"),
                    frames: n,
                    analyze_s: process_s,
                    floor_name,
                    floor_s: Some(floor_s),
                    opencv_s,
                });
            }
        }
    }
    if ffmpeg && !crate::capture::VideoDecoder::LIBAV_BUILT {
        notes.push(
            "H.264 with libav in-process: not in this build (cargo build --release --features \
             libav)"
                .to_string(),
        );
    }
    if python.is_none() {
        notes.push(
            "OpenCV-on-Python: skipped (python3 cannot import cv2 and numpy; \
             pip install opencv-python-headless numpy, or set DISPWATCH_PYTHON)"
                .to_string(),
        );
    }
    let mut s = format!(
        "`dispwatch analyze`, one {ROI_SIDE_PX}x{ROI_SIDE_PX} region, whole process per frame \
         (best of {rounds}), beside this machine's floors in the same run\n\n\
         | input | frames | analyze ms/frame | floor | floor ms/frame | analyze / floor | \
         OpenCV-Python ms/frame | OpenCV / analyze |\n|---|---|---|---|---|---|---|---|\n"
    );
    for l in &lines {
        let a = ms(l.analyze_s, l.frames);
        let (floor, ratio) = match l.floor_s {
            Some(f) => {
                let f = ms(f, l.frames);
                (format!("{f:.2}"), format!("{:.2}", a / f))
            }
            None => ("skipped".into(), "-".into()),
        };
        let (cv, cv_ratio) = match l.opencv_s {
            Some(c) => {
                let c = ms(c, l.frames);
                (format!("{c:.2}"), format!("{:.1}x", c / a))
            }
            None => ("skipped".into(), "-".into()),
        };
        s.push_str(&format!(
            "| {} | {} | {a:.2} | {} | {floor} | {ratio} | {cv} | {cv_ratio} |\n",
            l.input, l.frames, l.floor_name
        ));
    }
    s.push_str(
        "\nGoals (issue #19): PGM folders OpenCV / analyze >= 5x; video analyze / \
         (ffmpeg -f null) <= 1.10 (libav in-process; the ffmpeg process cannot beat its own \
         pipe).\n",
    );
    for n in notes {
        s.push_str(&format!("{n}\n"));
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_generated_folder_is_read_back_as_written() {
        let dir = std::env::temp_dir().join(format!("dispwatch-e2e-test-{}", std::process::id()));
        let _cleanup = TempDir(dir.clone());
        write_pgm_folder(&dir, 40, 30, 3).unwrap();
        let frames: Vec<_> = crate::capture::FolderFrames::open(&dir)
            .unwrap()
            .map(|f| f.unwrap())
            .collect();
        assert_eq!(frames.len(), 3);
        assert_eq!((frames[0].width(), frames[0].height()), (40, 30));
        // The scene moves (by whole pixels: frame 1 rounds to frame 0's shift, frame 2 is one
        // pixel down) and is textured.
        assert_eq!((shift(0), shift(2)), ((7, 4), (7, 5)));
        assert_ne!(frames[0], frames[2]);
        assert!(!frames[0].is_constant());
    }
}
