//! A target region too dark or bare to set up is set aside ([`Untextured::Lost`]): the other
//! targets are tracked exactly as without it, its samples are lost, and once it has texture it
//! is set up on the next try, its displacement counting from that frame with the camera's
//! motion still removed.
#![allow(clippy::unwrap_used)] // Tests may panic on failure.

use super::{Tracker, Untextured, RETRY_SETUP_FRAMES};
use crate::track::image::ImageF32;
use crate::track::testscene::Texture;
use crate::track::{Doubts, Frame, Roi, Status, TrackError, TrackParams};

const W: usize = 320;
const H: usize = 160;
const A: Roi = Roi {
    x: 28,
    y: 44,
    w: 72,
    h: 72,
};
const B: Roi = Roi {
    x: 150,
    y: 44,
    w: 72,
    h: 72,
};
const REFERENCE: Roi = Roi {
    x: 244,
    y: 44,
    w: 64,
    h: 64,
};
/// The frame from which B's region is lit (flat grey before).
const LIGHT: usize = 100;

struct Scene {
    a: Texture,
    b: Texture,
    background: Texture,
}

fn camera(k: usize) -> (f64, f64) {
    let t = k as f64;
    (1.5 * (0.31 * t).sin(), 1.1 * (0.23 * t + 0.5).sin())
}
fn motion_a(k: usize) -> (f64, f64) {
    let t = k as f64;
    (2.0 * (0.05 * t).sin(), 0.8 * (0.07 * t).sin())
}
fn motion_b(k: usize) -> (f64, f64) {
    let t = k as f64;
    (1.2 * (0.04 * t + 1.0).sin(), 2.5 * (0.06 * t).sin())
}

impl Scene {
    fn new() -> Self {
        Self {
            a: Texture::new(11, 40, 0.8),
            b: Texture::new(12, 40, 0.8),
            background: Texture::new(13, 40, 0.8),
        }
    }

    /// Frame `k`: A and B moved by their own motion and the camera's, the rest by the
    /// camera's; B flat grey before [`LIGHT`].
    fn frame(&self, k: usize, shake: bool) -> Frame {
        let c = if shake { camera(k) } else { (0.0, 0.0) };
        let (a, b) = (motion_a(k), motion_b(k));
        let mut img = ImageF32::new(W, H);
        for y in 0..H {
            for x in 0..W {
                let (xf, yf) = (x as f64 - c.0, y as f64 - c.1);
                let v = if x < 125 {
                    self.a.at(xf - a.0, yf - a.1)
                } else if x < 235 {
                    if k < LIGHT {
                        60.0
                    } else {
                        self.b.at(xf - b.0, yf - b.1)
                    }
                } else {
                    self.background.at(xf, yf)
                };
                img.set(x, y, v as f32);
            }
        }
        Frame::from_f32_u8(&img)
    }
}

