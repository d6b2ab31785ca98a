//! Occluders: a flat bar that covers the whole target for a few frames, and textured
//! vehicles, a roof, a bird and a sign that cover part of it for stretches.

use std::f64::consts::TAU;

use crate::synth::recipe::{inset_roi, path_nodes, photo, speckle, Scene};
use crate::synth::sequence::Sequence;
use crate::synth::texture::{self, SpeckleStyle};
use crate::synth::{Scale, SynthError};

pub(super) fn occlusion(scale: Scale) -> Result<Sequence, SynthError> {
    // (w, h, frames, object core, y amplitude, bar width, bar speed px/frame, bar start frame)
    let (w, h, len, core, amp_y, bar_w, speed, start) = match scale {
        Scale::Small => (128, 96, 60, (44, 28, 40, 40), 6.0, 44, 2.0, 5),
        Scale::Full => (320, 240, 240, (124, 84, 72, 72), 20.0, 80, 3.0, 60),
    };
    let fps = 30.0;
    let mut s = Scene::new("occlusion", w, h, fps, len);
    let truth = s.path(|t| (0.0, amp_y * (TAU * 0.5 * t).sin()));
    // A flat dark bar, full frame height, starting just left of the frame and sweeping right.
    let bar = (-(bar_w as i64) - 10, -20, bar_w, h + 40);
    let bar_path = (0..len)
        .map(|k| (speed * k.saturating_sub(start) as f64, 0.0))
        .collect();
    let seed = s.seed();
    s.still_speckle_background()
        .object(core, truth.clone(), speckle(seed, SpeckleStyle::FINE))?
        .flat_occluder(60.0, bar, bar_path);
    let description = format!(
        "A {}x{} fine-speckle target on a static coarse-speckle background moves y = \
         {amp_y} px sin(2 pi 0.5 Hz t); from frame {start} a flat opaque bar {bar_w} px \
         wide sweeps left to right at {speed} px/frame, covering part of the target for \
         many frames and all of it for a few ({w}x{h}, {fps} fps, {len} frames). \
         `occluded(k, 0)` is true while the whole region is covered; truth is unchanged.",
        core.2, core.3
    );
    Ok(s.finish(description, vec![inset_roi(core)], vec![truth]))
}

pub(super) fn partial_occlusion(scale: Scale) -> Result<Sequence, SynthError> {
    // Frame, frames, object core, motion amplitudes, timeline scale (frames per unit).
    let (w, h, len, core, (ax, ay), u) = match scale {
        Scale::Small => (128, 96, 60, (44, 28, 40, 40), (2.0, 4.0), 0.2),
        Scale::Full => (320, 240, 300, (124, 84, 72, 72), (3.0, 10.0), 1.0),
    };
    let fps = 30.0;
    let mut s = Scene::new("partial-occlusion", w, h, fps, len);
    let seed = s.seed();
    let truth = s.path(|t| (ax * (TAU * 0.7 * t).sin(), ay * (TAU * 0.4 * t).sin()));
    let astronaut = texture::astronaut()?;
    s.still_speckle_background()
        .object(core, truth.clone(), photo(&astronaut, (225, 115)))?;
    let (cx, cy, cw, ch) = (core.0 as f64, core.1 as f64, core.2 as f64, core.3 as f64);
    let (wi, hi) = (w as i64, h as i64);
    let f = |k: f64| ((k * u).round() as usize).min(len - 1);
    // Comes in along one axis by `shift` px between timeline units `t0` and `t1`, stays, and
    // leaves between `t2` and `t3`.
    let visit = |(t0, t1, t2, t3): (f64, f64, f64, f64), shift: (f64, f64)| {
        path_nodes(
            len,
            &[
                (f(t0), (0.0, 0.0)),
                (f(t1), shift),
                (f(t2), shift),
                (f(t3), (0.0, 0.0)),
            ],
        )
    };
    let vehicle = |seed: u64, mean: f64| {
        let style = SpeckleStyle {
            mean,
            half_range: 40.0,
            ..SpeckleStyle::COARSE
        };
        speckle(seed, style)
    };
    // (a) a van from the left: its front stops over 45 % of the target, then backs out.
    let van_w = (cw * 1.6) as usize;
    let van_x = -(van_w as i64) - 10;
    let van_shift = cx - van_x as f64 - van_w as f64 + 0.45 * cw;
    let van = (van_x, (cy - 0.6 * ch) as i64, van_w, (2.2 * ch) as usize);
    s.occluding_object(
        van,
        visit((20.0, 35.0, 75.0, 90.0), (van_shift, 0.0)),
        vehicle(seed ^ 5, 80.0),
    )?;
    // (b) a truck from the right over 65 %, leaving to the right.
    let truck_x = wi + 10;
    let truck_shift = cx + 0.35 * cw - truck_x as f64;
    let truck = (
        truck_x,
        (cy - 0.5 * ch) as i64,
        (cw * 2.0) as usize,
        (2.0 * ch) as usize,
    );
    s.occluding_object(
        truck,
        visit((110.0, 120.0, 150.0, 160.0), (truck_shift, 0.0)),
        vehicle(seed ^ 6, 150.0),
    )?;
    // (c) a roof rising from below over about 30 % (20-50 % as the target moves).
    let roof_y = hi + 10;
    let roof_shift = cy + 0.7 * ch - roof_y as f64;
    s.occluding_object(
        (-10, roof_y, w + 20, (ch * 1.5) as usize),
        visit((180.0, 190.0, 230.0, 240.0), (0.0, roof_shift)),
        vehicle(seed ^ 7, 100.0),
    )?;
    // (d) a bird crossing the target diagonally, fast, and (e) a sign lowered from above over
    // 55 %.
    let bird_w = (cw * 0.28) as usize;
    let bird_h = (ch * 0.18) as usize;
    let bird_start = (cx - 2.0 * cw, cy - 1.2 * ch);
    let bird_end = (cx + 2.0 * cw, cy + 1.6 * ch);
    let bird = (bird_start.0 as i64, bird_start.1 as i64, bird_w, bird_h);
    let flight = (bird_end.0 - bird_start.0, bird_end.1 - bird_start.1);
    let bird_path = path_nodes(len, &[(f(245.0), (0.0, 0.0)), (f(265.0), flight)])
        .into_iter()
        .enumerate()
        .map(|(k, p)| if k >= f(265.0) { (0.0, -500.0) } else { p })
        .collect();
    s.flat_occluder(35.0, bird, bird_path);
    let sign_h = (ch * 1.2) as usize;
    let sign_y = -(sign_h as i64) - 10;
    let sign_shift = cy + 0.55 * ch - (sign_y + sign_h as i64) as f64;
    s.occluding_object(
        ((cx - 0.3 * cw) as i64, sign_y, (cw * 1.6) as usize, sign_h),
        visit((268.0, 276.0, 292.0, 299.0), (0.0, sign_shift)),
        vehicle(seed ^ 8, 190.0),
    )?;
    let description = format!(
        "A {}x{} patch of the astronaut photograph moves x = {ax} px sin(2 pi 0.7 Hz t), \
         y = {ay} px sin(2 pi 0.4 Hz t) over a static coarse speckle while textured \
         occluders cover part of it for stretches, never all: a van from the left over 45 \
         %, a truck from the right over 65 %, a roof from below over 20-50 %, a bird \
         crossing diagonally, a sign lowered from above over 55 % ({w}x{h}, {fps} fps, \
         {len} frames).",
        core.2, core.3
    );
    Ok(s.finish(description, vec![inset_roi(core)], vec![truth]))
}
