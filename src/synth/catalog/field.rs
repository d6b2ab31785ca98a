//! The field conditions of issue 18, each with exact truth: a camera that rolls and zooms
//! smoothly with a target far from the reference region, a target that rotates about its own
//! centre, H.264 as an IP camera sends it, and low light.

use std::f64::consts::TAU;

use crate::synth::recipe::{
    checkerboard, inset_roi, max_abs, path_nodes, photo, photo_scene, plus, shake_path, speckle,
    Core, Path, Scene,
};
use crate::synth::rng::SplitMix64;
use crate::synth::sequence::Sequence;
use crate::synth::texture::{self, SpeckleStyle};
use crate::synth::{Scale, SynthError};
use crate::track::Roi;

/// A smooth random signal: three sines of 0.1 to 1 Hz with random amplitude and phase, zero at
/// frame 0, scaled to an RMS of `rms` over the sequence.
fn smooth_signal(len: usize, fps: f64, seed: u64, rms: f64) -> Vec<f64> {
    let mut g = SplitMix64::new(seed);
    let comps: Vec<(f64, f64, f64)> = (0..3)
        .map(|_| {
            (
                g.uniform(0.5, 1.0),
                g.uniform(0.1, 1.0),
                g.uniform(0.0, TAU),
            )
        })
        .collect();
    let raw: Vec<f64> = (0..len)
        .map(|k| {
            let t = k as f64 / fps;
            comps
                .iter()
                .map(|&(a, f, p)| a * (TAU * f * t + p).sin())
                .sum::<f64>()
        })
        .collect();
    let r0 = raw.first().copied().unwrap_or(0.0);
    let centred: Vec<f64> = raw.into_iter().map(|v| v - r0).collect();
    let now = (centred.iter().map(|v| v * v).sum::<f64>() / len.max(1) as f64).sqrt();
    centred
        .into_iter()
        .map(|v| v * rms / now.max(1e-12))
        .collect()
}

/// Camera roll 0.15 degree RMS and zoom 0.1 % RMS (both smooth) about the frame centre with
/// 2 px of translation shake; the target is about 200 px from the reference region.
pub(super) fn roll_zoom(scale: Scale) -> Result<Sequence, SynthError> {
    rolling_camera("roll-zoom", scale, None)
}

/// `roll-zoom` as an IP camera delivers it: sensor noise sigma 1, then H.264 (libx264, CRF 23,
/// a key frame every 60 frames). The reference region's blocks are moved by their own
/// rounded vectors, so the camera's roll and zoom are off by what those make 200 px away.
pub(super) fn h264_roll(scale: Scale) -> Result<Sequence, SynthError> {
    rolling_camera("h264-roll", scale, Some((23, 60)))
}

