//! A generated scene: the demo source, so the daemon runs with no camera and no files.
//!
//! Textured targets sit at the configured regions and move with a sine; the reference region
//! is textured but fixed to the scene; optional shake moves everything (the reference then
//! carries the camera's motion), optional noise is added everywhere.
//!
//! Cost is kept flat in the frame size: the background is rendered once and copied at an
//! integer offset per frame (tracking never looks at it), and only the target and reference
//! windows are resampled at sub-pixel offsets, by a separable 4-tap Keys cubic whose weights
//! are the same for every pixel of a window (the shift is uniform). Noise comes from a
//! precomputed table read at a random offset.

use std::f64::consts::TAU;
use std::sync::Arc;
use std::time::Duration;

use super::settings::SyntheticConfig;
use super::source::{CapturedFrame, FrameSource, SourceError, SourceInfo};
use crate::track::rng::SplitMix64;
use crate::track::{Frame, Roi};

/// Length of the noise table (prime, so its period does not line up with rows).
const NOISE_LEN: usize = 65_521;

/// A rendered scene; [`SyntheticScene::render`] is deterministic in the frame index.
pub struct SyntheticScene {
    width: usize,
    height: usize,
    fps: f64,
    amplitude_px: f64,
    frequency_hz: f64,
    second_amplitude_px: f64,
    second_frequency_hz: f64,
    direction: (f64, f64),
    phase_step_rad: f64,
    shake_px: f64,
    bg: Vec<u8>,
    bg_w: usize,
    bg_margin: usize,
    patches: Vec<Patch>,
    targets: usize,
    noise: Vec<i16>,
    seed: u64,
    tmp: Vec<f32>,
}

struct Patch {
    roi: Roi,
    margin: usize,
    tex: Vec<f32>,
    tex_w: usize,
}

impl SyntheticScene {
    /// Builds the textures. `targets` and `reference` must fit in the frame (the config checks
    /// it); regions are clipped to the frame otherwise. `scale` (mm/px) converts
    /// `amplitude_mm`.
    pub fn new(
        cfg: &SyntheticConfig,
        targets: &[Roi],
        reference: Option<Roi>,
        scale: Option<(f64, f64)>,
    ) -> Self {
        let (width, height) = (cfg.width_px.max(1) as usize, cfg.height_px.max(1) as usize);
        let theta = cfg.direction_deg.to_radians();
        let direction = (theta.cos(), theta.sin());
        let amplitude_px = match (cfg.amplitude_mm, scale) {
            (Some(mm), Some((sx, sy))) => {
                mm / (sx * direction.0).hypot(sy * direction.1).max(1e-12)
            }
            _ => cfg.amplitude_px,
        };
        let bg_margin = cfg.shake_px.abs().ceil() as usize + 1;
        let bg_w = width + 2 * bg_margin;
        let bg_h = height + 2 * bg_margin;
        let bg = value_noise(bg_w, bg_h, &[(48.0, 1.0), (24.0, 0.5)], cfg.seed)
            .into_iter()
            .map(|v| (70.0 + 100.0 * v) as u8)
            .collect();
        // A target moves by A (sin(wt + phase) - sin(phase)), up to 2A, plus the shake.
        let motion_margin = (2.0 * (amplitude_px.abs() + cfg.second_amplitude_px.abs())
            + cfg.shake_px.abs())
        .ceil() as usize
            + 3;
        let clip = |r: Roi| Roi {
            x: r.x.min(width as u32 - 1),
            y: r.y.min(height as u32 - 1),
            w: r.w.min(width as u32 - r.x.min(width as u32 - 1)).max(1),
            h: r.h.min(height as u32 - r.y.min(height as u32 - 1)).max(1),
        };
        let patches = targets
            .iter()
            .copied()
            .chain(reference)
            .enumerate()
            .map(|(i, r)| {
                let roi = clip(r);
                let margin = motion_margin;
                let tex_w = roi.w as usize + 2 * margin;
                let tex_h = roi.h as usize + 2 * margin;
                let tex = value_noise(
                    tex_w,
                    tex_h,
                    &[(16.0, 1.0), (8.0, 0.6), (4.0, 0.3)],
                    cfg.seed.wrapping_add(1000 + i as u64),
                )
                .into_iter()
                .map(|v| 30.0 + 195.0 * v)
                .collect();
                Patch {
                    roi,
                    margin,
                    tex,
                    tex_w,
                }
            })
            .collect();
        let noise = if cfg.noise_sigma > 0.0 {
            let mut g = SplitMix64::new(cfg.seed ^ 0x9e37_79b9_7f4a_7c15);
            (0..NOISE_LEN)
                .map(|_| {
                    // Irwin–Hall: the sum of 12 uniforms minus 6 is close to N(0, 1).
                    let z: f64 = (0..12).map(|_| g.next_f64()).sum::<f64>() - 6.0;
                    (z * cfg.noise_sigma).round() as i16
                })
                .collect()
        } else {
            Vec::new()
        };
        Self {
            width,
            height,
            fps: cfg.fps,
            amplitude_px,
            frequency_hz: cfg.frequency_hz,
            second_amplitude_px: cfg.second_amplitude_px,
            second_frequency_hz: cfg.second_frequency_hz,
            direction,
            phase_step_rad: cfg.phase_step_deg.to_radians(),
            shake_px: cfg.shake_px,
            bg,
            bg_w,
            bg_margin,
            patches,
            targets: targets.len(),
            noise,
            seed: cfg.seed,
            tmp: Vec::new(),
        }
    }

