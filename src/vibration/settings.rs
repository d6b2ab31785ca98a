//! `[vibration]`: the live vibration analysis of the daemon, checked here.
//!
//! The daemon keeps the last `window_s` of every target's samples and analyses them every
//! `update_s` (both in source time, so a fast replay updates as often per recorded second as a
//! camera does). The Welch segment is `segment_s` long (default half the window: three
//! segments at 50 % overlap).

use serde::Deserialize;

use super::{AnalysisParams, Detrend, PeakParams, WelchParams, WindowKind};
use crate::section::{range, Checked, Problem};

/// Periods of `min_frequency_hz` a window (and a Welch segment) must hold at least.
pub const MIN_PERIODS: f64 = 4.0;

/// `[vibration]`: live spectra and modes per target.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VibrationSection {
    /// Run the analysis (default false: it costs CPU, see docs/vibration-live.md).
    pub enabled: bool,
    /// Length of the analysed record, s (2 to 3600).
    pub window_s: f64,
    /// A new analysis every this many seconds of samples, s (0.1 to `window_s`).
    pub update_s: f64,
    /// Lowest frequency searched for modes, Hz (> 0; the window holds at least 4 periods).
    pub min_frequency_hz: f64,
    /// Highest frequency searched, Hz (above `min_frequency_hz`; capped at 0.45 x the rate).
    pub max_frequency_hz: f64,
    /// At most this many modes per target (1 to 16).
    pub max_modes: usize,
    /// Welch segment length, s (default `window_s / 2`; at least 4 periods of
    /// `min_frequency_hz`, at most `window_s`).
    pub segment_s: Option<f64>,
    /// Fraction of a segment shared with the next (0 to 0.9).
    pub overlap: f64,
    /// Taper: `hann`, `hamming`, `blackman` or `rectangular` (see `vibration::welch`).
    pub window: String,
    /// Trend removed per segment: `none`, `constant` or `linear`.
    pub detrend: String,
    /// Probability that pure noise yields a mode in one analysis (1e-9 to 0.1).
    pub false_alarm_probability: f64,
}

impl Default for VibrationSection {
    fn default() -> Self {
        let p = PeakParams::default();
        Self {
            enabled: false,
            window_s: 60.0,
            update_s: 5.0,
            min_frequency_hz: p.min_frequency_hz,
            max_frequency_hz: p.max_frequency_hz,
            max_modes: p.max_modes,
            segment_s: None,
            overlap: 0.5,
            window: WindowKind::Hann.name().to_string(),
            detrend: Detrend::Linear.name().to_string(),
            false_alarm_probability: p.false_alarm_probability,
        }
    }
}

impl VibrationSection {
    /// Every range, naming the key (`vibration.window_s`) and what was expected.
    pub fn check(&self) -> Checked {
        range("vibration.window_s", self.window_s, 2.0, 3600.0, " s")?;
        range(
            "vibration.update_s",
            self.update_s,
            0.1,
            self.window_s,
            " s (at most window_s)",
        )?;
        if !(self.min_frequency_hz.is_finite() && self.min_frequency_hz > 0.0) {
            return Err(Problem::new(
                "vibration.min_frequency_hz",
                format!(
                    "{} is out of range, expected a frequency > 0 Hz",
                    self.min_frequency_hz
                ),
            ));
        }
        let shortest_s = MIN_PERIODS / self.min_frequency_hz;
        if self.window_s < shortest_s {
            return Err(Problem::new(
                "vibration.window_s",
                format!(
                    "{} s holds fewer than {MIN_PERIODS} periods of min_frequency_hz = {} Hz, \
                     expected at least {shortest_s} s (or a higher min_frequency_hz)",
                    self.window_s, self.min_frequency_hz
                ),
            ));
        }
        range(
            "vibration.max_frequency_hz",
            self.max_frequency_hz,
            self.min_frequency_hz,
            5000.0,
            " Hz (above min_frequency_hz)",
        )?;
        if self.max_frequency_hz <= self.min_frequency_hz {
            return Err(Problem::new(
                "vibration.max_frequency_hz",
                format!(
                    "{} Hz is not above min_frequency_hz = {} Hz",
                    self.max_frequency_hz, self.min_frequency_hz
                ),
            ));
        }
        range(
            "vibration.max_modes",
            self.max_modes as f64,
            1.0,
            16.0,
            " modes",
        )?;
        if let Some(s) = self.segment_s {
            range(
                "vibration.segment_s",
                s,
                shortest_s,
                self.window_s,
                " s (4 periods of min_frequency_hz to window_s)",
            )?;
        } else if self.window_s / 2.0 < shortest_s {
            return Err(Problem::new(
                "vibration.window_s",
                format!(
                    "the default segment (window_s / 2 = {} s) holds fewer than {MIN_PERIODS} \
                     periods of min_frequency_hz = {} Hz: expected window_s >= {} s, or set \
                     segment_s",
                    self.window_s / 2.0,
                    self.min_frequency_hz,
                    2.0 * shortest_s
                ),
            ));
        }
        range("vibration.overlap", self.overlap, 0.0, 0.9, "")?;
        if WindowKind::parse(&self.window).is_none() {
            return Err(Problem::new(
                "vibration.window",
                format!(
                    "'{}' is not a window, expected hann, hamming, blackman or rectangular",
                    self.window
                ),
            ));
        }
        if Detrend::parse(&self.detrend).is_none() {
            return Err(Problem::new(
                "vibration.detrend",
                format!(
                    "'{}' is not a detrend, expected none, constant or linear",
                    self.detrend
                ),
            ));
        }
        range(
            "vibration.false_alarm_probability",
            self.false_alarm_probability,
            1e-9,
            0.1,
            "",
        )
    }

