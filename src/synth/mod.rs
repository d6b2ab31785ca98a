//! Synthetic test sequences with exactly known motion.
//!
//! Pure and deterministic: no files (the photographs are embedded), no clock, no global state.
//! Textures ([`texture`]) are shifted by exact band-limited sub-pixel amounts with the Fourier
//! shift theorem ([`spectrum`]), composited as layers with feathered masks ([`scene`]),
//! optionally scaled by a brightness gain and given Gaussian noise, then quantised. Each named
//! sequence ([`names`], [`build`]) carries its target regions and the exact truth displacement
//! of every target at every frame ([`Sequence`]). The sequences are recipes (`catalog`, one
//! file a theme) written in a small scene vocabulary (`recipe`: a photo scene, a moving or
//! still background, objects, occluders, shake, light, noise, JPEG); `frame_hashes` keeps
//! every Small sequence bit for bit.
//!
//! ```
//! use dispwatch::synth::{build, Scale};
//! let seq = build("patch-0.5", Scale::Small).unwrap();
//! let frame = seq.frame(1);
//! assert_eq!((frame.width(), frame.height()), (seq.width(), seq.height()));
//! assert_eq!(seq.truth(1, 0), (0.5, 0.5));
//! ```

mod catalog;
mod frame_hashes;
pub mod modal;
pub mod modal_shift;
mod recipe;
/// The PRNG, kept in `track` (the lowest layer) so that every generator shares it.
pub use crate::track::rng;
pub mod scene;
mod sequence;
pub mod spectrum;
pub mod texture;

pub use sequence::{BitDepth, Sequence, ShadowEdge, H264};

/// How large a sequence is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Scale {
    /// Tiny and fast (about 128x128 px, 2-60 frames) for unit tests: builds and renders all
    /// frames in well under a second in a debug build.
    Small,
    /// The benchmark size (about 320x240 px, up to 600 frames).
    Full,
}

impl std::str::FromStr for Scale {
    type Err = String;
    /// Parses `small` or `full` (any case).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "small" => Ok(Scale::Small),
            "full" => Ok(Scale::Full),
            _ => Err(format!("scale '{s}' must be 'small' or 'full'")),
        }
    }
}

/// What can go wrong building a synthetic sequence.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum SynthError {
    #[error("unknown synthetic sequence '{name}'; known: {known}")]
    UnknownSequence { name: String, known: String },
    #[error("embedded asset {name} cannot be decoded: {reason}")]
    Asset { name: &'static str, reason: String },
    #[error(
        "crop {width}x{height} at ({x0}, {y0}) does not fit in the {src_width}x{src_height} image"
    )]
    CropOutside {
        x0: usize,
        y0: usize,
        width: usize,
        height: usize,
        src_width: usize,
        src_height: usize,
    },
    #[error("synthetic sequence '{name}' is inconsistent: {reason}")]
    BadSequence { name: String, reason: String },
}

/// The names [`build`] accepts, in catalogue order.
pub fn names() -> &'static [&'static str] {
    const NAMES: [&str; catalog::CATALOGUE.len()] = {
        let mut out = [""; catalog::CATALOGUE.len()];
        let mut i = 0;
        while i < out.len() {
            out[i] = catalog::CATALOGUE[i].0;
            i += 1;
        }
        out
    };
    &NAMES
}

/// Builds the named sequence at `scale`. Textures and spectra are prepared here; frames are
/// rendered on demand by [`Sequence::frame`].
///
/// Errors on an unknown name (the message lists the known names).
pub fn build(name: &str, scale: Scale) -> Result<Sequence, SynthError> {
    let builder = catalog::CATALOGUE
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, b)| *b)
        .ok_or_else(|| SynthError::UnknownSequence {
            name: name.to_string(),
            known: names().join(", "),
        })?;
    let seq = builder(scale)?;
    catalog::check(&seq)?;
    Ok(seq)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may panic on failure.
mod tests {
    use super::*;
    use crate::track::FramePixels;

