//! The noise floor and the detection threshold: when is a peak a mode?
//!
//! A Welch PSD value of a noise-only band is the true density times `chi^2_nu / nu`, with `nu`
//! the equivalent degrees of freedom of the average ([`super::welch`]). The floor is estimated
//! locally (a running median over a few dozen bins, which a narrow peak does not move),
//! converted from median to mean with the chi-square median, and a bin is a candidate mode
//! only when it exceeds the floor times the `1 - p / m` quantile of `chi^2_nu / nu`, where `p`
//! is the false-alarm probability for the whole band and `m` the number of bins searched
//! (Bonferroni). On pure noise, then, a mode is reported in at most a fraction `p` of the
//! analyses, whatever the colour of the noise.

/// The standard normal quantile (Acklam's rational approximation, relative error < 1.2e-9).
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let p = p.clamp(1e-300, 1.0 - 1e-16);
    let lo = 0.02425;
    if p < lo {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - lo {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -normal_quantile(1.0 - p)
    }
}

/// The `p` quantile of `chi^2_nu / nu` (Wilson–Hilferty; within 1 % for `nu >= 4`).
pub fn chi2_ratio_quantile(p: f64, nu: f64) -> f64 {
    let nu = nu.max(1.0);
    let h = 2.0 / (9.0 * nu);
    (1.0 - h + normal_quantile(p) * h.sqrt()).powi(3).max(0.0)
}

/// The detection threshold as a multiple of the mean floor: the `1 - p / m` quantile of
/// `chi^2_nu / nu`.
pub fn threshold_factor(false_alarm_probability: f64, bins: usize, nu: f64) -> f64 {
    let m = bins.max(1) as f64;
    chi2_ratio_quantile(1.0 - false_alarm_probability / m, nu)
}

/// Quantile of the local PSD used for the floor (the median).
pub const FLOOR_QUANTILE: f64 = 0.5;

/// The floor's window grows with frequency: at least this fraction of the bin's frequency on
/// each side. A resonance's width grows with its frequency (`2 zeta f`), so a fixed number of
/// bins that ignores a narrow low mode is filled by a wide high one (a 2 %-damped 5.2 Hz mode
/// of a 60 s free decay is 12 bins wide, half of a +-24-bin window) and lifts the median to
/// its own height. +-30 % keeps the median on the noise up to about 3 % damping. The median of
/// a monotone floor (red noise, 1/f^2) over a symmetric window is its centre value, so the
/// wider window does not bias a sloping floor.
pub const FLOOR_FRACTION: f64 = 0.3;

/// Half width of the floor's window at bin `k`, bins: the larger of `half_width` and
/// [`FLOOR_FRACTION`] of `k`.
pub fn floor_half_width(k: usize, half_width: usize) -> usize {
    half_width.max((FLOOR_FRACTION * k as f64).round() as usize)
}

/// The mean noise floor under each bin: the running [`FLOOR_QUANTILE`] of `psd` over
/// [`floor_half_width`] bins on each side (clamped at the ends), divided by the same quantile
/// of `chi^2_nu / nu`.
pub fn floor(psd: &[f64], half_width: usize, nu: f64) -> Vec<f64> {
    let ratio = chi2_ratio_quantile(FLOOR_QUANTILE, nu).max(1e-6);
    let n = psd.len();
    let mut buf = Vec::with_capacity(2 * half_width + 1);
    (0..n)
        .map(|k| {
            let hw = floor_half_width(k, half_width);
            let a = k.saturating_sub(hw);
            let b = (k + hw + 1).min(n);
            buf.clear();
            buf.extend_from_slice(&psd[a..b]);
            let at = ((buf.len() - 1) as f64 * FLOOR_QUANTILE).round() as usize;
            let (_, m, _) = buf.select_nth_unstable_by(at, |x, y| x.total_cmp(y));
            *m / ratio
        })
        .collect()
}

/// How much deeper than the lower of two maxima the valley between them must be for the two
/// to be separate peaks: the ratio of the `1 - alpha` to the `alpha` quantile of
/// `chi^2_nu / nu` (alpha = 1 %). A resonance estimated from few segments is a hump with
/// several local maxima, whose dips are chi-square scatter: at nu = 12 a dip to half the
/// height is common, to a seventh rare.
pub fn valley_ratio(nu: f64) -> f64 {
    let lo = chi2_ratio_quantile(0.01, nu).max(1e-6);
    chi2_ratio_quantile(0.99, nu) / lo
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_tables() {
        assert!((normal_quantile(0.975) - 1.959_963_985).abs() < 1e-8);
        assert!((normal_quantile(0.001) + 3.090_232_306).abs() < 1e-8);
        assert!(normal_quantile(0.5).abs() < 1e-12);
        // chi^2_10 upper 1 % point is 23.209; median 9.342.
        assert!((chi2_ratio_quantile(0.99, 10.0) * 10.0 - 23.209).abs() < 0.1);
        assert!((chi2_ratio_quantile(0.5, 10.0) * 10.0 - 9.342).abs() < 0.02);
        assert!(threshold_factor(1e-3, 500, 20.0) > chi2_ratio_quantile(0.999, 20.0));
    }

    #[test]
    fn floor_ignores_a_narrow_peak() {
        let mut psd = vec![1.0; 200];
        psd[100] = 1000.0;
        psd[101] = 300.0;
        let f = floor(&psd, 16, 1e9);
        assert!((f[100] - 1.0).abs() < 1e-6 && (f[0] - 1.0).abs() < 1e-6);
    }
}
