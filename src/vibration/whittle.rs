//! The fitted single-degree-of-freedom mode of a stationary (ambient) record: the Whittle
//! maximum-likelihood fit of a resonance plus a flat floor to the record's full-resolution
//! periodogram in a band around the peak.
//!
//! For a stationary Gaussian series the periodogram values `I_k` are independent exponentials
//! about the true density `S_k` (to first order), so the negative log-likelihood is
//! `sum_k ln S_k + I_k / S_k` (Whittle 1953). The model is the displacement response of a mode
//! to white force plus white tracker noise,
//! `S(f) = P (2 zeta f_n^2)^2 / ((f_n^2 - f^2)^2 + (2 zeta f_n f)^2) + N`,
//! with `P` the peak height and `N` the floor. It is minimised by Nelder–Mead over
//! `(ln P, f_n, ln zeta, ln N)`; the standard uncertainties are from the inverse Fisher
//! information `F = sum_k grad(ln S_k) grad(ln S_k)^T`, which is what the estimator's scatter
//! is over many records (checked by the Monte-Carlo test in `vibration::tests`). It uses the
//! whole record at full resolution, so it works on records far too short for a resolved Welch
//! half-power width.

use nalgebra::{Matrix4, Vector4};
use rustfft::num_complex::Complex;
use rustfft::FftPlanner;

use super::signature::SdofFit;

fn model(th: &[f64; 4], f: f64) -> f64 {
    let (p, fnat, z, n) = (th[0].exp(), th[1], th[2].exp(), th[3].exp());
    let num = (2.0 * z * fnat * fnat).powi(2);
    let den = (fnat * fnat - f * f).powi(2) + (2.0 * z * fnat * f).powi(2);
    p * num / den.max(1e-300) + n
}

fn nll(th: &[f64; 4], f: &[f64], i: &[f64]) -> f64 {
    if th[1].is_nan() || th[1] <= 0.0 || th[2] > 0.0 || th.iter().any(|v| !v.is_finite()) {
        return f64::INFINITY;
    }
    f.iter()
        .zip(i)
        .map(|(&f, &i)| {
            let s = model(th, f);
            s.ln() + i / s
        })
        .sum()
}

/// Nelder–Mead (standard coefficients) from `x0` with initial steps `step`.
#[allow(clippy::needless_range_loop)] // Four coordinates side by side read best indexed.
fn nelder_mead(x0: [f64; 4], step: [f64; 4], f: impl Fn(&[f64; 4]) -> f64) -> [f64; 4] {
    let mut s: Vec<([f64; 4], f64)> = Vec::with_capacity(5);
    s.push((x0, f(&x0)));
    for d in 0..4 {
        let mut x = x0;
        x[d] += step[d];
        s.push((x, f(&x)));
    }
    for _ in 0..2000 {
        s.sort_by(|a, b| a.1.total_cmp(&b.1));
        if (s[4].1 - s[0].1).abs() < 1e-10 * (1.0 + s[0].1.abs()) {
            break;
        }
        let mut c = [0.0; 4];
        for p in &s[..4] {
            for d in 0..4 {
                c[d] += p.0[d] / 4.0;
            }
        }
        let at = |t: f64| {
            let mut x = [0.0; 4];
            for d in 0..4 {
                x[d] = c[d] + t * (s[4].0[d] - c[d]);
            }
            x
        };
        let xr = at(-1.0);
        let fr = f(&xr);
        if fr < s[0].1 {
            let xe = at(-2.0);
            let fe = f(&xe);
            s[4] = if fe < fr { (xe, fe) } else { (xr, fr) };
        } else if fr < s[3].1 {
            s[4] = (xr, fr);
        } else {
            let xc = if fr < s[4].1 { at(-0.5) } else { at(0.5) };
            let fc = f(&xc);
            if fc < s[4].1.min(fr) {
                s[4] = (xc, fc);
            } else {
                let best = s[0].0;
                for p in s.iter_mut().skip(1) {
                    for d in 0..4 {
                        p.0[d] = best[d] + 0.5 * (p.0[d] - best[d]);
                    }
                    p.1 = f(&p.0);
                }
            }
        }
    }
    s.sort_by(|a, b| a.1.total_cmp(&b.1));
    s[0].0
}