    fn all_small() -> Vec<Sequence> {
        names()
            .iter()
            .map(|n| build(n, Scale::Small).unwrap())
            .collect()
    }

    #[test]
    fn required_names_are_present_and_unknown_is_an_error() {
        for n in [
            "patch-0.5",
            "patch-20",
            "mts-sine",
            "mts-sine-noise",
            "free-fall",
            "sine-brightness",
            "bricks-sine",
            "photo-sine",
            "shake",
            "occlusion",
            "fast-jumps",
        ] {
            assert!(names().contains(&n), "{n} missing");
        }
        let err = build("nope", Scale::Small).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("nope") && msg.contains("mts-sine"), "{msg}");
    }

    #[test]
    fn every_sequence_builds_small_with_sane_rois_and_zero_start() {
        for s in all_small() {
            assert!(
                !s.is_empty() && s.len() <= 60,
                "{}: {} frames",
                s.name(),
                s.len()
            );
            assert!(
                s.width() * s.height() <= 128 * 512 && s.height() <= 512,
                "{}",
                s.name()
            );
            assert!(s.fps() > 0.0 && !s.description().is_empty());
            assert!(!s.rois().is_empty());
            for (t, roi) in s.rois().iter().enumerate() {
                assert!(roi.fits(s.width(), s.height()), "{}: {roi}", s.name());
                assert!(roi.w >= 32 && roi.h >= 32, "{}: {roi} too small", s.name());
                assert_eq!(s.truth(0, t), (0.0, 0.0), "{}", s.name());
            }
            if let Some(r) = s.reference_roi() {
                assert!(r.fits(s.width(), s.height()));
            }
            let f = s.frame(s.len() - 1);
            assert_eq!((f.width(), f.height()), (s.width(), s.height()));
            assert!(!f.is_constant(), "{}: blank frame", s.name());
        }
    }

    #[test]
    fn frames_are_deterministic() {
        for name in ["mts-sine-noise", "shake", "free-fall"] {
            let a = build(name, Scale::Small).unwrap();
            let b = build(name, Scale::Small).unwrap();
            let k = a.len() / 2;
            assert_eq!(a.frame(k), a.frame(k), "{name}");
            assert_eq!(a.frame(k), b.frame(k), "{name}");
            assert_ne!(a.frame(k), a.frame(k + 1), "{name}");
        }
    }

    /// Mean absolute difference between a region of frame `k` and the same region of frame 0
    /// moved by `(dx, dy)` whole pixels.
    fn region_mismatch(s: &Sequence, k: usize, dx: i64, dy: i64) -> f64 {
        let (f0, fk) = (s.frame_f32(0), s.frame_f32(k));
        let roi = s.rois()[0];
        let mut sum = 0.0;
        for y in roi.y as i64..(roi.y + roi.h) as i64 {
            for x in roi.x as i64..(roi.x + roi.w) as i64 {
                let a = f0.get(x as usize, y as usize) as f64;
                let b = fk.get((x + dx) as usize, (y + dy) as usize) as f64;
                sum += (a - b).abs();
            }
        }
        sum / (roi.w * roi.h) as f64
    }

    #[test]
    fn content_moves_by_the_truth() {
        // patch-20 moves by whole pixels: frame 1 at +20 equals frame 0 (before quantisation).
        let s = build("patch-20", Scale::Small).unwrap();
        assert!(region_mismatch(&s, 1, 20, 20) < 1e-3);
        assert!(region_mismatch(&s, 1, 0, 0) > 10.0);
        // The falling object lands where the truth says, up to the sub-pixel part.
        let s = build("free-fall", Scale::Small).unwrap();
        let k = s.len() - 1;
        let (tx, ty) = s.truth(k, 0);
        assert!(ty - s.truth(k - 1, 0).1 > 100.0, "last step under 100 px");
        let at_truth = region_mismatch(&s, k, tx.round() as i64, ty.round() as i64);
        let off_by_two = region_mismatch(&s, k, tx.round() as i64, ty.round() as i64 + 2);
        assert!(at_truth < 0.5 * off_by_two, "{at_truth} vs {off_by_two}");
    }

    #[test]
    fn half_pixel_patch_moves_towards_plus_x_plus_y() {
        // Frame 1 of patch-0.5 must match frame 0 sampled at (x - 0.5, y - 0.5) (Lanczos-3),
        // far better than frame 0 itself or frame 0 sampled at (x + 0.5, y + 0.5).
        let s = build("patch-0.5", Scale::Small).unwrap();
        let (f0, f1) = (s.frame_f32(0), s.frame_f32(1));
        let sinc = |t: f64| {
            if t == 0.0 {
                1.0
            } else {
                let p = std::f64::consts::PI * t;
                p.sin() / p
            }
        };
        // Taps for a sample half a pixel before (sign -1) or after (+1) pixel 0.
        let taps = |sign: f64| -> Vec<(i64, f64)> {
            (-3i64..=3)
                .map(|i| {
                    let t = sign * 0.5 - i as f64;
                    (
                        i,
                        if t.abs() < 3.0 {
                            sinc(t) * sinc(t / 3.0)
                        } else {
                            0.0
                        },
                    )
                })
                .collect()
        };
        let roi = s.rois()[0];
        let mismatch = |sign: f64| {
            let tp = taps(sign);
            let norm: f64 = tp.iter().map(|t| t.1).sum();
            let mut sum = 0.0;
            for y in roi.y as i64..(roi.y + roi.h) as i64 {
                for x in roi.x as i64..(roi.x + roi.w) as i64 {
                    let mut v = 0.0;
                    for &(j, wy) in &tp {
                        for &(i, wx) in &tp {
                            v += wx * wy * f0.get((x + i) as usize, (y + j) as usize) as f64;
                        }
                    }
                    sum += (v / (norm * norm) - f1.get(x as usize, y as usize) as f64).abs();
                }
            }
            sum / (roi.w * roi.h) as f64
        };
        let unshifted = region_mismatch(&s, 1, 0, 0);
        let right = mismatch(-1.0);
        let wrong = mismatch(1.0);
        assert!(right < 0.05 * unshifted, "{right} vs unshifted {unshifted}");
        assert!(right < 0.05 * wrong, "{right} vs wrong direction {wrong}");
    }

    /// Mean absolute difference, over the inner part of target `t`'s region in frame `k`,
    /// between frame `k` and frame 0 resampled (Lanczos-3) at the point moved back by
    /// `(dx, dy)`.
    fn resampled_mismatch(s: &Sequence, k: usize, t: usize, dx: f64, dy: f64) -> f64 {
        let (f0, fk) = (s.frame_f32(0), s.frame_f32(k));
        let lanczos = sequence::lanczos3;
        let sample = |x: f64, y: f64| {
            let (ix, iy) = (x.floor() as i64, y.floor() as i64);
            let (mut v, mut wsum) = (0.0, 0.0);
            for j in iy - 2..=iy + 3 {
                let wy = lanczos(y - j as f64);
                for i in ix - 2..=ix + 3 {
                    let w = wy * lanczos(x - i as f64);
                    v += w * f0.get(i as usize, j as usize) as f64;
                    wsum += w;
                }
            }
            v / wsum
        };
        let roi = s.rois()[t];
        let (x0, y0) = (
            (roi.x as f64 + dx).round() as i64,
            (roi.y as f64 + dy).round() as i64,
        );
        let inset = 4;
        let (mut sum, mut n) = (0.0, 0);
        for y in y0 + inset..y0 + roi.h as i64 - inset {
            for x in x0 + inset..x0 + roi.w as i64 - inset {
                let want = sample(x as f64 - dx, y as f64 - dy);
                sum += (fk.get(x as usize, y as usize) as f64 - want).abs();
                n += 1;
            }
        }
        sum / n as f64
    }

    #[test]
    fn targets_move_by_truth_plus_camera_to_a_fraction_of_a_pixel() {
        // For several sequences and frames, the apparent motion of the target in the frame is
        // truth + camera: moving the comparison by a quarter pixel either way is clearly worse.
        for (name, k) in [
            ("photo-sine", 7),
            ("shake", 23),
            ("free-fall", 7),
            ("fast-jumps", 30),
            ("mts-sine", 17),
        ] {
            let s = build(name, Scale::Small).unwrap();
            let (tx, ty) = s.truth(k, 0);
            let (cx, cy) = s.camera_px(k);
            let (dx, dy) = (tx + cx, ty + cy);
            let at = resampled_mismatch(&s, k, 0, dx, dy);
            for (ex, ey) in [(0.25, 0.0), (0.0, 0.25)] {
                let plus = resampled_mismatch(&s, k, 0, dx + ex, dy + ey);
                let minus = resampled_mismatch(&s, k, 0, dx - ex, dy - ey);
                let worse = plus.min(minus);
                assert!(
                    at < 0.65 * worse,
                    "{name} frame {k}: {at:.3} at truth vs {worse:.3} a quarter px off"
                );
                // Symmetric around the truth: a bias of even 0.05 px would tilt it.
                assert!(
                    (plus - minus).abs() < 0.25 * (worse - at),
                    "{name} frame {k}: asymmetric {minus:.3} / {plus:.3} around ({ex}, {ey})"
                );
            }
            assert!(at < 1.5, "{name} frame {k}: mismatch {at:.3} at truth");
        }
    }

    #[test]
    fn scale_parses_and_frames_iterates() {
        assert_eq!("Small".parse::<Scale>(), Ok(Scale::Small));
        assert_eq!("full".parse::<Scale>(), Ok(Scale::Full));
        assert!("huge".parse::<Scale>().unwrap_err().contains("small"));
        let s = build("patch-20", Scale::Small).unwrap();
        let frames: Vec<_> = s.frames().collect();
        assert_eq!(frames.len(), 2);
        assert_eq!(frames[1], s.frame(1));
    }

    #[test]
    fn sequences_can_be_shared_across_threads() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<Sequence>();
    }

    #[test]
    fn brightness_ramp_reaches_plus_and_minus_30_percent() {
        for scale in [Scale::Small, Scale::Full] {
            let s = build("sine-brightness", scale).unwrap();
            let gains: Vec<f64> = (0..s.len()).map(|k| s.gain(k)).collect();
            let hi = gains.iter().copied().fold(f64::MIN, f64::max);
            let lo = gains.iter().copied().fold(f64::MAX, f64::min);
            assert!(
                (hi - 1.3).abs() < 1e-9 && (lo - 0.7).abs() < 1e-9,
                "{lo}..{hi}"
            );
            assert_eq!(gains[0], 1.0);
        }
        // The frame really is brighter, and the speckle does not saturate at +30 %.
        let s = build("sine-brightness", Scale::Small).unwrap();
        let k_hi = (0..s.len())
            .max_by(|&a, &b| s.gain(a).total_cmp(&s.gain(b)))
            .unwrap();
        let mean = |k: usize| {
            let f = s.frame_f32(k);
            f.data().iter().map(|&v| v as f64).sum::<f64>() / f.data().len() as f64
        };
        let ratio = mean(k_hi) / mean(0);
        assert!((ratio - 1.3).abs() < 0.03, "mean ratio {ratio}");
        assert!(s.frame_f32(k_hi).data().iter().all(|&v| v < 255.0));
    }

    #[test]
    fn noise_has_the_stated_sigma() {
        let clean = build("mts-sine", Scale::Small).unwrap();
        assert_eq!(clean.noise_sigma(), 0.0);
        let noisy = build("mts-sine-noise", Scale::Small).unwrap();
        assert_eq!(noisy.noise_sigma(), 2.0);
        let mut quiet = noisy.clone();
        quiet.noise_sigma = 0.0;
        let (c, d) = (noisy.frame_f32(3), quiet.frame_f32(3));
        let var_noise = c
            .data()
            .iter()
            .zip(d.data())
            .map(|(x, y)| ((x - y) as f64).powi(2))
            .sum::<f64>()
            / c.data().len() as f64;
        assert!(
            (var_noise.sqrt() - 2.0).abs() < 0.1,
            "sigma {}",
            var_noise.sqrt()
        );
    }

    #[test]
    fn occlusion_flags_a_few_full_frames_and_more_partial_ones() {
        let s = build("occlusion", Scale::Small).unwrap();
        let full: Vec<usize> = (0..s.len()).filter(|&k| s.occluded(k, 0)).collect();
        let partial = (0..s.len())
            .filter(|&k| {
                let c = s.covered_fraction(k, 0);
                c > 0.05 && c < 0.95
            })
            .count();
        assert!((2..=8).contains(&full.len()), "fully occluded at {full:?}");
        assert!(partial > full.len(), "partial {partial}");
        assert!(!s.occluded(0, 0) && s.covered_fraction(0, 0) == 0.0);
        // While covered the region shows the flat bar.
        let f = s.frame(full[full.len() / 2]);
        let roi = s.rois()[0];
        let (_, ty) = s.truth(full[full.len() / 2], 0);
        let y = (roi.y as f64 + ty).round() as usize + 5;
        let x = roi.x as usize + 5;
        assert!((f.get(x, y) - 60.0).abs() < 1.0);
        // Other sequences never report occlusion.
        let m = build("mts-sine", Scale::Small).unwrap();
        assert!(!m.occluded(10, 0));
    }

    #[test]
    fn shake_moves_the_reference_region_only_with_the_camera() {
        let s = build("shake", Scale::Small).unwrap();
        let r = s.reference_roi().unwrap();
        assert!(r.fits(s.width(), s.height()));
        let moving = (0..s.len())
            .filter(|&k| s.camera_px(k) != (0.0, 0.0))
            .count();
        assert!(moving > s.len() / 2);
    }

    #[test]
    fn u16_sequence_gives_16_bit_frames() {
        let s = build("patch-0.5-u16", Scale::Small).unwrap();
        assert_eq!(s.bit_depth(), BitDepth::U16);
        assert!(matches!(s.frame(0).pixels(), FramePixels::U16(_)));
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may panic on failure.
mod timing {
    use super::*;

    /// Prints build and render times for every sequence at both scales. Ignored by default
    /// (Full takes tens of seconds in a debug build): `cargo test synth::timing -- --ignored
    /// --nocapture`.
    #[test]
    #[ignore]
    fn print_generation_times() {
        for scale in [Scale::Small, Scale::Full] {
            for name in names() {
                let t0 = std::time::Instant::now();
                let s = build(name, scale).unwrap();
                let t1 = std::time::Instant::now();
                for k in 0..s.len() {
                    std::hint::black_box(s.frame(k));
                }
                let t2 = std::time::Instant::now();
                println!(
                    "{scale:?} {name:18} {}x{} {} frames @ {} fps: build {:.3} s, frames {:.3} s",
                    s.width(),
                    s.height(),
                    s.len(),
                    s.fps(),
                    (t1 - t0).as_secs_f64(),
                    (t2 - t1).as_secs_f64()
                );
            }
        }
    }

    /// Writes frames 0, middle and last of every Full sequence as PNG to
    /// `$TMPDIR/dispwatch-synth-preview/` for a look by eye. Ignored by default.
    #[test]
    #[ignore]
    fn write_preview_frames() {
        let dir = std::env::temp_dir().join("dispwatch-synth-preview");
        std::fs::create_dir_all(&dir).unwrap();
        for name in names() {
            let s = build(name, Scale::Full).unwrap();
            for k in [0, s.len() / 2, s.len() - 1] {
                let img = s.frame_f32(k);
                let data: Vec<u8> = img
                    .data()
                    .iter()
                    .map(|&v| v.round().clamp(0.0, 255.0) as u8)
                    .collect();
                let out =
                    image::GrayImage::from_raw(s.width() as u32, s.height() as u32, data).unwrap();
                out.save(dir.join(format!("{name}-{k:03}.png"))).unwrap();
            }
        }
        println!("wrote {}", dir.display());
    }
}
