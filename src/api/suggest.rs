//! How well a region would track, judged on the latest frame by the tracker itself, and the
//! best-textured regions of a size (`POST /api/v1/trackability`, `POST /api/v1/suggest`).
//!
//! Nothing here scores texture its own way: a region is assessed by building the tracker's
//! own [`TargetTracker`] on it (the points it would pick, its texture score — the median
//! smallest structure-tensor eigenvalue of the windows — and the periodic-texture lags it
//! found), and suggestions are pre-ranked by the Shi–Tomasi response of
//! [`crate::track::corners`] (the same smallest eigenvalue) and then assessed the same way.

use axum::body::Bytes;
use axum::extract::State;
use axum::Json;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::error::ApiError;
use super::ApiState;
use crate::track::corners::{self, CornerParams};
use crate::track::{FeatureKind, Frame, ImageF32, Roi, TargetTracker, TrackParams};

/// Largest number of suggestions one request may ask for.
pub const MAX_SUGGESTIONS: usize = 32;
/// Regions one trackability request may carry at most.
pub const MAX_REGIONS: usize = 64;

/// What the tracker makes of one region of the latest frame.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Trackability {
    /// The region `[x, y, w, h]`, px.
    pub roi: [u32; 4],
    /// The tracker accepted the region (it fits, is large enough, has texture).
    pub trackable: bool,
    /// Why not, when not trackable (the tracker's own error).
    pub reason: Option<String>,
    /// Feature points the tracker would use, frame px.
    pub points: Vec<[f64; 2]>,
    /// Texture score: median smallest eigenvalue of the points' windows, grey²/px².
    pub min_eig: Option<f32>,
    /// The texture repeats within reach (bars, bricks, a grid): a slip by one period
    /// is possible under fast motion.
    pub periodic: bool,
    /// The shifts at which it repeats, px.
    pub alias_lags_px: Vec<[f64; 2]>,
    /// Distance from the region to the nearest frame edge, px.
    pub edge_margin_px: u32,
    /// Set when the margin is smaller than the expected motion plus half a window.
    pub edge_warning: Option<String>,
}

/// Assesses `roi` on `frame` with the tracker's parameters; `expected_motion_px` is the
/// largest displacement the region should survive without leaving the frame.
pub fn assess(
    frame: &Frame,
    roi: [u32; 4],
    params: &TrackParams,
    expected_motion_px: f64,
) -> Trackability {
    let (fw, fh) = (frame.width() as i64, frame.height() as i64);
    let [x, y, w, h] = roi.map(i64::from);
    let margin = x.min(y).min(fw - (x + w)).min(fh - (y + h)).max(0) as u32;
    let need = expected_motion_px + params.half_window() as f64;
    let edge_warning = (f64::from(margin) < need).then(|| {
        format!(
            "the region is {margin} px from the frame edge, less than the expected motion ({expected_motion_px} px) plus half a window ({} px): it may leave the frame",
            params.half_window()
        )
    });
    let r = Roi {
        x: roi[0],
        y: roi[1],
        w: roi[2],
        h: roi[3],
    };
    match TargetTracker::new(frame, r, params) {
        Ok(t) => {
            let lags = t.alias_lags_px();
            Trackability {
                roi,
                trackable: true,
                reason: None,
                points: t.points().into_iter().map(|(x, y)| [x, y]).collect(),
                min_eig: Some(t.min_eigenvalue()),
                periodic: !lags.is_empty(),
                alias_lags_px: lags.into_iter().map(|(x, y)| [x, y]).collect(),
                edge_margin_px: margin,
                edge_warning,
            }
        }
        Err(e) => Trackability {
            roi,
            trackable: false,
            reason: Some(e.to_string()),
            points: Vec::new(),
            min_eig: None,
            periodic: false,
            alias_lags_px: Vec::new(),
            edge_margin_px: margin,
            edge_warning,
        },
    }
}

/// Sum of `img` over every rectangle, by a summed-area table (f64: no drift over a frame).
struct Integral {
    w: usize,
    s: Vec<f64>,
}

impl Integral {
    fn new(img: &ImageF32) -> Self {
        let (w, h) = (img.width(), img.height());
        let mut s = vec![0.0; (w + 1) * (h + 1)];
        for y in 0..h {
            let mut row = 0.0;
            for (x, v) in img.row(y).iter().enumerate() {
                row += f64::from(v.max(0.0));
                s[(y + 1) * (w + 1) + x + 1] = s[y * (w + 1) + x + 1] + row;
            }
        }
        Self { w: w + 1, s }
    }

    fn sum(&self, x: usize, y: usize, w: usize, h: usize) -> f64 {
        let at = |x: usize, y: usize| self.s[y * self.w + x];
        at(x + w, y + h) - at(x, y + h) - at(x + w, y) + at(x, y)
    }
}