fn check(shake: bool) {
    let scene = Scene::new();
    let p = TrackParams::default();
    let refs: Vec<Roi> = if shake { vec![REFERENCE] } else { Vec::new() };
    let f0 = scene.frame(0, shake);
    assert!(matches!(
        Tracker::with_references(&f0, &[A, B], &refs, &p),
        Err(TrackError::NoTexture { roi }) if roi == B
    ));
    let mut both = Tracker::set_up_on(&f0, &[A, B], &refs, &p, Untextured::Lost).unwrap();
    let mut alone = Tracker::with_references(&f0, &[A], &refs, &p).unwrap();
    let aside: Vec<usize> = both.unset_targets().map(|(i, _, _)| i).collect();
    assert_eq!(aside, [1]);
    assert!(both.target(1).is_none() && both.target(0).is_some());
    // B is tried on every 64th frame: the first try after the light is its setup frame.
    let setup = LIGHT.div_ceil(RETRY_SETUP_FRAMES as usize) * RETRY_SETUP_FRAMES as usize;
    let (mut ok, mut off, mut seen) = (0usize, 0usize, 0usize);
    for k in 1..setup + 120 {
        let f = scene.frame(k, shake);
        let out = both.track(&f).unwrap();
        let a = &alone.track(&f).unwrap()[0];
        // A is tracked as if B were not there.
        assert_eq!(
            (out[0].dx_px, out[0].dy_px),
            (a.dx_px, a.dy_px),
            "frame {k}"
        );
        assert_eq!(out[0].status, a.status, "frame {k}");
        let s = &out[1];
        assert_eq!(s.target, 1);
        if k < setup {
            assert_eq!(s.status, Status::Lost, "frame {k}");
            assert_eq!(s.doubts, Doubts::SET_ASIDE, "frame {k}");
            assert!(s.sigma_px.is_infinite(), "frame {k}: {}", s.sigma_px);
            assert!(both.target(1).is_none(), "frame {k}");
            continue;
        }
        assert_eq!(both.set_up_late_on(1), Some(setup as u64), "frame {k}");
        // Counted from its setup frame, the camera's motion removed.
        let (tb, t0) = (motion_b(k), motion_b(setup));
        let e = (s.dx_px - (tb.0 - t0.0)).hypot(s.dy_px - (tb.1 - t0.1));
        seen += 1;
        if s.status == Status::Ok {
            ok += 1;
            off += (e > 0.1) as usize;
        }
        assert!(
            s.status == Status::Lost || e < 0.1 || e < 3.0 * s.sigma_px,
            "frame {k}: B off by {e:.3} px, claiming {:.3} ({:?})",
            s.sigma_px,
            s.status
        );
    }
    assert_eq!(both.unset_targets().count(), 0);
    assert_eq!(off, 0, "ok samples off by > 0.1 px");
    assert!(ok * 10 >= seen * 9, "{ok} of {seen} ok");
}

#[test]
fn a_bare_target_is_set_aside_and_set_up_once_it_has_texture() {
    check(false);
}

#[test]
fn a_target_set_up_late_counts_from_its_setup_frame_with_the_camera_removed() {
    check(true);
}

#[test]
fn a_tracker_whose_every_target_is_bare_reports_them_lost() {
    let scene = Scene::new();
    let p = TrackParams::default();
    let f0 = scene.frame(0, false);
    let mut t = Tracker::set_up_on(&f0, &[B], &[], &p, Untextured::Lost).unwrap();
    assert_eq!(t.set_up_targets().count(), 0);
    for k in 1..10 {
        let out = t.track(&scene.frame(k, false)).unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].status, Status::Lost);
        assert_eq!(out[0].doubts.to_string(), "set_aside");
    }
    // A region outside the frame is refused whatever the choice.
    let outside = Roi { x: 300, ..B };
    assert!(matches!(
        Tracker::set_up_on(&f0, &[A, outside], &[], &p, Untextured::Lost),
        Err(TrackError::RoiOutside { .. })
    ));
}

#[test]
fn a_target_whose_reference_region_is_hidden_is_lost_for_the_camera_and_says_so() {
    let scene = Scene::new();
    let p = TrackParams::default();
    let f0 = scene.frame(0, true);
    let mut t = Tracker::with_references(&f0, &[A], &[REFERENCE], &p).unwrap();
    let hidden = 20..30;
    let mut lost = 0;
    for k in 1..45 {
        let f = scene.frame(k, true);
        let f = if hidden.contains(&k) {
            // Something flat in front of the whole reference region.
            let mut img = ImageF32::new(W, H);
            for y in 0..H {
                for x in 0..W {
                    let v = if x >= 235 { 60.0 } else { f.get(x, y) };
                    img.set(x, y, v);
                }
            }
            Frame::from_f32_u8(&img)
        } else {
            f
        };
        let s = &t.track(&f).unwrap()[0];
        assert_eq!(s.status, s.doubts.status(), "frame {k}: {:?}", s.doubts);
        if hidden.contains(&k) {
            // The target itself is seen; the camera's motion is not known.
            assert_eq!(s.status, Status::Lost, "frame {k}");
            assert!(
                s.doubts.contains(Doubts::CAMERA_LOST),
                "frame {k}: {}",
                s.doubts
            );
            assert!(
                !s.raw.quality.doubts.contains(Doubts::NOT_SEEN),
                "frame {k}"
            );
            lost += 1;
        } else if k < 20 {
            assert_eq!(s.status, Status::Ok, "frame {k}: {}", s.doubts);
        }
    }
    assert_eq!(lost, hidden.len());
}
