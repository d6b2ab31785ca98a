//! Welch's averaged periodogram: auto- and cross-spectral densities of several channels.
//!
//! Segments of `segment_len` samples overlap by `overlap`; each is detrended, windowed and
//! transformed; the products `conj(X_i) X_j` are averaged. The scaling is SciPy's
//! `signal.welch(..., scaling="density")`: one-sided, `unit^2/Hz`, so the PSD integrates to the
//! variance. A segment touching an invalid grid point is skipped (see [`super::grid`]); the
//! number used and the equivalent degrees of freedom of each PSD value are returned for the
//! noise threshold ([`super::noise`]).

use rustfft::num_complex::Complex;
use rustfft::FftPlanner;

use super::VibrationError;

/// Taper applied to each segment.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum WindowKind {
    /// Hann (raised cosine): the usual choice; sidelobes fall fast, so a strong mode does not
    /// hide a weak one a few bins away.
    #[default]
    Hann,
    /// Hamming: a lower first sidelobe, slower fall-off.
    Hamming,
    /// Blackman: very low sidelobes, wider main lobe.
    Blackman,
    /// No taper (box): the narrowest main lobe, strong leakage.
    Rectangular,
}

impl WindowKind {
    /// The window of length `n` (periodic form, as SciPy's `get_window`).
    pub fn coefficients(self, n: usize) -> Vec<f64> {
        let tau = std::f64::consts::TAU;
        (0..n)
            .map(|k| {
                let x = k as f64 / n as f64;
                match self {
                    WindowKind::Hann => 0.5 - 0.5 * (tau * x).cos(),
                    WindowKind::Hamming => 0.54 - 0.46 * (tau * x).cos(),
                    WindowKind::Blackman => {
                        0.42 - 0.5 * (tau * x).cos() + 0.08 * (2.0 * tau * x).cos()
                    }
                    WindowKind::Rectangular => 1.0,
                }
            })
            .collect()
    }

    /// Full width at half maximum of the window's power response, in bins: how much the window
    /// alone widens a peak (used to correct half-power damping).
    pub fn half_power_width_bins(self) -> f64 {
        match self {
            WindowKind::Hann => 1.44,
            WindowKind::Hamming => 1.30,
            WindowKind::Blackman => 1.68,
            WindowKind::Rectangular => 0.89,
        }
    }

    /// Parses `hann`, `hamming`, `blackman` or `rectangular` (or `boxcar`).
    pub fn parse(s: &str) -> Option<WindowKind> {
        match s.to_ascii_lowercase().as_str() {
            "hann" | "hanning" => Some(WindowKind::Hann),
            "hamming" => Some(WindowKind::Hamming),
            "blackman" => Some(WindowKind::Blackman),
            "rectangular" | "boxcar" | "none" => Some(WindowKind::Rectangular),
            _ => None,
        }
    }

    /// The name [`WindowKind::parse`] accepts (SciPy's name too, except `rectangular` =
    /// `boxcar`).
    pub fn name(self) -> &'static str {
        match self {
            WindowKind::Hann => "hann",
            WindowKind::Hamming => "hamming",
            WindowKind::Blackman => "blackman",
            WindowKind::Rectangular => "rectangular",
        }
    }
}

/// What is removed from each segment before the window.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Detrend {
    /// Nothing.
    None,
    /// The mean.
    Constant,
    /// The least-squares line (a slow drift of the structure or the camera would otherwise leak
    /// into the lowest bins). The default.
    #[default]
    Linear,
}

impl Detrend {
    /// Parses `none`, `constant` or `linear`.
    pub fn parse(s: &str) -> Option<Detrend> {
        match s.to_ascii_lowercase().as_str() {
            "none" | "false" => Some(Detrend::None),
            "constant" | "mean" => Some(Detrend::Constant),
            "linear" => Some(Detrend::Linear),
            _ => None,
        }
    }

    /// The name [`Detrend::parse`] accepts (SciPy's `detrend=` value).
    pub fn name(self) -> &'static str {
        match self {
            Detrend::None => "none",
            Detrend::Constant => "constant",
            Detrend::Linear => "linear",
        }
    }
}

