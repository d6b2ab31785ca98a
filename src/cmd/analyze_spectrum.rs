//! `dispwatch analyze ... --spectrum / --modes / --plot-spectrum`: the vibration analysis
//! ([`crate::vibration`]) of the tracked series, offline.
//!
//! Each target's samples (ok samples only; suspect and lost ones are holes, see
//! [`crate::vibration::grid`]) go onto an even grid at the sequence's frame rate and through
//! [`vibration::analyze`], the same function the daemon runs on its sliding window, so the two
//! report the same modes for the same samples. The unit is the CSV's: mm with a scale, else
//! px.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::vibration::{
    self, AnalysisParams, Detrend, Grid, Observation, SharedMode, TargetSpectrum, WindowKind,
};

use super::analyze::AnalyzeError;

/// The vibration options of `dispwatch analyze`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct SpectrumArgs {
    /// Write each target's Welch PSD (dx, dy, noise floor) here as CSV.
    #[arg(long, value_name = "FILE.csv")]
    pub spectrum: Option<PathBuf>,
    /// Report each target's modes (frequency, damping, amplitude, uncertainties) and the modes
    /// shared by several targets: a table on standard error, or CSV into FILE when given.
    #[arg(long, value_name = "FILE.csv", num_args = 0..=1, default_missing_value = "-")]
    pub modes: Option<PathBuf>,
    /// Draw each target's PSD (log scale, peaks labelled with frequency and damping) as PNG.
    #[arg(long, value_name = "FILE.png")]
    pub plot_spectrum: Option<PathBuf>,
    /// Welch segment length, samples (frequency resolution = frame rate / this).
    #[arg(long, value_name = "N", default_value_t = 1024)]
    pub segment: usize,
    /// Welch overlap between segments, fraction in [0, 0.95].
    #[arg(long, value_name = "F", default_value_t = 0.5)]
    pub overlap: f64,
    /// Welch window: hann, hamming, blackman or rectangular.
    #[arg(long, value_name = "NAME", default_value = "hann")]
    pub spectrum_window: String,
    /// Trend removed from each segment: none, constant or linear.
    #[arg(long, value_name = "NAME", default_value = "linear")]
    pub detrend: String,
    /// Lowest mode frequency searched, Hz.
    #[arg(long, value_name = "HZ", default_value_t = 0.5)]
    pub min_frequency: f64,
    /// Highest mode frequency searched, Hz (at most 0.45 x the frame rate).
    #[arg(long, value_name = "HZ", default_value_t = 12.0)]
    pub max_frequency: f64,
    /// At most this many modes per target, strongest first.
    #[arg(long, value_name = "N", default_value_t = 4)]
    pub max_modes: usize,
}

impl SpectrumArgs {
    /// True when any vibration output was asked for.
    pub fn wanted(&self) -> bool {
        self.spectrum.is_some() || self.modes.is_some() || self.plot_spectrum.is_some()
    }

    /// The analysis parameters, each checked with the option's name.
    pub fn params(&self) -> Result<AnalysisParams, AnalyzeError> {
        let mut p = AnalysisParams::default();
        p.welch.segment_len = self.segment;
        p.welch.overlap = self.overlap;
        p.welch.window =
            WindowKind::parse(&self.spectrum_window).ok_or_else(|| AnalyzeError::BadArg {
                what: "--spectrum-window",
                value: self.spectrum_window.clone(),
                expected: "hann, hamming, blackman or rectangular",
            })?;
        p.welch.detrend = Detrend::parse(&self.detrend).ok_or_else(|| AnalyzeError::BadArg {
            what: "--detrend",
            value: self.detrend.clone(),
            expected: "none, constant or linear",
        })?;
        p.peaks.min_frequency_hz = self.min_frequency;
        p.peaks.max_frequency_hz = self.max_frequency;
        p.peaks.max_modes = self.max_modes;
        p.validate().map_err(|e| match e {
            vibration::VibrationError::BadParam {
                name,
                value,
                expected,
            } => AnalyzeError::BadArg {
                what: option_name(name),
                value,
                expected,
            },
            other => AnalyzeError::Vibration {
                target: None,
                reason: other.to_string(),
            },
        })?;
        Ok(p)
    }
}