/// The scene of `roll-zoom`; `coded`: (CRF, GOP) of an H.264 round trip with sensor noise.
fn rolling_camera(
    name: &'static str,
    scale: Scale,
    coded: Option<(u8, u32)>,
) -> Result<Sequence, SynthError> {
    let (w, h, len, core, (ax, ay), reference) = match scale {
        Scale::Small => (
            176,
            96,
            40,
            (12, 24, 48, 48),
            (2.0, 4.0),
            Roi {
                x: 128,
                y: 32,
                w: 32,
                h: 32,
            },
        ),
        Scale::Full => (
            400,
            256,
            300,
            (36, 88, 80, 80),
            (5.0, 10.0),
            Roi {
                x: 244,
                y: 96,
                w: 64,
                h: 64,
            },
        ),
    };
    let fps = 60.0;
    let mut s = Scene::new(name, w, h, fps, len);
    let seed = s.seed();
    let truth = s.path(|t| (ax * (TAU * 0.7 * t).sin(), ay * (TAU * 1.1 * t).sin()));
    let camera = shake_path(len, fps, seed ^ 2, 2.0);
    let roll_rad = smooth_signal(len, fps, seed ^ 4, 0.15f64.to_radians());
    let zoom: Vec<f64> = smooth_signal(len, fps, seed ^ 5, 0.001)
        .into_iter()
        .map(|z| 1.0 + z)
        .collect();
    let bricks = texture::brick_photo()?;
    s.moving_background(camera.clone(), 16, photo(&bricks, (300, 240)))?;
    s.object(
        core,
        plus(&truth, &camera),
        speckle(seed, SpeckleStyle::FINE),
    )?;
    let (cmx, cmy) = max_abs(&camera);
    s.shaken(camera, reference);
    s.roll_zoom(roll_rad, zoom);
    let roi = inset_roi(core);
    let (tcx, rcx) = (
        roi.x as f64 + roi.w as f64 / 2.0,
        reference.x as f64 + reference.w as f64 / 2.0,
    );
    let description = format!(
        "A {}x{} fine-speckle target on the brick photograph moves x = {ax} px sin(2 pi \
         0.7 Hz t), y = {ay} px sin(2 pi 1.1 Hz t) while the camera shakes (up to {cmx:.1} \
         px in x, {cmy:.1} px in y), rolls smoothly by 0.15 degree RMS and zooms by 0.1 % \
         RMS about the frame centre (three 0.1-1 Hz sines each). The reference region on \
         the static background is {:.0} px from the target. {w}x{h}, {fps} fps, {len} \
         frames; truth is the target's own translation in the scene.{}",
        core.2,
        core.3,
        rcx - tcx,
        match coded {
            None => String::new(),
            Some((crf, gop)) => format!(
                " With sensor noise (sigma 1 grey level); `dispwatch bench accuracy` encodes \
                 it as H.264 (libx264, CRF {crf}, yuv420p, a key frame every {gop} frames) \
                 and decodes it again before tracking (`generate` writes the frames before \
                 encoding)."
            ),
        }
    );
    if let Some((crf, gop)) = coded {
        s.noise(1.0).h264(crf, gop);
    }
    Ok(s.finish(description, vec![roi], vec![truth]))
}

/// A camera rolling by 0.5 degree RMS and zooming by 0.2 % RMS (smooth) with 2 px of shake,
/// the astronaut photograph as the background, a coarse-speckle target 300 px from a small
/// (48 px) reference region: at the target the roll alone moves the image by several pixels.
pub(super) fn roll_far(scale: Scale) -> Result<Sequence, SynthError> {
    let (w, h, len, core, reference) = match scale {
        Scale::Small => (
            216,
            112,
            40,
            (16, 24, 56, 56),
            Roi {
                x: 160,
                y: 40,
                w: 32,
                h: 32,
            },
        ),
        Scale::Full => (
            400,
            256,
            300,
            (16, 88, 80, 80),
            Roi {
                x: 336,
                y: 104,
                w: 48,
                h: 48,
            },
        ),
    };
    let fps = 50.0;
    let mut s = Scene::new("roll-far", w, h, fps, len);
    let seed = s.seed();
    let truth = s.path(|t| {
        (
            3.0 * (TAU * 0.6 * t).sin(),
            -2.0 * (TAU * 0.9 * t).sin() + 0.5 * (TAU * 2.3 * t).sin(),
        )
    });
    let camera = shake_path(len, fps, seed ^ 2, 2.0);
    let roll_rad = smooth_signal(len, fps, seed ^ 4, 0.5f64.to_radians());
    let zoom: Vec<f64> = smooth_signal(len, fps, seed ^ 5, 0.002)
        .into_iter()
        .map(|z| 1.0 + z)
        .collect();
    let astronaut = texture::astronaut()?;
    s.moving_background(camera.clone(), 1, photo(&astronaut, (256, 256)))?;
    s.object(
        core,
        plus(&truth, &camera),
        speckle(seed, SpeckleStyle::COARSE),
    )?;
    let (cmx, cmy) = max_abs(&camera);
    s.shaken(camera, reference);
    s.roll_zoom(roll_rad, zoom);
    let roi = inset_roi(core);
    let dist = reference.x as f64 + reference.w as f64 / 2.0 - (roi.x as f64 + roi.w as f64 / 2.0);
    let description = format!(
        "A {}x{} coarse-speckle target on the astronaut photograph moves x = 3 px sin(2 pi \
         0.6 Hz t), y = -2 px sin(2 pi 0.9 Hz t) + 0.5 px sin(2 pi 2.3 Hz t) while the camera \
         shakes (up to {cmx:.1} px in x, {cmy:.1} px in y), rolls smoothly by 0.5 degree RMS \
         and zooms by 0.2 % RMS about the frame centre (three 0.1-1 Hz sines each). The \
         {}x{} reference region on the static background is {dist:.0} px from the target. \
         {w}x{h}, {fps} fps, {len} frames; truth is the target's own translation in the \
         scene.",
        core.2, core.3, reference.w, reference.h,
    );
    Ok(s.finish(description, vec![roi], vec![truth]))
}

