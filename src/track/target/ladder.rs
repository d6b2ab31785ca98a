//! The escalation ladder: one frame of one target, from the prediction through ever wider
//! attempts to the judged measurement.

use super::alias::{AliasVerdict, PINNED_SHARE};
use super::attempt::Attempt;
use super::judge::{agrees, judge, Evidence, Sighting};
use super::{Doubts, Measurement, Quality, Status, TargetTracker};
use crate::track::{Frame, Method, TrackError, TrackParams};
/// Basin of attraction assumed per level, level px: how far off a start may be at a level.
const BASIN_LEVEL_PX: f64 = 2.5;
/// Radial RMS of a 2-D Gaussian scatter per unit of the robust spread `1.4826 median |r|`
/// (the median length is `sqrt(2 ln 2)` sigma per axis, the radial RMS `sqrt(2)` sigma).
const RADIAL_PER_SPREAD: f64 = std::f64::consts::SQRT_2 / (1.4826 * 1.177_410_022_515_474_6);
/// A turn that the translation consensus's inliers show beyond the field it was taken about is
/// counted in the standard error ([`TargetTracker::unkept_turn`]) when it exceeds this many
/// standard errors (as a kept similarity's must, `attempt::refine_similarity`), taken at the
/// same confidence for a standard error estimated from few points ([`student_t`]): on a
/// target that only translates the fitted turn is noise, and the path stays the old one.
const TURN_Z: f64 = 3.0;

/// Two attempts one period apart whose merits (inlier share times correlation) differ by less
/// than this are tied: a single window's correlation moves by about this with noise 1 on a
/// high-contrast texture.
const ALIAS_TIE: f64 = 0.002;

impl TargetTracker {
    /// Tracks one frame (same size as frame 0; [`super::Tracker`] checks that).
    pub fn track(&mut self, frame: &Frame) -> Result<Measurement, TrackError> {
        self.track_seen_by(frame, None)
    }

