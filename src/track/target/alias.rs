//! Alias handling: on a periodic texture (bars, bricks, a grid) the region also matches itself
//! one period away; these are found in frame 0 and every result is checked against them.

use super::attempt::Attempt;
use super::reference::TrackPoint;
use super::region::Region;
use super::TargetTracker;
use crate::track::image::ImageF32;
use crate::track::lk::{self, LevelOffset, LkScratch};
use crate::track::motion::Prediction;
use crate::track::template::{score_map, Score, ScoreMap};
use crate::track::{Frame, Roi, TrackParams};
/// An alias lag (px) and the mean loss of window correlation there in frame 0.
pub(super) type Alias = ((f64, f64), f64);

/// What the alias check says about a result on a periodic texture.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum AliasVerdict {
    /// No alias comes close.
    Clear,
    /// An alias matches about as well: the period cannot be told.
    Ambiguous,
    /// The result is one period off: this lag matches clearly better.
    Better((f64, f64)),
}

/// Largest alias lag looked for, px: beyond it, the motion between frames that would be
/// needed to slip by one period is caught by the prediction and the search anyway.
const ALIAS_RADIUS_PX: i64 = 48;

/// The lags (px) at which the region matches frame 0 itself with a ZNCC of at least
/// `min_zncc` (a periodic texture), each with the mean loss of window correlation there in
/// frame 0, and the reach the current region needs to compare them.
pub(super) fn find_aliases(
    frame0: &Frame,
    roi: Roi,
    points: &[TrackPoint],
    reference: &Region,
    tmpl: &ImageF32,
    p: &TrackParams,
) -> (Vec<Alias>, i64) {
    let r = (roi.w.min(roi.h) as i64).min(ALIAS_RADIUS_PX);
    let mut reg = Region::default();
    let (ox, oy) = (roi.x as i64 - r, roi.y as i64 - r);
    let (w, h) = (
        roi.w as usize + 2 * r as usize,
        roi.h as usize + 2 * r as usize,
    );
    reg.prepare(frame0, ox, oy, w, h, 0, p, false);
    let mut map = ScoreMap::default();
    let stride = if tmpl.width() * tmpl.height() > 2500 {
        2
    } else {
        1
    };
    score_map(
        reg.pyr.level(0),
        tmpl,
        Score::Zncc,
        0,
        0,
        2 * r,
        2 * r,
        stride,
        &mut map,
    );
    let mut scratch = LkScratch::default();
    let off = LevelOffset { x: 0.0, y: 0.0 };
    let mut out: Vec<Alias> = Vec::new();
    for m in map.peaks(9, 3) {
        let lag = (m.x - r as f64, m.y - r as f64);
        if lag.0.hypot(lag.1) < 3.0 || m.score < p.min_zncc {
            continue;
        }
        let (mut loss, mut n) = (0.0f64, 0usize);
        for pt in points {
            let Some(tm) = pt.levels[0].as_ref() else {
                continue;
            };
            let d = (lag.0, lag.1);
            if let Some((z, _)) =
                lk::zncc_at(tm, &reference.coeffs[0], p.interp, off, d, &mut scratch)
            {
                loss += 1.0 - z as f64;
                n += 1;
            }
        }
        if 2 * n >= points.len() && n > 0 {
            out.push((lag, (loss / n as f64).max(0.0)));
        }
    }
    let reach = out
        .iter()
        .map(|(l, _)| l.0.abs().max(l.1.abs()).ceil() as i64 + 2)
        .max()
        .unwrap_or(0);
    (out, reach)
}

/// The least separation of two correlations that makes an alias the better match: below it,
/// something in front of part of the region can order them (a region inside a checkerboard
/// matches itself one square diagonally away to within 0.001 in frame 0, and with a box over
/// part of it a correction on a separation of 0.0004 moved a right result a period off). The
/// slips of `grating-fast` are corrected on larger separations: at 0.01 some were not.
const MIN_ALIAS_SEPARATION: f64 = 0.003;

/// Separation of the correlations at a result and at its alias (`gap0`: the alias's loss in
/// frame 0, `z`: the result's correlation now) within which the two cannot be told: noise and
/// blur scale both scores alike, so the separation expected now is `gap0 z`, and less than
/// half of it is no verdict.
pub(super) fn alias_margin(gap0: f64, z: f64) -> f64 {
    0.5 * gap0 * z.max(0.0)
}

/// How much better than the result `z` an alias must correlate to be taken instead: its
/// [`alias_margin`], and at least [`MIN_ALIAS_SEPARATION`].
pub(super) fn alias_lead(gap0: f64, z: f64) -> f64 {
    alias_margin(gap0, z).max(MIN_ALIAS_SEPARATION)
}

/// The motion pins a result to its period when the prediction, its uncertainty included, is
/// within this share of the shortest alias lag: a result a period away from it is then a
/// slip, not the motion.
pub(super) const PINNED_SHARE: f64 = 0.25;

/// Two results of a periodic texture further apart than this (px) are different places.
const ALIAS_MATCH_PX: f64 = 1.5;

/// Whether the result `r` lies on another period than the motion says: the prediction `p` is
/// sure of its period (its bound, [`Prediction::bound_px`], within half the shortest alias
/// lag `lag`) and `r` is further from it than both its bound and half a lag.
fn against_motion(r: (f64, f64), p: (f64, f64), bound: f64, lag: f64) -> bool {
    let d = (r.0 - p.0).hypot(r.1 - p.1);
    2.0 * bound < lag && d > bound.max(0.5 * lag)
}