    /// Frame size `(width, height)`, px.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Frame rate, frames/s.
    pub fn fps(&self) -> f64 {
        self.fps
    }

    /// Target `i`'s own motion at time `t_s`, px: zero at `t = 0`.
    pub fn motion_px(&self, i: usize, t_s: f64) -> (f64, f64) {
        let phase = i as f64 * self.phase_step_rad;
        let mut s =
            self.amplitude_px * ((TAU * self.frequency_hz * t_s + phase).sin() - phase.sin());
        if self.second_frequency_hz > 0.0 && self.second_amplitude_px != 0.0 {
            s += self.second_amplitude_px
                * ((TAU * self.second_frequency_hz * t_s + phase).sin() - phase.sin());
        }
        (s * self.direction.0, s * self.direction.1)
    }

    /// Whole-frame shake at time `t_s`, px: zero at `t = 0`. Two incommensurate sines per
    /// axis, so it looks irregular but is repeatable.
    pub fn shake_at(&self, t_s: f64) -> (f64, f64) {
        if self.shake_px == 0.0 {
            return (0.0, 0.0);
        }
        let f = |a: f64, b: f64, p: f64| {
            0.6 * (TAU * a * t_s + p).sin() + 0.4 * (TAU * b * t_s + 2.0 * p).sin()
                - 0.6 * p.sin()
                - 0.4 * (2.0 * p).sin()
        };
        (
            0.5 * self.shake_px * f(3.7, 11.3, 0.3),
            0.5 * self.shake_px * f(5.1, 8.9, 1.1),
        )
    }

    /// Renders frame `index` (time `index / fps`).
    pub fn render(&mut self, index: u64) -> Frame {
        self.render_at(index, index as f64 / self.fps)
    }