    /// [`TargetTracker::track`] in a frame whose camera has rolled or zoomed: `camera` is the
    /// linear part `(a, b)` of the camera's similarity in this frame (`a = s cos(roll) - 1`,
    /// `b = s sin(roll)`, [`crate::track::CameraMotion::params`]), which moves each window
    /// by `[[a, -b], [b, a]] p` at its frame-0 position `p` besides the target's own motion.
    /// That known motion is taken out of the windows' scatter before the standard error is
    /// drawn from it; the displacement itself is measured exactly as by `track` (the mean of
    /// the inliers is the displacement at their centroid, whatever the linear field).
    pub fn track_seen_by(
        &mut self,
        frame: &Frame,
        camera: Option<(f64, f64)>,
    ) -> Result<Measurement, TrackError> {
        self.frame_no += 1;
        // The windows' warp for this frame: the target's turn so far (none until it turns).
        self.scratch.turn.begin(self.frame_no);
        let pr = self.motion.predict(self.frame_no);
        let pred = pr.d;
        let hold = pr.hold;

        if matches!(self.params.method, Method::Template | Method::TemplateSsd) {
            return Ok(self.track_template(frame, &pr));
        }

        // Start with the fewest pyramid levels the recent motion calls for (after a loss,
        // none: most structures are where they were), and escalate only if that fails, so a
        // periodic texture is not exposed to coarse levels where it aliases.
        let l_use = if pr.gap == 1 {
            let mut l = 0usize;
            while l < self.lmax && BASIN_LEVEL_PX * (1u64 << l) as f64 <= pr.uncertainty_px {
                l += 1;
            }
            l
        } else {
            0
        };

        let npts = self.points.len();
        let good = |a: &Attempt, p: &TrackParams| agrees(a.share(npts), a.zncc, p);
        let mut best = self.attempt(frame, pred, l_use);
        std::mem::swap(&mut self.best_results, &mut self.results);
        let mut reacquired = false;
        // On a periodic texture an attempt one period from the best so far is the same
        // texture again. Where the motion pins the period (tracked in the last frame, the
        // prediction, its uncertainty included, well within a period, and the best found
        // there), it is not taken at all: more windows converging a period away (some
        // hidden, others not, by something in front of the region), or a higher mean
        // correlation of other windows, says nothing about which period is right, and the
        // alias verdict below compares the same windows at both. Elsewhere it must at least
        // beat a tie ([`ALIAS_TIE`]: a tie stays with the prediction's). Without this, on
        // `marker-cover` the target slipped by 19.8-44 px in ok samples. (Refusing, while
        // pinned, every attempt away from the prediction, also when nothing converged
        // there, and pinning across lost frames, cost `grating-fast` a tenth of its ok
        // samples and fixed no slip: a target found again away from the prediction is put
        // in doubt below instead.)
        let reach = PINNED_SHARE * self.shortest_alias_px();
        let pinned = pr.gap == 1 && pr.uncertainty_px < reach;
        let at_pred = move |b: &Attempt| (b.dx - pred.0).hypot(b.dy - pred.1) < reach;
        let consider = |this: &mut Self, a: Attempt, best: &mut Attempt| {
            let aliased =
                best.inliers > 0 && this.one_period_apart(a.displacement(), best.displacement());
            let (merit, best_merit) = (a.merit(npts) as f64, best.merit(npts) as f64);
            let better = match aliased {
                true if pinned && at_pred(best) => false,
                true => merit > best_merit + ALIAS_TIE,
                false => merit > best_merit + 1e-6,
            };
            if better {
                *best = a;
                std::mem::swap(&mut this.best_results, &mut this.results);
                true
            } else {
                false
            }
        };
        if !good(&best, &self.params) && l_use < self.lmax {
            let a = self.attempt(frame, pred, self.lmax);
            consider(self, a, &mut best);
        }
        let differs = (hold.0 - pred.0).abs() + (hold.1 - pred.1).abs() > 0.5;
        if !good(&best, &self.params) && differs {
            let a = self.attempt(frame, hold, self.lmax);
            consider(self, a, &mut best);
        }
        if !good(&best, &self.params) && self.params.reacquire && self.params.search_radius_px > 0 {
            // The longer a target has been lost, the further it may have gone.
            let grow = pr.gap.clamp(1, 4) as u32;
            let cands = self.search_candidates(frame, pred, self.params.search_radius_px * grow);
            for c in cands {
                let a = self.attempt(frame, c, self.lmax);
                if consider(self, a, &mut best) {
                    reacquired = true;
                }
                if good(&best, &self.params) {
                    break;
                }
            }
        }

        // Judge what was found.
        let seen = Sighting {
            inliers: best.inliers,
            share: best.share(npts),
            zncc: best.zncc,
            inside: self.inside_share(frame, &best),
        };
        let mut quality = Quality {
            inliers: best.inliers,
            points: npts as u32,
            zncc: best.zncc,
            residual: best.rms,
            min_eig: self.min_eig,
            fb_error_px: if best.inliers == 0 || self.params.fb_max_px <= 0.0 {
                f32::NAN
            } else {
                best.fb
            },
            crosscheck_px: f32::NAN,
            spread_px: best.spread,
            levels: best.levels,
            reacquired,
            sigma_px: f32::NAN,
            rot_deg: best.rot_rad.to_degrees() as f32,
            doubts: Doubts::NONE,
        };
        self.current_xy.clear();
        for (p, r) in self.points.iter().zip(&self.best_results) {
            self.current_xy.push((p.x + r.dx, p.y + r.dy, r.usable));
        }
        if seen.is_lost(&self.params) {
            quality.sigma_px = f32::INFINITY;
            quality.doubts = seen.lost_doubts(&self.params);
            return Ok(Measurement {
                dx_px: pred.0,
                dy_px: pred.1,
                status: Status::Lost,
                quality,
            });
        }
        // A periodic texture: make sure no other period matches better, and that this one
        // is clearly told from the others.
        let mut ambiguous = false;
        if !self.aliases.is_empty() {
            // The last verdict: a clear one may confirm the period.
            let mut last = AliasVerdict::Ambiguous;
            for _ in 0..2 {
                last = self.alias_verdict(frame, &best);
                match last {
                    AliasVerdict::Clear => break,
                    AliasVerdict::Ambiguous => {
                        ambiguous = true;
                        break;
                    }
                    // The motion pins this result's period and the correlation says
                    // another: one of the two is misled (something in front of part of the
                    // region can tip the correlation), so the sample is doubted, not moved.
                    AliasVerdict::Better(_) if pinned && at_pred(&best) => {
                        ambiguous = true;
                        break;
                    }
                    AliasVerdict::Better(lag) => {
                        let a = self.attempt(frame, (best.dx + lag.0, best.dy + lag.1), 0);
                        if a.inliers == 0 || a.zncc < self.params.min_zncc {
                            ambiguous = true;
                            break;
                        }
                        best = a;
                        std::mem::swap(&mut self.best_results, &mut self.results);
                        quality.inliers = best.inliers;
                        quality.zncc = best.zncc;
                        quality.residual = best.rms;
                        quality.spread_px = best.spread;
                        quality.rot_deg = best.rot_rad.to_degrees() as f32;
                        ambiguous = true;
                    }
                }
            }
            if ambiguous {
                // One more look after a correction: clear now means the correction held.
                last = self.alias_verdict(frame, &best);
                ambiguous = last != AliasVerdict::Clear;
            }
            // A target found again on another period than the motion says puts the period
            // in doubt until the texture confirms it ([`Self::period_in_doubt`]).
            let clear = last == AliasVerdict::Clear;
            ambiguous |= self.period_in_doubt((best.dx, best.dy), &pr, clear, reacquired);
        }
        // The standard error of the mean, the largest of three figures (docs/tracker.md,
        // "Noise"):
        // - the scatter of the points: they scatter around their mean by `spread`, but their
        //   windows overlap, so their errors are correlated (mean correlation `rho`): the mean
        //   is uncertain by `sigma_point sqrt(rho)`, and the scatter shows only
        //   `sigma_point sqrt(1 - rho)` of it (`1 / sqrt(n - 1)` for independent windows);
        // - the model's own figure, which counts with few points: a window of `m` pixels with
        //   residual `r` and smallest gradient eigenvalue `l` per pixel is uncertain by
        //   `r / sqrt(m l)` along its weakest direction (the LK covariance); model errors
        //   (clipping, blur, compression) raise the residual, and with it this;
        // - the noise model: the measured white noise of frame 0 and of this frame through the
        //   smoothing and the windows' gradients, overlaps included ([`NoiseModel`]).
        if self.noise.is_none() {
            self.noise = Some(self.noise_model());
        }
        // Under a camera roll or zoom the windows spread by the camera's own linear field
        // (0.08 px across a 64 px region at 0.15 degree), which is known, not error: it is
        // removed at each window's position first (a kept similarity has absorbed it).
        // A target that turns but whose similarity was not kept this frame (its turn too
        // small yet to be significant): its points' scatter holds the turn's linear field,
        // which is not error, and their mean is the displacement of their centroid, off the
        // centre by the turn ([`UnkeptTurn`]).
        let unkept = if best.rot_rad == 0.0
            && self.params.target_model == crate::track::TargetModel::Similarity
        {
            self.unkept_turn(best.field, camera)
        } else {
            None
        };
        let spread = match (unkept, camera) {
            (Some(t), _) => t.spread_px,
            (None, Some((a, b))) if best.rot_rad == 0.0 && (a != 0.0 || b != 0.0) => {
                self.spread_without(a, b)
            }
            _ => best.spread as f64,
        };
        let inliers = self.best_results.iter().map(|r| r.usable);
        let n_in = best.inliers.max(1) as f64;
        let rho = crate::track::noise::mean_correlation(
            self.points
                .iter()
                .zip(inliers.clone())
                .filter(|(_, u)| *u)
                .filter_map(|(p, _)| {
                    p.levels[0].as_ref().map(|t| crate::track::noise::Window {
                        x: p.x,
                        y: p.y,
                        half: t.half as f64,
                    })
                }),
            0.0,
        );
        // (A kept similarity's residuals are mostly the windows' own unmodelled turn, a
        // smooth field antisymmetric about the centre that the fit averages out, not local
        // errors that overlapping windows share: there the plain `1 / sqrt(n)` holds; with
        // `rho` the ok share of `target-rotate` fell from 93 % to 51 % at a calibration of
        // 0.4.)
        // (About a kept similarity, `n` points leave `2 n - 4` degrees of freedom to the
        // residuals, and the robust spread, 1.4826 times the median residual length, is 1.23
        // times their radial RMS for a Gaussian scatter: the standard error of the fit at the
        // centre is the radial RMS over the square root of `n` when the centre is near the
        // points' centroid.)
        let spread_se = if best.rot_rad != 0.0 {
            spread * RADIAL_PER_SPREAD * (2.0 / (2.0 * n_in - 4.0).max(1.0)).sqrt()
        } else {
            spread * (rho / (1.0 - rho).max(0.1)).sqrt()
        };
        let model_se =
            best.rms as f64 / (self.win_px * self.min_eig.max(1e-6) as f64).sqrt() * rho.sqrt();
        let var = self.reference.noise_px.powi(2) + self.cur.noise_px.powi(2);
        let noise_se = self
            .noise
            .as_ref()
            .map_or(f64::NAN, |m| m.sigma_of_mean(inliers, var));
        let mut std_error = spread_se.max(model_se);
        if noise_se.is_finite() {
            std_error = std_error.max(noise_se);
        }
        // A noise-limited target: the dense fit over the whole region, from the windows'
        // result, replaces it and its standard error when it agrees ([`super::dense`]).
        let mut unkept = unkept;
        if let Some((s, turn)) = self.dense_refine(frame, &best, camera, std_error) {
            best.dx = s.d.0;
            best.dy = s.d.1;
            std_error = s.sigma_px;
            // A turn the windows did not keep but the whole region shows: the centre's
            // displacement, with the turn (the windows' unkept turn is then accounted for).
            if let Some(t) = turn.filter(|_| {
                best.rot_rad == 0.0
                    && self.params.target_model == crate::track::TargetModel::Similarity
            }) {
                best.dx = t.centre.d.0;
                best.dy = t.centre.d.1;
                std_error = t.centre.sigma_px;
                best.rot_rad = t.rot_rad;
                quality.rot_deg = best.rot_rad.to_degrees() as f32;
                unkept = None;
            }
        }
        // The turn's displacement from the mean's point to the centre is an error of the
        // centre's displacement besides the mean's own (radial: in quadrature), and so is the
        // uncertainty of that displacement.
        if let Some(t) = unkept {
            std_error = std_error.hypot(t.bias_px).hypot(t.bias_se_px);
        }
        // A single-step method's result is off by what it did not converge, common to its
        // windows (their start): the mean of the inliers' next steps.
        if matches!(self.params.method, Method::Lk | Method::Pyramid) {
            std_error = std_error.hypot(self.unconverged_px());
        }
        let std_error = self.with_codec_term(std_error, (best.dx, best.dy));
        quality.sigma_px = std_error as f32;
        // `None` (the region of the last attempt does not cover the result) is no verdict.
        let crosscheck_px = if self.params.crosscheck_px > 0.0 {
            self.crosscheck(best.dx, best.dy, best.rot_rad)
        } else {
            None
        };
        if let Some(d) = crosscheck_px {
            quality.crosscheck_px = d as f32;
        }
        let doubts = judge(
            &Evidence {
                seen,
                share: best.share(npts),
                zncc: best.zncc,
                period_ambiguous: ambiguous,
                std_error_px: std_error,
                crosscheck_px,
            },
            &self.params,
        );
        quality.doubts = doubts;
        self.motion.accept(self.frame_no, (best.dx, best.dy));
        let (fit, significant) = best.turn.map_or((None, false), |(f, s)| (Some(f), s));
        self.scratch.turn.record(self.frame_no, fit, significant);
        Ok(Measurement {
            dx_px: best.dx,
            dy_px: best.dy,
            status: doubts.status(),
            quality,
        })
    }

