//! Whole-region template matching: the search fallback (ZNCC peaks in a wide radius), the
//! cross-check of an LK result, and the template-only methods (`template`, `template-ssd`).

use super::region::round_up;
use super::{Doubts, Measurement, Quality, Status, TargetTracker};
use crate::track::motion::Prediction;
use crate::track::template::{score_map, Score, ScoreMap};
use crate::track::{Frame, ImageF32, Method};
impl TargetTracker {
    /// Candidate displacements from a ZNCC template search around `centre` (frame px), best
    /// first.
    pub(super) fn search_candidates(
        &mut self,
        frame: &Frame,
        centre: (f64, f64),
        radius_px: u32,
    ) -> Vec<(f64, f64)> {
        let ls = self.search_level;
        let s = 1i64 << ls;
        // Never wider than the frame itself.
        let r = (radius_px as i64).min(frame.width().max(frame.height()) as i64);
        let (cx, cy) = (centre.0.round() as i64, centre.1.round() as i64);
        let ox = self.roi.x as i64 + cx - r;
        let oy = self.roi.y as i64 + cy - r;
        let w = round_up(self.roi.w as i64 + 2 * r, s) as usize;
        let h = round_up(self.roi.h as i64 + 2 * r, s) as usize;
        // The search area (the region plus the radius on every side, up to four times the
        // radius after a long loss) is prepared in buffers that live for this search only:
        // kept in the tracker, every target that had been lost once held its last search's
        // buffers for good (several MiB, more after a long loss), for a search that runs
        // only while the target is not found. What stays is the empty `Region` `take` left.
        let mut search = std::mem::take(&mut self.search);
        search.prepare(frame, ox, oy, w, h, ls, &self.params, false);
        let img = search.pyr.level(ls);
        let stride = if self.search_tmpl.width() * self.search_tmpl.height() > 2500 {
            2
        } else {
            1
        };
        // Its own score map too: the FFT buffers of a wide search would otherwise stay in
        // `self.map`, which the per-frame cross-check reuses at a few placements.
        let mut map = ScoreMap::default();
        score_map(
            img,
            &self.search_tmpl,
            Score::Zncc,
            0,
            0,
            img.width() as i64,
            img.height() as i64,
            stride,
            &mut map,
        );
        let sep = (self.search_tmpl.width().min(self.search_tmpl.height()) / 3).max(2);
        map.peaks(3, sep)
            .into_iter()
            .filter(|m| m.score > 0.3)
            .map(|m| {
                (
                    (ox as f64 + m.x * s as f64) - self.roi.x as f64,
                    (oy as f64 + m.y * s as f64) - self.roi.y as f64,
                )
            })
            .collect()
    }

    /// ZNCC template match of the whole region around the LK result (turned by the result's
    /// `rot_rad` where that matters); returns the distance between the two, px, or `None`
    /// when the region left the prepared area.
    pub(super) fn crosscheck(&mut self, dx: f64, dy: f64, rot_rad: f64) -> Option<f64> {
        let d = self.crosscheck_unturned(dx, dy);
        // A disputed target turned so far that its region's corners move by half a pixel or
        // more: an unturned template matches it poorly and off its centre (`target-sweep`:
        // at 4-10 degrees half the samples were disputed 1.2-2.2 px away while 0.006 px
        // right), so the dispute is checked again on the frame read on a grid turned with
        // the target. (Only then: an unturned check that agrees is kept as it is, and costs
        // a turned target nothing more.)
        let half_diagonal = 0.5 * (self.roi.w as f64).hypot(self.roi.h as f64);
        let disputed = d.is_some_and(|d| d > self.params.crosscheck_px as f64);
        if disputed && rot_rad.abs() * half_diagonal >= 0.5 {
            // (A turned grid that leaves the current region gives no verdict: the dispute
            // stands.)
            return self.crosscheck_turned(dx, dy, rot_rad).or(d);
        }
        d
    }

