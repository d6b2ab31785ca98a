//! Vibration analysis: a target's displacement series in, its spectrum and modes out.
//!
//! Pure like [`crate::track`]: no clock, no files, no logging; every function takes its
//! parameters and returns a value. The daemon (on its own thread) and `dispwatch analyze` both
//! call [`analyze`], so they report the same modes for the same samples.
//!
//! The steps, each in its own file:
//! 1. [`grid`]: the samples are put on an even time grid; short holes (one or two dropped
//!    frames, lost or suspect samples) are bridged linearly, longer ones stay holes.
//! 2. [`welch`]: Welch PSD of dx and dy (segment length, overlap, window and detrending are
//!    parameters); segments touching a hole are skipped, never zero-filled.
//! 3. [`noise`] and [`peaks`]: peaks above a chi-square threshold over a running-median floor
//!    (a set false-alarm probability per analysis), with a log-parabolic sub-bin frequency and
//!    the half-power bandwidth corrected for the window's own width.
//! 4. [`signature`]: for each peak a single-degree-of-freedom fit to the mode's free-decay
//!    signature (the band-passed record for a transient, its autocorrelation for ambient
//!    response), the second damping estimator that also works on short records, and the most
//!    precise frequency.
//! 5. [`shared`]: for several targets, the modes they share and the operating deflection shape
//!    (relative amplitude, phase and coherence of each target from the cross-spectra).
//!
//! Every mode carries standard uncertainties; see `docs/vibration.md` for the method, the
//! choices and the measured accuracy.

pub mod grid;
pub mod noise;
pub mod peaks;
pub mod settings;
pub mod shared;
pub mod signature;
#[cfg(test)]
mod tests;
pub mod welch;
pub mod whittle;

pub use grid::{resample, Grid, Observation};
pub use peaks::PeakParams;
pub use shared::{shared_modes, ShapeComponent, SharedMode, TargetShape};
pub use signature::SdofFit;
pub use welch::{Detrend, WelchParams, WindowKind};

/// What can go wrong in a vibration analysis.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum VibrationError {
    #[error("{name} = {value} is out of range: expected {expected}")]
    BadParam {
        name: &'static str,
        value: String,
        expected: &'static str,
    },
    #[error("bad input series: {reason}")]
    BadInput { reason: String },
    #[error("series too short: {have} usable samples, need at least {need}")]
    TooShort { have: usize, need: usize },
    #[error(
        "no Welch segment of {segment_len} samples is free of holes (longest clean stretch \
         {longest_clean} samples)"
    )]
    NoCleanSegment {
        segment_len: usize,
        longest_clean: usize,
    },
}

/// Everything the analysis needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AnalysisParams {
    /// Welch estimate.
    pub welch: WelchParams,
    /// What counts as a mode.
    pub peaks: PeakParams,
    /// Longest hole bridged by linear interpolation, samples (see [`grid`]).
    pub max_bridge_samples: usize,
}

impl Default for AnalysisParams {
    fn default() -> Self {
        AnalysisParams {
            welch: WelchParams::default(),
            peaks: PeakParams::default(),
            max_bridge_samples: 2,
        }
    }
}

