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
    let o = solve_iterative(
        &tm,
        &[c],
        Interp::BSpline,
        off,
        &mut d,
        30,
        1e-4,
        None,
        &mut s,
    );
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
        None,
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
        None,
        &mut LkScratch::default(),
    );
    assert!(!o.valid);
}

/// The analytic texture turned by `theta` about `c` and then shifted by `s`: the content at
/// `p` in [`texture`] is at `c + R (p - c) + s` here.
fn turned(w: usize, h: usize, c: (f64, f64), theta: f64, s: (f64, f64)) -> ImageF32 {
    let base = |u: f64, v: f64| {
        120.0
            + 40.0 * (0.31 * u + 0.2 * v).sin()
            + 30.0 * (0.23 * u - 0.41 * v + 1.0).cos()
            + 20.0 * (0.5 * u + 0.07 * v + 2.0).sin() * (0.13 * v).cos()
    };
    let (co, si) = (theta.cos(), theta.sin());
    let mut im = ImageF32::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f64 - c.0 - s.0, y as f64 - c.1 - s.1);
            // R^-1 (x - c - s) + c
            let (pu, pv) = (co * u + si * v + c.0, -si * u + co * v + c.1);
            im.set(x, y, base(pu, pv) as f32);
        }
    }
    im
}

/// A window turned by 3 degrees (corners 0.74 px from where a translation puts them) and
/// shifted by a fraction of a pixel: warped by the turn, the iterative and the one-step
/// solver find the shift of its centre to 0.005 px; the translation solve is off by more
/// (the test's own contrast: it shows the bias the warp removes).
#[test]
fn a_turned_window_is_found_when_warped_by_its_turn() {
    let theta = 3f64.to_radians();
    let shift = (0.4, -0.3);
    let r = texture(96, 96, 0.0, 0.0, 1.0);
    // Off the texture's symmetry: the window's centre is not the turn's.
    let c = (44.0, 51.0);
    let cur = turned(96, 96, (48.0, 48.0), theta, shift);
    // Where the window centred at c went: centre of turn + R (c - centre) + shift.
    let (u, v) = (c.0 - 48.0, c.1 - 48.0);
    let truth = (
        48.0 + theta.cos() * u - theta.sin() * v + shift.0 - c.0,
        48.0 + theta.sin() * u + theta.cos() * v + shift.1 - c.1,
    );
    let mut cc = cur.clone();
    bspline_prefilter(&mut cc, &mut Vec::new());
    let tm = template_of(&r, Gradient::Spline, c.0 as usize, c.1 as usize, 12);
    let warp = WindowWarp::similarity(theta.cos() - 1.0, theta.sin());
    assert!((warp.corner_px(12.0) - 12.0 * 2f64.sqrt() * 2.0 * (theta / 2.0).sin()).abs() < 1e-9);
    let off = LevelOffset { x: 0.0, y: 0.0 };
    let mut s = LkScratch::default();
    let err = |d: (f64, f64)| (d.0 - truth.0).hypot(d.1 - truth.1);
    let mut plain = (0.0, 0.0);
    let o = solve_iterative(
        &tm,
        std::slice::from_ref(&cc),
        Interp::BSpline,
        off,
        &mut plain,
        50,
        1e-5,
        None,
        &mut s,
    );
    assert!(o.valid);
    let mut warped = (0.0, 0.0);
    let o = solve_iterative(
        &tm,
        std::slice::from_ref(&cc),
        Interp::BSpline,
        off,
        &mut warped,
        50,
        1e-5,
        Some(&warp),
        &mut s,
    );
    assert!(o.valid && o.converged, "{o:?}");
    assert!(err(warped) < 0.005, "warped {warped:?} vs {truth:?}");
    assert!(
        err(plain) > 2.0 * err(warped),
        "plain {plain:?} warped {warped:?} truth {truth:?}"
    );
    let mut once = (0.0, 0.0);
    for _ in 0..4 {
        let o = solve_once(
            &tm,
            std::slice::from_ref(&cc),
            Interp::BSpline,
            Gradient::Spline,
            off,
            &mut once,
            Some(&warp),
            &mut s,
        );
        assert!(o.valid);
    }
    assert!(err(once) < 0.01, "one-step {once:?} vs {truth:?}");
    // Warped, the window correlates with the template nearly perfectly; unwarped less so.
    let (zw, _) = zncc_at_warped(
        &tm,
        std::slice::from_ref(&cc),
        Interp::BSpline,
        off,
        warped,
        Some(&warp),
        &mut s,
    )
    .unwrap();
    let (zp, _) = zncc_at(
        &tm,
        std::slice::from_ref(&cc),
        Interp::BSpline,
        off,
        plain,
        &mut s,
    )
    .unwrap();
    assert!(zw > 0.9999 && zw > zp, "zncc warped {zw} plain {zp}");
    // Tracked back into the reference (read on the warped grid, then by translation), the
    // window comes home.
    let mut rc = r.clone();
    bspline_prefilter(&mut rc, &mut Vec::new());
    let fb = forward_backward(
        &tm,
        std::slice::from_ref(&cc),
        std::slice::from_ref(&rc),
        Interp::BSpline,
        off,
        warped,
        (0.0, 0.0),
        30,
        1e-4,
        Some(&warp),
        &mut s,
    )
    .unwrap();
    assert!(fb < 0.01, "forward-backward {fb}");
}