    /// [`Self::crosscheck`] with the template as it is (unturned).
    fn crosscheck_unturned(&mut self, dx: f64, dy: f64) -> Option<f64> {
        let img = self.cur.pyr.level(0);
        let px = (self.roi.x as f64 + dx - self.cur.ox as f64).round() as i64;
        let py = (self.roi.y as f64 + dy - self.cur.oy as f64).round() as i64;
        // About a thousand template samples: plenty to check a result to a fraction of a px.
        let area = self.xcheck_tmpl.width() * self.xcheck_tmpl.height();
        let stride = ((area as f64 / 1000.0).sqrt().floor() as usize).max(1);
        score_map(
            img,
            &self.xcheck_tmpl,
            Score::Zncc,
            px - 2,
            py - 2,
            px + 2,
            py + 2,
            stride,
            &mut self.map,
        );
        let m = self.map.best()?;
        let tx = m.x + self.cur.ox as f64 - self.roi.x as f64;
        let ty = m.y + self.cur.oy as f64 - self.roi.y as f64;
        Some(((tx - dx).powi(2) + (ty - dy).powi(2)).sqrt())
    }

    /// [`Self::crosscheck`] of a target turned by `rot_rad` about its region's centre: the
    /// current frame is read (bilinear, from the smoothed level 0) on the region's grid,
    /// with a 2 px border for the search, turned by `rot_rad` about the centre displaced by
    /// `(dx, dy)`, and the template is matched on that within 2 px of where the result puts
    /// it. The distance is the same in the turned grid as in the image. `None` (no verdict)
    /// when the turned grid leaves the current region.
    fn crosscheck_turned(&mut self, dx: f64, dy: f64, rot_rad: f64) -> Option<f64> {
        const B: usize = 2;
        let img = self.cur.pyr.level(0);
        let (tw, th) = (self.xcheck_tmpl.width(), self.xcheck_tmpl.height());
        let (pw, ph) = (tw + 2 * B, th + 2 * B);
        if self.xcheck_turned.width() != pw || self.xcheck_turned.height() != ph {
            self.xcheck_turned = ImageF32::new(pw, ph);
        }
        let (c, s) = (rot_rad.cos(), rot_rad.sin());
        let (cx, cy) = self.roi.centre();
        // The centre in the current region's coordinates.
        let (qx, qy) = (cx + dx - self.cur.ox as f64, cy + dy - self.cur.oy as f64);
        let (iw, ih) = (img.width(), img.height());
        if iw < 2 || ih < 2 {
            return None;
        }
        // The grid's point (i, j), in the current region's coordinates.
        let at = |i: usize, j: usize| {
            let u = (self.roi.x as f64 + i as f64 - B as f64) - cx;
            let v = (self.roi.y as f64 + j as f64 - B as f64) - cy;
            (qx + c * u - s * v, qy + s * u + c * v)
        };
        // The grid is a turned rectangle: inside when its corners are.
        for (i, j) in [(0, 0), (pw - 1, 0), (0, ph - 1), (pw - 1, ph - 1)] {
            let (x, y) = at(i, j);
            if !(x >= 0.0 && y >= 0.0 && x < (iw - 1) as f64 && y < (ih - 1) as f64) {
                return None;
            }
        }
        let data = img.data();
        let out = self.xcheck_turned.data_mut();
        for j in 0..ph {
            let (mut x, mut y) = at(0, j);
            for o in &mut out[j * pw..(j + 1) * pw] {
                // (Inside by the corners; `min` keeps a rounding at the edge in bounds.)
                let (x0, y0) = ((x as usize).min(iw - 2), (y as usize).min(ih - 2));
                let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
                let k = y0 * iw + x0;
                let top = data[k] + fx * (data[k + 1] - data[k]);
                let bottom = data[k + iw] + fx * (data[k + iw + 1] - data[k + iw]);
                *o = top + fy * (bottom - top);
                x += c;
                y += s;
            }
        }
        let area = tw * th;
        let stride = ((area as f64 / 1000.0).sqrt().floor() as usize).max(1);
        let b = B as i64;
        score_map(
            &self.xcheck_turned,
            &self.xcheck_tmpl,
            Score::Zncc,
            0,
            0,
            2 * b,
            2 * b,
            stride,
            &mut self.map,
        );
        let m = self.map.best()?;
        Some((m.x - B as f64).hypot(m.y - B as f64))
    }