impl AnalysisParams {
    /// Checks every range, naming the field.
    pub fn validate(&self) -> Result<(), VibrationError> {
        self.welch.validate()?;
        let p = &self.peaks;
        if !(p.min_frequency_hz.is_finite() && p.min_frequency_hz >= 0.0) {
            return Err(VibrationError::BadParam {
                name: "min_frequency_hz",
                value: p.min_frequency_hz.to_string(),
                expected: "a frequency >= 0 Hz",
            });
        }
        if !(p.max_frequency_hz.is_finite() && p.max_frequency_hz > p.min_frequency_hz) {
            return Err(VibrationError::BadParam {
                name: "max_frequency_hz",
                value: p.max_frequency_hz.to_string(),
                expected: "a frequency above min_frequency_hz",
            });
        }
        if !(1..=32).contains(&p.max_modes) {
            return Err(VibrationError::BadParam {
                name: "max_modes",
                value: p.max_modes.to_string(),
                expected: "1 ..= 32",
            });
        }
        if !(p.false_alarm_probability > 0.0 && p.false_alarm_probability < 0.5) {
            return Err(VibrationError::BadParam {
                name: "false_alarm_probability",
                value: p.false_alarm_probability.to_string(),
                expected: "a probability in (0, 0.5)",
            });
        }
        if !(2..=1000).contains(&p.floor_half_width_bins) {
            return Err(VibrationError::BadParam {
                name: "floor_half_width_bins",
                value: p.floor_half_width_bins.to_string(),
                expected: "2 ..= 1000 bins",
            });
        }
        if self.max_bridge_samples > 16 {
            return Err(VibrationError::BadParam {
                name: "max_bridge_samples",
                value: self.max_bridge_samples.to_string(),
                expected: "0 ..= 16 samples",
            });
        }
        Ok(())
    }
}

/// Which displacement component dominates a mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Axis {
    /// Horizontal (dx).
    X,
    /// Vertical (dy).
    Y,
}

impl Axis {
    /// `"x"` or `"y"`.
    pub fn name(self) -> &'static str {
        match self {
            Axis::X => "x",
            Axis::Y => "y",
        }
    }
}

/// How the reported damping was obtained.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DampingMethod {
    /// The single-degree-of-freedom fit to the free-decay signature ([`signature`]).
    SdofFit,
    /// The window-corrected half-power bandwidth of the Welch peak ([`peaks`]).
    HalfPower,
    /// Neither could be made (the peak is unresolved and its signature too short).
    None,
}

impl DampingMethod {
    /// `"sdof_fit"`, `"half_power"` or `"none"`.
    pub fn name(self) -> &'static str {
        match self {
            DampingMethod::SdofFit => "sdof_fit",
            DampingMethod::HalfPower => "half_power",
            DampingMethod::None => "none",
        }
    }
}

/// One mode of one target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mode {
    /// Natural frequency, Hz: the signature fit's when there is one, else the sub-bin peak.
    pub frequency_hz: f64,
    /// Standard uncertainty of `frequency_hz`, Hz.
    pub frequency_sd_hz: f64,
    /// Damping ratio (fraction of critical; 0.01 = 1 %): the fit's when there is one, else the
    /// half-power one; NaN when neither.
    pub damping: f64,
    /// Standard uncertainty of `damping`.
    pub damping_sd: f64,
    /// Where `damping` comes from.
    pub damping_method: DampingMethod,
    /// Sub-bin (log-parabolic) frequency of the Welch peak, Hz.
    pub peak_frequency_hz: f64,
    /// Half-power damping (window-corrected), when the peak is resolved.
    pub half_power_damping: Option<f64>,
    /// Its standard uncertainty.
    pub half_power_damping_sd: Option<f64>,
    /// The signature fit, when it could be made.
    pub fit: Option<SdofFit>,
    /// RMS of the mode over the window (the band's PSD above the floor), in the series' unit.
    pub amplitude_rms: f64,
    /// Horizontal part of `amplitude_rms`.
    pub amplitude_dx_rms: f64,
    /// Vertical part of `amplitude_rms`.
    pub amplitude_dy_rms: f64,
    /// The component with more of the mode.
    pub axis: Axis,
    /// Peak density over the mean noise floor.
    pub snr: f64,
}