/// The warped read: with the identity it is the plain window read; its gradient is the
/// spline's, turned into the window's coordinates (checked against a difference of reads);
/// a grid whose taps leave the image, or a coordinate that is not finite, is refused.
#[test]
fn the_warped_read_matches_the_plain_read_and_its_gradient() {
    let mut c = texture(64, 64, 0.3, 0.1, 1.0);
    bspline_prefilter(&mut c, &mut Vec::new());
    let side = 9;
    let (mut a, mut b) = (vec![0.0f32; side * side], vec![0.0f32; side * side]);
    let id = WindowWarp::similarity(0.0, 0.0);
    assert!(sample_warped(
        &c,
        Interp::BSpline,
        30.25,
        28.5,
        &id,
        side,
        &mut a,
        None
    ));
    assert!(sample_window(
        &c,
        Interp::BSpline,
        26.25,
        24.5,
        side,
        side,
        &mut b,
        &mut Vec::new()
    ));
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-3, "{x} vs {y}");
    }
    let w = WindowWarp::similarity(0.02 * 0.3f64.cos() - 0.0, 0.1);
    let (mut v, mut gx, mut gy) = (
        vec![0.0f32; side * side],
        vec![0.0f32; side * side],
        vec![0.0f32; side * side],
    );
    assert!(sample_warped(
        &c,
        Interp::BSpline,
        30.0,
        30.0,
        &w,
        side,
        &mut v,
        Some((&mut gx, &mut gy))
    ));
    // d/dx of the window's value at (q, r) is the derivative along the grid's first axis.
    let h = 1e-3;
    let (mut p, mut m) = (vec![0.0f32; 1], vec![0.0f32; 1]);
    let [m00, _, m10, _] = w.m;
    let (q, r) = (6usize, 2usize);
    let (x, y) = (q as f64 - 4.0, r as f64 - 4.0);
    let (px, py) = (30.0 + m00 * x + w.m[1] * y, 30.0 + m10 * x + w.m[3] * y);
    assert!(sample_warped(
        &c,
        Interp::BSpline,
        px + m00 * h,
        py + m10 * h,
        &id,
        1,
        &mut p,
        None
    ));
    assert!(sample_warped(
        &c,
        Interp::BSpline,
        px - m00 * h,
        py - m10 * h,
        &id,
        1,
        &mut m,
        None
    ));
    let fd = (p[0] - m[0]) as f64 / (2.0 * h);
    assert!(
        (fd - gx[r * side + q] as f64).abs() < 0.02 * fd.abs().max(1.0),
        "{fd} vs {}",
        gx[r * side + q]
    );
    assert!((v[r * side + q] - (p[0] + m[0]) / 2.0).abs() < 1e-2);
    assert!(gy.iter().any(|g| g.abs() > 0.1));
    // Out of the image, or not finite: refused.
    assert!(!sample_warped(
        &c,
        Interp::BSpline,
        4.0,
        30.0,
        &w,
        side,
        &mut v,
        None
    ));
    assert!(!sample_warped(
        &c,
        Interp::BSpline,
        30.0,
        59.5,
        &w,
        side,
        &mut v,
        None
    ));
    assert!(!sample_warped(
        &c,
        Interp::BSpline,
        f64::NAN,
        30.0,
        &w,
        side,
        &mut v,
        None
    ));
}

/// The turn memory predicts at constant rate from the two frames before, holds the last fit
/// after a gap, and holds nothing for a target that has never turned significantly.
#[test]
fn the_turn_memory_predicts_only_for_a_target_that_turns() {
    let mut t = TurnMemory::default();
    for f in 1..=3 {
        t.begin(f);
        assert_eq!(t.predicted(), None);
        t.record(f, Some((0.001, 0.002)), false);
    }
    // One significant frame now and then is not a turning target.
    t.begin(4);
    t.record(4, Some((0.0, 0.01)), true);
    t.begin(5);
    assert!(!t.turning());
    assert_eq!(t.predicted(), None);
    let mut f = 5;
    while !t.turning() {
        t.record(f, Some((0.0, 0.01 * (f - 3) as f64)), true);
        f += 1;
        assert!(f < 20, "not turning after {f} significant frames");
    }
    t.begin(f);
    let p = t.predicted().unwrap();
    let want = 0.01 * (f - 3) as f64;
    assert!(
        (p.1 - want).abs() < 1e-12 && p.0.abs() < 1e-12,
        "{p:?} vs {want}"
    );
    // A lost frame (nothing recorded): the last fit.
    t.begin(f + 2);
    assert!((t.predicted().unwrap().1 - 0.01 * (f - 4) as f64).abs() < 1e-12);
    // Long after the last significant fit: forgotten.
    t.begin(f + TURN_MEMORY_FRAMES + 1);
    assert_eq!(t.predicted(), None);
}