    /// The turn in the inliers of the last attempt kept (`best_results`), when their mean was
    /// taken by translation: the similarity `d(p) = t + [[a, -b], [b, a]] (p - c)` fitted to
    /// them by least squares about their frame-0 centroid `c`, and, when its linear part
    /// differs from `about` (the field the consensus was taken about: a turn it was solved
    /// with, or the camera's roll and zoom, which the caller removes at the centroid) by more
    /// than three standard errors, what it means for the mean: the robust spread of the points
    /// about it (their scatter without the turn's field) and the displacement from the
    /// centroid's to the region centre's by the rest of the turn, `|[[a', -b'], [b', a']]
    /// (centre - c)|` (`a' = a - about.a`: the mean is taken where the camera's motion is
    /// removed or at the centre of `about`'s field). `None` with fewer than four inliers or
    /// no significant turn beyond `about`.
    fn unkept_turn(
        &mut self,
        field: Option<(f64, f64)>,
        camera: Option<(f64, f64)>,
    ) -> Option<UnkeptTurn> {
        let (fa, fb) = field.or(camera).unwrap_or((0.0, 0.0));
        let used = || {
            self.points
                .iter()
                .zip(&self.best_results)
                .filter(|(_, r)| r.usable)
        };
        let (mut sx, mut sy, mut mx, mut my, mut n) = (0.0, 0.0, 0.0, 0.0, 0usize);
        for (p, r) in used() {
            sx += p.x;
            sy += p.y;
            mx += r.dx;
            my += r.dy;
            n += 1;
        }
        if n < 4 {
            return None;
        }
        let nf = n as f64;
        let (cx, cy, mx, my) = (sx / nf, sy / nf, mx / nf, my / nf);
        let (mut suu, mut sa, mut sb) = (0.0, 0.0, 0.0);
        for (p, r) in used() {
            let (u, v) = (p.x - cx, p.y - cy);
            let (ex, ey) = (r.dx - mx, r.dy - my);
            suu += u * u + v * v;
            sa += u * ex + v * ey;
            sb += u * ey - v * ex;
        }
        if suu <= 0.0 {
            return None;
        }
        let (a, b) = (sa / suu, sb / suu);
        let mut ss = 0.0;
        for (p, r) in used() {
            let (u, v) = (p.x - cx, p.y - cy);
            let e = (r.dx - mx - (a * u - b * v), r.dy - my - (b * u + a * v));
            ss += e.0 * e.0 + e.1 * e.1;
        }
        let se = (ss / (2.0 * nf - 4.0).max(1.0)).sqrt() / suu.sqrt();
        let (ta, tb) = (a - fa, b - fb);
        let z = ta.abs().max(tb.abs()) / se.max(1e-300);
        // (With the plain 3: `shadow-sweep`'s shading gave 4-point fits 3.3 standard errors
        // of turn, and a claimed sigma of 0.45 px where the error was 0.03.)
        let need = student_t(TURN_Z, 2.0 * nf - 4.0);
        if z > need {
            return self.turn_at_centre(field, camera);
        }
        // Not significant as the windows' centres read it, but each window reads a turn at its
        // own lever, differently: their scatter about a plain similarity can hide a turn that
        // the fit with their levers explains (a photographic target turning by 0.6 degree
        // under a rolling camera read 0.0069 rad of 0.0157, z 1.4, and its mean was 0.16 px
        // off while claiming 0.06).
        self.turn_at_centre(field, camera).filter(|t| t.z > need)
    }

