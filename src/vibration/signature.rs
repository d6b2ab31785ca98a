//! The second damping (and frequency) estimator: a single-degree-of-freedom fit to the mode's
//! free-decay signature, which works on records too short for a resolved half-power width.
//!
//! The record is band-passed around the mode with a Gaussian band of standard deviation
//! `sigma` Hz, on positive frequencies only, so the result is analytic: one complex decaying
//! phasor `A exp(-a t) exp(i w_d t)`. The signature is
//! - for a **transient** record (the band's energy in the first quarter is more than 100 times
//!   that in the last: a free decay after a release or an impact), the band-passed record
//!   itself from its envelope maximum on;
//! - otherwise (ambient, stationary response) the unbiased masked autocorrelation of the
//!   band-passed record, which for a white-noise-driven mode is the same decaying phasor (the
//!   random-decrement signature of a Gaussian process is proportional to it, Vandiver 1982).
//!   Holes are handled by dividing by the autocorrelation of the validity mask.
//!
//! A Gaussian band leaves an exponential decay rate unchanged away from the origin (the
//! convolution of `exp(-a t)` with a Gaussian of width `s` is `exp(-a t)` times a constant for
//! `t > a s^2 + 3 s`), so the fit starts `3.5 s` after the start. It runs while the envelope
//! is above 20 % of its starting value (and for stationary records over at most a quarter of
//! the record, where the correlation estimate is still good). `ln |z|` and the unwrapped phase
//! are straight lines in `t`, fitted by least squares weighted by `|z|^2`: the slopes are
//! `-a` and `w_d`, so `f_n = sqrt(a^2 + w_d^2) / 2 pi` and `zeta = a / sqrt(a^2 + w_d^2)`.
//!
//! Uncertainty: the regression's standard errors, inflated for the correlation of neighbouring
//! residuals (one independent value per `1 / (2 sqrt(pi) sigma)` s); for a stationary record the
//! statistical scatter of a finite record is added (see [`stationary_scatter`]).

use rustfft::num_complex::Complex;
use rustfft::FftPlanner;

/// The fitted single-degree-of-freedom mode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SdofFit {
    /// Undamped natural frequency, Hz.
    pub frequency_hz: f64,
    /// Its standard uncertainty, Hz.
    pub frequency_sd_hz: f64,
    /// Damping ratio (fraction of critical).
    pub damping: f64,
    /// Its standard uncertainty.
    pub damping_sd: f64,
    /// Length of the fitted stretch of the signature, s.
    pub span_s: f64,
    /// True when the record was judged a transient (free decay) rather than stationary.
    pub transient: bool,
}

/// Statistical scatter (standard deviations) of frequency and damping estimated from a
/// stationary white-noise response of `record_s` seconds: the record holds about
/// `B T = 2 zeta f T` independent looks at the resonance, so the relative scatter of the
/// damping is `~ 1 / sqrt(B T)` and that of the frequency `~ zeta / sqrt(B T)`. The
/// coefficients come from the Monte-Carlo test in this module (200 records).
pub fn stationary_scatter(frequency_hz: f64, damping: f64, record_s: f64) -> (f64, f64) {
    let bt = (2.0 * damping * frequency_hz * record_s).max(1.0);
    let sf = 0.85 * damping * frequency_hz / bt.sqrt();
    let sz = 0.9 * damping / bt.sqrt();
    (sf, sz)
}