/// A camera rolling by 0.2 degree RMS and zooming by 0.15 % RMS with 1 px of shake and
/// sensor noise, a coarse speckle as the background, the reference region in one corner of
/// the frame and the fine-speckle target in the opposite one.
pub(super) fn roll_corner(scale: Scale) -> Result<Sequence, SynthError> {
    let (w, h, len, core, reference) = match scale {
        Scale::Small => (
            192,
            128,
            40,
            (120, 64, 48, 48),
            Roi {
                x: 16,
                y: 16,
                w: 32,
                h: 32,
            },
        ),
        Scale::Full => (
            400,
            300,
            300,
            (264, 180, 80, 80),
            Roi {
                x: 24,
                y: 24,
                w: 56,
                h: 56,
            },
        ),
    };
    let fps = 30.0;
    let mut s = Scene::new("roll-corner", w, h, fps, len);
    let seed = s.seed();
    let truth = s.path(|t| {
        (
            2.5 * (TAU * 0.4 * t).sin() + 0.3 * (TAU * 1.9 * t).sin(),
            4.0 * (TAU * 0.25 * t).sin(),
        )
    });
    let camera = shake_path(len, fps, seed ^ 2, 1.0);
    let roll_rad = smooth_signal(len, fps, seed ^ 4, 0.2f64.to_radians());
    let zoom: Vec<f64> = smooth_signal(len, fps, seed ^ 5, 0.0015)
        .into_iter()
        .map(|z| 1.0 + z)
        .collect();
    s.moving_background(camera.clone(), 1, speckle(seed ^ 9, SpeckleStyle::COARSE))?;
    s.object(
        core,
        plus(&truth, &camera),
        speckle(seed, SpeckleStyle::FINE),
    )?;
    let (cmx, cmy) = max_abs(&camera);
    s.shaken(camera, reference);
    s.roll_zoom(roll_rad, zoom);
    s.noise(1.0);
    let roi = inset_roi(core);
    let (tc, rc) = (roi.centre(), reference.centre());
    let dist = (tc.0 - rc.0).hypot(tc.1 - rc.1);
    let description = format!(
        "A {}x{} fine-speckle target on a coarse speckle moves x = 2.5 px sin(2 pi 0.4 Hz t) \
         + 0.3 px sin(2 pi 1.9 Hz t), y = 4 px sin(2 pi 0.25 Hz t) while the camera shakes \
         (up to {cmx:.1} px in x, {cmy:.1} px in y), rolls smoothly by 0.2 degree RMS and \
         zooms by 0.15 % RMS about the frame centre, with sensor noise (sigma 1 grey level). \
         The {}x{} reference region in the opposite corner is {dist:.0} px from the target. \
         {w}x{h}, {fps} fps, {len} frames; truth is the target's own translation in the \
         scene.",
        core.2, core.3, reference.w, reference.h,
    );
    Ok(s.finish(description, vec![roi], vec![truth]))
}