    /// The turn of the inliers of the last attempt kept, fitted with each window's own view of
    /// it: a window matched by translation (or warped by `field`, the turn it was solved
    /// with) on a patch turned by `[[a, -b], [b, a]]` beyond that does not read the turn's
    /// displacement at its centre `p` but, to first order, `[[a, -b], [b, a]] (p - c) + a P
    /// + b Q` ([`window_lever`]): for a window on one straight edge the turn along the edge
    /// is not seen at all, and a fit that took the windows at their centres found 0.42
    /// degree where `target-sweep`'s bricks had turned by 0.72 degree. The similarity
    /// `D_i = t + a X_i + b Y_i` (`D_i` the displacement less `field`'s,
    /// `X_i = p_i - c + P_i`, `Y_i = J (p_i - c) + Q_i`, `c` the region's centre) is fitted
    /// to the inliers by least squares; their mean is then off the centre's displacement `t` by `a X + b Y` (`X`,
    /// `Y` the means), less the camera's linear field from the centroid to the centre when
    /// `field` is `None` (the caller removes the camera's motion at the inliers' centroid).
    fn turn_at_centre(
        &mut self,
        field: Option<(f64, f64)>,
        camera: Option<(f64, f64)>,
    ) -> Option<UnkeptTurn> {
        let (x0, y0) = self.centre_px();
        let (fa, fb) = field.unwrap_or((0.0, 0.0));
        // (X, Y, D) per inlier.
        let mut rows: Vec<[f64; 6]> = Vec::new();
        for (p, r) in self.points.iter().zip(&self.best_results) {
            if !r.usable {
                continue;
            }
            let ((px, py), (qx, qy)) = p.lever?;
            let (u, v) = (p.x - x0, p.y - y0);
            let d = (r.dx - (fa * u - fb * v), r.dy - (fb * u + fa * v));
            rows.push([u + px, v + py, -v + qx, u + qy, d.0, d.1]);
        }
        let n = rows.len();
        if n < 4 {
            return None;
        }
        let nf = n as f64;
        let mut m = [0.0f64; 6];
        for r in &rows {
            for (mk, rk) in m.iter_mut().zip(r) {
                *mk += rk / nf;
            }
        }
        let (mut nxx, mut nxy, mut nyy, mut rx, mut ry) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for r in &rows {
            let x = (r[0] - m[0], r[1] - m[1]);
            let y = (r[2] - m[2], r[3] - m[3]);
            let d = (r[4] - m[4], r[5] - m[5]);
            nxx += x.0 * x.0 + x.1 * x.1;
            nxy += x.0 * y.0 + x.1 * y.1;
            nyy += y.0 * y.0 + y.1 * y.1;
            rx += x.0 * d.0 + x.1 * d.1;
            ry += y.0 * d.0 + y.1 * d.1;
        }
        let det = nxx * nyy - nxy * nxy;
        if det <= 0.0 || !det.is_finite() {
            return None;
        }
        let (ia, ib, ic) = (nyy / det, -nxy / det, nxx / det);
        let (a, b) = (ia * rx + ib * ry, ib * rx + ic * ry);
        let mut res = std::mem::take(&mut self.sort_buf);
        res.clear();
        let mut ss = 0.0;
        for r in &rows {
            let e = (
                r[4] - m[4] - a * (r[0] - m[0]) - b * (r[2] - m[2]),
                r[5] - m[5] - a * (r[1] - m[1]) - b * (r[3] - m[3]),
            );
            ss += e.0 * e.0 + e.1 * e.1;
            res.push(e.0.hypot(e.1));
        }
        let spread_px = 1.4826 * super::attempt::median(&mut res);
        self.sort_buf = res;
        let s2 = ss / (2.0 * nf - 4.0).max(1.0);
        let mut bx = a * m[0] + b * m[2];
        let mut by = a * m[1] + b * m[3];
        if let (None, Some((ca, cb))) = (field, camera) {
            // The inliers' centroid less the centre (the means of `X`, `Y` hold it).
            let (mut su, mut sv) = (0.0, 0.0);
            for (p, r) in self.points.iter().zip(&self.best_results) {
                if r.usable {
                    su += p.x - x0;
                    sv += p.y - y0;
                }
            }
            let (u, v) = (su / nf, sv / nf);
            bx -= ca * u - cb * v;
            by -= cb * u + ca * v;
        }
        let xm2 = m[0] * m[0] + m[1] * m[1];
        let xy = m[0] * m[2] + m[1] * m[3];
        let ym2 = m[2] * m[2] + m[3] * m[3];
        let var = s2 * (ia * xm2 + 2.0 * ib * xy + ic * ym2);
        // The turn beyond the one the windows' consensus was taken about, in its standard
        // errors.
        let (za, zb) = field.or(camera).unwrap_or((0.0, 0.0));
        let z = ((a - za).abs() / (s2 * ia).max(1e-300).sqrt())
            .max((b - zb).abs() / (s2 * ic).max(1e-300).sqrt());
        Some(UnkeptTurn {
            spread_px,
            bias_px: bx.hypot(by),
            bias_se_px: var.max(0.0).sqrt(),
            z: if z.is_nan() { 0.0 } else { z },
        })
    }