    /// Renders frame `index` with the scene at time `t_s` (the noise follows `index`): a
    /// warped time makes the targets' frequency vary (`synth::modal_shift`).
    pub fn render_at(&mut self, index: u64, t_s: f64) -> Frame {
        let t = t_s;
        let (w, h) = (self.width, self.height);
        let shake = self.shake_at(t);
        let mut data = vec![0u8; w * h];
        // Background: integer shift only; it is never tracked.
        let ox = (self.bg_margin as f64 - shake.0.round()) as usize;
        let oy = (self.bg_margin as f64 - shake.1.round()) as usize;
        for (y, row) in data.chunks_exact_mut(w).enumerate() {
            let src = (y + oy) * self.bg_w + ox;
            row.copy_from_slice(&self.bg[src..src + w]);
        }
        for i in 0..self.patches.len() {
            let m = if i < self.targets {
                self.motion_px(i, t)
            } else {
                (0.0, 0.0)
            };
            let d = (m.0 + shake.0, m.1 + shake.1);
            render_patch(&self.patches[i], d, &mut self.tmp, &mut data, w);
        }
        if !self.noise.is_empty() {
            let mut g = SplitMix64::new(self.seed ^ index.wrapping_mul(0x2545_f491_4f6c_dd1d));
            let mut off = (g.next_u64() % NOISE_LEN as u64) as usize;
            for chunk in data.chunks_mut(NOISE_LEN) {
                let mut k = off;
                for p in chunk.iter_mut() {
                    *p = (*p as i16 + self.noise[k]).clamp(0, 255) as u8;
                    k += 1;
                    if k == NOISE_LEN {
                        k = 0;
                    }
                }
                off = k;
            }
        }
        // The buffer length is w * h by construction and both sides are >= 1.
        Frame::from_u8(w, h, data).unwrap_or_else(|_| Frame::from_f32_u8(&Default::default()))
    }
}

/// Keys cubic (a = -0.5) weights of the taps at -1, 0, +1, +2 for fraction `t` in [0, 1).
fn keys_weights(t: f64) -> [f32; 4] {
    let (t2, t3) = (t * t, t * t * t);
    [
        (-0.5 * t3 + t2 - 0.5 * t) as f32,
        (1.5 * t3 - 2.5 * t2 + 1.0) as f32,
        (-1.5 * t3 + 2.0 * t2 + 0.5 * t) as f32,
        (0.5 * t3 - 0.5 * t2) as f32,
    ]
}

/// Writes `tex(x + margin - dx, y + margin - dy)` into the patch's window of `out`.
fn render_patch(p: &Patch, d: (f64, f64), tmp: &mut Vec<f32>, out: &mut [u8], out_w: usize) {
    let (w, h) = (p.roi.w as usize, p.roi.h as usize);
    let m = p.margin as f64;
    // |d| < margin - 2 by construction of the margin, so every tap index is inside `tex`.
    let ux = (m - d.0).clamp(1.0, 2.0 * m - 2.0);
    let uy = (m - d.1).clamp(1.0, 2.0 * m - 2.0);
    let (ix, iy) = (ux.floor() as usize, uy.floor() as usize);
    let wx = keys_weights(ux - ux.floor());
    let wy = keys_weights(uy - uy.floor());
    tmp.resize(w * (h + 3), 0.0);
    for r in 0..h + 3 {
        let src = &p.tex[(iy - 1 + r) * p.tex_w + ix - 1..];
        let dst = &mut tmp[r * w..(r + 1) * w];
        for (x, o) in dst.iter_mut().enumerate() {
            *o = wx[0] * src[x] + wx[1] * src[x + 1] + wx[2] * src[x + 2] + wx[3] * src[x + 3];
        }
    }
    for y in 0..h {
        let row = &mut out[(p.roi.y as usize + y) * out_w + p.roi.x as usize..][..w];
        let (a, b, c, e) = (
            &tmp[y * w..],
            &tmp[(y + 1) * w..],
            &tmp[(y + 2) * w..],
            &tmp[(y + 3) * w..],
        );
        for (x, o) in row.iter_mut().enumerate() {
            let v = wy[0] * a[x] + wy[1] * b[x] + wy[2] * c[x] + wy[3] * e[x];
            *o = v.round().clamp(0.0, 255.0) as u8;
        }
    }
}

/// The value of lattice point `(ix, iy)`: the first draw of its own stream.
fn lattice(ix: i64, iy: i64, seed: u64) -> f32 {
    let s = seed ^ (ix as u64).wrapping_mul(0x517c_c1b7_2722_0a95) ^ (iy as u64) << 32;
    SplitMix64::new(s).next_f64() as f32
}

