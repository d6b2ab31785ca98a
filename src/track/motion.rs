//! Motion prediction for a target: where to start the solver in the next frame.
//!
//! Three predictors run side by side on the accepted displacements: hold (the last value),
//! constant velocity and constant acceleration. Each keeps an exponential average of its own
//! recent error, and the one that has predicted best lately is used. Smooth vibration and a
//! free fall favour velocity and acceleration; camera jitter favours holding, since
//! extrapolating a random step doubles it. The recent errors of the chosen predictor
//! ("innovations") say how far off the next start may be, which sets how many pyramid levels
//! the solver needs.

/// A prediction for one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prediction {
    /// The chosen predictor's displacement, px.
    pub d: (f64, f64),
    /// The last accepted displacement, px.
    pub hold: (f64, f64),
    /// Frames since the last accepted one (1 = the previous frame was accepted).
    pub gap: u64,
    /// Expected error of `d`, px (twice the recent worst innovation, plus a floor).
    pub uncertainty_px: f64,
    /// How far from `d` the target may be by now, px: `uncertainty_px` once for every frame
    /// the predictors extrapolate across the gap and, where they hold (a longer gap), the
    /// distance the last velocity covers in it (infinite there if no velocity is known yet).
    pub bound_px: f64,
}

/// Weight of the newest error in each predictor's running average.
const EMA_WEIGHT: f64 = 0.3;
/// Predictors used across a gap of at most this many frames; beyond it, hold.
const MAX_EXTRAPOLATE_FRAMES: u64 = 3;

/// The motion history of one target.
#[derive(Clone, Debug)]
pub struct MotionModel {
    /// Accepted (frame, dx, dy), newest first.
    hist: [Option<(u64, f64, f64)>; 3],
    /// Running error of hold, constant velocity, constant acceleration, px.
    err: [f64; 3],
    /// Recent innovations of the chosen predictor, px.
    innov: [f64; 4],
}

impl Default for MotionModel {
    fn default() -> Self {
        Self {
            // Frame 0 is the reference: displacement zero by definition.
            hist: [Some((0, 0.0, 0.0)), None, None],
            err: [1.0, 0.5, 0.75],
            innov: [0.0; 4],
        }
    }
}

impl MotionModel {
    /// What each predictor says for frame `k` (hold, velocity, acceleration).
    fn candidates(&self, k: u64) -> [Option<(f64, f64)>; 3] {
        let [h0, h1, h2] = self.hist;
        let Some((k0, x0, y0)) = h0 else {
            return [None, None, None];
        };
        let ahead = k.saturating_sub(k0) as f64;
        let mut out = [Some((x0, y0)), None, None];
        if k.saturating_sub(k0) > MAX_EXTRAPOLATE_FRAMES {
            return out;
        }
        if let Some((k1, x1, y1)) = h1 {
            let g = k0.saturating_sub(k1).max(1) as f64;
            let (vx, vy) = ((x0 - x1) / g, (y0 - y1) / g);
            out[1] = Some((x0 + vx * ahead, y0 + vy * ahead));
            if let Some((k2, x2, y2)) = h2 {
                // Acceleration only over consecutive frames: uneven spacing amplifies noise.
                if k0 - k1 == 1 && k1 - k2 == 1 {
                    let (ax, ay) = (x0 - 2.0 * x1 + x2, y0 - 2.0 * y1 + y2);
                    let t = ahead;
                    out[2] = Some((
                        x0 + vx * t + 0.5 * ax * t * (t + 1.0),
                        y0 + vy * t + 0.5 * ay * t * (t + 1.0),
                    ));
                }
            }
        }
        out
    }

