//! `GET /api/v1/snapshot.png` and `.jpg`: the last tracked frame with every target's region
//! (moved by its displacement) and centre marker drawn in its status colour (green ok, amber
//! suspect, red lost, grey without a sample) and the reference region(s) in blue.

use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use image::{ImageFormat, Rgb, RgbImage};

use super::error::ApiError;
use super::ApiState;
use crate::pipeline::Sample;
use crate::track::{Frame, FramePixels, Status};

const GREEN: Rgb<u8> = Rgb([40, 200, 60]);
const AMBER: Rgb<u8> = Rgb([255, 176, 0]);
const RED: Rgb<u8> = Rgb([230, 30, 30]);
const GREY: Rgb<u8> = Rgb([160, 160, 160]);
const BLUE: Rgb<u8> = Rgb([40, 120, 255]);

fn colour(s: Option<&Sample>) -> Rgb<u8> {
    match s.map(|s| s.status) {
        Some(Status::Ok) => GREEN,
        Some(Status::Suspect) => AMBER,
        Some(Status::Lost) => RED,
        None => GREY,
    }
}

fn to_rgb(f: &Frame) -> RgbImage {
    let (w, h) = (f.width(), f.height());
    let grey: Vec<u8> = match f.pixels() {
        FramePixels::U8(v) => v.clone(),
        FramePixels::U16(v) => v.iter().map(|&p| (p / 257) as u8).collect(),
    };
    RgbImage::from_fn(w as u32, h as u32, |x, y| {
        let g = grey.get(y as usize * w + x as usize).copied().unwrap_or(0);
        Rgb([g, g, g])
    })
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// A rectangle outline `thick` px wide, clipped to the image.
fn rect(img: &mut RgbImage, x: i64, y: i64, w: i64, h: i64, thick: i64, c: Rgb<u8>) {
    for t in 0..thick {
        for i in x..x + w {
            put(img, i, y + t, c);
            put(img, i, y + h - 1 - t, c);
        }
        for j in y..y + h {
            put(img, x + t, j, c);
            put(img, x + w - 1 - t, j, c);
        }
    }
}

fn cross(img: &mut RgbImage, x: i64, y: i64, r: i64, c: Rgb<u8>) {
    for d in -r..=r {
        for t in -1..=1 {
            put(img, x + d, y + t, c);
            put(img, x + t, y + d, c);
        }
    }
}

/// The annotated frame; `None` before the first tracked frame.
pub(crate) fn render(state: &ApiState) -> Option<RgbImage> {
    let h = state.handle();
    let frame = h.latest_frame().borrow().clone()?;
    let batch = h.latest().borrow().clone();
    let cfg = h.settings();
    let mut img = to_rgb(&frame.frame);
    for r in cfg.reference_rois() {
        rect(
            &mut img,
            r.x.into(),
            r.y.into(),
            r.w.into(),
            r.h.into(),
            2,
            BLUE,
        );
    }
    for (i, t) in cfg.targets.iter().enumerate() {
        let s = batch
            .as_ref()
            .and_then(|b| b.samples.get(i))
            .filter(|s| *s.name == *t.name);
        let (dx, dy) = s.map(|s| (s.dx_px, s.dy_px)).unwrap_or((0.0, 0.0));
        let (ox, oy) = (dx.round() as i64, dy.round() as i64);
        let c = colour(s);
        let [x, y, w, hh] = t.roi.map(i64::from);
        rect(&mut img, x + ox, y + oy, w, hh, 2, c);
        cross(&mut img, x + w / 2 + ox, y + hh / 2 + oy, 6, c);
    }
    Some(img)
}

async fn encoded(state: ApiState, format: ImageFormat, mime: &'static str) -> Response {
    // Drawing and encoding a frame takes milliseconds: keep it off the async workers.
    let job = tokio::task::spawn_blocking(move || {
        let img = render(&state)?;
        let mut out = std::io::Cursor::new(Vec::new());
        Some(img.write_to(&mut out, format).map(|_| out.into_inner()))
    })
    .await;
    match job {
        Ok(Some(Ok(bytes))) => (
            [
                (header::CONTENT_TYPE, mime),
                (header::CACHE_CONTROL, "no-store"),
            ],
            bytes,
        )
            .into_response(),
        Ok(None) => ApiError::NotFound {
            message: "no frame yet".into(),
        }
        .into_response(),
        Ok(Some(Err(e))) => ApiError::Internal {
            detail: format!("snapshot encoding: {e}"),
        }
        .into_response(),
        Err(e) => ApiError::Internal {
            detail: format!("snapshot task: {e}"),
        }
        .into_response(),
    }
}

pub(crate) async fn png(State(state): State<ApiState>) -> Response {
    encoded(state, ImageFormat::Png, "image/png").await
}

pub(crate) async fn jpeg(State(state): State<ApiState>) -> Response {
    encoded(state, ImageFormat::Jpeg, "image/jpeg").await
}