/// A target's spectrum and modes.
#[derive(Clone, Debug, PartialEq)]
pub struct TargetSpectrum {
    /// Grid sample rate, Hz.
    pub rate_hz: f64,
    /// Length of the analysed record, s.
    pub record_s: f64,
    /// Welch segment length used, samples.
    pub segment_len: usize,
    /// Welch segments averaged / skipped for holes.
    pub segments: usize,
    /// Segments skipped because they touched a hole.
    pub segments_skipped: usize,
    /// Equivalent degrees of freedom of one PSD value.
    pub dof: f64,
    /// Grid points that were holes.
    pub invalid_samples: usize,
    /// Grid points bridged over short holes.
    pub bridged_samples: usize,
    /// Bin frequencies, Hz.
    pub freq_hz: Vec<f64>,
    /// PSD of dx, unit^2/Hz.
    pub psd_dx: Vec<f64>,
    /// PSD of dy, unit^2/Hz.
    pub psd_dy: Vec<f64>,
    /// Mean noise floor of `psd_dx + psd_dy`, unit^2/Hz.
    pub floor: Vec<f64>,
    /// A bin is a candidate mode above `threshold_factor x floor`.
    pub threshold_factor: f64,
    /// Modes, strongest first.
    pub modes: Vec<Mode>,
}

/// True when the record is a transient (a free decay): the energy of the first quarter,
/// after removing the record's straight line, is over 400 times that of the last quarter (a
/// stationary record gets there with a probability of about 1e-5).
pub fn is_transient(grid: &Grid) -> bool {
    let n = grid.len();
    let q = n / 4;
    if q < 8 || grid.invalid() * 10 > n {
        return false;
    }
    let energy = |x: &[f64]| -> (f64, f64) {
        let idx: Vec<usize> = (0..n).filter(|&k| grid.valid[k]).collect();
        let m = idx.len() as f64;
        let tm = idx.iter().map(|&k| k as f64).sum::<f64>() / m;
        let xm = idx.iter().map(|&k| x[k]).sum::<f64>() / m;
        let stt: f64 = idx.iter().map(|&k| (k as f64 - tm).powi(2)).sum();
        let b = idx
            .iter()
            .map(|&k| (k as f64 - tm) * (x[k] - xm))
            .sum::<f64>()
            / stt;
        let e = |r: std::ops::Range<usize>| -> f64 {
            r.filter(|&k| grid.valid[k])
                .map(|k| (x[k] - xm - b * (k as f64 - tm)).powi(2))
                .sum()
        };
        (e(0..q), e(n - q..n))
    };
    let (ax, bx) = energy(&grid.dx);
    let (ay, by) = energy(&grid.dy);
    ax + ay > 400.0 * (bx + by).max(1e-300)
}

