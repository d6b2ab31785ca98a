//! Tests of the dense camera fit (`dense.rs`), in a file of their own: they use the generated
//! sequences (`crate::synth`), which the layout lists above `track`.
#![allow(clippy::unwrap_used)] // Tests may panic on failure.

use super::*;
use crate::track::interp::weights;
use crate::track::rng::SplitMix64;
use crate::track::Interp;

/// A band-limited texture: 24 plane waves of 0.15 to 0.9 rad/px.
struct Texture(Vec<(f64, f64, f64, f64)>);

impl Texture {
    fn new(seed: u64) -> Self {
        let mut g = SplitMix64::new(seed);
        Texture(
            (0..24)
                .map(|_| {
                    let (w, th) = (g.uniform(0.15, 0.9), g.uniform(0.0, std::f64::consts::TAU));
                    (
                        w * th.cos(),
                        w * th.sin(),
                        g.uniform(0.0, 6.3),
                        g.uniform(4.0, 12.0),
                    )
                })
                .collect(),
        )
    }
    fn at(&self, x: f64, y: f64) -> f64 {
        110.0
            + self
                .0
                .iter()
                .map(|&(a, b, p, amp)| amp * (a * x + b * y + p).sin())
                .sum::<f64>()
    }
}

/// A 160x120 frame of the scene seen through the similarity `(roll, zoom, shift)` about
/// `c`: the scene point `q` is seen at `c + zoom R(roll) (q - c) + shift`; gain, offset and
/// Gaussian noise of `noise` grey levels; an optional bright square (an intruder).
#[allow(clippy::too_many_arguments)]
fn frame(
    tex: &Texture,
    c: (f64, f64),
    roll_deg: f64,
    zoom: f64,
    shift: (f64, f64),
    gain: f64,
    noise: f64,
    seed: u64,
    intruder: Option<(usize, usize)>,
) -> Frame {
    let (w, h) = (160usize, 120usize);
    let (cs, sn) = (
        roll_deg.to_radians().cos() / zoom,
        roll_deg.to_radians().sin() / zoom,
    );
    let mut g = SplitMix64::new(seed);
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f64 - c.0 - shift.0, y as f64 - c.1 - shift.1);
            let (qx, qy) = (c.0 + cs * u + sn * v, c.1 - sn * u + cs * v);
            let mut val = gain * tex.at(qx, qy) + 5.0 * (gain - 1.0) + noise * g.normal_pair().0;
            if let Some((ix, iy)) = intruder {
                if (ix..ix + 12).contains(&x) && (iy..iy + 12).contains(&y) {
                    val = 250.0;
                }
            }
            data.push(val.round().clamp(0.0, 255.0) as u8);
        }
    }
    Frame::from_u8(w, h, data).unwrap()
}

const ROI: Roi = Roi {
    x: 56,
    y: 36,
    w: 48,
    h: 48,
};

/// Truth `[a, b, tx, ty]` about the fit's centre for a similarity about `c`.
fn truth_about(
    centre: (f64, f64),
    c: (f64, f64),
    roll_deg: f64,
    zoom: f64,
    shift: (f64, f64),
) -> [f64; 4] {
    let (a, b) = (
        zoom * roll_deg.to_radians().cos() - 1.0,
        zoom * roll_deg.to_radians().sin(),
    );
    let (u, v) = (centre.0 - c.0, centre.1 - c.1);
    [a, b, a * u - b * v + shift.0, b * u + a * v + shift.1]
}