    /// The `template` method: ZNCC matching of the whole region, no LK.
    pub(super) fn track_template(&mut self, frame: &Frame, pr: &Prediction) -> Measurement {
        let pred = pr.d;
        let full = self.params.search_radius_px.max(4) as f64;
        let r = if pr.gap == 1 {
            (pr.uncertainty_px * 2.0 + 4.0).min(full) as i64
        } else {
            full.min(16.0) as i64
        };
        let mut found = self.template_match(frame, pred, r);
        let mut reacquired = false;
        if found.is_none_or(|m| m.2 < self.params.ok_zncc) && self.params.reacquire {
            let grow = pr.gap.clamp(1, 4) as u32;
            let radius = self.params.search_radius_px * grow;
            for c in self.search_candidates(frame, pred, radius) {
                let m = self.template_match(frame, c, 4);
                if let Some(m) = m {
                    if found.is_none_or(|f| m.2 > f.2) {
                        found = Some(m);
                        reacquired = true;
                    }
                }
            }
        }
        let quality = Quality {
            points: 1,
            fb_error_px: f32::NAN,
            crosscheck_px: f32::NAN,
            min_eig: self.min_eig,
            sigma_px: f32::INFINITY,
            ..Default::default()
        };
        let mut ambiguous = false;
        if let Some(m) = found.filter(|m| m.2 >= self.params.min_zncc) {
            let (m, amb) = self.template_alias_check(frame, m);
            found = Some(m);
            ambiguous = amb;
            if !self.aliases.is_empty() {
                ambiguous |= self.period_in_doubt((m.0, m.1), pr, !amb, reacquired);
            }
        }
        match found {
            Some((dx, dy, score)) if score >= self.params.min_zncc => {
                self.motion.accept(self.frame_no, (dx, dy));
                // The match's own standard error (its sub-pixel fit's bias and the frame's
                // noise, [`super::template_sigma`]): a high score alone is no precision.
                let sigma = match self.template_sigma.as_mut() {
                    Some(t) => t.sigma(frame, self.roi, (dx, dy), score, self.params.inter_coded),
                    None => f64::INFINITY,
                };
                let mut doubts = Doubts::NONE;
                if score < self.params.ok_zncc {
                    doubts |= Doubts::LOW_ZNCC;
                }
                let precise = 3.0 * sigma <= self.params.ok_error_px as f64;
                if !precise {
                    doubts |= Doubts::IMPRECISE;
                }
                if ambiguous {
                    doubts |= Doubts::PERIOD;
                }
                Measurement {
                    dx_px: dx,
                    dy_px: dy,
                    status: doubts.status(),
                    quality: Quality {
                        inliers: 1,
                        zncc: score,
                        reacquired,
                        sigma_px: sigma as f32,
                        doubts,
                        ..quality
                    },
                }
            }
            other => Measurement {
                dx_px: pred.0,
                dy_px: pred.1,
                status: Status::Lost,
                quality: Quality {
                    zncc: other.map(|m| m.2).unwrap_or(f32::NAN),
                    doubts: Doubts::NOT_SEEN,
                    ..quality
                },
            },
        }
    }
    /// On a periodic texture, the whole-region match `m` (dx, dy, ZNCC) against the region's
    /// aliases (its own lags in frame 0), as [`Self::alias_verdict`] does for the windows:
    /// the match one period away when that scores clearly better, and whether an alias
    /// scores about as well (the period cannot be told: not ok). A template match has no
    /// other defence against slipping by a period (before, 10 % of the ok samples of the
    /// `template` method on `grating-fast` were whole periods off).
    fn template_alias_check(
        &mut self,
        frame: &Frame,
        m: (f64, f64, f32),
    ) -> ((f64, f64, f32), bool) {
        match self.template_alias_scan(frame, m) {
            // A correction is itself checked once more, without a further correction:
            // ambiguous unless every alias now scores clearly worse.
            (Some(better), _) => {
                let (again, close) = self.template_alias_scan(frame, better);
                (better, again.is_some() || close)
            }
            (None, close) => (m, close),
        }
    }