/// The command-line option behind an [`AnalysisParams`] field.
fn option_name(field: &'static str) -> &'static str {
    match field {
        "segment_len" => "--segment",
        "overlap" => "--overlap",
        "min_frequency_hz" => "--min-frequency",
        "max_frequency_hz" => "--max-frequency",
        "max_modes" => "--max-modes",
        other => other,
    }
}

/// One target's analysis.
#[derive(Debug, Clone)]
pub struct TargetAnalysis {
    /// Its grid (kept for the shared modes).
    pub grid: Grid,
    /// Spectrum and modes.
    pub spectrum: TargetSpectrum,
}

/// Every target's analysis, and the modes they share.
#[derive(Debug, Clone)]
pub struct SpectrumReport {
    /// `px` or `mm`.
    pub unit: &'static str,
    /// Per target; `Err` says why that one could not be analysed (too short, all holes).
    pub targets: Vec<Result<TargetAnalysis, String>>,
    /// Modes shared by two or more targets (on the samples valid in all of them).
    pub shared: Vec<SharedMode>,
}

/// Analyses every target's observations at `rate_hz`.
pub fn analyze_series(
    series: &[Vec<Observation>],
    rate_hz: f64,
    params: &AnalysisParams,
    unit: &'static str,
) -> SpectrumReport {
    let targets: Vec<Result<TargetAnalysis, String>> = series
        .iter()
        .map(|obs| {
            let grid = vibration::resample(obs, rate_hz, params.max_bridge_samples)
                .map_err(|e| e.to_string())?;
            let spectrum = vibration::analyze(&grid, params).map_err(|e| e.to_string())?;
            Ok(TargetAnalysis { grid, spectrum })
        })
        .collect();
    // Shared modes need one common grid: all targets analysed, same start and length.
    let ok: Vec<&TargetAnalysis> = targets.iter().filter_map(|t| t.as_ref().ok()).collect();
    let common = ok.len() == targets.len()
        && ok.len() >= 2
        && ok.iter().all(|t| {
            t.grid.len() == ok[0].grid.len()
                && (t.grid.start_s - ok[0].grid.start_s).abs() < 0.5 / rate_hz
        });
    let shared = if common {
        let grids: Vec<&Grid> = ok.iter().map(|t| &t.grid).collect();
        let spectra: Vec<TargetSpectrum> = ok.iter().map(|t| t.spectrum.clone()).collect();
        vibration::shared_modes(&grids, &spectra, &params.welch).unwrap_or_default()
    } else {
        Vec::new()
    };
    SpectrumReport {
        unit,
        targets,
        shared,
    }
}

/// Header of the spectrum CSV (`{u}` is the unit).
pub fn spectrum_header(unit: &str) -> String {
    format!("target,frequency_hz,psd_dx_{unit}2_per_hz,psd_dy_{unit}2_per_hz,floor_{unit}2_per_hz")
}

/// Header of the modes CSV.
pub const MODES_HEADER: &str = "target,mode,frequency_hz,frequency_sd_hz,damping,damping_sd,\
damping_method,peak_frequency_hz,half_power_damping,amplitude_rms,amplitude_dx_rms,\
amplitude_dy_rms,axis,snr,unit";

fn out_err(path: &Path) -> impl Fn(std::io::Error) -> AnalyzeError + '_ {
    move |e| AnalyzeError::Output {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

fn create(path: &Path) -> Result<std::io::BufWriter<std::fs::File>, AnalyzeError> {
    Ok(std::io::BufWriter::new(
        std::fs::File::create(path).map_err(out_err(path))?,
    ))
}

/// Writes every analysed target's PSD to `path`.
pub fn write_spectrum_csv(path: &Path, report: &SpectrumReport) -> Result<(), AnalyzeError> {
    let e = out_err(path);
    let mut w = create(path)?;
    writeln!(w, "{}", spectrum_header(report.unit)).map_err(&e)?;
    for (t, a) in report.targets.iter().enumerate() {
        let Ok(a) = a else { continue };
        let s = &a.spectrum;
        for k in 0..s.freq_hz.len() {
            writeln!(
                w,
                "{t},{},{:e},{:e},{:e}",
                s.freq_hz[k], s.psd_dx[k], s.psd_dy[k], s.floor[k]
            )
            .map_err(&e)?;
        }
    }
    w.flush().map_err(&e)
}

fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        String::new()
    }
}