fn overlaps(a: [u32; 4], b: [u32; 4]) -> bool {
    a[0] < b[0] + b[2] && b[0] < a[0] + a[2] && a[1] < b[1] + b[3] && b[1] < a[1] + a[3]
}

/// Up to `count` regions of `size` (`[w, h]` px) that do not overlap each other nor
/// `avoid`, best first: candidates on a grid of a quarter of the size are pre-ranked by
/// their summed Shi–Tomasi response, and the best few are assessed by the tracker and ranked
/// by its texture score (periodic textures last). Only trackable regions are returned.
pub fn suggest(
    frame: &Frame,
    size: [u32; 2],
    count: usize,
    avoid: &[[u32; 4]],
    params: &TrackParams,
    expected_motion_px: f64,
) -> Vec<Trackability> {
    let (fw, fh) = (frame.width(), frame.height());
    let (w, h) = (size[0] as usize, size[1] as usize);
    if w == 0 || h == 0 || w > fw || h > fh || count == 0 {
        return Vec::new();
    }
    let img = frame.to_f32();
    let mut resp = ImageF32::default();
    corners::response(
        &img,
        FeatureKind::ShiTomasi,
        &CornerParams::default(),
        &mut resp,
    );
    let table = Integral::new(&resp);
    let step_x = (w / 4).max(1);
    let step_y = (h / 4).max(1);
    let mut cands: Vec<([u32; 4], f64)> = Vec::new();
    let mut y = 0;
    while y + h <= fh {
        let mut x = 0;
        while x + w <= fw {
            cands.push((
                [x as u32, y as u32, w as u32, h as u32],
                table.sum(x, y, w, h),
            ));
            x += step_x;
        }
        y += step_y;
    }
    cands.sort_by(|a, b| b.1.total_cmp(&a.1));
    // Greedy: the best candidate, then the best that overlaps none taken, ...
    let mut picked: Vec<[u32; 4]> = Vec::new();
    let shortlist = (count * 3).min(MAX_SUGGESTIONS * 3);
    for (r, _) in cands {
        if picked.len() >= shortlist {
            break;
        }
        if avoid.iter().chain(&picked).any(|o| overlaps(*o, r)) {
            continue;
        }
        picked.push(r);
    }
    let mut out: Vec<Trackability> = picked
        .into_iter()
        .map(|r| assess(frame, r, params, expected_motion_px))
        .filter(|t| t.trackable)
        .collect();
    out.sort_by(|a, b| {
        a.periodic.cmp(&b.periodic).then(
            b.min_eig
                .unwrap_or(0.0)
                .total_cmp(&a.min_eig.unwrap_or(0.0)),
        )
    });
    out.truncate(count);
    out
}

/// The latest frame (503 until one has been tracked).
fn latest_frame(state: &ApiState) -> Result<std::sync::Arc<Frame>, ApiError> {
    state
        .handle()
        .latest_frame()
        .borrow()
        .as_ref()
        .map(|f| f.frame.clone())
        .ok_or_else(|| {
            ApiError::unavailable("no frame has been tracked yet: try again in a moment")
        })
}

pub(crate) fn track_params(state: &ApiState) -> Result<TrackParams, ApiError> {
    state
        .handle()
        .settings()
        .tracker
        .params()
        .map_err(|p| ApiError::Internal {
            detail: format!("running tracker settings do not check: {p}"),
        })
}

/// A JSON body, or 400 naming what is wrong with it.
pub(crate) fn parse_body<T: serde::de::DeserializeOwned>(body: &Bytes) -> Result<T, ApiError> {
    serde_json::from_slice(body).map_err(|e| ApiError::bad_request(format!("request body: {e}")))
}

fn motion(v: Option<f64>) -> Result<f64, ApiError> {
    match v {
        None => Ok(DEFAULT_MOTION_PX),
        Some(m) if m.is_finite() && (0.0..=1000.0).contains(&m) => Ok(m),
        Some(m) => Err(ApiError::bad_request(format!(
            "expected_motion_px: {m} is out of range, expected 0 to 1000 px"
        ))),
    }
}

/// Expected motion when a request does not say, px.
pub const DEFAULT_MOTION_PX: f64 = 10.0;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TrackabilityBody {
    regions: Vec<[u32; 4]>,
    #[serde(default)]
    expected_motion_px: Option<f64>,
}