    /// Length of the mean next step of the inliers of the last attempt kept (`best_results`,
    /// [`super::attempt::PointResult::next`]), px; infinite when no inlier could take one.
    fn unconverged_px(&self) -> f64 {
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
        for r in self.best_results.iter().filter(|r| r.usable) {
            if r.next.0.is_finite() && r.next.1.is_finite() {
                sx += r.next.0;
                sy += r.next.1;
                n += 1;
            }
        }
        if n == 0 {
            return f64::INFINITY;
        }
        (sx / n as f64).hypot(sy / n as f64)
    }

    /// The robust spread of the inliers of the last attempt kept (`best_results`) about their
    /// mean, as [`super::attempt::combine`] takes it, after the linear field `[[a, -b], [b,
    /// a]] p` has been taken from each one's displacement at its frame-0 position `p`.
    fn spread_without(&mut self, a: f64, b: f64) -> f64 {
        let (x0, y0) = self.centre_px();
        let own = |p: &super::reference::TrackPoint, r: &super::attempt::PointResult| {
            let (u, v) = (p.x - x0, p.y - y0);
            (r.dx - (a * u - b * v), r.dy - (b * u + a * v))
        };
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
        for (p, r) in self.points.iter().zip(&self.best_results) {
            if r.usable {
                let e = own(p, r);
                sx += e.0;
                sy += e.1;
                n += 1;
            }
        }
        if n == 0 {
            return 0.0;
        }
        let (mx, my) = (sx / n as f64, sy / n as f64);
        self.sort_buf.clear();
        for (p, r) in self.points.iter().zip(&self.best_results) {
            if r.usable {
                let e = own(p, r);
                self.sort_buf.push((e.0 - mx).hypot(e.1 - my));
            }
        }
        1.4826 * super::attempt::median(&mut self.sort_buf)
    }