/// Writes every target's modes to `path` as CSV.
pub fn write_modes_csv(path: &Path, report: &SpectrumReport) -> Result<(), AnalyzeError> {
    let e = out_err(path);
    let mut w = create(path)?;
    writeln!(w, "{MODES_HEADER}").map_err(&e)?;
    for (t, a) in report.targets.iter().enumerate() {
        let Ok(a) = a else { continue };
        for (i, m) in a.spectrum.modes.iter().enumerate() {
            writeln!(
                w,
                "{t},{i},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                num(m.frequency_hz),
                num(m.frequency_sd_hz),
                num(m.damping),
                num(m.damping_sd),
                m.damping_method.name(),
                num(m.peak_frequency_hz),
                m.half_power_damping.map(num).unwrap_or_default(),
                num(m.amplitude_rms),
                num(m.amplitude_dx_rms),
                num(m.amplitude_dy_rms),
                m.axis.name(),
                num(m.snr),
                report.unit
            )
            .map_err(&e)?;
        }
    }
    w.flush().map_err(&e)
}

/// The modes as a text table (what `--modes` without a file prints).
pub fn modes_table(report: &SpectrumReport) -> String {
    let u = report.unit;
    let mut s = String::new();
    for (t, a) in report.targets.iter().enumerate() {
        match a {
            Err(reason) => s.push_str(&format!("target {t}: no spectrum: {reason}\n")),
            Ok(a) => {
                let sp = &a.spectrum;
                s.push_str(&format!(
                    "target {t}: {:.1} s at {:.3} Hz, {} Welch segment(s) of {} ({} skipped for \
                     holes), {} hole sample(s), {} bridged; {} mode(s)\n",
                    sp.record_s,
                    sp.rate_hz,
                    sp.segments,
                    sp.segment_len,
                    sp.segments_skipped,
                    sp.invalid_samples,
                    sp.bridged_samples,
                    sp.modes.len()
                ));
                for m in &sp.modes {
                    let damping = if m.damping.is_finite() {
                        format!(
                            "{:.2} % +- {:.2} % ({})",
                            100.0 * m.damping,
                            100.0 * m.damping_sd,
                            m.damping_method.name()
                        )
                    } else {
                        "not measurable".to_string()
                    };
                    s.push_str(&format!(
                        "  {:.4} Hz +- {:.4} Hz  damping {damping}  rms {:.4} {u} ({}), snr {:.0}\n",
                        m.frequency_hz,
                        m.frequency_sd_hz,
                        m.amplitude_rms,
                        m.axis.name(),
                        m.snr
                    ));
                }
            }
        }
    }
    for m in &report.shared {
        s.push_str(&format!(
            "shared {:.4} Hz (reference target {} {}):",
            m.frequency_hz,
            m.reference_target,
            m.reference_axis.name()
        ));
        for c in &m.shape {
            let comp = match m.reference_axis {
                vibration::Axis::X => c.dx,
                vibration::Axis::Y => c.dy,
            };
            s.push_str(&format!(
                "  target {} x{:.3} {:+.0} deg (coherence {:.2})",
                c.target, comp.amplitude_rel, comp.phase_deg, comp.coherence
            ));
        }
        s.push('\n');
    }
    s
}

/// Draws every analysed target's PSD to `path`.
pub fn write_spectrum_plot(
    path: &Path,
    input: &Path,
    report: &SpectrumReport,
) -> Result<(), AnalyzeError> {
    use crate::plot::{write_spectrum_png, PeakLabel, SpectrumSeries};
    let mut series = Vec::new();
    let mut peaks = Vec::new();
    for (t, a) in report.targets.iter().enumerate() {
        let Ok(a) = a else { continue };
        let s = &a.spectrum;
        let total: Vec<(f64, f64)> = s
            .freq_hz
            .iter()
            .zip(s.psd_dx.iter().zip(&s.psd_dy))
            .map(|(f, (x, y))| (*f, x + y))
            .collect();
        series.push(SpectrumSeries {
            label: format!("target {t} dx+dy"),
            points: total,
            dashed: false,
        });
        series.push(SpectrumSeries {
            label: format!("target {t} floor"),
            points: s
                .freq_hz
                .iter()
                .copied()
                .zip(s.floor.iter().copied())
                .collect(),
            dashed: true,
        });
        for m in &s.modes {
            let bin = s
                .freq_hz
                .get(1)
                .copied()
                .unwrap_or(1.0)
                .max(f64::MIN_POSITIVE);
            let k = ((m.peak_frequency_hz / bin).round() as usize).min(s.freq_hz.len() - 1);
            let damping = if m.damping.is_finite() {
                format!(", z {:.1} %", 100.0 * m.damping)
            } else {
                String::new()
            };
            peaks.push(PeakLabel {
                frequency_hz: m.frequency_hz,
                density: s.psd_dx[k] + s.psd_dy[k],
                text: format!("{:.3} Hz{damping}", m.frequency_hz),
            });
        }
    }
    let title = format!("dispwatch spectrum: {}", input.display());
    write_spectrum_png(path, &title, report.unit, &series, &peaks).map_err(|e| {
        AnalyzeError::Output {
            path: path.to_path_buf(),
            reason: e.to_string(),
        }
    })
}