/// `POST /api/v1/trackability` `{"regions": [[x, y, w, h], ...], "expected_motion_px": 10}`.
pub(crate) async fn trackability(
    State(state): State<ApiState>,
    body: Bytes,
) -> Result<Json<Value>, ApiError> {
    let b: TrackabilityBody = parse_body(&body)?;
    if b.regions.len() > MAX_REGIONS {
        return Err(ApiError::bad_request(format!(
            "regions: {} given, expected at most {MAX_REGIONS}",
            b.regions.len()
        )));
    }
    let m = motion(b.expected_motion_px)?;
    let frame = latest_frame(&state)?;
    let params = track_params(&state)?;
    let out = tokio::task::spawn_blocking(move || {
        b.regions
            .iter()
            .map(|r| assess(&frame, *r, &params, m))
            .collect::<Vec<_>>()
    })
    .await
    .map_err(|e| ApiError::Internal {
        detail: format!("trackability task: {e}"),
    })?;
    Ok(Json(json!({ "regions": out })))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SuggestBody {
    size_px: [u32; 2],
    #[serde(default)]
    count: Option<usize>,
    #[serde(default)]
    avoid: Vec<[u32; 4]>,
    #[serde(default)]
    expected_motion_px: Option<f64>,
}

/// `POST /api/v1/suggest` `{"size_px": [w, h], "count": 5, "avoid": [[x, y, w, h]]}`.
pub(crate) async fn suggest_handler(
    State(state): State<ApiState>,
    body: Bytes,
) -> Result<Json<Value>, ApiError> {
    let b: SuggestBody = parse_body(&body)?;
    let count = b.count.unwrap_or(5);
    if !(1..=MAX_SUGGESTIONS).contains(&count) {
        return Err(ApiError::bad_request(format!(
            "count: {count} is out of range, expected 1 to {MAX_SUGGESTIONS}"
        )));
    }
    if b.size_px.iter().any(|&s| !(8..=4096).contains(&s)) {
        return Err(ApiError::bad_request(format!(
            "size_px: {:?} is out of range, expected 8 to 4096 px each",
            b.size_px
        )));
    }
    if b.avoid.len() > MAX_REGIONS {
        return Err(ApiError::bad_request(format!(
            "avoid: {} given, expected at most {MAX_REGIONS}",
            b.avoid.len()
        )));
    }
    let m = motion(b.expected_motion_px)?;
    let frame = latest_frame(&state)?;
    let params = track_params(&state)?;
    let out = tokio::task::spawn_blocking(move || {
        suggest(&frame, b.size_px, count, &b.avoid, &params, m)
    })
    .await
    .map_err(|e| ApiError::Internal {
        detail: format!("suggest task: {e}"),
    })?;
    Ok(Json(json!({ "size_px": b.size_px, "candidates": out })))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::Frame;

    /// A frame flat but for a checkerboard-ish random patch at (x0, y0, s, s).
    fn frame_with_patch(x0: usize, y0: usize, s: usize) -> Frame {
        let (w, h) = (320, 240);
        let mut rng = crate::track::rng::SplitMix64::new(7);
        let mut px = vec![128u8; w * h];
        for y in y0..y0 + s {
            for x in x0..x0 + s {
                px[y * w + x] = (rng.next_u64() % 200) as u8 + 20;
            }
        }
        Frame::from_u8(w, h, px).unwrap()
    }

    #[test]
    fn a_textured_region_is_trackable_and_a_flat_one_is_not() {
        let f = frame_with_patch(100, 80, 64);
        let p = TrackParams::default();
        let good = assess(&f, [100, 80, 64, 64], &p, 10.0);
        assert!(good.trackable, "{good:?}");
        assert!(!good.points.is_empty());
        assert!(good.min_eig.unwrap() > 0.5);
        assert!(good.edge_warning.is_none());
        let flat = assess(&f, [10, 150, 48, 48], &p, 10.0);
        assert!(!flat.trackable);
        assert!(flat.reason.unwrap().contains("texture"));
        let edge = assess(&f, [0, 80, 40, 40], &p, 10.0);
        assert_eq!(edge.edge_margin_px, 0);
        assert!(edge.edge_warning.is_some());
    }

    #[test]
    fn suggestions_find_the_textured_patch_and_avoid_taken_regions() {
        let f = frame_with_patch(200, 120, 64);
        let p = TrackParams::default();
        let s = suggest(&f, [48, 48], 3, &[], &p, 10.0);
        assert!(!s.is_empty());
        let r = s[0].roi;
        assert!(overlaps(r, [200, 120, 64, 64]), "{r:?}");
        let none = suggest(&f, [48, 48], 3, &[[180, 100, 110, 110]], &p, 10.0);
        assert!(none
            .iter()
            .all(|t| !overlaps(t.roi, [200, 120, 64, 64]) || t.trackable));
        assert!(none.iter().all(|t| !overlaps(t.roi, [180, 100, 110, 110])));
    }
}