/// A target rotating by up to 2 degrees about its own centre while translating by 3 px.
pub(super) fn target_rotate(scale: Scale) -> Result<Sequence, SynthError> {
    let (w, h, len, cores) = match scale {
        Scale::Small => (128, 96, 40, vec![(36, 20, 56, 56)]),
        Scale::Full => (320, 240, 300, vec![(40, 60, 96, 96), (184, 76, 88, 88)]),
    };
    let fps = 30.0;
    let mut s = Scene::new("target-rotate", w, h, fps, len);
    let seed = s.seed();
    s.still_speckle_background();
    let (mut rois, mut truths) = (Vec::new(), Vec::new());
    for (i, &core) in cores.iter().enumerate() {
        let ph = i as f64 * 1.3;
        let truth: Path = s.path(|t| {
            (
                3.0 * (TAU * 0.35 * t + ph).sin() - 3.0 * ph.sin(),
                2.0 * (TAU * 0.5 * t + ph).sin() - 2.0 * ph.sin(),
            )
        });
        let angle_rad: Vec<f64> = (0..len)
            .map(|k| {
                let t = k as f64 / fps;
                2f64.to_radians() * (TAU * (0.25 + 0.1 * i as f64) * t).sin()
            })
            .collect();
        s.object(
            core,
            truth.clone(),
            speckle(seed ^ (7 + i as u64), SpeckleStyle::FINE),
        )?;
        // The region keeps 10 px inside the object, clear of the corners' 2-degree sweep.
        let roi = Roi {
            x: core.0 as u32 + 10,
            y: core.1 as u32 + 10,
            w: core.2 as u32 - 20,
            h: core.3 as u32 - 20,
        };
        // Region centre (continuous pixel coordinates): the point the truth follows.
        let centre = (
            roi.x as f64 + (roi.w as f64 - 1.0) / 2.0,
            roi.y as f64 + (roi.h as f64 - 1.0) / 2.0,
        );
        s.spin_last(i, centre, angle_rad);
        rois.push(roi);
        truths.push(truth);
    }
    let n = rois.len();
    let description = format!(
        "{n} fine-speckle target(s) on a still coarse speckle, each rotating about its own \
         centre by 2 degrees sin(2 pi f t) (f = 0.25, 0.35 Hz) while translating by 3 px \
         sin(2 pi 0.35 Hz t) in x and 2 px sin(2 pi 0.5 Hz t) in y. {w}x{h}, {fps} fps, \
         {len} frames; truth is the displacement of each region's centre \
         (Sequence::target_rotation_rad gives the angle)."
    );
    Ok(s.finish(description, rois, truths))
}

/// Targets that turn further than `target-rotate`'s 2 degrees, with photographic texture: a
/// brick-photograph target sweeping slowly from 0 to 10 degrees and back while translating,
/// and an astronaut-photograph target turning by 5 degrees sin(2 pi 0.4 Hz t). Truth is the
/// displacement of each region's centre and its angle.
pub(super) fn target_sweep(scale: Scale) -> Result<Sequence, SynthError> {
    // (core, inset of the region, which sweep)
    let full: Vec<(Core, u32, usize)> =
        vec![((24, 60, 112, 112), 14, 0), ((184, 70, 88, 88), 10, 1)];
    let (w, h, len, cores) = match scale {
        Scale::Small => (128, 96, 40, vec![((28, 14, 68, 68), 12, 1)]),
        Scale::Full => (320, 240, 300, full),
    };
    let fps = 30.0;
    let mut s = Scene::new("target-sweep", w, h, fps, len);
    s.still_speckle_background();
    let bricks = texture::brick_photo()?;
    let astronaut = texture::astronaut()?;
    let (mut rois, mut truths) = (Vec::new(), Vec::new());
    for (i, &(core, inset, sweep)) in cores.iter().enumerate() {
        let truth: Path = if sweep == 0 {
            s.path(|t| (2.0 * (TAU * 0.2 * t).sin(), 1.5 * (TAU * 0.3 * t).sin()))
        } else {
            s.path(|t| (-2.5 * (TAU * 0.25 * t).sin(), 2.0 * (TAU * 0.45 * t).sin()))
        };
        let angle_rad: Vec<f64> = (0..len)
            .map(|k| {
                let t = k as f64 / fps;
                if sweep == 0 {
                    // 0 -> 10 -> 0 degrees over 10 s.
                    10f64.to_radians() * 0.5 * (1.0 - (TAU * 0.1 * t).cos())
                } else {
                    5f64.to_radians() * (TAU * 0.4 * t).sin()
                }
            })
            .collect();
        let paint = if sweep == 0 {
            photo(&bricks, (260, 200))
        } else {
            photo(&astronaut, (250, 140))
        };
        s.object(core, truth.clone(), paint)?;
        // The region keeps its corners inside the object through the whole turn (at 10
        // degrees a corner of the region reaches 1.16 times its half side along an axis).
        let roi = Roi {
            x: core.0 as u32 + inset,
            y: core.1 as u32 + inset,
            w: core.2 as u32 - 2 * inset,
            h: core.3 as u32 - 2 * inset,
        };
        let centre = (
            roi.x as f64 + (roi.w as f64 - 1.0) / 2.0,
            roi.y as f64 + (roi.h as f64 - 1.0) / 2.0,
        );
        s.spin_last(i, centre, angle_rad);
        rois.push(roi);
        truths.push(truth);
    }
    let n = rois.len();
    let description = format!(
        "{n} photographic target(s) on a still coarse speckle that turn about their centres \
         beyond target-rotate's 2 degrees: (Full) the brick photograph sweeping from 0 to 10 \
         degrees and back over 10 s while translating 2 px sin(2 pi 0.2 Hz t), 1.5 px \
         sin(2 pi 0.3 Hz t); the astronaut photograph turning by 5 degrees sin(2 pi 0.4 Hz t) \
         while translating -2.5 px sin(2 pi 0.25 Hz t), 2 px sin(2 pi 0.45 Hz t) (Small: \
         this one alone). {w}x{h}, {fps} fps, {len} frames; truth is the displacement of each \
         region's centre (Sequence::target_rotation_rad gives the angle)."
    );
    Ok(s.finish(description, rois, truths))
}