/// Parameters of the Welch estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WelchParams {
    /// Samples per segment; the frequency resolution is `rate / segment_len`. A record shorter
    /// than this uses one segment of the record's length (rounded down to an even number).
    pub segment_len: usize,
    /// Fraction of a segment shared with the next, in `[0, 0.95]`.
    pub overlap: f64,
    /// Taper.
    pub window: WindowKind,
    /// Trend removed from each segment.
    pub detrend: Detrend,
}

impl Default for WelchParams {
    fn default() -> Self {
        WelchParams {
            segment_len: 1024,
            overlap: 0.5,
            window: WindowKind::Hann,
            detrend: Detrend::Linear,
        }
    }
}

impl WelchParams {
    /// Checks the ranges, naming the field.
    pub fn validate(&self) -> Result<(), VibrationError> {
        if self.segment_len < 16 || self.segment_len > 1 << 20 {
            return Err(VibrationError::BadParam {
                name: "segment_len",
                value: self.segment_len.to_string(),
                expected: "16 ..= 1048576 samples",
            });
        }
        if !(0.0..=0.95).contains(&self.overlap) {
            return Err(VibrationError::BadParam {
                name: "overlap",
                value: self.overlap.to_string(),
                expected: "a fraction in [0, 0.95]",
            });
        }
        Ok(())
    }
}

/// Averaged spectral densities of `channels` channels on the one-sided frequency axis.
#[derive(Clone, Debug, PartialEq)]
pub struct SpectralMatrix {
    /// Sample rate, Hz.
    pub rate_hz: f64,
    /// Segment length used, samples.
    pub segment_len: usize,
    /// Frequency of each bin, Hz (`k * rate / segment_len`, `k = 0 ..= segment_len / 2`).
    pub freq_hz: Vec<f64>,
    /// Number of channels.
    pub channels: usize,
    /// `[i * channels + j][bin]`: the density `E[conj(X_i) X_j]`, unit^2/Hz. Only the diagonal
    /// is filled unless cross-spectra were asked for.
    pub s: Vec<Vec<Complex<f64>>>,
    /// Segments averaged.
    pub segments: usize,
    /// Segments skipped because they touched an invalid sample.
    pub segments_skipped: usize,
    /// Equivalent degrees of freedom of one auto-spectral value (2 per independent segment,
    /// less for overlapping ones).
    pub dof: f64,
    /// Window used (for the half-power correction).
    pub window: WindowKind,
}

impl SpectralMatrix {
    /// Bin width, Hz.
    pub fn bin_hz(&self) -> f64 {
        self.rate_hz / self.segment_len as f64
    }

    /// The real auto-spectral density of channel `i`.
    pub fn auto(&self, i: usize) -> Vec<f64> {
        self.s[i * self.channels + i].iter().map(|c| c.re).collect()
    }

    /// The cross-spectral density `E[conj(X_i) X_j]` at `bin`.
    pub fn cross(&self, i: usize, j: usize, bin: usize) -> Complex<f64> {
        self.s[i * self.channels + j][bin]
    }
}

/// Removes the trend from `x` in place.
fn detrend(x: &mut [f64], how: Detrend) {
    let n = x.len() as f64;
    match how {
        Detrend::None => {}
        Detrend::Constant => {
            let m = x.iter().sum::<f64>() / n;
            x.iter_mut().for_each(|v| *v -= m);
        }
        Detrend::Linear => {
            let tm = (n - 1.0) / 2.0;
            let m = x.iter().sum::<f64>() / n;
            let (mut sxy, mut sxx) = (0.0, 0.0);
            for (k, v) in x.iter().enumerate() {
                let t = k as f64 - tm;
                sxy += t * (v - m);
                sxx += t * t;
            }
            let b = if sxx > 0.0 { sxy / sxx } else { 0.0 };
            for (k, v) in x.iter_mut().enumerate() {
                *v -= m + b * (k as f64 - tm);
            }
        }
    }
}

/// Equivalent degrees of freedom of a Welch average of `k` segments `step` samples apart
/// (Welch 1967: `nu = 2K / (1 + 2 sum_j (1 - j/K) rho(j step))`, `rho` the squared normalised
/// overlap correlation of the window).
fn welch_dof(w: &[f64], step: usize, k: usize) -> f64 {
    if k == 0 {
        return 0.0;
    }
    let e: f64 = w.iter().map(|v| v * v).sum();
    let mut sum = 0.0;
    for j in 1..k {
        let lag = j * step;
        if lag >= w.len() {
            break;
        }
        let c: f64 = (0..w.len() - lag).map(|n| w[n] * w[n + lag]).sum();
        sum += (1.0 - j as f64 / k as f64) * (c / e).powi(2);
    }
    2.0 * k as f64 / (1.0 + 2.0 * sum)
}

