//! `dispwatch bench speed`: time per frame of the tracker on frames already in memory.
//!
//! The scenes are the analytic textures of [`crate::track::testscene`], drawn only inside
//! patches around the targets (the rest of the frame is flat): the tracker reads only around
//! its targets, so this measures its real cost at any frame size, and the frames are cheap to
//! make at 4K.

use std::time::Instant;

use crate::track::testscene::Texture;
use crate::track::{Frame, Roi, TrackParams, Tracker, TrackerSample};

/// One speed scenario.
#[derive(Clone, Debug)]
pub struct SpeedCase {
    pub name: String,
    pub width: usize,
    pub height: usize,
    pub rois: Vec<Roi>,
    pub points_per_target: u32,
    /// Reference regions (the camera's motion is fitted to them: the window grid, then the
    /// dense similarity of all their pixels).
    pub references: Vec<Roi>,
    /// Amplitude of the first target's turn about its region's centre, degrees (a sine in
    /// step with the translation; 0: the targets only translate). A turning target is
    /// measured by its similarity with warped windows (`lk::WindowWarp`), the path this row
    /// times.
    pub turn_deg: f64,
}

/// The scenarios of the README's speed table.
pub fn cases() -> Vec<SpeedCase> {
    let mut v = Vec::new();
    for (w, h) in [(1920usize, 1080usize), (3840, 2160)] {
        // One 120x120 target in the frame's centre.
        let centre = Roi {
            x: (w / 2 - 60) as u32,
            y: (h / 2 - 60) as u32,
            w: 120,
            h: 120,
        };
        v.push(SpeedCase {
            name: format!("{w}x{h}, 1 target, 16 points"),
            width: w,
            height: h,
            rois: vec![centre],
            points_per_target: 16,
            references: Vec::new(),
            turn_deg: 0.0,
        });
        if w == 1920 {
            v.push(SpeedCase {
                name: format!(
                    "{w}x{h}, 1 target turning ±3°, 16 points (similarity, warped windows)"
                ),
                width: w,
                height: h,
                rois: vec![centre],
                points_per_target: 16,
                references: Vec::new(),
                turn_deg: 3.0,
            });
            for side in [64u32, 128] {
                v.push(SpeedCase {
                    name: format!("{w}x{h}, 1 target, 16 points, {side} px reference region"),
                    width: w,
                    height: h,
                    rois: vec![centre],
                    points_per_target: 16,
                    references: vec![Roi {
                        x: (w / 2 + 300) as u32,
                        y: (h / 2) as u32 - side / 2,
                        w: side,
                        h: side,
                    }],
                    turn_deg: 0.0,
                });
            }
        }
        v.push(SpeedCase {
            name: format!("{w}x{h}, 4 targets, 25 points each"),
            width: w,
            height: h,
            rois: (0..4)
                .map(|i| Roi {
                    x: (w / 5 * (i + 1) - 70) as u32,
                    y: (h / 2 - 70) as u32,
                    w: 140,
                    h: 140,
                })
                .collect(),
            points_per_target: 25,
            references: Vec::new(),
            turn_deg: 0.0,
        });
    }
    v
}

/// Sides of the square regions whose target setup is timed (`setup/<side>` in
/// `benches/track.rs`; issue #19's goals: 128 px in <= 5 ms, 512 px in <= 50 ms).
pub const SETUP_SIDES_PX: [u32; 3] = [128, 256, 512];

/// A 1080p frame textured around one centred square region of `side_px` (clamped to the
/// frame), and that region: the input of one target setup (`Tracker::new`).
pub fn setup_scene(side_px: u32) -> (Frame, Roi) {
    let (w, h) = (1920usize, 1080usize);
    let side = side_px.clamp(8, 1000) as usize;
    let roi = Roi {
        x: (w / 2 - side / 2) as u32,
        y: (h / 2 - side / 2) as u32,
        w: side as u32,
        h: side as u32,
    };
    let margin = 120;
    let patch = (
        (roi.x as usize).saturating_sub(margin),
        (roi.y as usize).saturating_sub(margin),
        side + 2 * margin,
        side + 2 * margin,
    );
    let tex = Texture::new(11, 48, 0.8);
    (tex.sparse_frame(w, h, &[patch], 0.0, 0.0), roi)
}

/// Result of one scenario.
#[derive(Clone, Debug)]
pub struct SpeedResult {
    pub name: String,
    pub points: usize,
    pub median_ms: f64,
    pub p99_ms: f64,
    pub frames_per_s: f64,
    /// Share of samples with status ok.
    pub ok_share: f64,
    /// Mean pyramid levels used above full resolution.
    pub mean_levels: f64,
    /// Share of samples measured with a turn (`rot_deg` not 0): the similarity path.
    pub turned_share: f64,
}

