//! `dispwatch bench accuracy`: every generated sequence, tracked by every method, against the
//! exact truth. Prints the README's accuracy table.

use crate::synth::{self, Scale, Sequence};
use crate::track::{Gradient, Method, Status, TrackParams, Tracker, TrackerSample};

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
                method: Method::Lk,
                gradient: Gradient::Central5,
                smooth_sigma_px: 2.0,
                reacquire: false,
                ..d.clone()
            },
        },
        Config {
            label: "pyramid",
            params: TrackParams {
                method: Method::Pyramid,
                gradient: Gradient::Central5,
                smooth_sigma_px: 2.0,
                reacquire: false,
                ..d.clone()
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

/// Figures of one (sequence, method) run.
#[derive(Clone, Debug, Default)]
pub struct Score {
    /// RMS error over the samples that are not fully occluded, px.
    pub rms_px: f64,
    /// Largest error over those samples, px.
    pub max_px: f64,
    /// RMS error over the samples reported ok, px.
    pub rms_ok_px: f64,
    /// Share of samples (frames 1.., every target) reported ok.
    pub ok_share: f64,
    /// Share of the fully occluded samples reported lost or suspect (NaN without occlusion).
    pub occluded_flagged: f64,
    /// Samples scored.
    pub samples: usize,
}

/// Tracks `seq` (frames already rendered) with `params`, scoring against the truth.
pub fn score(seq: &Sequence, frames: &[crate::track::Frame], params: &TrackParams) -> Option<Score> {
    let mut tr = Tracker::new(&frames[0], seq.rois(), seq.reference_roi(), params).ok()?;
    let mut out: Vec<TrackerSample> = Vec::new();
    let (mut se, mut max, mut n) = (0.0f64, 0.0f64, 0usize);
    let (mut se_ok, mut n_ok) = (0.0f64, 0usize);
    let (mut occ, mut occ_flag) = (0usize, 0usize);
    for (k, f) in frames.iter().enumerate().skip(1) {
        tr.track_into(f, &mut out).ok()?;
        for s in &out {
            let (tx, ty) = seq.truth(k, s.target);
            let e = ((s.dx_px - tx).powi(2) + (s.dy_px - ty).powi(2)).sqrt();
            if seq.occluded(k, s.target) {
                occ += 1;
                occ_flag += (s.status != Status::Ok) as usize;
                continue;
            }
            se += e * e;
            max = max.max(e);
            n += 1;
            if s.status == Status::Ok {
                se_ok += e * e;
                n_ok += 1;
            }
        }
    }
    let total = n + occ;
    Some(Score {
        rms_px: (se / n.max(1) as f64).sqrt(),
        max_px: max,
        rms_ok_px: (se_ok / n_ok.max(1) as f64).sqrt(),
        ok_share: n_ok as f64 / total.max(1) as f64,
        occluded_flagged: if occ > 0 {
            occ_flag as f64 / occ as f64
        } else {
            f64::NAN
        },
        samples: total,
    })
}

/// Runs the whole table. `only` restricts to sequences whose name contains it.
pub fn run(scale: Scale, only: Option<&str>) -> Result<String, synth::SynthError> {
    let mut s = String::from(
        "| sequence | method | RMS px | max px | RMS of ok px | ok | occluded flagged | floor |\n|---|---|---|---|---|---|---|---|\n",
    );
    for name in synth::names() {
        if only.is_some_and(|o| !name.contains(o)) {
            continue;
        }
        let seq = synth::build(name, scale)?;
        let frames: Vec<_> = seq.frames().collect();
        for c in configs() {
            let floor = FLOORS
                .iter()
                .find(|f| f.0 == *name && f.1 == c.label)
                .map(|f| f.2);
            let row = match score(&seq, &frames, &c.params) {
                Some(r) => {
                    let verdict = match floor {
                        Some(fl) if r.rms_px <= fl => format!("≤ {fl} pass"),
                        Some(fl) => format!("≤ {fl} FAIL"),
                        None => String::new(),
                    };
                    let occ = if r.occluded_flagged.is_nan() {
                        String::from("-")
                    } else {
                        format!("{:.0} %", 100.0 * r.occluded_flagged)
                    };
                    format!(
                        "| {name} | {} | {:.4} | {:.4} | {:.4} | {:.1} % | {occ} | {verdict} |\n",
                        c.label,
                        r.rms_px,
                        r.max_px,
                        r.rms_ok_px,
                        100.0 * r.ok_share
                    )
                }
                None => format!("| {name} | {} | no usable feature points | | | | | |\n", c.label),
            };
            s.push_str(&row);
        }
    }
    Ok(s)
}
