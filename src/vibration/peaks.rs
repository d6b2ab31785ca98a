//! Peak picking on a PSD: candidates above the noise threshold, a sub-bin frequency, and the
//! half-power bandwidth.
//!
//! Sub-bin frequency: a parabola through the logarithm of the three bins around the maximum
//! (Gaussian interpolation). A Hann main lobe is close to a Gaussian in log, so this is
//! unbiased to a few hundredths of a bin for a tone and for a resonance wider than a bin,
//! where the plain maximum is off by up to half a bin (1.5 % at 1.8 Hz with 1024 samples at
//! 30 fps).
//!
//! Half-power bandwidth: the two half-peak crossings, interpolated linearly between bins. The
//! window widens every peak by its own half-power width; the resonance's width is recovered by
//! treating the observed peak as a Voigt profile (a Lorentzian resonance convolved with a
//! Gaussian-like window lobe) and inverting Olivero's approximation
//! `f_V = 0.5346 f_L + sqrt(0.2166 f_L^2 + f_G^2)`. When the observed width is within 10 % of the
//! window's, the resonance is not resolved and no half-power damping is given.

use super::noise;

/// What counts as a mode in a spectrum.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PeakParams {
    /// Lowest frequency searched, Hz.
    pub min_frequency_hz: f64,
    /// Highest frequency searched, Hz (capped at 0.45 x the sample rate).
    pub max_frequency_hz: f64,
    /// At most this many modes, the strongest first.
    pub max_modes: usize,
    /// Probability that pure noise yields one or more modes in an analysis.
    pub false_alarm_probability: f64,
    /// Half width of the running floor, bins.
    pub floor_half_width_bins: usize,
}

impl Default for PeakParams {
    fn default() -> Self {
        PeakParams {
            min_frequency_hz: 0.5,
            max_frequency_hz: 12.0,
            max_modes: 4,
            false_alarm_probability: 1e-3,
            floor_half_width_bins: 24,
        }
    }
}

/// A detected peak.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Peak {
    /// Bin of the maximum.
    pub bin: usize,
    /// Sub-bin (log-parabolic) frequency, Hz.
    pub frequency_hz: f64,
    /// Interpolated peak density.
    pub psd_peak: f64,
    /// Mean noise floor at the peak.
    pub floor: f64,
    /// Observed half-power width, Hz (before the window correction); `None` when a crossing
    /// is missing (a neighbour too close).
    pub observed_width_hz: Option<f64>,
    /// Resonance half-power width after the window correction, Hz; `None` when unresolved.
    pub width_hz: Option<f64>,
    /// Half-power crossings, Hz.
    pub edges_hz: Option<(f64, f64)>,
}

/// The resonance width from an observed Voigt width `fv` and the window's width `fg`.
pub fn lorentz_width(fv: f64, fg: f64) -> Option<f64> {
    if fv <= 1.1 * fg {
        return None;
    }
    let (a, b) = (0.5346, 0.2166);
    let qa = a * a - b;
    let disc = 4.0 * a * a * fv * fv - 4.0 * qa * (fv * fv - fg * fg);
    if disc < 0.0 {
        return None;
    }
    Some((2.0 * a * fv - disc.sqrt()) / (2.0 * qa))
}

/// Peaks of `psd` (bins `df_hz` apart) above the noise threshold, strongest first. `nu` is the
/// equivalent degrees of freedom of one value; `window_bins` the window's own half-power width.
pub fn pick(psd: &[f64], df_hz: f64, nu: f64, window_bins: f64, p: &PeakParams) -> Vec<Peak> {
    let n = psd.len();
    if n < 5 {
        return Vec::new();
    }
    let lo = ((p.min_frequency_hz / df_hz).ceil() as usize).max(2);
    let hi = ((p.max_frequency_hz / df_hz).floor() as usize).min(n - 3);
    if hi <= lo {
        return Vec::new();
    }
    let fl = noise::floor(psd, p.floor_half_width_bins, nu);
    let factor = noise::threshold_factor(p.false_alarm_probability, hi - lo + 1, nu);
    let mut cands: Vec<usize> = (lo..=hi)
        .filter(|&k| {
            psd[k] > psd[k - 1] && psd[k] >= psd[k + 1] && psd[k] > factor * fl[k] && fl[k] > 0.0
        })
        .collect();
    cands.sort_by(|&a, &b| psd[b].total_cmp(&psd[a]));
    let mut out: Vec<Peak> = Vec::new();
    for k in cands {
        // A lower maximum within three bins of a stronger one is its shoulder (or leakage),
        // and so is one not separated from it by a valley deeper than chi-square scatter
        // ([`noise::valley_ratio`]): a noisy resonance (few Welch segments) has several local
        // maxima on one hump. Within the stronger one's half-power band the two cannot be
        // told apart anyway.
        // Two maxima are separate when the PSD between them drops to the mean noise floor
        // (there is noise between them: on a resonance skirt a few times above the floor a
        // chi-square dip that deep is rare), or, on one raised stretch, when the dip is deeper
        // than chi-square scatter.
        // And a maximum that the stronger one's resonance skirt explains (a Lorentzian of
        // its observed width, plus the floor, times the chi-square 99.9 % point) is a bump on
        // that skirt, not a second mode.
        let deep = noise::valley_ratio(nu).max(2.0);
        let skirt_q = noise::chi2_ratio_quantile(0.999, nu);
        if out.iter().any(|q| {
            let (a, b) = (q.bin.min(k), q.bin.max(k));
            let below = (a..=b).any(|j| psd[j] <= fl[j]);
            let valley = psd[a..=b].iter().copied().fold(f64::INFINITY, f64::min);
            let width_bins = q.observed_width_hz.unwrap_or(0.0) / df_hz;
            let hwhm_bins = (0.5 * width_bins).max(0.5 * window_bins).max(0.5);
            let x = (k as f64 - q.bin as f64) / hwhm_bins;
            let skirt = (q.psd_peak / (1.0 + x * x) + fl[k]) * skirt_q;
            (q.bin.abs_diff(k) as f64) <= width_bins.max(3.0)
                || (!below && valley * deep > psd[k])
                || psd[k] <= skirt
        }) {
            continue;
        }
        out.push(describe(psd, k, df_hz, fl[k], window_bins));
        if out.len() >= p.max_modes {
            break;
        }
    }
    out
}