#[test]
fn a_similarity_is_recovered_from_the_pixels() {
    let tex = Texture::new(1);
    let c = (80.0, 60.0);
    let f0 = frame(&tex, c, 0.0, 1.0, (0.0, 0.0), 1.0, 0.0, 1, None);
    let mut d = DenseCamera::new(&f0, &[ROI], 1.0).unwrap();
    for (roll, zoom, shift, gain) in [
        (0.3, 1.002, (1.3, -0.6), 1.0),
        (-0.5, 0.997, (-2.2, 0.8), 1.25),
        (0.0, 1.0, (0.4, 0.3), 0.8),
    ] {
        let fk = frame(&tex, c, roll, zoom, shift, gain, 0.0, 2, None);
        // Started half a pixel off and without roll or zoom.
        let t = truth_about(d.centre(), c, roll, zoom, shift);
        let f = d.fit(&fk, [0.0, 0.0, t[2] + 0.5, t[3] - 0.4]).unwrap();
        let droll = (f.p[1] - t[1]).abs().to_degrees();
        let dzoom = (f.p[0] - t[0]).abs();
        let dt = (f.p[2] - t[2]).hypot(f.p[3] - t[3]);
        eprintln!("roll {roll} zoom {zoom}: err roll {droll:.2e} deg zoom {dzoom:.2e} shift {dt:.2e} px, {} it", f.iterations);
        assert!(droll < 0.01, "roll off by {droll} deg");
        assert!(dzoom < 1e-4, "zoom off by {dzoom}");
        assert!(dt < 0.005, "shift off by {dt} px");
    }
}

#[test]
fn a_region_over_the_pixel_cap_is_sampled_and_still_exact() {
    let tex = Texture::new(5);
    let c = (80.0, 60.0);
    // 150 x 112 = 16,800 pixels, over MAX_PIXELS: every second pixel in x and y.
    let wide = Roi {
        x: 5,
        y: 4,
        w: 150,
        h: 112,
    };
    let f0 = frame(&tex, c, 0.0, 1.0, (0.0, 0.0), 1.0, 0.0, 1, None);
    let mut d = DenseCamera::new(&f0, &[wide], 1.0).unwrap();
    let (roll, zoom, shift) = (0.3, 1.002, (1.1, -0.7));
    let fk = frame(&tex, c, roll, zoom, shift, 1.0, 0.0, 2, None);
    let t = truth_about(d.centre(), c, roll, zoom, shift);
    let f = d.fit(&fk, [0.0, 0.0, t[2] + 0.5, t[3] - 0.4]).unwrap();
    assert!(
        f.pixels <= (16_800 / 4 + 200) && f.pixels > 3000,
        "{} pixels used",
        f.pixels
    );
    let droll = (f.p[1] - t[1]).abs().to_degrees();
    let dzoom = (f.p[0] - t[0]).abs();
    let dt = (f.p[2] - t[2]).hypot(f.p[3] - t[3]);
    assert!(droll < 0.01, "roll off by {droll} deg");
    assert!(dzoom < 1e-4, "zoom off by {dzoom}");
    assert!(dt < 0.005, "shift off by {dt} px");
}

#[test]
fn the_covariance_matches_the_scatter_under_noise() {
    let tex = Texture::new(3);
    let c = (80.0, 60.0);
    // The reference frame without noise: its noise would be one fixed bias for all trials.
    let f0 = frame(&tex, c, 0.0, 1.0, (0.0, 0.0), 1.0, 0.0, 100, None);
    let mut d = DenseCamera::new(&f0, &[ROI], 1.0).unwrap();
    let (roll, zoom, shift) = (0.2, 1.001, (0.7, -1.1));
    let t = truth_about(d.centre(), c, roll, zoom, shift);
    let trials = 40;
    let (mut se, mut claim) = ([0.0f64; 4], [0.0f64; 4]);
    for k in 0..trials {
        let fk = frame(&tex, c, roll, zoom, shift, 1.0, 2.0, 200 + k, None);
        let f = d.fit(&fk, [0.0, 0.0, t[2], t[3]]).unwrap();
        for i in 0..4 {
            se[i] += (f.p[i] - t[i]).powi(2);
            claim[i] += f.cov[i][i];
        }
    }
    for i in 0..4 {
        let ratio = (se[i] / claim[i]).sqrt();
        eprintln!(
            "param {i}: measured {:.2e} claimed {:.2e} ratio {ratio:.2}",
            (se[i] / trials as f64).sqrt(),
            (claim[i] / trials as f64).sqrt()
        );
        assert!(
            (0.6..1.6).contains(&ratio),
            "param {i}: measured / claimed {ratio}"
        );
    }
}

