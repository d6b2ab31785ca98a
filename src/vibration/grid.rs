//! Resampling a target's samples onto an even time grid, with the gaps marked.
//!
//! Spectra need evenly spaced samples, but a camera drops frames, the clock jitters, and the
//! tracker marks some samples `Suspect` or `Lost`. Each grid point gets the interpolation of
//! the usable samples around it (cubic, the four-point Lagrange polynomial through the two on
//! each side, when the outer ones are near; linear otherwise), but only when the two around it
//! are at most `max_bridge_samples + 1` grid steps apart (plus half a step of jitter). Longer holes stay
//! holes: the grid point is marked invalid, and the Welch estimator then drops every segment
//! that touches it ([`super::welch`]). Why not fill them: a zero or a held value inside a
//! segment is a step, and a step has a broadband spectrum that lifts the floor; periodic
//! drop-outs (a camera that loses every 10th frame) would put a comb of false peaks at the
//! drop-out rate. A bridge is not free of that either: its error repeats with the drop-outs
//! and modulates a strong mode into sidebands at `k x drop rate +- f`. A linear bridge of one
//! sample errs by `1 - cos(2 pi f / rate)` of the mode's amplitude (7 % for 1.8 Hz at 30 fps,
//! enough for sidebands 20 times over the floor); the cubic one by about the fourth power of
//! that step (0.3 %), below the floor.

use super::VibrationError;

/// One sample of a target as the tracker gave it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    /// Time of the frame, s (any origin; increasing).
    pub time_s: f64,
    /// Horizontal displacement (px or mm; the spectra carry the same unit squared per Hz).
    pub dx: f64,
    /// Vertical displacement (same unit as `dx`).
    pub dy: f64,
    /// False for a `Suspect` or `Lost` sample (or any sample the caller distrusts): it never
    /// enters a spectrum.
    pub usable: bool,
}

/// Evenly spaced samples with a validity mask.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    /// Sample rate of the grid, Hz.
    pub rate_hz: f64,
    /// Time of grid point 0, s.
    pub start_s: f64,
    /// Horizontal displacement at each grid point (0 where invalid).
    pub dx: Vec<f64>,
    /// Vertical displacement at each grid point (0 where invalid).
    pub dy: Vec<f64>,
    /// True where the grid point has a value.
    pub valid: Vec<bool>,
    /// Grid points filled by a bridge over a short hole (dropped frames, lost samples).
    pub bridged: usize,
}

impl Grid {
    /// A grid from samples that are already evenly spaced (all valid).
    pub fn uniform(dx: Vec<f64>, dy: Vec<f64>, rate_hz: f64) -> Result<Grid, VibrationError> {
        if dx.len() != dy.len() {
            return Err(VibrationError::BadInput {
                reason: format!("dx has {} samples but dy has {}", dx.len(), dy.len()),
            });
        }
        check_rate(rate_hz)?;
        let valid = dx
            .iter()
            .zip(&dy)
            .map(|(a, b)| a.is_finite() && b.is_finite())
            .collect::<Vec<_>>();
        let clean = |v: Vec<f64>| {
            v.into_iter()
                .map(|x| if x.is_finite() { x } else { 0.0 })
                .collect()
        };
        Ok(Grid {
            rate_hz,
            start_s: 0.0,
            dx: clean(dx),
            dy: clean(dy),
            valid,
            bridged: 0,
        })
    }

    /// Number of grid points.
    pub fn len(&self) -> usize {
        self.valid.len()
    }

    /// True when the grid has no points.
    pub fn is_empty(&self) -> bool {
        self.valid.is_empty()
    }

    /// Number of invalid grid points.
    pub fn invalid(&self) -> usize {
        self.valid.iter().filter(|v| !**v).count()
    }

    /// Duration covered, s.
    pub fn duration_s(&self) -> f64 {
        self.len() as f64 / self.rate_hz
    }
}