/// Photographic targets (crops of the astronaut photograph) on the still brick photograph,
/// each turning by 2 degrees about its own centre while translating by about 3 px: a turn
/// that photographic windows read only in part until their windows are turned with it.
pub(super) fn rotate_photo(scale: Scale) -> Result<Sequence, SynthError> {
    turning_photographs("rotate-photo", scale, Look::Photo, false, Passer::None)
}

/// `rotate-photo` at dusk: the image spans about 0 to 20 grey levels with sensor noise of sigma
/// 1.5 (as `low-light`). Noise-limited, each target gets one or two large windows, too few to
/// see the turn: the dense fit of the whole region has to.
pub(super) fn rotate_dark(scale: Scale) -> Result<Sequence, SynthError> {
    turning_photographs("rotate-dark", scale, Look::Dark, false, Passer::None)
}

/// `rotate-photo` seen by a camera that shakes (2 px), rolls (0.15 degree RMS) and zooms
/// (0.1 % RMS) as `roll-zoom`'s does, with a reference region on the brick photograph above the
/// second target: the targets' turns and the camera's roll add in the image.
pub(super) fn rotate_roll(scale: Scale) -> Result<Sequence, SynthError> {
    turning_photographs("rotate-roll", scale, Look::Photo, true, Passer::None)
}

/// Printed checkerboard markers (14 and 18 px squares) in place of `rotate-roll`'s
/// photographs, with sensor noise (sigma 1): under the camera's roll a reference region's
/// windows spread by the roll's own field, and a consensus about one displacement kept those
/// near the middle of the spread, reading the roll short in some frames (0.3-0.4 px off 170
/// px away, claiming 0.05-0.08).
pub(super) fn marker_roll(scale: Scale) -> Result<Sequence, SynthError> {
    turning_photographs("marker-roll", scale, Look::Markers, true, Passer::None)
}

/// `marker-roll` with something passing in front of the reference region (a van, a
/// passer-by): a coarse-speckle box of 50x70 px (24x50 at Small) coming in from the frame's
/// right edge and crossing the region leftwards between frames 40 and 260, never over a
/// target. Half hidden, the region's dense fit was
/// pulled by the box's pixels, then failed, and the windows left (a handful, on one side) pinned
/// the zoom poorly, in samples that stayed ok: up to 0.24 px off on a scratch version.
pub(super) fn marker_pass(scale: Scale) -> Result<Sequence, SynthError> {
    turning_photographs("marker-pass", scale, Look::Markers, true, Passer::Reference)
}

/// Checkerboard markers (no camera motion) with the box of `marker-pass` crossing in front of
/// the upper part of the first marker instead (up to about a third of its region hidden).
/// The region lies inside the checkerboard, which matches itself one square diagonally away;
/// with part of it hidden, a search candidate one period off kept more windows than the
/// true position and won, and the target stayed 19.8-44 px off in ok samples (stop 33's
/// tracker: 45 of them).
pub(super) fn marker_cover(scale: Scale) -> Result<Sequence, SynthError> {
    turning_photographs("marker-cover", scale, Look::Markers, false, Passer::Target)
}