    /// The dense fit of a noise-limited target's region from the attempt `best` (standard
    /// error `window_sigma_px`), seen by a camera with linear part `camera`; `None` for any
    /// other target or when the fit fails or disagrees ([`super::dense::DenseTarget::refine`]).
    fn dense_refine(
        &mut self,
        frame: &Frame,
        best: &Attempt,
        camera: Option<(f64, f64)>,
        window_sigma_px: f64,
    ) -> Option<(super::dense::DenseSample, Option<super::dense::DenseTurn>)> {
        self.dense.as_ref()?;
        // The largest half-diagonal of the windows: how far a window's lever can reach.
        let reach = self
            .points
            .iter()
            .filter_map(|p| p.levels[0].as_ref())
            .map(|t| t.half as f64 * std::f64::consts::SQRT_2)
            .fold(0.0, f64::max);
        // The point the windows' result is the displacement of, and their linear part there.
        let (at, ab) = if best.rot_rad != 0.0 {
            (
                self.centre_px(),
                (best.rot_rad.cos() - 1.0, best.rot_rad.sin()),
            )
        } else {
            (self.inlier_centroid(), camera.unwrap_or((0.0, 0.0)))
        };
        self.dense
            .as_mut()?
            .refine(frame, at, (best.dx, best.dy), ab, window_sigma_px, reach)
    }