fn check_rate(rate_hz: f64) -> Result<(), VibrationError> {
    if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 1.0e5) {
        return Err(VibrationError::BadParam {
            name: "rate_hz",
            value: rate_hz.to_string(),
            expected: "a sample rate in (0, 100000] Hz",
        });
    }
    Ok(())
}

/// Resamples `obs` (in time order) onto a grid of `rate_hz` starting at the first usable
/// sample and ending at the last. See the module doc for what happens at holes.
///
/// Errors when the times go backwards (naming the sample), when the rate is not positive, or
/// when fewer than two samples are usable.
pub fn resample(
    obs: &[Observation],
    rate_hz: f64,
    max_bridge_samples: usize,
) -> Result<Grid, VibrationError> {
    check_rate(rate_hz)?;
    for (i, w) in obs.windows(2).enumerate() {
        if w[1]
            .time_s
            .partial_cmp(&w[0].time_s)
            .is_none_or(|o| o.is_lt())
        {
            return Err(VibrationError::BadInput {
                reason: format!(
                    "sample {} at {} s comes before sample {} at {} s",
                    i + 1,
                    w[1].time_s,
                    i,
                    w[0].time_s
                ),
            });
        }
    }
    let usable: Vec<&Observation> = obs
        .iter()
        .filter(|o| o.usable && o.time_s.is_finite() && o.dx.is_finite() && o.dy.is_finite())
        .collect();
    if usable.len() < 2 {
        return Err(VibrationError::TooShort {
            have: usable.len(),
            need: 2,
        });
    }
    let dt = 1.0 / rate_hz;
    let t0 = usable[0].time_s;
    let span = usable[usable.len() - 1].time_s - t0;
    let n = (span * rate_hz + 0.5).floor() as usize + 1;
    let max_span_s = (max_bridge_samples as f64 + 1.5) * dt;
    let tol_s = 1e-6 * dt;
    let mut grid = Grid {
        rate_hz,
        start_s: t0,
        dx: vec![0.0; n],
        dy: vec![0.0; n],
        valid: vec![false; n],
        bridged: 0,
    };
    // `j` is the last usable sample at or before the grid time.
    let mut j = 0usize;
    for k in 0..n {
        let tg = t0 + k as f64 * dt;
        while j + 1 < usable.len() && usable[j + 1].time_s <= tg + tol_s {
            j += 1;
        }
        let a = usable[j];
        if (a.time_s - tg).abs() <= tol_s {
            grid.dx[k] = a.dx;
            grid.dy[k] = a.dy;
            grid.valid[k] = true;
            continue;
        }
        let Some(b) = usable.get(j + 1) else {
            continue;
        };
        if a.time_s > tg || b.time_s - a.time_s > max_span_s {
            continue;
        }
        // Cubic (four-point Lagrange) through the usable samples around, when the outer two
        // are each within one step and a half; linear otherwise.
        let outer = j
            .checked_sub(1)
            .map(|i| usable[i])
            .zip(usable.get(j + 2).copied())
            .filter(|(p, q)| {
                a.time_s - p.time_s <= 1.5 * dt + tol_s && q.time_s - b.time_s <= 1.5 * dt + tol_s
            });
        let (vx, vy) = match outer {
            Some((p, q)) => {
                let ts = [p.time_s, a.time_s, b.time_s, q.time_s];
                let w = lagrange_weights(&ts, tg);
                let pts = [p, a, *b, q];
                (
                    (0..4).map(|i| w[i] * pts[i].dx).sum(),
                    (0..4).map(|i| w[i] * pts[i].dy).sum(),
                )
            }
            None => {
                let u = (tg - a.time_s) / (b.time_s - a.time_s);
                (a.dx + u * (b.dx - a.dx), a.dy + u * (b.dy - a.dy))
            }
        };
        grid.dx[k] = vx;
        grid.dy[k] = vy;
        grid.valid[k] = true;
        if b.time_s - a.time_s > 1.5 * dt {
            grid.bridged += 1;
        }
    }
    Ok(grid)
}