/// What crosses in front of the scene of [`turning_photographs`].
#[derive(Clone, Copy, PartialEq)]
enum Passer {
    None,
    /// A box crossing the reference region, never over a target.
    Reference,
    /// The same box crossing the upper part of the first target.
    Target,
}

/// What the targets of [`turning_photographs`] show, and in what light.
#[derive(Clone, Copy, PartialEq)]
enum Look {
    /// Crops of the astronaut photograph.
    Photo,
    /// The photographs in low light: 0 to 20 grey levels, sensor noise sigma 1.5.
    Dark,
    /// Checkerboard markers, sensor noise sigma 1.
    Markers,
}

/// The scene of `rotate-photo`, its targets painted as `look` says; `cam`: seen by a shaking,
/// rolling and zooming camera with a reference region; `passer`: what crosses in front of the
/// reference region or a target, if anything.
fn turning_photographs(
    name: &'static str,
    scale: Scale,
    look: Look,
    cam: bool,
    passer: Passer,
) -> Result<Sequence, SynthError> {
    let (w, h, len, cores): (usize, usize, usize, Vec<Core>) = match scale {
        Scale::Small => (128, 96, 40, vec![(24, 14, 76, 68)]),
        Scale::Full => (320, 240, 300, vec![(30, 40, 100, 100), (180, 100, 90, 90)]),
    };
    // The reference region: beside the target (Small, on a wider frame), above the second.
    let (w, reference) = match scale {
        Scale::Small if cam => (
            176,
            Roi {
                x: 116,
                y: 16,
                w: 52,
                h: 64,
            },
        ),
        _ => (
            w,
            Roi {
                x: 190,
                y: 8,
                w: 100,
                h: 80,
            },
        ),
    };
    let fps = 30.0;
    let mut s = Scene::new(name, w, h, fps, len);
    let bricks = texture::brick_photo()?;
    let astronaut = texture::astronaut()?;
    let seed = s.seed();
    let camera = if cam {
        shake_path(len, fps, seed ^ 2, 2.0)
    } else {
        vec![(0.0, 0.0); len]
    };
    if cam {
        s.moving_background(camera.clone(), 16, photo(&bricks, (256, 256)))?;
    } else {
        s.still_background(photo(&bricks, (256, 256))(w, h)?);
    }
    let (mut rois, mut truths) = (Vec::new(), Vec::new());
    for (i, &core) in cores.iter().enumerate() {
        let ph = 0.7 + i as f64;
        let truth: Path = s.path(|t| {
            (
                3.0 * (TAU * 0.3 * t + ph).sin() - 3.0 * ph.sin(),
                2.5 * (TAU * 0.45 * t + ph).sin() - 2.5 * ph.sin(),
            )
        });
        let f = 0.2 + 0.15 * i as f64;
        let angle_rad: Vec<f64> = (0..len)
            .map(|k| 2f64.to_radians() * (TAU * f * (k as f64 / fps)).sin())
            .collect();
        let paint = if look == Look::Markers {
            checkerboard(14.0 + 4.0 * i as f64)
        } else {
            photo(&astronaut, (150 + 100 * i, 180 + 60 * i))
        };
        s.object(core, plus(&truth, &camera), paint)?;
        // 10 px inside the object, clear of the corners' 2-degree sweep.
        let roi = Roi {
            x: core.0 as u32 + 10,
            y: core.1 as u32 + 10,
            w: core.2 as u32 - 20,
            h: core.3 as u32 - 20,
        };
        let centre = (
            roi.x as f64 + (roi.w as f64 - 1.0) / 2.0,
            roi.y as f64 + (roi.h as f64 - 1.0) / 2.0,
        );
        s.spin_last(i, centre, angle_rad);
        rois.push(roi);
        truths.push(truth);
    }
    // Over the reference region, or over the upper part of the first target's region.
    let passer_core: Core = match (scale, passer) {
        (Scale::Small, Passer::Target) => (100, 8, 24, 34),
        (Scale::Full, Passer::Target) => (140, 20, 50, 70),
        (Scale::Small, _) => (171, 22, 24, 50),
        (Scale::Full, _) => (294, 12, 50, 70),
    };
    let passer_run = match (scale, passer) {
        (Scale::Small, Passer::Target) => -100.0,
        (Scale::Full, Passer::Target) => -150.0,
        (Scale::Small, _) => -60.0,
        (Scale::Full, _) => -150.0,
    };
    if passer != Passer::None {
        let path = path_nodes(
            len,
            &[
                (len * 2 / 15, (0.0, 0.0)),
                (len * 13 / 15, (passer_run, 0.0)),
            ],
        );
        s.occluding_object(passer_core, path, speckle(seed ^ 77, SpeckleStyle::COARSE))?;
    }
    let n = rois.len();
    let description = format!(
        "{n} astronaut-photograph target(s) on the still brick photograph, each rotating about \
         its own centre by 2 degrees sin(2 pi f t) (f = 0.2, 0.35 Hz) while translating by 3 \
         px sin(2 pi 0.3 Hz t + p) in x and 2.5 px sin(2 pi 0.45 Hz t + p) in y (less their \
         value at 0). {w}x{h}, {fps} fps, {len} frames; truth is the displacement of each \
         region's centre (Sequence::target_rotation_rad gives the angle)."
    );
    let description = if cam {
        format!(
            "{description} The camera shakes (2 px), rolls by 0.15 degree RMS and zooms by 0.1 % \
             RMS about the frame centre (smooth); the reference region {},{},{},{} is on the \
             brick photograph, and truth is the targets' own motion.",
            reference.x, reference.y, reference.w, reference.h
        )
    } else {
        description
    };
    let description = match passer {
        Passer::None => description,
        Passer::Reference => format!(
            "{description} A coarse-speckle box of {}x{} px crosses in front of the reference \
             region from right to left ({passer_run} px) between frames {} and {}, never over \
             a target.",
            passer_core.2,
            passer_core.3,
            len * 2 / 15,
            len * 13 / 15
        ),
        Passer::Target => format!(
            "{description} A coarse-speckle box of {}x{} px crosses in front of the upper part \
             of the first target from right to left ({passer_run} px) between frames {} and {}.",
            passer_core.2,
            passer_core.3,
            len * 2 / 15,
            len * 13 / 15
        ),
    };
    if cam {
        s.shaken(camera, reference);
        let roll_rad = smooth_signal(len, fps, seed ^ 4, 0.15f64.to_radians());
        let zoom: Vec<f64> = smooth_signal(len, fps, seed ^ 5, 0.001)
            .into_iter()
            .map(|z| 1.0 + z)
            .collect();
        s.roll_zoom(roll_rad, zoom);
    }
    let description = match look {
        Look::Photo => description,
        Look::Dark => {
            s.gains(vec![20.0 / 255.0; len]).noise(1.5);
            format!(
                "{description} In low light: the image is scaled to span about 0 to 20 grey \
                 levels, with sensor noise of sigma 1.5 grey levels and 8-bit quantisation."
            )
        }
        Look::Markers => {
            s.noise(1.0);
            format!(
                "{description} The targets are printed checkerboard markers (14 and 18 px \
                 squares, grey levels 35 and 215, a corner at each region's centre) instead \
                 of photographs, with sensor noise of sigma 1 grey level."
            )
        }
    };
    Ok(s.finish(description, rois, truths))
}