    /// `own` (the radial standard error of the windows' mean) with, for inter-coded frames
    /// ([`TrackParams::inter_coded`]), the motion vectors' rounding for the target's recent
    /// image motion `d` added in quadrature: an error common to all windows that neither
    /// their scatter, their residual nor the noise shows ([`crate::track::noise::CodedMotion`]).
    /// Raw and intra-coded frames keep `own`.
    fn with_codec_term(&mut self, own: f64, d: (f64, f64)) -> f64 {
        match self.noise.as_mut() {
            Some(m) if self.params.inter_coded => own.hypot(m.coded.sigma(d, own)),
            _ => own,
        }
    }

    /// The white-noise model of this target's level-0 windows. For `sobel2` the two
    /// channels are the smoothed image correlated with a Gaussian derivative along one axis
    /// and a Gaussian along the other ([`super::region::SOBEL2_SIGMA`]): the same noise
    /// through two kernels ([`NoiseModel::new_channels`]).
    fn noise_model(&self) -> crate::track::noise::NoiseModel {
        use crate::track::filter::{gaussian_derivative_kernel, gaussian_kernel};
        use crate::track::noise::{NoiseModel, WindowGradients};
        let nch = super::region::channel_count(&self.params);
        let wins: Vec<WindowGradients<'_>> = self
            .points
            .iter()
            .filter_map(|p| p.levels[0].as_ref())
            .filter(|t| t.nch == nch)
            .map(|t| WindowGradients {
                cx: t.cx as i64,
                cy: t.cy as i64,
                half: t.half,
                gx: &t.gx,
                gy: &t.gy,
                hinv: t.hinv,
            })
            .collect();
        if wins.len() != self.points.len() {
            return NoiseModel::default();
        }
        let smooth = gaussian_kernel(self.params.smooth_sigma_px);
        if nch == 1 {
            return NoiseModel::new(&wins, &smooth);
        }
        let full = |a: &[f32], b: &[f32]| -> Vec<f32> {
            let mut c = vec![0.0f32; a.len() + b.len() - 1];
            for (i, &x) in a.iter().enumerate() {
                for (j, &y) in b.iter().enumerate() {
                    c[i + j] += x * y;
                }
            }
            c
        };
        let d = full(
            &smooth,
            &gaussian_derivative_kernel(super::region::SOBEL2_SIGMA),
        );
        let g = full(&smooth, &gaussian_kernel(super::region::SOBEL2_SIGMA));
        NoiseModel::new_channels(&wins, &[(d.clone(), g.clone()), (g, d)])
    }