    /// The aliases of the match `m` scored in `frame`: the best that scores clearly better
    /// than `m`, if any, and whether one scores about as well.
    fn template_alias_scan(
        &mut self,
        frame: &Frame,
        m: (f64, f64, f32),
    ) -> (Option<(f64, f64, f32)>, bool) {
        let (mut better, mut close): (Option<(f64, f64, f32)>, bool) = (None, false);
        let aliases = std::mem::take(&mut self.aliases);
        for &(lag, gap0) in &aliases {
            let Some(there) = self.template_match(frame, (m.0 + lag.0, m.1 + lag.1), 1) else {
                continue;
            };
            // Within a pixel of the lag, or it is not this alias.
            if (there.0 - m.0 - lag.0).abs() > 1.0 || (there.1 - m.1 - lag.1).abs() > 1.0 {
                continue;
            }
            // Noise and blur scale both scores alike: the separation expected is `gap0`
            // times the match's score, and less than half of it is no verdict.
            let margin = super::alias::alias_margin(gap0, m.2 as f64);
            let sep = m.2 as f64 - there.2 as f64;
            if sep < -super::alias::alias_lead(gap0, m.2 as f64) {
                if better.is_none_or(|b| there.2 > b.2) {
                    better = Some(there);
                }
            } else if sep < margin {
                close = true;
            }
        }
        self.aliases = aliases;
        (better, close)
    }

    /// Sub-pixel template match (ZNCC, or SSD for `template-ssd`) of the whole region within
    /// `r` px of `centre`: (dx, dy, ZNCC at the match).
    fn template_match(
        &mut self,
        frame: &Frame,
        centre: (f64, f64),
        r: i64,
    ) -> Option<(f64, f64, f32)> {
        let (sx, sy) = (centre.0.round() as i64, centre.1.round() as i64);
        let ox = self.roi.x as i64 + sx - r - 2;
        let oy = self.roi.y as i64 + sy - r - 2;
        let w = (self.roi.w as i64 + 2 * r + 4) as usize;
        let h = (self.roi.h as i64 + 2 * r + 4) as usize;
        self.cur
            .prepare(frame, ox, oy, w, h, 0, &self.params, false);
        let score = if self.params.method == Method::TemplateSsd {
            Score::Ssd
        } else {
            Score::Zncc
        };
        let img = self.cur.pyr.level(0);
        score_map(
            img,
            &self.xcheck_tmpl,
            score,
            0,
            0,
            w as i64,
            h as i64,
            1,
            &mut self.map,
        );
        let m = self.map.best()?;
        let mut z = m.score;
        if score == Score::Ssd {
            // Judge an SSD match by its correlation, which is comparable across scenes.
            let (ix, iy) = (m.x.round() as i64, m.y.round() as i64);
            let mut one = ScoreMap::default();
            score_map(
                img,
                &self.xcheck_tmpl,
                Score::Zncc,
                ix,
                iy,
                ix,
                iy,
                1,
                &mut one,
            );
            z = one.scores.first().copied().unwrap_or(-1.0);
        }
        Some((
            ox as f64 + m.x - self.roi.x as f64,
            oy as f64 + m.y - self.roi.y as f64,
            z,
        ))
    }
}