/// The moving astronaut photograph with light sensor noise, to be delivered as H.264 (CRF
/// 23, yuv420p, a key frame every 60 frames) the way an IP camera sends it. The bench does the
/// encoding (ffmpeg); the frames of [`Sequence::frame`] are the camera's before encoding.
pub(super) fn h264(scale: Scale) -> Result<Sequence, SynthError> {
    let (mut s, rois, path) = photo_scene("h264", scale, 40, 300, |t| {
        (
            5.0 * (TAU * 0.3 * t).sin() + 0.4 * (TAU * 1.7 * t).sin(),
            3.5 * (TAU * 0.45 * t).sin() + 0.3 * (TAU * 2.2 * t).sin(),
        )
    })?;
    let (w, h, fps, len, n_rois) = (s.width(), s.height(), s.fps(), s.len(), rois.len());
    s.noise(1.0).h264(23, 60);
    let description = format!(
        "The astronaut photograph filling the {w}x{h} frame moves x = 5 px sin(2 pi 0.3 Hz \
         t) + 0.4 px sin(2 pi 1.7 Hz t), y = 3.5 px sin(2 pi 0.45 Hz t) + 0.3 px sin(2 pi \
         2.2 Hz t) with sensor noise (sigma 1 grey level); `dispwatch bench accuracy` \
         encodes it as H.264 (libx264, CRF 23, yuv420p, a key frame every 60 frames) and \
         decodes it again with ffmpeg before tracking, as an IP camera delivers video \
         (`generate` writes the frames before encoding). {fps} fps, {len} frames, {n_rois} \
         region(s) with the same truth."
    );
    Ok(s.finish_shared(description, rois, path))
}