/// Runs the analysis and writes what `args` asks for; `series` is each target's observations.
pub fn finish(
    args: &SpectrumArgs,
    input: &Path,
    series: &[Vec<Observation>],
    rate_hz: f64,
    unit: &'static str,
) -> Result<(), AnalyzeError> {
    if !args.wanted() {
        return Ok(());
    }
    let params = args.params()?;
    let report = analyze_series(series, rate_hz, &params, unit);
    if let Some(p) = &args.spectrum {
        write_spectrum_csv(p, &report)?;
    }
    match args.modes.as_deref() {
        Some(p) if p == Path::new("-") => eprint!("{}", modes_table(&report)),
        Some(p) => write_modes_csv(p, &report)?,
        None => {}
    }
    if let Some(p) = &args.plot_spectrum {
        write_spectrum_plot(p, input, &report)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(f: f64, n: usize, rate: f64) -> Vec<Observation> {
        (0..n)
            .map(|k| {
                let t = k as f64 / rate;
                Observation {
                    time_s: t,
                    dx: 0.0,
                    dy: 0.2 * (std::f64::consts::TAU * f * t).sin()
                        + 1e-3 * ((k * 7919 % 101) as f64 / 101.0 - 0.5),
                    usable: true,
                }
            })
            .collect()
    }

    #[test]
    fn bad_options_name_the_option() {
        let a = SpectrumArgs {
            segment: 8,
            ..base()
        };
        let e = a.params().unwrap_err().to_string();
        assert!(e.contains("--segment") && e.contains('8'), "{e}");
        let a = SpectrumArgs {
            spectrum_window: "kaiser".into(),
            ..base()
        };
        assert!(a
            .params()
            .unwrap_err()
            .to_string()
            .contains("--spectrum-window"));
        let a = SpectrumArgs {
            max_frequency: 0.1,
            ..base()
        };
        assert!(a
            .params()
            .unwrap_err()
            .to_string()
            .contains("--max-frequency"));
    }

    fn base() -> SpectrumArgs {
        SpectrumArgs {
            segment: 1024,
            overlap: 0.5,
            spectrum_window: "hann".into(),
            detrend: "linear".into(),
            min_frequency: 0.5,
            max_frequency: 12.0,
            max_modes: 4,
            ..Default::default()
        }
    }

    #[test]
    fn two_targets_share_a_sine_and_the_files_are_written() {
        let series = vec![sine(2.3, 3000, 30.0), sine(2.3, 3000, 30.0)];
        let r = analyze_series(&series, 30.0, &base().params().unwrap(), "px");
        for t in &r.targets {
            let m = &t.as_ref().unwrap().spectrum.modes[0];
            assert!((m.frequency_hz - 2.3).abs() < 0.005, "{m:?}");
        }
        assert_eq!(r.shared.len(), 1);
        let dir = tempfile::tempdir().unwrap();
        let sp = dir.path().join("s.csv");
        write_spectrum_csv(&sp, &r).unwrap();
        let text = std::fs::read_to_string(&sp).unwrap();
        assert!(text.starts_with("target,frequency_hz,psd_dx_px2_per_hz"));
        assert_eq!(text.lines().count(), 1 + 2 * 513);
        let mp = dir.path().join("m.csv");
        write_modes_csv(&mp, &r).unwrap();
        let text = std::fs::read_to_string(&mp).unwrap();
        assert_eq!(text.lines().count(), 3, "{text}");
        assert!(modes_table(&r).contains("shared 2.3"));
        let png = dir.path().join("s.png");
        write_spectrum_plot(&png, Path::new("x"), &r).unwrap();
        assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    }

    #[test]
    fn a_target_too_short_is_reported_not_fatal() {
        let series = vec![sine(2.3, 3000, 30.0), sine(2.3, 1, 30.0)];
        let r = analyze_series(&series, 30.0, &base().params().unwrap(), "px");
        assert!(r.targets[0].is_ok());
        assert!(r.targets[1].as_ref().unwrap_err().contains("usable"));
        assert!(r.shared.is_empty());
        assert!(modes_table(&r).contains("target 1: no spectrum"));
    }
}
