//! Motion faster than the solver's reach: single-frame jumps, random steps with motion blur,
//! and a railing stepped by about half its period.

use std::f64::consts::TAU;

use crate::synth::recipe::{centred_roi, inset_roi, jump, photo, walk, Core, Path, Scene};
use crate::synth::rng::SplitMix64;
use crate::synth::sequence::Sequence;
use crate::synth::texture::{self, GratingStyle, SpeckleStyle};
use crate::synth::{Scale, SynthError};
use crate::track::ImageF32;

pub(super) fn fast_jumps(scale: Scale) -> Result<Sequence, SynthError> {
    // (w, h, frames, object core, single-frame steps (frame, (dx, dy)))
    #[allow(clippy::type_complexity)]
    let (w, h, len, core, jumps): (usize, usize, usize, Core, &[(usize, (f64, f64))]) = match scale
    {
        Scale::Small => (
            128,
            96,
            48,
            (44, 28, 40, 40),
            &[
                (8, (30.25, 0.0)),
                (16, (0.0, -20.5)),
                (24, (-60.5, 10.25)),
                (32, (20.0, 15.0)),
                (40, (10.25, -4.75)),
            ],
        ),
        Scale::Full => (
            320,
            240,
            120,
            (124, 84, 72, 72),
            &[
                (20, (40.25, 0.0)),
                (40, (0.0, 55.5)),
                (60, (-80.75, -30.25)),
                (80, (30.5, -65.25)),
                (100, (10.0, 40.0)),
            ],
        ),
    };
    let fps = 30.0;
    let truth = walk(len, |k, pos| jump(jumps, k, pos));
    let astronaut = texture::astronaut()?;
    let mut s = Scene::new("fast-jumps", w, h, fps, len);
    s.still_bricks_background(96, 136)?.object(
        core,
        truth.clone(),
        photo(&astronaut, (225, 115)),
    )?;
    let steps: Vec<String> = jumps
        .iter()
        .map(|(k, (x, y))| format!("({x}, {y}) at frame {k}"))
        .collect();
    let description = format!(
        "A {}x{} patch of a photograph (the astronaut's face) rests, then jumps in single \
         frames by {}, over a static brick-photo background ({w}x{h}, {fps} fps, {len} \
         frames).",
        core.2,
        core.3,
        steps.join(", ")
    );
    Ok(s.finish(description, vec![inset_roi(core)], vec![truth]))
}

pub(super) fn blur_fast(scale: Scale) -> Result<Sequence, SynthError> {
    // (w, h, frames, object core, step lengths px, room |x|, |y| px)
    let (w, h, len, core, (smin, smax), room) = match scale {
        Scale::Small => (192, 160, 40, (76, 60, 40, 40), (30.0, 70.0), (66.0, 50.0)),
        Scale::Full => (
            512,
            384,
            120,
            (220, 156, 72, 72),
            (30.0, 150.0),
            (200.0, 140.0),
        ),
    };
    let fps = 30.0;
    // Exposure as a share of the frame interval: the blur is this share of each step.
    let exposure = 0.1;
    let mut s = Scene::new("blur-fast", w, h, fps, len);
    let mut g = SplitMix64::new(s.seed() ^ 3);
    let mut truth = vec![(0.0, 0.0); len];
    let mut step = (0.0, 0.0);
    for k in 5..len {
        let prev = truth[k - 1];
        step = if k % 4 == 0 {
            // A sudden reversal.
            (-step.0, -step.1)
        } else {
            let a = g.uniform(0.0, TAU);
            let l = g.uniform(smin, smax);
            (l * a.cos(), l * a.sin())
        };
        // Bounce off the edges of the room.
        if (prev.0 + step.0).abs() > room.0 {
            step.0 = -step.0;
        }
        if (prev.1 + step.1).abs() > room.1 {
            step.1 = -step.1;
        }
        let next = (
            (prev.0 + step.0).clamp(-room.0, room.0),
            (prev.1 + step.1).clamp(-room.1, room.1),
        );
        step = (next.0 - prev.0, next.1 - prev.1);
        truth[k] = next;
    }
    let blur: Path = (0..len)
        .map(|k| {
            if k == 0 {
                (0.0, 0.0)
            } else {
                (
                    exposure * (truth[k].0 - truth[k - 1].0),
                    exposure * (truth[k].1 - truth[k - 1].1),
                )
            }
        })
        .collect();
    let astronaut = texture::astronaut()?;
    s.still_bricks_background(0, 512 - h)?.blurred_object(
        core,
        truth.clone(),
        blur,
        photo(&astronaut, (225, 115)),
    )?;
    let steps_len: Vec<f64> = (1..len)
        .map(|k| (truth[k].0 - truth[k - 1].0).hypot(truth[k].1 - truth[k - 1].1))
        .filter(|&l| l > 0.0)
        .collect();
    let lmin = steps_len.iter().copied().fold(f64::MAX, f64::min);
    let lmax = steps_len.iter().copied().fold(0.0, f64::max);
    let description = format!(
        "A {}x{} patch of a photograph (the astronaut's face) rests for 5 frames, then \
         moves every frame by {lmin:.0} to {lmax:.0} px in random directions, every fourth \
         step a sudden reversal, over a static brick-photo background, with motion blur \
         along each step ({:.0} % of the frame interval exposed, so up to {:.0} px of blur \
         centred on the truth). {w}x{h}, {fps} fps, {len} frames.",
        core.2,
        core.3,
        100.0 * exposure,
        exposure * lmax
    );
    Ok(s.finish(description, vec![inset_roi(core)], vec![truth]))
}