/// Fits the mode near `f0_hz` in `x` (sampled at `rate_hz`, `valid` marking usable samples)
/// with a Gaussian band of `sigma_hz`. `None` when the signature is too short or too noisy to
/// fit (fewer than 1.5 cycles or 8 samples above 20 % of its start).
#[allow(clippy::too_many_arguments)]
pub fn fit(
    x: &[f64],
    valid: &[bool],
    rate_hz: f64,
    f0_hz: f64,
    sigma_hz: f64,
    zeta_guess: f64,
    half_band_max_hz: f64,
) -> Option<SdofFit> {
    let n = x.len();
    if n < 16 || valid.len() != n || !(f0_hz > 0.0 && sigma_hz > 0.0) {
        return None;
    }
    let nv = valid.iter().filter(|v| **v).count();
    if nv < 16 {
        return None;
    }
    let mean = super::grid::valid_mean(x, valid, nv);
    let m = (2 * n).next_power_of_two();
    let mut planner = FftPlanner::<f64>::new();
    let fwd = planner.plan_fft_forward(m);
    let inv = planner.plan_fft_inverse(m);
    let mut xs = vec![Complex::new(0.0, 0.0); m];
    for k in 0..n {
        if valid[k] {
            xs[k] = Complex::new(x[k] - mean, 0.0);
        }
    }
    fwd.process(&mut xs);
    let df = rate_hz / m as f64;
    let band = |k: usize| -> f64 {
        // Positive frequencies only (analytic); negative ones are zero.
        if k == 0 || k >= m / 2 {
            return 0.0;
        }
        let f = k as f64 * df;
        (-(f - f0_hz).powi(2) / (2.0 * sigma_hz * sigma_hz)).exp()
    };
    let sigma_t = 1.0 / (std::f64::consts::TAU * sigma_hz);
    let skip = (3.5 * sigma_t * rate_hz).ceil() as usize;

    // The band-passed analytic record, to judge transient vs stationary.
    let mut y: Vec<Complex<f64>> = xs
        .iter()
        .enumerate()
        .map(|(k, v)| v * (2.0 * band(k)))
        .collect();
    inv.process(&mut y);
    let y: Vec<Complex<f64>> = y[..n].iter().map(|v| v / m as f64).collect();
    let q = n / 4;
    let energy = |r: std::ops::Range<usize>| -> f64 {
        r.filter(|&k| valid[k])
            .map(|k| y[k].norm_sqr())
            .sum::<f64>()
    };
    let transient = q > 0 && energy(0..q) > 100.0 * energy(n - q..n).max(1e-300);

    if !transient {
        let zeta0 = zeta_guess.clamp(0.002, 0.1);
        let half_band = (15.0 * zeta0 * f0_hz)
            .max(0.3 * f0_hz)
            .max(12.0 * rate_hz / n as f64)
            .min(half_band_max_hz);
        return super::whittle::fit(x, valid, rate_hz, f0_hz, zeta0, half_band);
    }
    let kmax = (0..n / 2)
        .max_by(|&a, &b| y[a].norm_sqr().total_cmp(&y[b].norm_sqr()))
        .unwrap_or(0);
    let (sig, start, max_len) = (y, kmax + skip, n);
    let end_fraction = 0.2;
    fit_phasor(
        &sig,
        start,
        max_len,
        end_fraction,
        rate_hz,
        sigma_hz,
        transient,
        n as f64 / rate_hz,
    )
}

/// The weighted straight-line fits of log envelope and phase from `start`.
fn fit_phasor(
    z: &[Complex<f64>],
    start: usize,
    max_len: usize,
    end_fraction: f64,
    rate_hz: f64,
    sigma_hz: f64,
    transient: bool,
    record_s: f64,
) -> Option<SdofFit> {
    if start >= z.len() {
        return None;
    }
    let a0 = z[start].norm();
    if a0.is_nan() || a0 <= 0.0 {
        return None;
    }
    let end = (start..z.len().min(start + max_len))
        .find(|&k| z[k].norm() < end_fraction * a0)
        .unwrap_or(z.len().min(start + max_len));
    let len = end - start;
    if len < 8 {
        return None;
    }
    let dt = 1.0 / rate_hz;
    let mut t = Vec::with_capacity(len);
    let mut la = Vec::with_capacity(len);
    let mut ph = Vec::with_capacity(len);
    let mut w = Vec::with_capacity(len);
    let mut prev = z[start].arg();
    let mut unwrapped = prev;
    for (i, v) in z[start..end].iter().enumerate() {
        let p = v.arg();
        if i > 0 {
            let mut d = p - prev;
            d -= std::f64::consts::TAU * (d / std::f64::consts::TAU).round();
            unwrapped += d;
        }
        prev = p;
        t.push(i as f64 * dt);
        la.push(v.norm().ln());
        ph.push(unwrapped);
        w.push(v.norm_sqr());
    }
    let cycles = (ph[len - 1] - ph[0]).abs() / std::f64::consts::TAU;
    if cycles < 1.5 {
        return None;
    }
    let (slope_a, var_a) = weighted_slope(&t, &la, &w)?;
    let (slope_w, var_w) = weighted_slope(&t, &ph, &w)?;
    let a = -slope_a;
    let wd = slope_w;
    if !(a > 0.0 && wd > 0.0) {
        return None;
    }
    let wn = (a * a + wd * wd).sqrt();
    let span_s = len as f64 * dt;
    // Residuals are correlated over about 1 / (2 sqrt(pi) sigma) s.
    let n_eff = (span_s * 2.0 * std::f64::consts::PI.sqrt() * sigma_hz).clamp(2.0, len as f64);
    let inflate = len as f64 / n_eff;
    let tau = std::f64::consts::TAU;
    let mut sd_f = (var_w * inflate).sqrt() / tau;
    let mut sd_z = (var_a * inflate).sqrt() / wn;
    let frequency_hz = wn / tau;
    let damping = a / wn;
    if !transient {
        let (sf, sz) = stationary_scatter(frequency_hz, damping, record_s);
        sd_f = (sd_f * sd_f + sf * sf).sqrt();
        sd_z = (sd_z * sd_z + sz * sz).sqrt();
    }
    Some(SdofFit {
        frequency_hz,
        frequency_sd_hz: sd_f,
        damping,
        damping_sd: sd_z,
        span_s,
        transient,
    })
}