#[test]
fn an_intruder_in_the_region_is_outweighed() {
    let tex = Texture::new(5);
    let c = (80.0, 60.0);
    let f0 = frame(&tex, c, 0.0, 1.0, (0.0, 0.0), 1.0, 0.0, 1, None);
    let mut d = DenseCamera::new(&f0, &[ROI], 1.0).unwrap();
    let (roll, zoom, shift) = (0.25, 1.0015, (0.9, 0.2));
    let fk = frame(&tex, c, roll, zoom, shift, 1.0, 0.0, 2, Some((60, 40)));
    let t = truth_about(d.centre(), c, roll, zoom, shift);
    let f = d.fit(&fk, [0.0, 0.0, t[2], t[3]]).unwrap();
    let droll = (f.p[1] - t[1]).abs().to_degrees();
    let dt = (f.p[2] - t[2]).hypot(f.p[3] - t[3]);
    eprintln!(
        "intruder: roll err {droll:.2e} deg, shift err {dt:.2e}, inliers {:.2}",
        f.inlier_share
    );
    assert!(droll < 0.01 && dt < 0.01, "{droll} deg, {dt} px");
    assert!(f.inlier_share < 0.98);
}

/// Something in front of a third of the region (a passer-by, a vehicle: texture of its own,
/// moving on its own) is too much for Huber's weights alone: its pixels still pull the fit,
/// which claimed a roll 0.03-0.05 degree uncertain, or did not settle at all with the strip at
/// the region's right edge. Once aligned, the blocks that match far worse than most are left
/// out and the fit is made again; the hidden third counts against the fit's inlier share, so
/// the camera is doubted (`MIN_PIXEL_INLIERS`).
#[test]
fn a_third_of_the_region_hidden_is_screened_out() {
    let tex = Texture::new(5);
    let other = Texture::new(17);
    let c = (80.0, 60.0);
    let f0 = frame(&tex, c, 0.0, 1.0, (0.0, 0.0), 1.0, 1.0, 1, None);
    let mut d = DenseCamera::new(&f0, &[ROI], 1.0).unwrap();
    let (roll, zoom, shift) = (0.25, 1.0015, (0.9, 0.2));
    let t = truth_about(d.centre(), c, roll, zoom, shift);
    let (mut worst_z, mut worst_se, mut worst_share) = (0.0f64, 0.0f64, 0.0f64);
    for (k, strip_x) in [56usize, 64, 72, 80, 88].repeat(2).into_iter().enumerate() {
        let fk = frame(&tex, c, roll, zoom, shift, 1.0, 1.0, 2 + k as u64, None);
        // The intruder: a 16 px strip of another texture over the region's full height.
        let (w, h) = (fk.width(), fk.height());
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let inside = (strip_x..strip_x + 16).contains(&x) && (36..84).contains(&y);
                data.push(if inside {
                    other
                        .at(x as f64 * 1.3, y as f64 * 0.7)
                        .round()
                        .clamp(0.0, 255.0) as u8
                } else {
                    fk.get(x, y) as u8
                });
            }
        }
        let fk = Frame::from_u8(w, h, data).unwrap();
        let f = d
            .fit(&fk, [0.0, 0.0, t[2], t[3]])
            .unwrap_or_else(|| panic!("no fit with the strip at x {strip_x}"));
        let droll = (f.p[1] - t[1]).abs().to_degrees();
        let se = f.cov[1][1].sqrt().to_degrees();
        let dt = (f.p[2] - t[2]).hypot(f.p[3] - t[3]);
        eprintln!(
            "strip at x {strip_x}: roll {droll:.4} degree off (standard error {se:.4}), shift \
             {dt:.4} px off, inliers {:.2}",
            f.inlier_share
        );
        assert!(dt < 0.03, "strip at x {strip_x}: shift {dt} px off");
        worst_z = worst_z.max(droll / se);
        worst_se = worst_se.max(se);
        worst_share = worst_share.max(f.inlier_share);
    }
    assert!(worst_z < 4.0, "roll {worst_z:.1} standard errors off");
    assert!(worst_se < 0.025, "roll standard error {worst_se} degree");
    assert!(worst_share < 0.7, "inlier share {worst_share}");
}

