//! Frequency programs for the frequency-shift tests: a mode whose frequency steps or wobbles,
//! as the *scene time* to render at each real time, so a scene that moves with one fixed
//! frequency `f0` (the synthetic source's sine) moves with `f(t)` instead.
//!
//! A sine of `f0` rendered at scene time `tau(t)` has the phase `2 pi f0 tau(t)`; making that
//! `2 pi integral_0^t f(u) du` gives `tau(t) = integral_0^t f(u) du / f0`. The phase is
//! continuous, so a step is a pure change of frequency (no jump in displacement that would
//! put a broadband step into the spectrum).

use std::f64::consts::TAU;

/// How the frequency varies, as a ratio to the scene's own frequency.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FrequencyProgram {
    /// `f = f0` until `at_s`, then `f0 (1 + percent / 100)` (negative: a drop).
    Step { at_s: f64, percent: f64 },
    /// `f = f0 (1 + percent / 100 x sin(2 pi t / period_s))`.
    Wobble { percent: f64, period_s: f64 },
}

impl FrequencyProgram {
    /// The frequency at `t_s` relative to the scene's.
    pub fn ratio(&self, t_s: f64) -> f64 {
        match *self {
            FrequencyProgram::Step { at_s, percent } => {
                if t_s < at_s {
                    1.0
                } else {
                    1.0 + percent / 100.0
                }
            }
            FrequencyProgram::Wobble { percent, period_s } => {
                1.0 + percent / 100.0 * (TAU * t_s / period_s).sin()
            }
        }
    }

    /// The scene time to render at real time `t_s` (`integral_0^t ratio`).
    pub fn scene_time_s(&self, t_s: f64) -> f64 {
        match *self {
            FrequencyProgram::Step { at_s, percent } => {
                if t_s < at_s {
                    t_s
                } else {
                    at_s + (t_s - at_s) * (1.0 + percent / 100.0)
                }
            }
            FrequencyProgram::Wobble { percent, period_s } => {
                let w = TAU / period_s;
                t_s + percent / 100.0 * (1.0 - (w * t_s).cos()) / w
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_time_is_the_integral_of_the_ratio() {
        for p in [
            FrequencyProgram::Step {
                at_s: 3.0,
                percent: -3.0,
            },
            FrequencyProgram::Wobble {
                percent: 0.5,
                period_s: 4.0,
            },
        ] {
            let dt = 1e-4;
            let mut integral = 0.0;
            for k in 0..100_000 {
                let t = (k as f64 + 0.5) * dt;
                integral += p.ratio(t) * dt;
            }
            assert!((integral - p.scene_time_s(10.0)).abs() < 1e-6, "{p:?}");
        }
        let s = FrequencyProgram::Step {
            at_s: 3.0,
            percent: -3.0,
        };
        assert_eq!(s.ratio(2.9), 1.0);
        assert!((s.ratio(3.1) - 0.97).abs() < 1e-12);
    }
}
