//! The named sequences, each a recipe in the [`recipe`](super::recipe) vocabulary: sizes for
//! the [`Scale`], the paths things move along (computed up front), the layers and conditions,
//! and the description. Frames are rendered lazily by [`Sequence::frame`].

mod camera;
mod fast;
mod field;
mod light;
mod motion;
mod noise;
mod occlusion;

use super::sequence::Sequence;
use super::{Scale, SynthError};
use crate::track::Roi;

/// One builder per name, in catalogue order.
type Builder = fn(Scale) -> Result<Sequence, SynthError>;
pub(super) const CATALOGUE: &[(&str, Builder)] = &[
    ("patch-0.5", motion::patch_half),
    ("patch-20", motion::patch_twenty),
    ("mts-sine", motion::mts_sine),
    ("mts-sine-noise", motion::mts_sine_noise),
    ("free-fall", motion::free_fall),
    ("sine-brightness", motion::sine_brightness),
    ("bricks-sine", motion::bricks_sine),
    ("photo-sine", motion::photo_sine),
    ("shake", camera::shake),
    ("occlusion", occlusion::occlusion),
    ("fast-jumps", fast::fast_jumps),
    ("brick-photo-sine", motion::brick_photo_sine),
    ("patch-0.5-u16", motion::patch_half_u16),
    ("shadow-sweep", light::shadow_sweep),
    ("exposure-steps", light::exposure_steps),
    ("grating-fast", fast::grating_fast),
    ("blur-fast", fast::blur_fast),
    ("partial-occlusion", occlusion::partial_occlusion),
    ("shake-rotate", camera::shake_rotate),
    ("jpeg-noise", light::jpeg_noise),
    ("dusk", light::dusk),
    ("roll-zoom", field::roll_zoom),
    ("target-rotate", field::target_rotate),
    ("h264", field::h264),
    ("low-light", field::low_light),
    ("roll-far", field::roll_far),
    ("roll-corner", field::roll_corner),
    ("modal-free-decay", super::modal::free_decay_scaled),
    ("modal-random", super::modal::random_scaled),
    ("h264-crf28", noise::h264_crf28),
    ("dark-10", noise::dark_10),
    ("noise-3", noise::noise_3),
    ("h264-drift", noise::h264_drift),
    ("h264-ip", noise::h264_ip),
    ("dark-step", noise::dark_step),
    ("target-sweep", field::target_sweep),
    ("h264-roll", field::h264_roll),
    ("rotate-photo", field::rotate_photo),
    ("rotate-dark", field::rotate_dark),
    ("rotate-roll", field::rotate_roll),
    ("marker-roll", field::marker_roll),
    ("marker-pass", field::marker_pass),
    ("marker-cover", field::marker_cover),
];

/// Checks the invariants every catalogue sequence keeps: paths as long as the sequence, truth
/// zero at frame 0, and every target (and the reference region) inside the frame at every
/// frame.
pub(super) fn check(seq: &Sequence) -> Result<(), SynthError> {
    let bad = |reason: String| SynthError::BadSequence {
        name: seq.name.to_string(),
        reason,
    };
    let n = seq.len;
    if n == 0
        || seq.camera_px.len() != n
        || seq.gains.len() != n
        || seq.gammas.len() != n
        || seq.rotation_rad.len() != n
        || seq.zoom.len() != n
        || seq.jpeg_quality.len() != n
        || seq.shadow.as_ref().is_some_and(|s| s.pos_px.len() != n)
    {
        return Err(bad(format!("paths do not all have {n} frames")));
    }
    if seq
        .layers
        .iter()
        .any(|l| l.path_px.len() != n || !(l.blur_px.is_empty() || l.blur_px.len() == n))
    {
        return Err(bad(format!("a layer path does not have {n} frames")));
    }
    if seq.truth_px.len() != seq.rois.len() || seq.truth_px.iter().any(|t| t.len() != n) {
        return Err(bad(
            "one truth path of the sequence length per target".into()
        ));
    }
    let inside = |roi: &Roi, dx: f64, dy: f64| {
        let x0 = roi.x as f64 + dx;
        let y0 = roi.y as f64 + dy;
        x0 >= 0.0
            && y0 >= 0.0
            && x0 + roi.w as f64 <= seq.width as f64
            && y0 + roi.h as f64 <= seq.height as f64
    };
    for (t, roi) in seq.rois.iter().enumerate() {
        if seq.truth_px[t][0] != (0.0, 0.0) {
            return Err(bad(format!("truth of target {t} at frame 0 is not (0, 0)")));
        }
        for k in 0..n {
            let (tx, ty) = seq.truth_px[t][k];
            let (cx, cy) = seq.camera_px[k];
            if !inside(roi, tx + cx, ty + cy) {
                return Err(bad(format!(
                    "target {t} ({roi}) leaves the {}x{} frame at frame {k}",
                    seq.width, seq.height
                )));
            }
        }
    }
    if let Some(r) = &seq.reference_roi {
        for (k, &(cx, cy)) in seq.camera_px.iter().enumerate() {
            if !inside(r, cx, cy) {
                return Err(bad(format!(
                    "reference region {r} leaves the frame at frame {k}"
                )));
            }
        }
    }
    Ok(())
}