/// Makes `n` frames of a sine motion (amplitude 20 px, 2 s period at 60 fps) for `case`.
pub fn frames_for(case: &SpeedCase, n: usize) -> Vec<Frame> {
    let tex = Texture::new(11, 48, 0.8);
    let margin = 120;
    let patches: Vec<_> = case
        .rois
        .iter()
        .chain(&case.references)
        .map(|r| {
            (
                (r.x as usize).saturating_sub(margin),
                (r.y as usize).saturating_sub(margin),
                r.w as usize + 2 * margin,
                r.h as usize + 2 * margin,
            )
        })
        .collect();
    let centre = case.rois.first().map_or((0.0, 0.0), |r| {
        (
            r.x as f64 + (r.w as f64 - 1.0) / 2.0,
            r.y as f64 + (r.h as f64 - 1.0) / 2.0,
        )
    });
    (0..n)
        .map(|k| {
            let t = k as f64 / 60.0;
            let a = (std::f64::consts::TAU * 0.5 * t).sin();
            let turn = case.turn_deg.to_radians() * a;
            let tex = if turn != 0.0 {
                tex.turned(turn, centre)
            } else {
                tex.clone()
            };
            tex.sparse_frame(case.width, case.height, &patches, 7.0 * a, 20.0 * a)
        })
        .collect()
}

/// Times `rounds` passes over `frames` (after one warm-up pass) and returns per-frame figures.
pub fn run_case(case: &SpeedCase, frames: &[Frame], rounds: usize) -> SpeedResult {
    let params = TrackParams {
        max_points: case.points_per_target,
        ..TrackParams::default()
    };
    let mut times = Vec::with_capacity(frames.len() * rounds);
    let mut points = 0;
    let (mut ok, mut levels, mut samples, mut turned) = (0usize, 0usize, 0usize, 0usize);
    let mut out: Vec<TrackerSample> = Vec::new();
    for round in 0..=rounds {
        // A fresh tracker per round, so every round replays the same motion from frame 0.
        let Ok(mut tracker) =
            Tracker::with_references(&frames[0], &case.rois, &case.references, &params)
        else {
            break;
        };
        points = tracker.set_up_targets().map(|t| t.points().len()).sum();
        for f in &frames[1..] {
            let t0 = Instant::now();
            let r = tracker.track_into(f, &mut out);
            let dt = t0.elapsed().as_secs_f64() * 1e3;
            if r.is_ok() && round > 0 {
                times.push(dt);
                for smp in &out {
                    ok += (smp.status == crate::track::Status::Ok) as usize;
                    levels += smp.raw.quality.levels as usize;
                    turned += (smp.rot_deg != 0.0) as usize;
                    samples += 1;
                }
            }
        }
    }
    times.sort_by(|a, b| a.total_cmp(b));
    let pick = |q: f64| {
        times
            .get(((times.len() as f64 - 1.0) * q).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    let mean = times.iter().sum::<f64>() / times.len().max(1) as f64;
    SpeedResult {
        name: case.name.clone(),
        points,
        median_ms: pick(0.5),
        p99_ms: pick(0.99),
        frames_per_s: 1e3 / mean,
        ok_share: ok as f64 / samples.max(1) as f64,
        mean_levels: levels as f64 / samples.max(1) as f64,
        turned_share: turned as f64 / samples.max(1) as f64,
    }
}

/// Runs every scenario and formats the table.
pub fn run(quick: bool) -> String {
    let (n, rounds) = if quick { (30, 1) } else { (120, 5) };
    let mut s = String::from(
        "| scenario | points | median ms/frame | p99 ms/frame | frames/s | ok | levels used | turned |\n|---|---|---|---|---|---|---|---|\n",
    );
    for case in cases() {
        let frames = frames_for(&case, n);
        let r = run_case(&case, &frames, rounds);
        s.push_str(&format!(
            "| {} | {} | {:.3} | {:.3} | {:.0} | {:.1} % | {:.2} | {:.1} % |\n",
            r.name,
            r.points,
            r.median_ms,
            r.p99_ms,
            r.frames_per_s,
            100.0 * r.ok_share,
            r.mean_levels,
            100.0 * r.turned_share
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::{cases, frames_for, run_case};

    /// The turning row times the similarity path: its target is measured turned in most
    /// frames and stays ok, while a translating target never is.
    #[test]
    fn the_turning_row_runs_the_similarity_path() {
        let all = cases();
        let turning = all
            .iter()
            .find(|c| c.turn_deg != 0.0)
            .expect("a turning row");
        let r = run_case(turning, &frames_for(turning, 40), 1);
        assert!(
            r.turned_share > 0.5,
            "turned in {:.2} of samples",
            r.turned_share
        );
        assert!(r.ok_share > 0.9, "ok {:.2}", r.ok_share);
        let plain = &all[0];
        assert_eq!(plain.turn_deg, 0.0);
        let r = run_case(plain, &frames_for(plain, 20), 1);
        assert_eq!(r.turned_share, 0.0);
    }
}