fn describe(psd: &[f64], k: usize, df: f64, floor: f64, window_bins: f64) -> Peak {
    let l = |v: f64| v.max(1e-300).ln();
    let (a, b, c) = (l(psd[k - 1]), l(psd[k]), l(psd[k + 1]));
    let den = a - 2.0 * b + c;
    let delta = if den < 0.0 {
        (0.5 * (a - c) / den).clamp(-0.5, 0.5)
    } else {
        0.0
    };
    let peak = (b - 0.25 * (a - c) * delta).exp();
    let half = 0.5 * peak;
    // Walk down each side to the first half-power crossing.
    let cross = |dir: isize| -> Option<f64> {
        let mut j = k as isize;
        loop {
            let nj = j + dir;
            if nj < 0 || nj as usize >= psd.len() {
                return None;
            }
            let (v0, v1) = (psd[j as usize], psd[nj as usize]);
            if v1 <= half {
                let u = (v0 - half) / (v0 - v1);
                return Some((j as f64 + dir as f64 * u) * df);
            }
            // Through noise ripples, but not up into a stronger neighbour.
            if v1 > peak || nj.abs_diff(k as isize) > 64 {
                return None;
            }
            j = nj;
        }
    };
    let edges = cross(-1).zip(cross(1));
    let observed = edges.map(|(a, b)| b - a);
    Peak {
        bin: k,
        frequency_hz: (k as f64 + delta) * df,
        psd_peak: peak,
        floor,
        observed_width_hz: observed,
        width_hz: observed.and_then(|w| lorentz_width(w, window_bins * df)),
        edges_hz: edges,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn voigt_inversion_is_exact_at_the_ends() {
        // No window: the Lorentzian width comes back.
        let fl = lorentz_width(0.5346 * 2.0 + (0.2166f64 * 4.0 + 1.0).sqrt(), 1.0).unwrap();
        assert!((fl - 2.0).abs() < 1e-9, "{fl}");
        assert!(lorentz_width(1.05, 1.0).is_none());
    }

    #[test]
    fn a_lorentzian_peak_is_found_between_bins_with_its_width() {
        // True peak at bin 40.3, half-power width 4 bins, flat floor 1e-3 of the peak.
        let df = 0.05;
        let psd: Vec<f64> = (0..200)
            .map(|k| {
                let x = (k as f64 - 40.3) / 2.0;
                1.0 / (1.0 + x * x) + 1e-3
            })
            .collect();
        let p = PeakParams {
            min_frequency_hz: 0.2,
            max_frequency_hz: 9.0,
            ..Default::default()
        };
        let peaks = pick(&psd, df, 1e6, 0.0, &p);
        assert_eq!(peaks.len(), 1);
        let q = peaks[0];
        assert_eq!(q.bin, 40);
        assert!(
            (q.frequency_hz / df - 40.3).abs() < 0.05,
            "{}",
            q.frequency_hz / df
        );
        let w = q.observed_width_hz.unwrap() / df;
        assert!((w - 4.0).abs() < 0.15, "{w}");
    }

    #[test]
    fn flat_spectrum_has_no_peak_and_shoulders_are_merged() {
        let psd = vec![1.0; 100];
        assert!(pick(&psd, 0.1, 40.0, 1.44, &PeakParams::default()).is_empty());
        let mut psd = vec![1.0; 100];
        psd[50] = 100.0;
        psd[52] = 90.0;
        psd[51] = 80.0;
        let peaks = pick(&psd, 0.1, 40.0, 1.44, &PeakParams::default());
        assert_eq!(peaks.len(), 1, "{peaks:?}");
    }
}