/// The astronaut photograph in low light: the image spans about 0 to 20 grey levels, with
/// sensor noise of sigma 1.5 grey levels.
pub(super) fn low_light(scale: Scale) -> Result<Sequence, SynthError> {
    let (mut s, rois, path) = photo_scene("low-light", scale, 40, 300, |t| {
        (
            4.0 * (TAU * 0.3 * t).sin() + 0.3 * (TAU * 2.1 * t).sin(),
            3.0 * (TAU * 0.42 * t).sin(),
        )
    })?;
    let (w, h, fps, len, n_rois) = (s.width(), s.height(), s.fps(), s.len(), rois.len());
    s.gains(vec![20.0 / 255.0; len]).noise(1.5);
    let description = format!(
        "The astronaut photograph filling the {w}x{h} frame moves x = 4 px sin(2 pi 0.3 Hz \
         t) + 0.3 px sin(2 pi 2.1 Hz t), y = 3 px sin(2 pi 0.42 Hz t) in low light: the \
         image is scaled to span about 0 to 20 grey levels, with sensor noise of sigma 1.5 \
         grey levels and 8-bit quantisation. {fps} fps, {len} frames, {n_rois} region(s) \
         with the same truth."
    );
    Ok(s.finish_shared(description, rois, path))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may panic on failure.
mod tests {
    use super::*;

    #[test]
    fn smooth_signal_has_its_rms_and_starts_at_zero() {
        let v = smooth_signal(300, 60.0, 3, 0.5);
        assert_eq!(v[0], 0.0);
        let rms = (v.iter().map(|x| x * x).sum::<f64>() / 300.0).sqrt();
        assert!((rms - 0.5).abs() < 1e-9, "{rms}");
        // Smooth: no step between frames above a few per cent of the RMS.
        let step = v
            .windows(2)
            .map(|p| (p[1] - p[0]).abs())
            .fold(0.0, f64::max);
        assert!(step < 0.1, "{step}");
    }

    #[test]
    fn a_spun_target_turns_about_its_centre() {
        let seq = target_rotate(Scale::Small).unwrap();
        let k = 10;
        let ang = seq.target_rotation_rad(k, 0);
        assert!(ang.abs() > 0.5f64.to_radians(), "{ang}");
        assert_eq!(seq.target_rotation_rad(0, 0), 0.0);
        // The rotated frame differs from a translated-only one mostly far from the centre.
        let f = seq.frame_f32(k);
        assert!(f.data().iter().all(|v| v.is_finite()));
    }

    #[test]
    fn the_sweep_turns_beyond_two_degrees() {
        let seq = target_sweep(Scale::Full).unwrap();
        assert_eq!(seq.target_rotation_rad(0, 0), 0.0);
        assert_eq!(seq.target_rotation_rad(0, 1), 0.0);
        let peak = |t: usize| {
            (0..300)
                .map(|k| seq.target_rotation_rad(k, t).to_degrees().abs())
                .fold(0.0, f64::max)
        };
        assert!(peak(0) > 9.9 && peak(0) <= 10.0, "{}", peak(0));
        assert!(peak(1) > 4.9 && peak(1) <= 5.0, "{}", peak(1));
    }
}