#[test]
fn two_regions_apart_pin_the_roll_better_than_one() {
    let tex = Texture::new(7);
    let c = (80.0, 60.0);
    let f0 = frame(&tex, c, 0.0, 1.0, (0.0, 0.0), 1.0, 2.0, 300, None);
    let a = Roi {
        x: 8,
        y: 40,
        w: 32,
        h: 32,
    };
    let b = Roi {
        x: 120,
        y: 40,
        w: 32,
        h: 32,
    };
    let mut one = DenseCamera::new(&f0, &[a], 1.0).unwrap();
    let mut two = DenseCamera::new(&f0, &[a, b], 1.0).unwrap();
    let fk = frame(&tex, c, 0.3, 1.001, (0.5, 0.5), 1.0, 2.0, 301, None);
    let t1 = truth_about(one.centre(), c, 0.3, 1.001, (0.5, 0.5));
    let t2 = truth_about(two.centre(), c, 0.3, 1.001, (0.5, 0.5));
    let f1 = one.fit(&fk, [0.0, 0.0, t1[2], t1[3]]).unwrap();
    let f2 = two.fit(&fk, [0.0, 0.0, t2[2], t2[3]]).unwrap();
    assert!(
        f2.cov[1][1] < 0.25 * f1.cov[1][1],
        "{:?} {:?}",
        f2.cov[1][1],
        f1.cov[1][1]
    );
    let droll = (f2.p[1] - t2[1]).abs();
    assert!(droll < 4.0 * f2.cov[1][1].sqrt(), "{droll}");
    // Nothing left in view: no fit.
    assert!(two.fit(&fk, [0.0, 0.0, 500.0, 0.0]).is_none());
}