    /// The prediction for frame `k`.
    pub fn predict(&self, k: u64) -> Prediction {
        let c = self.candidates(k);
        let mut best = 0;
        for (i, cand) in c.iter().enumerate().skip(1) {
            if cand.is_some() && self.err[i] < self.err[best] {
                best = i;
            }
        }
        let hold = c[0].unwrap_or((0.0, 0.0));
        let gap = self.hist[0]
            .map(|h| k.saturating_sub(h.0))
            .unwrap_or(u64::MAX);
        let uncertainty_px = self.innov.iter().cloned().fold(0.0, f64::max) * 2.0 + 0.5;
        let extrapolated = gap.min(MAX_EXTRAPOLATE_FRAMES) as f64;
        let held = gap > MAX_EXTRAPOLATE_FRAMES;
        let speed = match self.hist {
            [Some((k0, x0, y0)), Some((k1, x1, y1)), _] => {
                (x0 - x1).hypot(y0 - y1) / k0.saturating_sub(k1).max(1) as f64
            }
            _ => f64::INFINITY,
        };
        Prediction {
            d: c[best].unwrap_or(hold),
            hold,
            gap,
            uncertainty_px,
            bound_px: uncertainty_px * extrapolated + if held { speed * gap as f64 } else { 0.0 },
        }
    }

    /// Records the accepted displacement `d` of frame `k`.
    pub fn accept(&mut self, k: u64, d: (f64, f64)) {
        let c = self.candidates(k);
        let chosen = self.predict(k).d;
        for (i, p) in c.iter().enumerate() {
            if let Some(p) = p {
                let e = ((p.0 - d.0).powi(2) + (p.1 - d.1).powi(2)).sqrt();
                self.err[i] = (1.0 - EMA_WEIGHT) * self.err[i] + EMA_WEIGHT * e;
            }
        }
        let innov = ((chosen.0 - d.0).powi(2) + (chosen.1 - d.1).powi(2)).sqrt();
        let gap = self.hist[0].map(|h| k.saturating_sub(h.0)).unwrap_or(1);
        if gap > 1 {
            // After a loss the old innovations say nothing about the motion now.
            self.innov = [innov.min(8.0); 4];
        } else {
            self.innov.rotate_left(1);
            self.innov[3] = innov;
        }
        self.hist = [Some((k, d.0, d.1)), self.hist[0], self.hist[1]];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_velocity_and_acceleration_are_predicted() {
        let mut m = MotionModel::default();
        for k in 1..10u64 {
            m.accept(k, (2.0 * k as f64, 0.5 * (k * k) as f64));
        }
        let p = m.predict(10);
        assert!((p.d.0 - 20.0).abs() < 1e-9, "{p:?}");
        assert!((p.d.1 - 50.0).abs() < 1e-9, "{p:?}");
        assert!(p.uncertainty_px < 1.0);
        assert_eq!(p.gap, 1);
        assert_eq!(p.bound_px, p.uncertainty_px);
    }

    #[test]
    fn jitter_prefers_holding() {
        let mut m = MotionModel::default();
        for k in 1..40u64 {
            let j = if k % 2 == 0 { 3.0 } else { -3.0 };
            m.accept(k, (j, 0.0));
        }
        let p = m.predict(40);
        assert!((p.d.0 - p.hold.0).abs() < 1e-9, "{p:?}");
        assert!(p.uncertainty_px > 6.0);
    }

    #[test]
    fn a_long_gap_holds_the_last_value() {
        let mut m = MotionModel::default();
        m.accept(1, (1.0, 0.0));
        m.accept(2, (2.0, 0.0));
        let p = m.predict(10);
        assert_eq!(p.d, (2.0, 0.0));
        assert_eq!(p.gap, 8);
        // Held: 8 frames at the last speed, 1 px a frame, beyond 3 frames' uncertainty.
        assert!(
            (p.bound_px - (p.uncertainty_px * 3.0 + 8.0)).abs() < 1e-9,
            "{p:?}"
        );
        // Across a short gap the predictors extrapolate: only the uncertainty grows.
        let p = m.predict(4);
        assert_eq!(p.gap, 2);
        assert_eq!(p.bound_px, p.uncertainty_px * 2.0);
    }
}