/// Spectrum and modes of one target's grid.
///
/// A transient record ([`is_transient`]) is analysed as one untapered segment: averaging
/// segments would dilute a decay that lives in the first one, and a taper would weigh its
/// start, where the higher modes are, to zero; the decay is its own window.
pub fn analyze(grid: &Grid, params: &AnalysisParams) -> Result<TargetSpectrum, VibrationError> {
    params.validate()?;
    let transient = is_transient(grid);
    let welch_params = if transient {
        WelchParams {
            segment_len: grid.len().max(16),
            overlap: 0.0,
            window: WindowKind::Rectangular,
            detrend: params.welch.detrend,
        }
    } else {
        params.welch
    };
    let sm = welch::spectral_matrix(
        &[&grid.dx, &grid.dy],
        &grid.valid,
        grid.rate_hz,
        &welch_params,
        false,
    )?;
    let (px, py) = (sm.auto(0), sm.auto(1));
    let trace: Vec<f64> = px.iter().zip(&py).map(|(a, b)| a + b).collect();
    let df = sm.bin_hz();
    let mut pp = params.peaks;
    pp.max_frequency_hz = pp.max_frequency_hz.min(0.45 * grid.rate_hz);
    let window_bins = sm.window.half_power_width_bins();
    let peaks = peaks::pick(&trace, df, sm.dof, window_bins, &pp);
    let floor = noise::floor(&trace, pp.floor_half_width_bins, sm.dof);
    let floor_x = noise::floor(&px, pp.floor_half_width_bins, sm.dof);
    let floor_y = noise::floor(&py, pp.floor_half_width_bins, sm.dof);
    let lo = ((pp.min_frequency_hz / df).ceil() as usize).max(2);
    let hi = ((pp.max_frequency_hz / df).floor() as usize).min(trace.len().saturating_sub(3));
    let factor = noise::threshold_factor(
        pp.false_alarm_probability,
        hi.saturating_sub(lo) + 1,
        sm.dof,
    );
    let record_s = grid.duration_s();
    let describe = |peaks: &[peaks::Peak]| -> Vec<Mode> {
        let mut modes = Vec::with_capacity(peaks.len());
        for (i, pk) in peaks.iter().enumerate() {
            let nearest = peaks
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, q)| (q.frequency_hz - pk.frequency_hz).abs())
                .fold(f64::INFINITY, f64::min);
            let axis = if px[pk.bin] >= py[pk.bin] {
                Axis::X
            } else {
                Axis::Y
            };
            let hp = pk.width_hz.map(|w| w / (2.0 * pk.frequency_hz));
            // Half-power uncertainty: each crossing moves by about (B / 2) sqrt(2 / nu).
            let hp_sd = pk
                .width_hz
                .zip(hp)
                .map(|(w, z)| z * (2.0 / sm.dof).sqrt() * (pk.observed_width_hz.unwrap_or(w) / w));
            let zeta_guess = hp.unwrap_or(0.02).clamp(0.002, 0.1);
            let sigma_hz = (8.0 * zeta_guess * pk.frequency_hz)
                .max(2.0 * df)
                .min(0.3 * pk.frequency_hz)
                .min(0.35 * nearest);
            let x = match axis {
                Axis::X => &grid.dx,
                Axis::Y => &grid.dy,
            };
            let fit = signature::fit(
                x,
                &grid.valid,
                grid.rate_hz,
                pk.frequency_hz,
                sigma_hz,
                zeta_guess,
                (0.4 * pk.frequency_hz).min(0.45 * nearest),
            )
            // A fit that wandered off the peak's hump locked onto something else. The hump is
            // judged by both widths: a noisy Welch peak can sit on a spike of the hump a few
            // bins from the centre, where the fit (on the whole record at full resolution) is
            // right and the peak is not.
            .filter(|f| {
                let hump = pk
                    .observed_width_hz
                    .unwrap_or(0.0)
                    .max(2.0 * f.damping * f.frequency_hz);
                (f.frequency_hz - pk.frequency_hz).abs()
                    <= (2.0 * df).max(4.0 * f.frequency_sd_hz).max(1.5 * hump)
            });
            let (frequency_hz, frequency_sd_hz) = match fit {
                Some(f) => (f.frequency_hz, f.frequency_sd_hz),
                None => {
                    let (sf, _) =
                        signature::stationary_scatter(pk.frequency_hz, zeta_guess, record_s);
                    (pk.frequency_hz, (sf * sf + (0.05 * df).powi(2)).sqrt())
                }
            };
            let (damping, damping_sd, damping_method) = match (fit, hp, hp_sd) {
                (Some(f), _, _) => (f.damping, f.damping_sd, DampingMethod::SdofFit),
                (None, Some(z), Some(s)) => (z, s, DampingMethod::HalfPower),
                _ => (f64::NAN, f64::NAN, DampingMethod::None),
            };
            // Band RMS: the PSD above the floor around the mode's frequency, within six
            // half-widths (the fitted one when there is a fit, else half the observed Welch
            // width; at least 3 bins) and not beyond half way to a neighbour. A resonance
            // has Lorentzian tails, so the part outside the band, `1 - (2 / pi) atan(x)` of
            // the power for a band of `x` half-widths (window-broadened), is added back.
            let observed_hwhm = 0.5 * pk.observed_width_hz.unwrap_or(2.0 * df);
            let hwhm = if damping.is_finite() && damping_method == DampingMethod::SdofFit {
                damping * frequency_hz
            } else {
                observed_hwhm
            };
            let half_band_hz = (6.0 * hwhm).max(3.0 * df).min(0.5 * nearest);
            let broadened = hwhm + 0.5 * window_bins * df;
            let captured = std::f64::consts::FRAC_2_PI * (half_band_hz / broadened).atan();
            let (a, b) = (
                ((frequency_hz - half_band_hz) / df).round().max(1.0) as usize,
                (((frequency_hz + half_band_hz) / df).round() as usize).min(trace.len() - 1),
            );
            let band = |p: &[f64], f: &[f64]| -> f64 {
                (a..=b).map(|k| (p[k] - f[k]).max(0.0)).sum::<f64>() * df / captured.max(0.5)
            };
            let (vx, vy) = (band(&px, &floor_x), band(&py, &floor_y));
            modes.push(Mode {
                frequency_hz,
                frequency_sd_hz,
                damping,
                damping_sd,
                damping_method,
                peak_frequency_hz: pk.frequency_hz,
                half_power_damping: hp,
                half_power_damping_sd: hp_sd,
                fit,
                amplitude_rms: (vx + vy).sqrt(),
                amplitude_dx_rms: vx.sqrt(),
                amplitude_dy_rms: vy.sqrt(),
                axis,
                snr: pk.psd_peak / pk.floor.max(1e-300),
            });
        }
        modes
    };
    // Two peaks whose fitted modes fall within one half-power band of either are one mode
    // seen twice (a noisy hump); keep the stronger. So is a weaker peak that the stronger's
    // fitted resonance skirt explains (a Lorentzian of its fitted half-width, plus the floor,
    // times the chi-square 99.9 % point): the observed Welch width of a noisy peak is that of
    // its top spike, so this is judged after the fits.
    let skirt_q = noise::chi2_ratio_quantile(0.999, sm.dof);
    let hwhm = |m: &Mode| -> f64 {
        let fitted = if m.damping.is_finite() {
            m.damping * m.frequency_hz
        } else {
            0.0
        };
        fitted.max(0.5 * window_bins * df)
    };
    let dedupe = |modes: Vec<Mode>, peaks: &[peaks::Peak]| -> Vec<(Mode, peaks::Peak)> {
        let mut kept: Vec<(Mode, peaks::Peak)> = Vec::with_capacity(modes.len());
        for (m, pk) in modes.into_iter().zip(peaks.iter().copied()) {
            let dup = kept.iter().any(|(k, kp)| {
                // Either one's fitted half-power band holds the other.
                let band = |m: &Mode| {
                    if m.damping.is_finite() {
                        (2.0 * m.damping * m.frequency_hz).min(0.2 * m.frequency_hz)
                    } else {
                        0.0
                    }
                };
                let x = (pk.frequency_hz - kp.frequency_hz) / hwhm(k);
                let skirt = (kp.psd_peak / (1.0 + x * x) + pk.floor) * skirt_q;
                (m.frequency_hz - k.frequency_hz).abs() <= band(k).max(band(&m)).max(2.0 * df)
                    || pk.psd_peak <= skirt
            });
            if !dup {
                kept.push((m, pk));
            }
        }
        kept
    };
    // A peak's fit band stops half way to its nearest neighbour, so a split hump narrows it:
    // once the duplicates are gone, the survivors are fitted again without them.
    let first = describe(&peaks);
    let n_first = first.len();
    let mut kept = dedupe(first, &peaks);
    if kept.len() < n_first {
        let survivors: Vec<peaks::Peak> = kept.iter().map(|(_, p)| *p).collect();
        kept = dedupe(describe(&survivors), &survivors);
    }
    let kept: Vec<Mode> = kept.into_iter().map(|(m, _)| m).collect();
    let modes = kept;
    Ok(TargetSpectrum {
        rate_hz: grid.rate_hz,
        record_s,
        segment_len: sm.segment_len,
        segments: sm.segments,
        segments_skipped: sm.segments_skipped,
        dof: sm.dof,
        invalid_samples: grid.invalid(),
        bridged_samples: grid.bridged,
        freq_hz: sm.freq_hz,
        psd_dx: px,
        psd_dy: py,
        floor,
        threshold_factor: factor,
        modes,
    })
}