/// Weights of the Lagrange polynomial through the four nodes `ts` (distinct, increasing) at
/// `t`.
fn lagrange_weights(ts: &[f64; 4], t: f64) -> [f64; 4] {
    let mut w = [1.0; 4];
    for (i, wi) in w.iter_mut().enumerate() {
        for (m, tm) in ts.iter().enumerate() {
            if m != i {
                *wi *= (t - tm) / (ts[i] - tm);
            }
        }
    }
    w
}

/// Mean of the samples marked valid; `nv` is their count (at least 1).
pub(crate) fn valid_mean(x: &[f64], valid: &[bool], nv: usize) -> f64 {
    x.iter()
        .zip(valid)
        .filter(|p| *p.1)
        .map(|p| p.0)
        .sum::<f64>()
        / nv.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(t: f64, v: f64, usable: bool) -> Observation {
        Observation {
            time_s: t,
            dx: v,
            dy: -v,
            usable,
        }
    }

    #[test]
    fn even_samples_come_back_unchanged() {
        let o: Vec<_> = (0..10)
            .map(|k| obs(k as f64 * 0.1, k as f64, true))
            .collect();
        let g = resample(&o, 10.0, 0).unwrap();
        assert_eq!(g.len(), 10);
        assert!(g.valid.iter().all(|v| *v));
        for k in 0..10 {
            assert!((g.dx[k] - k as f64).abs() < 1e-9);
            assert!((g.dy[k] + k as f64).abs() < 1e-9);
        }
    }

    #[test]
    fn jitter_is_interpolated_and_a_ramp_stays_exact() {
        // Times jittered by up to 0.3 steps; a linear ramp must come back exactly.
        let o: Vec<_> = (0..50)
            .map(|k| {
                let t = k as f64 * 0.1 + if k % 2 == 1 { 0.03 } else { -0.0 };
                obs(t, 2.0 * t, true)
            })
            .collect();
        let g = resample(&o, 10.0, 0).unwrap();
        for k in 0..g.len() {
            assert!(g.valid[k], "{k}");
            assert!((g.dx[k] - 2.0 * k as f64 * 0.1).abs() < 1e-9, "{k}");
        }
    }

    #[test]
    fn short_holes_are_bridged_and_long_ones_stay_invalid() {
        let mut o: Vec<_> = (0..40).map(|k| obs(k as f64, k as f64, true)).collect();
        o[5].usable = false; // one lost sample: bridged with max_bridge 1
        o.retain(|x| x.time_s != 10.0); // one dropped frame: bridged
        for x in o.iter_mut().filter(|x| (20.0..25.0).contains(&x.time_s)) {
            x.usable = false; // five lost: a hole
        }
        let g = resample(&o, 1.0, 1).unwrap();
        assert_eq!(g.len(), 40);
        assert!(g.valid[5] && g.valid[10]);
        assert!((g.dx[5] - 5.0).abs() < 1e-12 && (g.dx[10] - 10.0).abs() < 1e-12);
        assert_eq!(g.bridged, 2);
        assert!((20..25).all(|k| !g.valid[k]));
        assert!(g.valid[19] && g.valid[25]);
        assert_eq!(g.invalid(), 5);
        // Without bridging the single holes stay holes.
        let g0 = resample(&o, 1.0, 0).unwrap();
        assert!(!g0.valid[5] && !g0.valid[10]);
    }

    #[test]
    fn bad_input_is_named() {
        let o = vec![obs(1.0, 0.0, true), obs(0.5, 0.0, true)];
        let e = resample(&o, 10.0, 0).unwrap_err().to_string();
        assert!(e.contains("sample 1") && e.contains("0.5"), "{e}");
        let e = resample(&[obs(0.0, 0.0, true)], 10.0, 0).unwrap_err();
        assert!(matches!(e, VibrationError::TooShort { have: 1, .. }));
        let e = resample(&[], -1.0, 0).unwrap_err().to_string();
        assert!(e.contains("rate_hz"), "{e}");
        assert!(Grid::uniform(vec![0.0], vec![], 1.0).is_err());
    }
}