pub(super) fn grating_fast(scale: Scale) -> Result<Sequence, SynthError> {
    let style = GratingStyle::default();
    let p = style.period_x_px as f64;
    let py = style.period_y_px as f64;
    // (w, h, frames, roi side, single-frame steps (frame, (dx, dy)), run (from, to, dx/frame))
    #[allow(clippy::type_complexity)]
    let (w, h, len, roi_side, jumps, run): (
        usize,
        usize,
        usize,
        u32,
        Vec<(usize, (f64, f64))>,
        (usize, usize, f64),
    ) = match scale {
        Scale::Small => (
            128,
            128,
            45,
            40,
            vec![
                (5, (0.55 * p, 0.0)),
                (10, (-0.6 * p, 0.0)),
                (15, (1.0 * p, 0.0)),
                (20, (-1.25 * p, 0.0)),
                (25, (0.0, 0.55 * py)),
                (30, (0.0, -0.625 * py)),
            ],
            (35, 39, 0.6 * p),
        ),
        Scale::Full => (
            320,
            240,
            240,
            64,
            vec![
                (30, (0.45 * p, 0.0)),
                (50, (-0.5 * p, 0.0)),
                (70, (0.55 * p, 0.0)),
                (90, (0.6 * p, 0.0)),
                (110, (-0.7 * p, 0.0)),
                (130, (1.0 * p, 0.0)),
                (150, (-1.25 * p, 0.0)),
                (170, (0.75 * p, 0.0)),
                (190, (0.0, 0.55 * py)),
                (200, (0.0, -0.625 * py)),
            ],
            (210, 220, 0.6 * p),
        ),
    };
    let fps = 30.0;
    // The steps, then a run of `run.2` px/frame and the same run back.
    let stepped = walk(len, |k, pos| {
        jump(&jumps, k, pos);
        if (run.0..run.1).contains(&k) {
            pos.0 += run.2;
        } else if (run.1..2 * run.1 - run.0).contains(&k) {
            pos.0 -= run.2;
        }
    });
    let mut s = Scene::new("grating-fast", w, h, fps, len);
    let slow = s.path(|t| (3.0 * (TAU * 0.25 * t).sin(), 1.5 * (TAU * 0.4 * t).sin()));
    let path: Path = stepped
        .iter()
        .zip(&slow)
        .map(|(&(x, y), &(sx, sy))| (x + sx, y + sy))
        .collect();
    let seed = s.seed();
    let period = style.period_x_px.max(style.period_y_px);
    let railing = Box::new(|cw: usize, ch: usize| -> Result<ImageF32, SynthError> {
        let mut g = texture::grating(cw, ch, &style);
        // Rust and dirt: a faint fine speckle (12 % of the bar contrast) is all that tells
        // one period from the next.
        let dirt = texture::speckle(cw, ch, seed, &SpeckleStyle::FINE);
        let f = 0.12 * (style.gap_level - style.bar_level) / (2.0 * SpeckleStyle::FINE.half_range);
        for (v, d) in g.data_mut().iter_mut().zip(dirt.data()) {
            *v += (f * (*d as f64 - SpeckleStyle::FINE.mean)) as f32;
        }
        Ok(g)
    });
    s.moving_background(path.clone(), period, railing)?
        .noise(1.0);
    let list: Vec<String> = jumps
        .iter()
        .map(|(k, (x, y))| format!("({x:.1}, {y:.1}) at frame {k}"))
        .collect();
    let description = format!(
        "A railing (dark bars {} px wide every {} px, rails {} px high every {} px, a faint \
         dirt speckle at 12 % of its contrast) fills the {w}x{h} frame. It moves by a slow \
         sine (3 px at 0.25 Hz in x, 1.5 px at 0.4 Hz in y) plus single-frame steps near \
         and beyond half a period: {}; then {:.1} px/frame for {} frames and back. The \
         nearest match after a step of more than half a period is the wrong bar: such \
         samples must be right or flagged. {fps} fps, {len} frames, Gaussian noise sigma \
         1, one {roi_side}x{roi_side} region in the middle.",
        style.bar_px,
        style.period_x_px,
        style.rail_px,
        style.period_y_px,
        list.join(", "),
        run.2,
        run.1 - run.0
    );
    Ok(s.finish(
        description,
        vec![centred_roi(w, h, roi_side, roi_side)],
        vec![path],
    ))
}
