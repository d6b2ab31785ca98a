//! A moving camera: shake, and shake with roll and zoom, with a reference region on the
//! still background that carries only the camera's motion.

use std::f64::consts::TAU;

use crate::synth::recipe::{
    inset_roi, max_abs, photo, plus, shake_path, speckle, Core, Path, Scene,
};
use crate::synth::sequence::Sequence;
use crate::synth::texture::{self, SpeckleStyle};
use crate::synth::{Scale, SynthError};
use crate::track::Roi;

/// What `shake` and `shake-rotate` share: a 60 fps scene whose fine-speckle target moves
/// x = ax sin(2 pi 0.8 Hz t), y = ay sin(2 pi 1.2 Hz t) while the camera shakes (seeded from
/// the name), with a reference region on the background. Each recipe adds its own background
/// first, then [`Shaken::with_target`] the target over it.
struct Shaken {
    scene: Scene,
    core: Core,
    amp: (f64, f64),
    reference: Roi,
    truth: Path,
    camera: Path,
}

fn shaken(name: &'static str, scale: Scale) -> Shaken {
    let (w, h, len, core, (ax, ay), reference) = match scale {
        Scale::Small => (
            128,
            96,
            60,
            (16, 28, 40, 40),
            (3.0, 8.0),
            Roi {
                x: 84,
                y: 32,
                w: 32,
                h: 32,
            },
        ),
        Scale::Full => (
            320,
            240,
            300,
            (56, 76, 88, 88),
            (6.0, 15.0),
            Roi {
                x: 216,
                y: 88,
                w: 64,
                h: 64,
            },
        ),
    };
    let fps = 60.0;
    let scene = Scene::new(name, w, h, fps, len);
    let truth = scene.path(|t| (ax * (TAU * 0.8 * t).sin(), ay * (TAU * 1.2 * t).sin()));
    let camera = shake_path(len, fps, scene.seed() ^ 2, 3.0);
    Shaken {
        scene,
        core,
        amp: (ax, ay),
        reference,
        truth,
        camera,
    }
}

impl Shaken {
    /// Adds the target (moving with the camera) and the shake; returns the scene, truth and
    /// the largest camera excursion.
    fn with_target(self) -> Result<(Scene, Path, (f64, f64)), SynthError> {
        let mut s = self.scene;
        let obj_path = plus(&self.truth, &self.camera);
        s.object(self.core, obj_path, speckle(s.seed(), SpeckleStyle::FINE))?;
        let shake_max = max_abs(&self.camera);
        s.shaken(self.camera, self.reference);
        Ok((s, self.truth, shake_max))
    }
}

pub(super) fn shake(scale: Scale) -> Result<Sequence, SynthError> {
    let mut sh = shaken("shake", scale);
    let seed = sh.scene.seed();
    let background = speckle(seed ^ 1, SpeckleStyle::COARSE);
    sh.scene
        .moving_background(sh.camera.clone(), 16, background)?;
    let (core, (ax, ay)) = (sh.core, sh.amp);
    let (s, truth, (cmx, cmy)) = sh.with_target()?;
    let (w, h, fps, len) = (s.width(), s.height(), s.fps(), s.len());
    let description = format!(
        "A {}x{} fine-speckle target on a coarse-speckle background moves x = {ax} px \
         sin(2 pi 0.8 Hz t), y = {ay} px sin(2 pi 1.2 Hz t) while the whole image shakes \
         (three random 1.5-6 Hz sines plus white jitter per axis, up to {cmx:.1} px in x and \
         {cmy:.1} px in y). {w}x{h}, {fps} fps, {len} frames. The reference region lies on \
         the static background; truth is the target relative to the background.",
        core.2, core.3
    );
    Ok(s.finish(description, vec![inset_roi(core)], vec![truth]))
}

pub(super) fn shake_rotate(scale: Scale) -> Result<Sequence, SynthError> {
    let mut sh = shaken("shake-rotate", scale);
    let (len, fps, seed) = (sh.scene.len(), sh.scene.fps(), sh.scene.seed());
    // Roll and zoom: the same kind of shake, scaled to peaks of 0.5 degree and 0.3 %.
    let rz = shake_path(len, fps, seed ^ 4, 1.0);
    let (mr, mz) = max_abs(&rz);
    let rot_max = 0.5f64.to_radians();
    let rotation: Vec<f64> = rz.iter().map(|p| p.0 / mr.max(1e-9) * rot_max).collect();
    let zoom: Vec<f64> = rz
        .iter()
        .map(|p| 1.0 + p.1 / mz.max(1e-9) * 0.003)
        .collect();
    let bricks = texture::brick_photo()?;
    sh.scene
        .moving_background(sh.camera.clone(), 16, photo(&bricks, (256, 256)))?;
    let (core, (ax, ay)) = (sh.core, sh.amp);
    let (mut s, truth, (cmx, cmy)) = sh.with_target()?;
    s.roll_zoom(rotation, zoom);
    let (w, h) = (s.width(), s.height());
    let description = format!(
        "A {}x{} fine-speckle target on the brick photograph moves x = {ax} px sin(2 pi \
         0.8 Hz t), y = {ay} px sin(2 pi 1.2 Hz t) while the camera shakes (up to \
         {cmx:.1} px in x, {cmy:.1} px in y), rolls up to 0.5 degree and zooms by up to \
         0.3 % about the frame centre (random 1.5-6 Hz sines plus jitter). {w}x{h}, {fps} \
         fps, {len} frames. The reference region lies on the static background, far from \
         the target; truth is the target's own translation in the scene.",
        core.2, core.3
    );
    Ok(s.finish(description, vec![inset_roi(core)], vec![truth]))
}