    /// Share of the region inside the frame at the attempt's result (NaN when not finite).
    fn inside_share(&self, frame: &Frame, a: &Attempt) -> f64 {
        let (fw, fh) = (frame.width() as f64, frame.height() as f64);
        let x0 = self.roi.x as f64 + a.dx;
        let y0 = self.roi.y as f64 + a.dy;
        let ix = (x0 + self.roi.w as f64).min(fw) - x0.max(0.0);
        let iy = (y0 + self.roi.h as f64).min(fh) - y0.max(0.0);
        ix.max(0.0) * iy.max(0.0) / (self.roi.w as f64 * self.roi.h as f64)
    }
}

/// What a turn the translation consensus did not keep means for its mean
/// ([`TargetTracker::unkept_turn`]).
#[derive(Clone, Copy, Debug)]
struct UnkeptTurn {
    /// Robust spread of the inliers about the fitted similarity, px.
    spread_px: f64,
    /// Length of the turn's displacement from the inliers' centroid to the region's centre,
    /// px: an error of the mean as the centre's displacement.
    bias_px: f64,
    /// Radial standard error of that length (the fitted turn's covariance).
    bias_se_px: f64,
    /// The fitted turn beyond the windows' field (or the camera's), in its standard errors.
    z: f64,
}

/// Where a window matched by translation sees a linear field about its centre: the field
/// `[[a, -b], [b, a]] x` over the window moves its translation estimate by `a P + b Q` to
/// first order, `P = H^-1 sum g (g . x)`, `Q = H^-1 sum g (g . J x)` (`g` the template's
/// gradient at offset `x` from the window's centre, `H = sum g g^T`, `J x = (-y, x)`): the
/// least-squares translation of the field's displacements weighted by the window's gradients,
/// which is the field at the centre only for a texture symmetric about it. Returns `(P, Q)`,
/// px per unit of `a` and `b`.
pub(super) fn window_lever(t: &crate::track::lk::LevelTemplate) -> ((f64, f64), (f64, f64)) {
    let side = t.side();
    let h = t.half as f64;
    let (mut s1, mut s2) = ((0.0f64, 0.0f64), (0.0f64, 0.0f64));
    for (i, (&gx, &gy)) in t.gx.iter().zip(&t.gy).enumerate() {
        let k = i % (side * side);
        let (x, y) = ((k % side) as f64 - h, (k / side) as f64 - h);
        let (gx, gy) = (gx as f64, gy as f64);
        let along = gx * x + gy * y;
        let across = gy * x - gx * y;
        s1.0 += gx * along;
        s1.1 += gy * along;
        s2.0 += gx * across;
        s2.1 += gy * across;
    }
    let [ha, hb, hc] = t.hinv;
    (
        (ha * s1.0 + hb * s1.1, hb * s1.0 + hc * s1.1),
        (ha * s2.0 + hb * s2.1, hb * s2.0 + hc * s2.1),
    )
}

/// The quantile of Student's t with `dof` degrees of freedom at the confidence of the normal
/// quantile `z` (Cornish-Fisher expansion, within 3 % of the exact value from 4 degrees of
/// freedom at `z = 3`: 6.42 for 6.62, 4.27 for 4.28 at 8); a test of a fitted parameter
/// against its standard error estimated from the same residuals needs it.
fn student_t(z: f64, dof: f64) -> f64 {
    let v = dof.max(1.0);
    let (z2, z3) = (z * z, z * z * z);
    let (z5, z7) = (z3 * z2, z3 * z2 * z2);
    z + (z3 + z) / (4.0 * v)
        + (5.0 * z5 + 16.0 * z3 + 3.0 * z) / (96.0 * v * v)
        + (3.0 * z7 + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / (384.0 * v * v * v)
}