/// Weighted least-squares slope of `y` on `t` and its variance (from the weighted residuals).
fn weighted_slope(t: &[f64], y: &[f64], w: &[f64]) -> Option<(f64, f64)> {
    let sw: f64 = w.iter().sum();
    if sw.is_nan() || sw <= 0.0 || t.len() < 3 {
        return None;
    }
    let tm = t.iter().zip(w).map(|(a, b)| a * b).sum::<f64>() / sw;
    let ym = y.iter().zip(w).map(|(a, b)| a * b).sum::<f64>() / sw;
    let (mut stt, mut sty) = (0.0, 0.0);
    for i in 0..t.len() {
        stt += w[i] * (t[i] - tm).powi(2);
        sty += w[i] * (t[i] - tm) * (y[i] - ym);
    }
    if stt.is_nan() || stt <= 0.0 {
        return None;
    }
    let b = sty / stt;
    let mut ssr = 0.0;
    for i in 0..t.len() {
        ssr += w[i] * (y[i] - ym - b * (t[i] - tm)).powi(2);
    }
    // Effective number of points for unequal weights (Kish).
    let sw2: f64 = w.iter().map(|v| v * v).sum();
    let n_eff = (sw * sw / sw2).max(3.0);
    let var = ssr / sw * n_eff / (n_eff - 2.0) / (stt / sw) / n_eff;
    Some((b, var))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    #[test]
    fn free_decay_comes_back_exactly() {
        let rate = 30.0;
        let (f, z) = (1.8, 0.01);
        let wn = TAU * f;
        let wd = wn * (1.0f64 - z * z).sqrt();
        let x: Vec<f64> = (0..1800)
            .map(|k| {
                let t = k as f64 / rate;
                (-z * wn * t).exp() * (wd * t).cos()
                    + 0.3 * (-0.02 * TAU * 5.2 * t).exp() * (TAU * 5.2 * t).sin()
            })
            .collect();
        let fit = fit(&x, &vec![true; x.len()], rate, 1.8, 0.4, 0.01, 1.0).unwrap();
        assert!(fit.transient);
        assert!((fit.frequency_hz / f - 1.0).abs() < 2e-4, "{fit:?}");
        assert!((fit.damping / z - 1.0).abs() < 0.02, "{fit:?}");
        assert!(
            fit.frequency_sd_hz < 1e-3 && fit.damping_sd < 1e-3,
            "{fit:?}"
        );
    }

    #[test]
    fn too_short_or_silent_gives_none() {
        assert!(fit(&[0.0; 10], &[true; 10], 30.0, 2.0, 0.5, 0.02, 1.0).is_none());
        assert!(fit(
            &vec![0.0; 1000],
            &vec![true; 1000],
            30.0,
            2.0,
            0.5,
            0.02,
            1.0
        )
        .is_none());
    }
}