/// Where the error of the default tracker on `roll-zoom` comes from (run by hand:
/// `cargo test --release --lib dense::tests::roll_zoom_budget -- --ignored --nocapture`).
#[test]
#[ignore]
fn roll_zoom_budget() {
    use crate::synth::{build, Scale};
    use crate::track::{Status, TrackParams, Tracker};
    let name = std::env::var("DISPWATCH_PROBE_SEQ").unwrap_or_else(|_| "roll-zoom".into());
    let seq = build(&name, Scale::Full).unwrap();
    let p = TrackParams::default();
    let frames: Vec<_> = seq.frames().collect();
    let mut tr = Tracker::new(&frames[0], seq.rois(), seq.reference_roi(), &p).unwrap();
    let (cx, cy) = (
        (seq.width() as f64 - 1.0) / 2.0,
        (seq.height() as f64 - 1.0) / 2.0,
    );
    let (mut e_cam, mut s_cam, mut e_own, mut s_own, mut e_tot, mut n) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut e_roll, mut e_zoom, mut dense, mut ok) = (0.0, 0.0, 0usize, 0usize);
    // Significance of the fitted roll or zoom (the larger, in standard errors) per frame.
    let mut zs = Vec::new();
    // Regressions of the roll and zoom errors on the true roll and zoom (a gain error?),
    // and the claimed standard errors of a and b.
    let (mut rr, mut re, mut zz, mut ze, mut s_ab) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (k, f) in frames.iter().enumerate().skip(1) {
        let s = tr.track(f).unwrap().remove(0);
        let (rot, zoom) = seq.roll_zoom(k);
        let cam = seq.camera_px(k);
        let (cs, sn) = (zoom * rot.cos(), zoom * rot.sin());
        let seen = |q: (f64, f64)| {
            let (u, v) = (q.0 + cam.0 - cx, q.1 + cam.1 - cy);
            (cx + cs * u - sn * v - q.0, cy + sn * u + cs * v - q.1)
        };
        let p0 = tr.target(0).unwrap().measured_point(&s.raw);
        let tr_k = seq.truth(k, 0);
        let c = s.camera.unwrap();
        let cam_true = seen(p0);
        let cam_est = c.displacement_at(p0);
        e_cam += (cam_true.0 - cam_est.0).powi(2) + (cam_true.1 - cam_est.1).powi(2);
        s_cam += c.sigma_at(p0).powi(2);
        // What the target's own windows should have seen: its frame-0 point moved.
        let q = (p0.0 + tr_k.0, p0.1 + tr_k.1);
        let sq = seen(q);
        let own_true = (q.0 + sq.0 - p0.0, q.1 + sq.1 - p0.1);
        e_own += (s.raw.dx_px - own_true.0).powi(2) + (s.raw.dy_px - own_true.1).powi(2);
        s_own += (s.raw.quality.sigma_px as f64).powi(2);
        let tot = (s.dx_px - tr_k.0).hypot(s.dy_px - tr_k.1);
        e_tot += tot * tot;
        if s.status == Status::Ok && tot > 0.05 {
            eprintln!(
                "frame {k}: ok, off {tot:.3} px (camera {:.3}, own {:.3}), sigma {:.4} (camera {:.4}, own {:.4}), roll {:.3} deg, target rot {:.3} deg",
                (cam_true.0 - cam_est.0).hypot(cam_true.1 - cam_est.1),
                (s.raw.dx_px - own_true.0).hypot(s.raw.dy_px - own_true.1),
                s.sigma_px,
                c.sigma_at(p0),
                s.raw.quality.sigma_px,
                rot.to_degrees(),
                s.raw.quality.rot_deg,
            );
        }
        let (fr, fz) = (c.fitted_roll_deg.to_radians(), c.fitted_zoom);
        let cv = c.covariance();
        let z = ((fz * fr.cos() - 1.0).abs() / cv[0][0].sqrt())
            .max((fz * fr.sin()).abs() / cv[1][1].sqrt());
        zs.push(z);
        e_roll += (c.fitted_roll_deg - rot.to_degrees()).powi(2);
        rr += rot.to_degrees().powi(2);
        re += rot.to_degrees() * (c.fitted_roll_deg - rot.to_degrees());
        zz += (zoom - 1.0).powi(2);
        ze += (zoom - 1.0) * (c.fitted_zoom - zoom);
        s_ab += c.covariance()[1][1];
        e_zoom += (c.fitted_zoom - zoom).powi(2);
        dense += c.dense as usize;
        ok += (s.status == Status::Ok) as usize;
        n += 1.0;
    }
    let r = |v: f64| (v / n).sqrt();
    eprintln!(
        "camera at target: error {:.4} claimed {:.4}; own: error {:.4} claimed {:.4}; total {:.4}; roll err {:.5} deg, zoom err {:.2e}; dense {dense}, ok {ok} of {n}",
        r(e_cam), r(s_cam), r(e_own), r(s_own), r(e_tot), r(e_roll), r(e_zoom)
    );
    eprintln!(
        "roll error / roll slope {:.4}, zoom error / zoom slope {:.4}, claimed roll se {:.5} deg",
        re / rr,
        ze / zz,
        r(s_ab).to_degrees()
    );
    zs.sort_by(f64::total_cmp);
    let beyond = |t: f64| zs.iter().filter(|&&z| z > t).count();
    eprintln!(
        "significance of the fitted roll or zoom: median {:.1}, max {:.1}; beyond 3: {}, 4: {}, 5: {}, 6: {} of {}",
        zs[zs.len() / 2],
        zs[zs.len() - 1],
        beyond(3.0),
        beyond(4.0),
        beyond(5.0),
        beyond(6.0),
        zs.len()
    );
}

