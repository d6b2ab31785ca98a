//! `dispwatch bench accuracy`: every generated sequence, tracked by every method, against the
//! exact truth. Prints the README's accuracy table.

use crate::synth::{self, Scale, Sequence, H264};
use crate::track::{
    Doubts, Frame, FramePixels, Gradient, Method, Status, TrackParams, Tracker, TrackerSample,
};

/// One configuration of the table.
#[derive(Clone, Debug)]
pub struct Config {
    pub label: &'static str,
    pub params: TrackParams,
}

/// The methods compared: the paper's traditional LK (one level, one solve, no re-acquisition),
/// pyramid LK, warp LK, warp with the second-derivative Sobel variant, our default, and the
/// ZNCC template cross-check.
pub fn configs() -> Vec<Config> {
    let d = TrackParams::default();
    vec![
        Config {
            label: "lk",
            params: TrackParams {
                reacquire: false,
                ..TrackParams::for_method(Method::Lk)
            },
        },
        Config {
            label: "pyramid",
            params: TrackParams {
                reacquire: false,
                ..TrackParams::for_method(Method::Pyramid)
            },
        },
        Config {
            label: "warp",
            params: TrackParams {
                method: Method::Warp,
                reacquire: false,
                ..d.clone()
            },
        },
        Config {
            label: "warp sobel2",
            params: TrackParams {
                method: Method::Warp,
                gradient: Gradient::SobelSecond,
                reacquire: false,
                ..d.clone()
            },
        },
        Config {
            label: "template (zncc)",
            params: TrackParams {
                method: Method::Template,
                ..d.clone()
            },
        },
        Config {
            label: "pyramid-warp (default)",
            params: d,
        },
    ]
}

/// Floors from the issue, per sequence: (sequence, method label, max RMS px).
pub const FLOORS: &[(&str, &str, f64)] = &[
    ("patch-0.5", "lk", 0.003),
    ("patch-20", "pyramid-warp (default)", 0.01),
    ("mts-sine", "pyramid-warp (default)", 0.005),
    ("mts-sine-noise", "pyramid-warp (default)", 0.01),
    ("free-fall", "pyramid-warp (default)", 0.02),
    ("sine-brightness", "pyramid-warp (default)", 0.02),
];

/// The label of the default configuration (the calibration table's rows).
const DEFAULT_LABEL: &str = "pyramid-warp (default)";

/// An ok sample should be within this of the truth, px.
pub const OK_ERROR_PX: f64 = 0.1;

/// The frames of `seq` as the tracker is to see them: rendered, and for a sequence meant to be
/// delivered as H.264 ([`Sequence::h264`]) encoded with libx264 and decoded again by ffmpeg.
/// `Err` says why the H.264 round trip could not be made (ffmpeg missing or failing).
pub fn delivered_frames(seq: &Sequence) -> Result<Vec<Frame>, String> {
    let frames: Vec<Frame> = seq.frames().collect();
    match seq.h264() {
        None => Ok(frames),
        Some(h) => h264_round_trip(&frames, seq.fps(), h, seq.name()),
    }
}