    /// Segment length in samples at `rate_hz` (at least 16, even).
    pub fn segment_len(&self, rate_hz: f64) -> usize {
        let s = self.segment_s.unwrap_or(self.window_s / 2.0);
        (((s * rate_hz).round() as usize) & !1).max(16)
    }

    /// The analysis parameters for samples at `rate_hz`.
    pub fn analysis_params(&self, rate_hz: f64) -> AnalysisParams {
        AnalysisParams {
            welch: WelchParams {
                segment_len: self.segment_len(rate_hz),
                overlap: self.overlap,
                window: WindowKind::parse(&self.window).unwrap_or(WindowKind::Hann),
                detrend: Detrend::parse(&self.detrend).unwrap_or(Detrend::Linear),
            },
            peaks: PeakParams {
                min_frequency_hz: self.min_frequency_hz,
                max_frequency_hz: self.max_frequency_hz,
                max_modes: self.max_modes,
                false_alarm_probability: self.false_alarm_probability,
                ..PeakParams::default()
            },
            ..AnalysisParams::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(s: VibrationSection) -> String {
        s.check().unwrap_err().key
    }

    #[test]
    fn defaults_are_valid_and_off() {
        let s = VibrationSection::default();
        assert!(!s.enabled);
        s.check().unwrap();
        let p = s.analysis_params(30.0);
        p.validate().unwrap();
        assert_eq!(p.welch.segment_len, 900);
        assert_eq!(p.peaks.max_modes, 4);
    }

    #[test]
    fn bad_values_name_their_key() {
        let d = VibrationSection::default;
        assert_eq!(
            key(VibrationSection {
                update_s: 61.0,
                ..d()
            }),
            "vibration.update_s"
        );
        let p = VibrationSection {
            window_s: 5.0,
            update_s: 1.0,
            ..d()
        }
        .check()
        .unwrap_err();
        assert_eq!(p.key, "vibration.window_s");
        assert!(p.message.contains("periods of min_frequency_hz"), "{p}");
        assert_eq!(
            key(VibrationSection {
                max_frequency_hz: 0.4,
                ..d()
            }),
            "vibration.max_frequency_hz"
        );
        assert_eq!(
            key(VibrationSection {
                min_frequency_hz: 0.0,
                ..d()
            }),
            "vibration.min_frequency_hz"
        );
        assert_eq!(
            key(VibrationSection {
                max_modes: 0,
                ..d()
            }),
            "vibration.max_modes"
        );
        assert_eq!(
            key(VibrationSection {
                segment_s: Some(1.0),
                ..d()
            }),
            "vibration.segment_s"
        );
        assert_eq!(
            key(VibrationSection {
                window: "kaiser".into(),
                ..d()
            }),
            "vibration.window"
        );
        // Half the window too short for the default segment: window_s is named.
        let p = VibrationSection {
            window_s: 10.0,
            update_s: 1.0,
            ..d()
        }
        .check()
        .unwrap_err();
        assert_eq!(p.key, "vibration.window_s");
        assert!(p.message.contains("segment_s"), "{p}");
        VibrationSection {
            window_s: 10.0,
            update_s: 1.0,
            segment_s: Some(8.0),
            ..d()
        }
        .check()
        .unwrap();
    }
}
