//! The solvers on an analytic texture: sub-pixel shifts come back under a gain change, and
//! flat or out-of-frame windows are refused.

use super::*;
use crate::track::filter::{gaussian_blur, gradient};
use crate::track::interp::bspline_prefilter;

fn texture(w: usize, h: usize, sx: f64, sy: f64, gain: f64) -> ImageF32 {
    // A smooth, band-limited texture evaluated analytically, so any shift is exact.
    let mut im = ImageF32::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f64 - sx, y as f64 - sy);
            let val = 120.0
                + 40.0 * (0.31 * u + 0.2 * v).sin()
                + 30.0 * (0.23 * u - 0.41 * v + 1.0).cos()
                + 20.0 * (0.5 * u + 0.07 * v + 2.0).sin() * (0.13 * v).cos();
            im.set(x, y, (val * gain) as f32);
        }
    }
    im
}

fn template_of(img: &ImageF32, op: Gradient, cx: usize, cy: usize, half: usize) -> LevelTemplate {
    let (mut t, mut gx, mut gy) = Default::default();
    gradient(img, op, &mut t, &mut gx, &mut gy);
    LevelTemplate::build(cx, cy, half, std::slice::from_ref(img), &[gx], &[gy]).unwrap()
}

#[test]
fn iterative_recovers_a_subpixel_shift_under_a_gain_change() {
    let r = texture(64, 64, 0.0, 0.0, 1.0);
    let mut c = texture(64, 64, 1.3, -0.7, 0.7);
    bspline_prefilter(&mut c, &mut Vec::new());
    let tm = template_of(&r, Gradient::Scharr, 32, 32, 10);
    let mut d = (0.0, 0.0);
    let mut s = LkScratch::default();
    let off = LevelOffset { x: 0.0, y: 0.0 };
    let o = solve_iterative(&tm, &[c], Interp::BSpline, off, &mut d, 30, 1e-4, &mut s);
    assert!(o.valid && o.converged, "{o:?}");
    assert!(
        (d.0 - 1.3).abs() < 2e-3 && (d.1 + 0.7).abs() < 2e-3,
        "{d:?}"
    );
}

#[test]
fn one_solve_is_close_for_half_a_pixel() {
    let r = texture(64, 64, 0.0, 0.0, 1.0);
    let c = texture(64, 64, 0.5, 0.5, 1.0);
    let mut rb = ImageF32::default();
    let mut cb = ImageF32::default();
    let mut t = ImageF32::default();
    gaussian_blur(&r, 1.0, &mut t, &mut rb);
    gaussian_blur(&c, 1.0, &mut t, &mut cb);
    let mut cc = cb.clone();
    bspline_prefilter(&mut cc, &mut Vec::new());
    let tm = template_of(&rb, Gradient::Central5, 32, 32, 10);
    let mut d = (0.0, 0.0);
    let mut s = LkScratch::default();
    let off = LevelOffset { x: 0.0, y: 0.0 };
    let o = solve_once(
        &tm,
        &[cc],
        Interp::BSpline,
        Gradient::Central5,
        off,
        &mut d,
        &mut s,
    );
    assert!(o.valid);
    assert!(
        (d.0 - 0.5).abs() < 0.01 && (d.1 - 0.5).abs() < 0.01,
        "{d:?}"
    );
}

#[test]
fn flat_window_has_no_template_and_outside_is_invalid() {
    let flat = ImageF32::new(30, 30);
    let (mut t, mut gx, mut gy) = Default::default();
    gradient(&flat, Gradient::Sobel, &mut t, &mut gx, &mut gy);
    assert!(LevelTemplate::build(15, 15, 5, std::slice::from_ref(&flat), &[gx], &[gy]).is_none());
    let r = texture(40, 40, 0.0, 0.0, 1.0);
    let tm = template_of(&r, Gradient::Sobel, 20, 20, 8);
    let mut d = (30.0, 0.0);
    let o = solve_iterative(
        &tm,
        &[r],
        Interp::Bicubic,
        LevelOffset { x: 0.0, y: 0.0 },
        &mut d,
        5,
        1e-3,
        &mut LkScratch::default(),
    );
    assert!(!o.valid);
}