/// `frames` (8-bit) through `ffmpeg -c:v libx264 -crf CRF -g GOP -pix_fmt yuv420p` and back to
/// 8-bit grey, via two files in the temporary directory (removed afterwards).
pub fn h264_round_trip(
    frames: &[Frame],
    fps: f64,
    h264: H264,
    name: &str,
) -> Result<Vec<Frame>, String> {
    use std::process::Command;
    let Some(f0) = frames.first() else {
        return Ok(Vec::new());
    };
    let (w, h) = (f0.width(), f0.height());
    // Unique per call: two threads of one process may encode the same sequence at once.
    static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!(
        "dispwatch-h264-{}-{call}-{name}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let raw_in = dir.join("in.gray");
    let video = dir.join("out.mkv");
    let raw_out = dir.join("out.gray");
    let result = (|| {
        let mut bytes = Vec::with_capacity(w * h * frames.len());
        for f in frames {
            match f.pixels() {
                FramePixels::U8(p) => bytes.extend_from_slice(p),
                FramePixels::U16(_) => return Err("H.264 needs 8-bit frames".to_string()),
            }
        }
        std::fs::write(&raw_in, &bytes)
            .map_err(|e| format!("cannot write {}: {e}", raw_in.display()))?;
        let size = format!("{w}x{h}");
        let rate = format!("{fps}");
        let (crf, gop) = (h264.crf.to_string(), h264.gop.to_string());
        let enc = Command::new("ffmpeg")
            .args([
                "-y",
                "-loglevel",
                "error",
                "-f",
                "rawvideo",
                "-pix_fmt",
                "gray",
            ])
            .args(["-s", &size, "-r", &rate, "-i"])
            .arg(&raw_in)
            .args([
                "-c:v",
                "libx264",
                "-crf",
                &crf,
                "-g",
                &gop,
                "-keyint_min",
                &gop,
            ])
            .args(["-sc_threshold", "0", "-pix_fmt", "yuv420p"])
            .arg(&video)
            .output()
            .map_err(|e| format!("ffmpeg not found ({e})"))?;
        if !enc.status.success() {
            return Err(format!(
                "ffmpeg (libx264) failed: {}",
                String::from_utf8_lossy(&enc.stderr).trim()
            ));
        }
        let dec = Command::new("ffmpeg")
            .args(["-y", "-loglevel", "error", "-i"])
            .arg(&video)
            .args(["-f", "rawvideo", "-pix_fmt", "gray"])
            .arg(&raw_out)
            .output()
            .map_err(|e| format!("ffmpeg not found ({e})"))?;
        if !dec.status.success() {
            return Err(format!(
                "ffmpeg (decode) failed: {}",
                String::from_utf8_lossy(&dec.stderr).trim()
            ));
        }
        let out = std::fs::read(&raw_out)
            .map_err(|e| format!("cannot read {}: {e}", raw_out.display()))?;
        if out.len() != w * h * frames.len() {
            return Err(format!(
                "ffmpeg returned {} bytes, expected {} frames of {size}",
                out.len(),
                frames.len()
            ));
        }
        out.chunks(w * h)
            .map(|c| Frame::from_u8(w, h, c.to_vec()).map_err(|e| e.to_string()))
            .collect()
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

/// Figures of one (sequence, method) run. Samples of fully occluded targets are scored only
/// on whether they were flagged; every other sample counts.
#[derive(Clone, Debug, Default)]
pub struct Score {
    /// RMS error of the samples that claim a value (status ok or suspect), px.
    pub rms_px: f64,
    /// Largest error among them, px.
    pub max_px: f64,
    /// Share of the samples reported ok.
    pub ok_share: f64,
    /// Share reported suspect.
    pub suspect_share: f64,
    /// Share reported lost.
    pub lost_share: f64,
    /// Largest error among samples reported ok, px (what a user trusting "ok" risks).
    pub max_ok_px: f64,
    /// Share of the ok samples that are more than 0.1 px off (NaN without ok samples).
    pub ok_off_share: f64,
    /// Share of the fully occluded samples reported lost or suspect (NaN without occlusion).
    pub occluded_flagged: f64,
    /// Samples scored.
    pub samples: usize,
    /// RMS of the claimed standard error `sigma_px` over the samples that claim a value and
    /// give a finite one, px (NaN when none does): beside `rms_px`, the calibration check.
    pub sigma_rms_px: f64,
    /// Every sample's status and doubts, fully occluded ones included.
    pub tally: super::analyze::Tally,
    /// Samples whose status is not what their doubts give ([`Doubts::status`]): always 0.
    pub unexplained: usize,
}

/// Tracks `seq` (frames already rendered) with `params`, scoring against the truth. A
/// sequence delivered as H.264 is tracked as inter-coded ([`TrackParams::inter_coded`]): the
/// round trip knows it encoded with libx264.
pub fn score(
    seq: &Sequence,
    frames: &[crate::track::Frame],
    params: &TrackParams,
) -> Option<Score> {
    let coded;
    let params = if seq.h264().is_some() && !params.inter_coded {
        coded = TrackParams {
            inter_coded: true,
            ..params.clone()
        };
        &coded
    } else {
        params
    };
    let mut tr = Tracker::new(&frames[0], seq.rois(), seq.reference_roi(), params).ok()?;
    let mut out: Vec<TrackerSample> = Vec::new();
    let mut r = Score::default();
    let (mut se, mut n_claim, mut n) = (0.0f64, 0usize, 0usize);
    let (mut ok, mut suspect, mut lost) = (0usize, 0usize, 0usize);
    let (mut occ, mut occ_flag, mut ok_off) = (0usize, 0usize, 0usize);
    let (mut sig2, mut n_sig) = (0.0f64, 0usize);
    for (k, f) in frames.iter().enumerate().skip(1) {
        tr.track_into(f, &mut out).ok()?;
        for s in &out {
            r.unexplained += (s.doubts.status() != s.status) as usize;
            r.tally.add(s);
            if seq.occluded(k, s.target) {
                occ += 1;
                occ_flag += (s.status != Status::Ok) as usize;
                continue;
            }
            n += 1;
            let (tx, ty) = seq.truth(k, s.target);
            let e = ((s.dx_px - tx).powi(2) + (s.dy_px - ty).powi(2)).sqrt();
            match s.status {
                Status::Ok => {
                    ok += 1;
                    ok_off += (e > OK_ERROR_PX) as usize;
                    r.max_ok_px = r.max_ok_px.max(e);
                }
                Status::Suspect => suspect += 1,
                Status::Lost => lost += 1,
            }
            if s.status != Status::Lost && s.sigma_px.is_finite() {
                sig2 += s.sigma_px * s.sigma_px;
                n_sig += 1;
            }
            if s.status != Status::Lost {
                se += e * e;
                n_claim += 1;
                r.max_px = r.max_px.max(e);
            }
        }
    }
    r.rms_px = if n_claim > 0 {
        (se / n_claim as f64).sqrt()
    } else {
        f64::NAN
    };
    let nn = n.max(1) as f64;
    r.ok_share = ok as f64 / nn;
    r.suspect_share = suspect as f64 / nn;
    r.ok_off_share = if ok > 0 {
        ok_off as f64 / ok as f64
    } else {
        f64::NAN
    };
    r.lost_share = lost as f64 / nn;
    r.occluded_flagged = if occ > 0 {
        occ_flag as f64 / occ as f64
    } else {
        f64::NAN
    };
    r.samples = n + occ;
    r.sigma_rms_px = if n_sig > 0 {
        (sig2 / n_sig as f64).sqrt()
    } else {
        f64::NAN
    };
    Some(r)
}

/// Runs the whole table. `only` restricts to sequences whose name contains it.
pub fn run(scale: Scale, only: Option<&str>) -> Result<String, synth::SynthError> {
    let mut s = String::from(
        "| sequence | method | RMS px | max px | max px when ok | ok | ok off > 0.1 px | suspect | lost | occluded flagged | floor |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let pct = |v: f64| {
        if v.is_nan() {
            String::from("-")
        } else {
            format!("{:.1} %", 100.0 * v)
        }
    };
    let mut why = String::from(
        "\nWhy the default's samples were not ok (share of the samples with each doubt; a sample can have several):\n\n| sequence | not ok | doubts |\n|---|---|---|\n",
    );
    let mut calib = String::from(
        "\nCalibration of the default's sigma_px (1 sigma, radial) against its errors:\n\n| sequence | claimed sigma px (RMS) | measured RMS px | measured / claimed |\n|---|---|---|---|\n",
    );
    for name in synth::names() {
        if only.is_some_and(|o| !name.contains(o)) {
            continue;
        }
        let seq = synth::build(name, scale)?;
        let frames = match delivered_frames(&seq) {
            Ok(f) => f,
            Err(why) => {
                if std::env::var_os("CI").is_some() {
                    return Err(synth::SynthError::BadSequence {
                        name: name.to_string(),
                        reason: format!("H.264 round trip failed under CI: {why}"),
                    });
                }
                s.push_str(&format!("| {name} | skipped: {why} | | | | | | | | | |\n"));
                continue;
            }
        };
        for c in configs() {
            let floor = FLOORS
                .iter()
                .find(|f| f.0 == *name && f.1 == c.label)
                .map(|f| f.2);
            let row = match score(&seq, &frames, &c.params) {
                Some(r) => {
                    if c.label == DEFAULT_LABEL {
                        let n = (r.samples as f64).max(1.0);
                        let listed: Vec<String> = Doubts::ALL
                            .iter()
                            .zip(r.tally.doubts)
                            .filter(|(_, k)| *k > 0)
                            .map(|((_, name), k)| format!("{name} {}", pct(k as f64 / n)))
                            .collect();
                        let mut cell = listed.join(", ");
                        if r.unexplained > 0 {
                            cell.push_str(&format!("; {} UNEXPLAINED", r.unexplained));
                        }
                        why.push_str(&format!(
                            "| {name} | {} | {cell} |\n",
                            pct((r.tally.suspect + r.tally.lost) as f64 / n)
                        ));
                        calib.push_str(&format!(
                            "| {name} | {:.4} | {:.4} | {:.2} |\n",
                            r.sigma_rms_px,
                            r.rms_px,
                            r.rms_px / r.sigma_rms_px
                        ));
                    }
                    let verdict = match floor {
                        Some(fl) if r.rms_px <= fl && r.lost_share == 0.0 => {
                            format!("≤ {fl} pass")
                        }
                        Some(fl) => format!("≤ {fl} FAIL"),
                        None => String::new(),
                    };
                    let num = |v: f64| {
                        if v.is_nan() {
                            String::from("-")
                        } else {
                            format!("{v:.4}")
                        }
                    };
                    format!(
                        "| {name} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {verdict} |\n",
                        c.label,
                        num(r.rms_px),
                        num(r.max_px),
                        num(r.max_ok_px),
                        pct(r.ok_share),
                        pct(r.ok_off_share),
                        pct(r.suspect_share),
                        pct(r.lost_share),
                        pct(r.occluded_flagged),
                    )
                }
                None => format!(
                    "| {name} | {} | no usable feature points | | | | | | | | |\n",
                    c.label
                ),
            };
            s.push_str(&row);
        }
    }
    s.push_str(&calib);
    s.push_str(&why);
    Ok(s)
}