/// Fits the mode near `f0_hz` (initial damping `zeta0`) in the band `f0 +- half_band_hz` of
/// the periodogram of `x` (holes zeroed after removing the mean; the record should be mostly
/// valid). `None` when the band holds fewer than 12 bins or the fit is degenerate.
pub fn fit(
    x: &[f64],
    valid: &[bool],
    rate_hz: f64,
    f0_hz: f64,
    zeta0: f64,
    half_band_hz: f64,
) -> Option<SdofFit> {
    let n = x.len();
    let nv = valid.iter().filter(|v| **v).count();
    if nv < 32 {
        return None;
    }
    let mean = super::grid::valid_mean(x, valid, nv);
    let mut buf: Vec<Complex<f64>> = x
        .iter()
        .zip(valid)
        .map(|(v, ok)| Complex::new(if *ok { v - mean } else { 0.0 }, 0.0))
        .collect();
    FftPlanner::<f64>::new()
        .plan_fft_forward(n)
        .process(&mut buf);
    let df = rate_hz / n as f64;
    let scale = 2.0 / (rate_hz * nv as f64);
    let lo = (((f0_hz - half_band_hz) / df).ceil() as usize).max(1);
    let hi = (((f0_hz + half_band_hz) / df).floor() as usize).min(n / 2 - 1);
    if hi < lo + 12 {
        return None;
    }
    let f: Vec<f64> = (lo..=hi).map(|k| k as f64 * df).collect();
    let i: Vec<f64> = (lo..=hi).map(|k| buf[k].norm_sqr() * scale).collect();
    let mut sorted = i.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let floor0 = sorted[sorted.len() / 5].max(1e-300);
    // The peak height: the mean of the periodogram within the half-power band of the guess.
    let w0 = (zeta0 * f0_hz).max(df);
    let near: Vec<f64> = f
        .iter()
        .zip(&i)
        .filter(|(fk, _)| (**fk - f0_hz).abs() <= w0)
        .map(|p| *p.1)
        .collect();
    let p0 = (near.iter().sum::<f64>() / near.len().max(1) as f64).max(floor0);
    // A resonance narrower than a periodogram bin cannot be told from one large bin.
    let zeta_min = 0.75 * df / f0_hz;
    let objective = |t: &[f64; 4]| {
        if t[2].exp() < zeta_min {
            f64::INFINITY
        } else {
            nll(t, &f, &i)
        }
    };
    // Several starting dampings: the likelihood has local minima on a noisy periodogram.
    let th = [0.5 * zeta0, zeta0, 2.0 * zeta0, 0.02]
        .iter()
        .map(|z0| {
            let z = z0.max(1.5 * zeta_min);
            let x0 = [p0.ln(), f0_hz, z.ln(), floor0.ln()];
            let step = [0.5, 0.5 * w0, 0.3, 0.5];
            let th = nelder_mead(x0, step, objective);
            (th, objective(&th))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|p| p.0)?;
    let (fnat, zeta) = (th[1], th[2].exp());
    if !(fnat > f[0] && fnat < f[f.len() - 1] && zeta > zeta_min && zeta < 0.5) {
        return None;
    }
    // Fisher information of the Whittle likelihood.
    let mut fi = Matrix4::<f64>::zeros();
    let h = [1e-4, 1e-6 * fnat, 1e-4, 1e-4];
    for &fk in &f {
        let mut g = Vector4::zeros();
        for d in 0..4 {
            let (mut a, mut b) = (th, th);
            a[d] += h[d];
            b[d] -= h[d];
            g[d] = (model(&a, fk).ln() - model(&b, fk).ln()) / (2.0 * h[d]);
        }
        fi += g * g.transpose();
    }
    let cov = fi.try_inverse()?;
    let (vf, vz) = (cov[(1, 1)], cov[(2, 2)]);
    if !(vf > 0.0 && vz > 0.0) {
        return None;
    }
    Some(SdofFit {
        frequency_hz: fnat,
        frequency_sd_hz: vf.sqrt(),
        damping: zeta,
        damping_sd: zeta * vz.sqrt(),
        span_s: n as f64 / rate_hz,
        transient: false,
    })
}