/// Smooth value noise in [0, 1]: octaves of `(cell_px, weight)`, smoothstep-interpolated.
fn value_noise(w: usize, h: usize, octaves: &[(f32, f32)], seed: u64) -> Vec<f32> {
    let mut out = vec![0f32; w * h];
    for (o, &(cell, weight)) in octaves.iter().enumerate() {
        let seed = seed.wrapping_add(o as u64 * 7919);
        for y in 0..h {
            let fy = y as f32 / cell;
            let iy = fy.floor();
            let ty = fy - iy;
            let sy = ty * ty * (3.0 - 2.0 * ty);
            for x in 0..w {
                let fx = x as f32 / cell;
                let ix = fx.floor();
                let tx = fx - ix;
                let sx = tx * tx * (3.0 - 2.0 * tx);
                let (ix, iy) = (ix as i64, iy as i64);
                let a = lattice(ix, iy, seed);
                let b = lattice(ix + 1, iy, seed);
                let c = lattice(ix, iy + 1, seed);
                let d = lattice(ix + 1, iy + 1, seed);
                let v = a + (b - a) * sx + (c - a) * sy + (a - b - c + d) * sx * sy;
                out[y * w + x] += weight * v;
            }
        }
    }
    let (lo, hi) = out
        .iter()
        .fold((f32::MAX, f32::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    let span = (hi - lo).max(1e-6);
    for v in &mut out {
        *v = (*v - lo) / span;
    }
    out
}

/// The synthetic scene as a [`FrameSource`]: never ends, time is `index / fps`.
pub struct SyntheticSource {
    cfg: SyntheticConfig,
    targets: Vec<Roi>,
    reference: Option<Roi>,
    scale: Option<(f64, f64)>,
    scene: Option<SyntheticScene>,
    index: u64,
}

impl SyntheticSource {
    /// The scene is built on the first `open` (textures take a moment at large sizes).
    pub fn new(
        cfg: &SyntheticConfig,
        targets: &[Roi],
        reference: Option<Roi>,
        scale: Option<(f64, f64)>,
    ) -> Self {
        Self {
            cfg: cfg.clone(),
            targets: targets.to_vec(),
            reference,
            scale,
            scene: None,
            index: 0,
        }
    }
}

impl FrameSource for SyntheticSource {
    fn describe(&self) -> String {
        format!(
            "synthetic {}x{} @ {} fps",
            self.cfg.width_px, self.cfg.height_px, self.cfg.fps
        )
    }

    fn report(&self) -> super::source::SourceReport {
        super::source::SourceReport {
            clock: Some("frame-index"),
            ..Default::default()
        }
    }

    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        if self.scene.is_none() {
            self.scene = Some(SyntheticScene::new(
                &self.cfg,
                &self.targets,
                self.reference,
                self.scale,
            ));
        }
        Ok(SourceInfo {
            width: self.cfg.width_px as usize,
            height: self.cfg.height_px as usize,
            fps: Some(self.cfg.fps),
            pace: self.cfg.pace,
            coding: super::source::Coding::Raw,
        })
    }

    fn next_frame(&mut self, _timeout: Duration) -> Result<Option<CapturedFrame>, SourceError> {
        let scene = self.scene.as_mut().ok_or_else(|| SourceError::Read {
            what: "synthetic scene".into(),
            reason: "not opened".into(),
        })?;
        let frame = scene.render(self.index);
        let source_time_s = self.index as f64 / scene.fps();
        self.index += 1;
        Ok(Some(CapturedFrame {
            frame: Arc::new(frame),
            source_time_s,
        }))
    }

    fn close(&mut self) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> SyntheticConfig {
        SyntheticConfig {
            width_px: 160,
            height_px: 120,
            fps: 10.0,
            amplitude_px: 3.0,
            frequency_hz: 1.0,
            direction_deg: 0.0,
            phase_step_deg: 90.0,
            ..Default::default()
        }
    }

    const T: Roi = Roi {
        x: 20,
        y: 20,
        w: 40,
        h: 40,
    };
    const R: Roi = Roi {
        x: 100,
        y: 60,
        w: 40,
        h: 40,
    };

    #[test]
    fn motion_starts_at_zero_and_follows_the_sine() {
        let s = SyntheticScene::new(&cfg(), &[T, T], None, None);
        assert_eq!(s.motion_px(0, 0.0), (0.0, 0.0));
        assert!(s.motion_px(1, 0.0).0.abs() < 1e-12);
        let (dx, dy) = s.motion_px(0, 0.25);
        assert!((dx - 3.0).abs() < 1e-9 && dy.abs() < 1e-9);
    }

    #[test]
    fn amplitude_mm_uses_the_scale() {
        let c = SyntheticConfig {
            amplitude_mm: Some(1.0),
            ..cfg()
        };
        let s = SyntheticScene::new(&c, &[T], None, Some((0.5, 0.25)));
        assert!((s.motion_px(0, 0.25).0 - 2.0).abs() < 1e-9);
    }

    /// A whole-pixel shift of the scene moves the target window's content by exactly that
    /// shift (Keys weights are [0, 1, 0, 0] at fraction 0), and the reference does not move.
    #[test]
    fn integer_motion_shifts_the_window_exactly() {
        let mut s = SyntheticScene::new(&cfg(), &[T], Some(R), None);
        let f0 = s.render(0);
        // t = 0.25 s is frame 2.5 at 10 fps; render at 20 fps index 5 instead.
        s.fps = 20.0;
        let f1 = s.render(5);
        let (dx, _) = s.motion_px(0, 0.25);
        assert!((dx - 3.0).abs() < 1e-9);
        for y in T.y as usize..(T.y + T.h) as usize {
            for x in (T.x as usize + 3)..(T.x + T.w) as usize {
                assert_eq!(f1.get(x, y), f0.get(x - 3, y), "({x},{y})");
            }
        }
        for y in R.y as usize..(R.y + R.h) as usize {
            for x in R.x as usize..(R.x + R.w) as usize {
                assert_eq!(f1.get(x, y), f0.get(x, y));
            }
        }
    }

    #[test]
    fn rendering_is_deterministic_and_noise_changes_pixels() {
        let mut a = SyntheticScene::new(&cfg(), &[T], None, None);
        let mut b = SyntheticScene::new(&cfg(), &[T], None, None);
        assert_eq!(a.render(7), b.render(7));
        let noisy = SyntheticConfig {
            noise_sigma: 3.0,
            ..cfg()
        };
        let mut n = SyntheticScene::new(&noisy, &[T], None, None);
        let (f, g) = (a.render(3), n.render(3));
        let differ = (0..120)
            .flat_map(|y| (0..160).map(move |x| (x, y)))
            .filter(|&(x, y)| f.get(x, y) != g.get(x, y))
            .count();
        assert!(differ > 160 * 120 / 2, "{differ}");
        assert!(!f.is_constant());
    }

    #[test]
    fn shake_moves_the_reference_too() {
        let c = SyntheticConfig {
            shake_px: 2.0,
            amplitude_px: 0.0,
            ..cfg()
        };
        let s = SyntheticScene::new(&c, &[T], Some(R), None);
        assert_eq!(s.shake_at(0.0), (0.0, 0.0));
        let moved = (1..20).any(|i| {
            let (x, y) = s.shake_at(i as f64 / 10.0);
            x.abs() > 0.1 || y.abs() > 0.1
        });
        assert!(moved);
    }

    #[test]
    fn source_counts_time_from_zero() {
        let mut src = SyntheticSource::new(&cfg(), &[T], None, None);
        let info = src.open().unwrap();
        assert_eq!((info.width, info.height), (160, 120));
        let a = src.next_frame(Duration::from_secs(1)).unwrap().unwrap();
        let b = src.next_frame(Duration::from_secs(1)).unwrap().unwrap();
        assert_eq!(a.source_time_s, 0.0);
        assert!((b.source_time_s - 0.1).abs() < 1e-12);
    }
}