/// The dense fit's roll and zoom against the truth of the generated roll sequences: the
/// regression slope of the fitted on the true roll and zoom (1 = no gain error), started
/// from the truth. Run by hand: `cargo test --release --lib dense::tests::roll_gain_probe
/// -- --ignored --nocapture` (`DISPWATCH_PROBE_SCALE=small` for the small sequences).
#[test]
#[ignore]
fn roll_gain_probe() {
    use crate::synth::{build, Scale};
    let scale = match std::env::var("DISPWATCH_PROBE_SCALE").as_deref() {
        Ok("small") => Scale::Small,
        _ => Scale::Full,
    };
    for name in ["roll-zoom", "shake-rotate", "roll-far", "roll-corner"] {
        let seq = build(name, scale).unwrap();
        let slope = sequence_gain(&seq, 1.0, 1);
        eprintln!(
            "{name}: roll slope {:.4}, zoom slope {:.4}, roll rms err {:.5} deg over {} frames",
            slope.0, slope.1, slope.2, slope.3
        );
    }
}

/// Regression slopes (fitted on true) of the roll and the zoom of the dense fit over the
/// frames `1, 1 + every, ...` of `seq`, the RMS roll error (degree) and the frames used.
fn sequence_gain(seq: &crate::synth::Sequence, sigma: f32, every: usize) -> (f64, f64, f64, usize) {
    let f0 = seq.frame(0);
    let roi = seq.reference_roi().unwrap();
    let mut d = DenseCamera::new(&f0, &[roi], sigma).unwrap();
    let (cx, cy) = (
        (seq.width() as f64 - 1.0) / 2.0,
        (seq.height() as f64 - 1.0) / 2.0,
    );
    let cam0 = seq.camera_px(0);
    let (mut rr, mut rf, mut zz, mut zf, mut e2, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0, 0usize);
    for k in (1..seq.len()).step_by(every) {
        let (rot, zoom) = seq.roll_zoom(k);
        let cam = seq.camera_px(k);
        // Frame-0 point x is the scene point x - cam0, seen at c + S (x - cam0 + cam - c).
        let (a, b) = (zoom * rot.cos() - 1.0, zoom * rot.sin());
        let q = d.centre();
        let (u, v) = (q.0 - cam0.0 + cam.0 - cx, q.1 - cam0.1 + cam.1 - cy);
        let t = (
            cx + (1.0 + a) * u - b * v - q.0,
            cy + b * u + (1.0 + a) * v - q.1,
        );
        let Some(f) = d.fit(&seq.frame(k), [a, b, t.0, t.1]) else {
            continue;
        };
        let fitted_roll = f.p[1].atan2(1.0 + f.p[0]);
        let fitted_zoom = ((1.0 + f.p[0]).powi(2) + f.p[1].powi(2)).sqrt();
        rr += rot * rot;
        rf += rot * fitted_roll;
        zz += (zoom - 1.0).powi(2);
        zf += (zoom - 1.0) * (fitted_zoom - 1.0);
        e2 += (fitted_roll - rot).to_degrees().powi(2);
        n += 1;
    }
    (rf / rr, zf / zz, (e2 / n.max(1) as f64).sqrt(), n)
}

/// The fit's own B-spline weights are the interpolation module's, to rounding, and its
/// sampler is the module's window sampler at the same point.
#[test]
fn bspline_weights_match_the_interpolation_module() {
    for i in 0..=64 {
        let f = i as f32 / 64.0;
        let (a, b) = (bspline_weights(f), weights(Interp::BSpline, f));
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-6, "f = {f}: {a:?} vs {b:?}");
        }
        assert!((a.iter().sum::<f32>() - 1.0).abs() < 1e-6, "f = {f}: {a:?}");
    }
    // A linear ramp is reproduced exactly by the prefiltered B-spline away from the edges.
    let mut img = ImageF32::new(32, 32);
    for y in 0..32 {
        for x in 0..32 {
            img.set(x, y, 2.0 * x as f32 + 0.5 * y as f32);
        }
    }
    let mut line = Vec::new();
    bspline_prefilter(&mut img, &mut line);
    for &(x, y) in &[(10.25, 12.5), (15.0, 15.0), (20.875, 9.125)] {
        let v = sample(&img, x, y);
        let want = 2.0 * x as f32 + 0.5 * y as f32;
        assert!((v - want).abs() < 1e-3, "({x}, {y}): {v} vs {want}");
    }
}