impl TargetTracker {
    /// Whether the results `a` and `b` (displacements, px) are to be taken as the same
    /// periodic texture a period apart: on a texture with aliases, any two results further
    /// apart than [`ALIAS_MATCH_PX`]. Only the nearest lags are listed, but a periodic texture
    /// matches itself on every point of its lattice (on `marker-cover` a candidate 44 px off,
    /// (-14, 42), was not among them). Never without aliases.
    pub(super) fn one_period_apart(&self, a: (f64, f64), b: (f64, f64)) -> bool {
        let d = (a.0 - b.0, a.1 - b.1);
        !self.aliases.is_empty() && d.0.hypot(d.1) > ALIAS_MATCH_PX
    }

    /// The length of the shortest alias lag, px (infinite without aliases).
    pub(super) fn shortest_alias_px(&self) -> f64 {
        self.aliases
            .iter()
            .map(|a| a.0 .0.hypot(a.0 .1))
            .fold(f64::INFINITY, f64::min)
    }

    /// Whether the target's period is in doubt after the result `r` (px) for the prediction
    /// `pr`, its alias check `clear` or not, `reacquired` by the search or not. A target
    /// found again (by the search, or after lost frames) on another period than a sure
    /// motion says ([`against_motion`]) puts its period in doubt: something hid it, and what
    /// hides part of a periodic texture can make a wrong period correlate better than the
    /// right one. The doubt lasts until the texture itself confirms the period: a clear
    /// alias check on a texture whose aliases were each told from it in frame 0 by at least
    /// [`MIN_ALIAS_SEPARATION`], the least separation a correction needs. Where they were
    /// not (a checkerboard matches itself a period away to within 0.001), only the motion
    /// could have told, and the target stays suspect. (A checkerboard marker hidden with its
    /// surroundings was found by the search outside the cover, periods away, and was ok
    /// there, 56 px off; on `marker-cover`, `pyramid` re-acquired the first marker one period
    /// down after 5 frames lost under the box and kept 28 px off, ok, where the correlation
    /// favoured the wrong period by 0.05-0.5: the right one was hidden.) A target tracked
    /// from frame to frame is left to the alias check as before: on a railing moving half a
    /// period a frame erratically (`grating-fast` at small scale, aliases told apart by
    /// 0.002 in frame 0), putting every result away from the prediction in doubt made 9 %
    /// of its samples ok instead of 59 %, none of which had been off.
    pub(super) fn period_in_doubt(
        &mut self,
        r: (f64, f64),
        pr: &Prediction,
        clear: bool,
        reacquired: bool,
    ) -> bool {
        let confirmed = clear && self.aliases.iter().all(|a| a.1 >= MIN_ALIAS_SEPARATION);
        if confirmed {
            self.period_doubt = false;
        } else if (reacquired || pr.gap > 1)
            && against_motion(r, pr.d, pr.bound_px, self.shortest_alias_px())
        {
            self.period_doubt = true;
        }
        self.period_doubt
    }

    /// Compares the windows at `best` with the same windows one alias lag away. The region
    /// is prepared afresh around `best` (one LK pass, which starts at the answer).
    pub(super) fn alias_verdict(&mut self, frame: &Frame, best: &Attempt) -> AliasVerdict {
        let d = (best.dx, best.dy);
        let _ = self.attempt(frame, d, 0);
        let p = &self.params;
        let off = LevelOffset {
            x: (self.reference.ox - self.cur.ox) as f64,
            y: (self.reference.oy - self.cur.oy) as f64,
        };
        let mut verdict = AliasVerdict::Clear;
        let mut worst = f64::MAX;
        for &(lag, gap0) in &self.aliases {
            let (mut sum_here, mut sum_there, mut n) = (0.0f64, 0.0f64, 0usize);
            for (pt, r) in self.points.iter().zip(&self.best_results) {
                if !r.usable {
                    continue;
                }
                let Some(tm) = pt.levels[0].as_ref() else {
                    continue;
                };
                let cur = &self.cur.coeffs[0];
                let here = lk::zncc_at(tm, cur, p.interp, off, (r.dx, r.dy), &mut self.scratch);
                let there = lk::zncc_at(
                    tm,
                    cur,
                    p.interp,
                    off,
                    (r.dx + lag.0, r.dy + lag.1),
                    &mut self.scratch,
                );
                if let (Some(h), Some(t)) = (here, there) {
                    sum_here += h.0 as f64;
                    sum_there += t.0 as f64;
                    n += 1;
                }
            }
            if n == 0 {
                // Cannot compare: no verdict against this alias.
                continue;
            }
            let (zh, zt) = (sum_here / n as f64, sum_there / n as f64);
            // In frame 0 the alias scored `1 - gap0` ([`alias_margin`]).
            let margin = alias_margin(gap0, zh);
            let sep = zh - zt;
            if sep < -alias_lead(gap0, zh) {
                if sep < worst {
                    worst = sep;
                    verdict = AliasVerdict::Better(lag);
                }
            } else if sep < margin && !matches!(verdict, AliasVerdict::Better(_)) {
                verdict = AliasVerdict::Ambiguous;
            }
        }
        verdict
    }
}