/// Welch spectral densities of `channels` (all the same length as `valid`), sampled at
/// `rate_hz`. With `cross`, every pair `(i, j)` is estimated; otherwise the diagonal only.
///
/// Errors on mismatched lengths, bad parameters, or when no segment is free of invalid samples
/// (the message says how long the longest clean stretch was).
pub fn spectral_matrix(
    channels: &[&[f64]],
    valid: &[bool],
    rate_hz: f64,
    params: &WelchParams,
    cross: bool,
) -> Result<SpectralMatrix, VibrationError> {
    params.validate()?;
    let n = valid.len();
    if channels.is_empty() || channels.iter().any(|c| c.len() != n) {
        return Err(VibrationError::BadInput {
            reason: format!("every channel must have the mask's {n} samples"),
        });
    }
    let len = params.segment_len.min(n) & !1;
    if len < 16 {
        return Err(VibrationError::TooShort { have: n, need: 16 });
    }
    let step = ((len as f64 * (1.0 - params.overlap)).round() as usize).max(1);
    let w = params.window.coefficients(len);
    let wss: f64 = w.iter().map(|v| v * v).sum();
    let scale = 1.0 / (rate_hz * wss);
    let nb = len / 2 + 1;
    let m = channels.len();
    let mut s = vec![vec![Complex::new(0.0, 0.0); nb]; m * m];
    let fft = FftPlanner::<f64>::new().plan_fft_forward(len);
    let mut bufs = vec![vec![Complex::new(0.0, 0.0); len]; m];
    let mut seg = vec![0.0; len];
    // Prefix count of invalid samples: a segment is clean when its count is zero.
    let mut bad = vec![0usize; n + 1];
    for i in 0..n {
        bad[i + 1] = bad[i] + usize::from(!valid[i]);
    }
    let (mut used, mut skipped) = (0usize, 0usize);
    let mut start = 0;
    while start + len <= n {
        if bad[start + len] != bad[start] {
            skipped += 1;
            start += step;
            continue;
        }
        for (c, buf) in channels.iter().zip(bufs.iter_mut()) {
            seg.copy_from_slice(&c[start..start + len]);
            detrend(&mut seg, params.detrend);
            for ((b, v), wk) in buf.iter_mut().zip(&seg).zip(&w) {
                *b = Complex::new(v * wk, 0.0);
            }
            fft.process(buf);
        }
        for i in 0..m {
            for j in 0..m {
                if i != j && !cross {
                    continue;
                }
                let out = &mut s[i * m + j];
                for (k, o) in out.iter_mut().enumerate() {
                    *o += bufs[i][k].conj() * bufs[j][k];
                }
            }
        }
        used += 1;
        start += step;
    }
    if used == 0 {
        let mut longest = 0;
        let mut run = 0;
        for v in valid {
            run = if *v { run + 1 } else { 0 };
            longest = longest.max(run);
        }
        return Err(VibrationError::NoCleanSegment {
            segment_len: len,
            longest_clean: longest,
        });
    }
    for out in s.iter_mut() {
        for (k, o) in out.iter_mut().enumerate() {
            let one_sided = if k == 0 || (k == len / 2) { 1.0 } else { 2.0 };
            *o *= scale * one_sided / used as f64;
        }
    }
    Ok(SpectralMatrix {
        rate_hz,
        segment_len: len,
        freq_hz: (0..nb).map(|k| k as f64 * rate_hz / len as f64).collect(),
        channels: m,
        s,
        segments: used,
        segments_skipped: skipped,
        dof: welch_dof(&w, step, used),
        window: params.window,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    #[test]
    fn a_sine_integrates_to_its_variance_at_its_frequency() {
        let rate = 32.0;
        let n = 4096;
        let f = 4.0; // exactly on a bin of a 256-sample segment
        let a = 2.0;
        let x: Vec<f64> = (0..n)
            .map(|k| a * (TAU * f * k as f64 / rate).sin())
            .collect();
        let p = WelchParams {
            segment_len: 256,
            detrend: Detrend::Constant,
            ..Default::default()
        };
        let sm = spectral_matrix(&[&x], &vec![true; n], rate, &p, false).unwrap();
        let psd = sm.auto(0);
        let df = sm.bin_hz();
        let var: f64 = psd.iter().sum::<f64>() * df;
        // Hann ENBW 1.5 bins: the integral of a windowed tone is its power.
        assert!((var - a * a / 2.0).abs() < 1e-6 * a * a, "{var}");
        let peak = psd
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap()
            .0;
        assert!((sm.freq_hz[peak] - f).abs() < 1e-12);
        assert_eq!(sm.segments, (n - 256) / 128 + 1);
        // Hann at 50 %: about 1.9 dof per segment (Welch 1967).
        let per = sm.dof / sm.segments as f64;
        assert!((1.8..1.95).contains(&per), "{per}");
    }

    #[test]
    fn white_noise_has_a_flat_density_of_variance_over_half_the_rate() {
        let mut s = 0x1234_5678u64;
        let mut uni = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let n = 1 << 15;
        let sigma = 0.5;
        // Box-Muller.
        let x: Vec<f64> = (0..n)
            .map(|_| sigma * (-2.0 * uni().max(1e-300).ln()).sqrt() * (TAU * uni()).cos())
            .collect();
        let rate = 100.0;
        let sm =
            spectral_matrix(&[&x], &vec![true; n], rate, &WelchParams::default(), false).unwrap();
        let psd = sm.auto(0);
        let mean: f64 = psd[1..psd.len() - 1].iter().sum::<f64>() / (psd.len() - 2) as f64;
        let want = sigma * sigma / (rate / 2.0);
        assert!((mean / want - 1.0).abs() < 0.03, "{mean} vs {want}");
    }

    #[test]
    fn cross_spectrum_gives_the_delay_as_phase() {
        let rate = 50.0;
        let n = 2048;
        let f = 3.125; // bin 16 of 256
        let x: Vec<f64> = (0..n).map(|k| (TAU * f * k as f64 / rate).cos()).collect();
        // y lags x by 60 degrees and is half as large.
        let y: Vec<f64> = (0..n)
            .map(|k| 0.5 * (TAU * f * k as f64 / rate - TAU / 6.0).cos())
            .collect();
        let p = WelchParams {
            segment_len: 256,
            ..Default::default()
        };
        let sm = spectral_matrix(&[&x, &y], &vec![true; n], rate, &p, true).unwrap();
        let c = sm.cross(0, 1, 16);
        let h = c / sm.cross(0, 0, 16).re;
        assert!((h.norm() - 0.5).abs() < 1e-4, "{h}");
        assert!((h.arg() + TAU / 6.0).abs() < 1e-4, "{}", h.arg());
    }

    #[test]
    fn segments_touching_holes_are_skipped_and_no_clean_segment_is_an_error() {
        let n = 1024;
        let x = vec![0.0; n];
        let mut valid = vec![true; n];
        valid[300] = false;
        let p = WelchParams {
            segment_len: 128,
            ..Default::default()
        };
        let sm = spectral_matrix(&[&x], &valid, 10.0, &p, false).unwrap();
        assert_eq!(sm.segments + sm.segments_skipped, 15);
        assert_eq!(sm.segments_skipped, 2);
        for k in (0..n).step_by(100) {
            valid[k] = false;
        }
        let e = spectral_matrix(&[&x], &valid, 10.0, &p, false).unwrap_err();
        assert!(
            matches!(
                e,
                VibrationError::NoCleanSegment {
                    longest_clean: 99,
                    ..
                }
            ),
            "{e}"
        );
        let bad = WelchParams { overlap: 0.99, ..p };
        assert!(spectral_matrix(&[&x], &valid, 10.0, &bad, false)
            .unwrap_err()
            .to_string()
            .contains("overlap"));
    }

    #[test]
    fn linear_detrend_removes_a_ramp_completely() {
        let mut x: Vec<f64> = (0..64).map(|k| 3.0 + 0.25 * k as f64).collect();
        detrend(&mut x, Detrend::Linear);
        assert!(x.iter().all(|v| v.abs() < 1e-12));
    }
}
