//! The vibration rules: `frequency_shift` and `vibration_amplitude`, fed by the live analysis
//! ([`crate::modal`]) once per `[vibration] update_s`.
//!
//! - `frequency_shift`: value = `|f - baseline| / baseline x 100`, %, where `f` is the mode
//!   nearest to the baseline within `search_percent` of it (default 10 %; inside `band_hz`
//!   when given). The baseline is `baseline_hz`, or learnt: the median, over the first
//!   `baseline_s` of updates (source time), of the strongest mode (inside `band_hz` when
//!   given). Keys `trigger_percent` / `clear_percent`. A drop of a natural frequency is lost
//!   stiffness; so is a rise lost mass (ice shed, a sensor fallen off): both count.
//! - `vibration_amplitude`: value = the RMS displacement in `band_hz = [lo, hi]` (the PSD of
//!   dx plus dy integrated over the band), mm (`trigger_mm`) or px (`trigger_px`): torsional
//!   galloping of a solar tracker, a cable's rain-wind vibration.
//!
//! Suspect and lost samples never feed them: they are holes in the analysis' windows (never
//! in a spectrum). A target still warming up (or whose mode is not found) pauses the rule like
//! a suspect sample pauses a displacement rule: states kept, holds start over. The hold times
//! and hysteresis are the level machine's, as for every rule.

use std::sync::Arc;

use super::config::{RuleConfig, RuleKind};
use crate::section::{range, Checked, Problem};
use crate::vibration::settings::VibrationSection;
use crate::vibration::TargetSpectrum;

/// Default search band around the baseline, %.
pub const DEFAULT_SEARCH_PERCENT: f64 = 10.0;

/// What the vibration rules read of one update.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ModalReading {
    /// Source time of the update, s (the learning of a baseline counts it).
    pub source_time_s: f64,
    /// Spectra per target (config order); `None` while warming up.
    pub targets: Vec<Option<Arc<TargetSpectrum>>>,
    /// True when the spectra are in mm (`[scale]`), false in px.
    pub in_mm: bool,
    /// `[scale]` factors, mm/px, to turn mm spectra into px for `_px` thresholds.
    pub scale: Option<(f64, f64)>,
}

impl From<&crate::modal::ModalUpdate> for ModalReading {
    fn from(u: &crate::modal::ModalUpdate) -> Self {
        Self {
            source_time_s: u.source_time_s,
            targets: u.targets.iter().map(|t| t.spectrum.clone()).collect(),
            in_mm: u.targets.first().is_some_and(|t| t.unit == "mm"),
            scale: None,
        }
    }
}

/// What an update means for one vibration rule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ModalEval {
    Value(f64),
    /// No trustworthy value (warming up, mode not found): keep states, restart holds.
    Pause,
    /// Nothing yet (learning the baseline).
    Skip,
}

/// A vibration rule's own state.
#[derive(Clone, Debug, PartialEq)]
pub struct ModalMeasure {
    baseline_hz: Option<f64>,
    learn_s: f64,
    learn_from_s: Option<f64>,
    learnt: Vec<f64>,
    search: f64,
    band_hz: Option<(f64, f64)>,
}

impl ModalMeasure {
    /// The state of rule `r` (checked by [`check_rule`]).
    pub fn new(r: &RuleConfig) -> Self {
        Self {
            baseline_hz: r.baseline_hz,
            learn_s: r.baseline_s.unwrap_or(60.0),
            learn_from_s: None,
            learnt: Vec::new(),
            search: r.search_percent.unwrap_or(DEFAULT_SEARCH_PERCENT) / 100.0,
            band_hz: r.band_hz.map(|b| (b[0], b[1])),
        }
    }

    /// The baseline in effect (`None` while it is being learnt).
    pub fn baseline_hz(&self) -> Option<f64> {
        self.baseline_hz
    }

    fn in_band(&self, f: f64) -> bool {
        self.band_hz.is_none_or(|(lo, hi)| (lo..=hi).contains(&f))
    }

    /// The value of a `kind` rule on `target` for update `m`; `in_px`: the thresholds are px.
    pub fn evaluate(
        &mut self,
        kind: RuleKind,
        target: Option<usize>,
        m: &ModalReading,
        in_px: bool,
    ) -> ModalEval {
        let Some(spectrum) = target.and_then(|i| m.targets.get(i)) else {
            return ModalEval::Skip;
        };
        let Some(s) = spectrum.as_deref() else {
            return ModalEval::Pause;
        };
        match kind {
            RuleKind::FrequencyShift => self.shift(s, m.source_time_s),
            RuleKind::VibrationAmplitude => {
                let Some((lo, hi)) = self.band_hz else {
                    return ModalEval::Skip;
                };
                let rms = band_rms(s, lo, hi, m.in_mm && in_px, m.scale);
                match rms {
                    Some(v) => ModalEval::Value(v),
                    None => ModalEval::Pause,
                }
            }
            _ => ModalEval::Skip,
        }
    }

    fn shift(&mut self, s: &TargetSpectrum, t_s: f64) -> ModalEval {
        let Some(b) = self.baseline_hz else {
            let from = *self.learn_from_s.get_or_insert(t_s);
            // Modes are strongest first.
            if let Some(m) = s.modes.iter().find(|m| self.in_band(m.frequency_hz)) {
                if m.frequency_hz.is_finite() && self.learnt.len() < 100_000 {
                    self.learnt.push(m.frequency_hz);
                }
            }
            if t_s - from >= self.learn_s && !self.learnt.is_empty() {
                self.learnt.sort_by(f64::total_cmp);
                let n = self.learnt.len();
                let median = if n % 2 == 1 {
                    self.learnt[n / 2]
                } else {
                    0.5 * (self.learnt[n / 2 - 1] + self.learnt[n / 2])
                };
                tracing::info!(
                    baseline_hz = median,
                    updates = n,
                    "frequency baseline learnt"
                );
                self.baseline_hz = Some(median);
                self.learnt = Vec::new();
            }
            return ModalEval::Skip;
        };
        let nearest = s
            .modes
            .iter()
            .map(|m| m.frequency_hz)
            .filter(|f| f.is_finite() && self.in_band(*f) && (f - b).abs() <= self.search * b)
            .min_by(|x, y| (x - b).abs().total_cmp(&(y - b).abs()));
        match nearest {
            Some(f) => ModalEval::Value((f - b).abs() / b * 100.0),
            None => ModalEval::Pause,
        }
    }
}

/// RMS of dx and dy together in `[lo_hz, hi_hz]` of `s` (in the spectrum's unit, or px when
/// `to_px` with the mm/px `scale`); `None` when the band holds no bin.
pub fn band_rms(
    s: &TargetSpectrum,
    lo_hz: f64,
    hi_hz: f64,
    to_px: bool,
    scale: Option<(f64, f64)>,
) -> Option<f64> {
    let df = s.rate_hz / s.segment_len.max(1) as f64;
    let (kx, ky) = match (to_px, scale) {
        (true, Some((sx, sy))) => (1.0 / (sx * sx), 1.0 / (sy * sy)),
        _ => (1.0, 1.0),
    };
    let mut power = 0.0;
    let mut bins = 0;
    for ((f, px), py) in s.freq_hz.iter().zip(&s.psd_dx).zip(&s.psd_dy) {
        if (lo_hz..=hi_hz).contains(f) {
            power += (kx * px + ky * py) * df;
            bins += 1;
        }
    }
    (bins > 0 && power.is_finite()).then(|| power.max(0.0).sqrt())
}

/// The keys of the vibration rules on rule `i`: only they take `baseline_hz`, `baseline_s`,
/// `search_percent` and `band_hz`, and they need them in range.
pub fn check_rule(i: usize, r: &RuleConfig) -> Checked {
    let at = |k: &str| format!("alarm[{i}].{k}");
    let modal = matches!(
        r.kind,
        RuleKind::FrequencyShift | RuleKind::VibrationAmplitude
    );
    let given = [
        ("baseline_hz", r.baseline_hz.is_some()),
        ("baseline_s", r.baseline_s.is_some()),
        ("search_percent", r.search_percent.is_some()),
        ("band_hz", r.band_hz.is_some()),
    ];
    if !modal {
        if let Some((k, _)) = given.iter().find(|(_, g)| *g) {
            return Err(Problem::new(
                at(k),
                format!(
                    "a {} rule has no {k}, expected it only on frequency_shift and vibration_amplitude rules",
                    r.kind.name()
                ),
            ));
        }
        return Ok(());
    }
    if let Some([lo, hi]) = r.band_hz {
        if !(lo.is_finite() && hi.is_finite() && lo >= 0.0 && hi > lo) {
            return Err(Problem::new(
                at("band_hz"),
                format!("[{lo}, {hi}] is not a band, expected [lo, hi] Hz with 0 <= lo < hi"),
            ));
        }
    }
    match r.kind {
        RuleKind::FrequencyShift => {
            match (r.baseline_hz, r.baseline_s) {
                (Some(_), Some(_)) => {
                    return Err(Problem::new(
                        at("baseline_s"),
                        "give baseline_hz (a known frequency) or baseline_s (learn it), not both",
                    ))
                }
                (None, None) => {
                    return Err(Problem::new(
                        at("baseline_hz"),
                        "missing, expected baseline_hz = <Hz> or baseline_s = <s> to learn it",
                    ))
                }
                (Some(f), None) => range(&at("baseline_hz"), f, 0.001, 5000.0, " Hz")?,
                (None, Some(s)) => range(&at("baseline_s"), s, 1.0, 86_400.0, " s")?,
            }
            if let Some(p) = r.search_percent {
                range(&at("search_percent"), p, 0.1, 50.0, " %")?;
            }
            if let (Some(f), Some([lo, hi])) = (r.baseline_hz, r.band_hz) {
                if !(lo..=hi).contains(&f) {
                    return Err(Problem::new(
                        at("baseline_hz"),
                        format!("{f} Hz is outside band_hz [{lo}, {hi}]"),
                    ));
                }
            }
        }
        _ => {
            if r.band_hz.is_none() {
                return Err(Problem::new(
                    at("band_hz"),
                    "missing, expected band_hz = [lo, hi] (Hz) to measure the RMS in",
                ));
            }
            if let Some(k) = [
                ("baseline_hz", r.baseline_hz.is_some()),
                ("baseline_s", r.baseline_s.is_some()),
                ("search_percent", r.search_percent.is_some()),
            ]
            .iter()
            .find(|(_, g)| *g)
            .map(|(k, _)| k)
            {
                return Err(Problem::new(
                    at(k),
                    format!("a vibration_amplitude rule has no {k}, expected band_hz only"),
                ));
            }
        }
    }
    Ok(())
}

/// The vibration rules need `[vibration]` on, and their bands inside its search band.
pub fn check_against(rules: &[RuleConfig], v: &VibrationSection) -> Checked {
    for (i, r) in rules.iter().enumerate() {
        if !matches!(
            r.kind,
            RuleKind::FrequencyShift | RuleKind::VibrationAmplitude
        ) {
            continue;
        }
        if !v.enabled {
            return Err(Problem::new(
                format!("alarm[{i}].kind"),
                format!(
                    "a {} rule needs the vibration analysis: set [vibration] enabled = true",
                    r.kind.name()
                ),
            ));
        }
        let inside = |f: f64| (v.min_frequency_hz..=v.max_frequency_hz).contains(&f);
        if let Some(f) = r.baseline_hz.filter(|f| !inside(*f)) {
            return Err(Problem::new(
                format!("alarm[{i}].baseline_hz"),
                format!(
                    "{f} Hz is outside [vibration] min_frequency_hz to max_frequency_hz ({} to {} Hz), where modes are searched",
                    v.min_frequency_hz, v.max_frequency_hz
                ),
            ));
        }
    }
    Ok(())
}

/// The next vibration update of `rx` (Lagged ones skipped); never resolves without one or
/// once the analysis has ended.
pub async fn next_update(
    rx: &mut Option<tokio::sync::broadcast::Receiver<Arc<crate::modal::ModalUpdate>>>,
) -> Arc<crate::modal::ModalUpdate> {
    use tokio::sync::broadcast::error::RecvError;
    loop {
        let Some(r) = rx.as_mut() else {
            return std::future::pending().await;
        };
        match r.recv().await {
            Ok(u) => return u,
            Err(RecvError::Lagged(n)) => {
                tracing::warn!(missed = n, "alarms missed vibration updates")
            }
            Err(RecvError::Closed) => *rx = None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vibration::{analyze, AnalysisParams, Grid};

    fn spectrum(f_hz: f64, amp: f64) -> Arc<TargetSpectrum> {
        let rate = 30.0;
        let n = 1800;
        let dy: Vec<f64> = (0..n)
            .map(|k| {
                let t = k as f64 / rate;
                amp * (std::f64::consts::TAU * f_hz * t).sin()
                    + 0.01 * ((k * 7919 % 1000) as f64 / 1000.0 - 0.5)
            })
            .collect();
        let g = Grid::uniform(vec![0.0; n], dy, rate).unwrap();
        let mut p = AnalysisParams::default();
        p.welch.segment_len = 900;
        Arc::new(analyze(&g, &p).unwrap())
    }

    fn rule(kind: &str, extra: &str) -> RuleConfig {
        toml::from_str(&format!(
            "id = \"r\"\nkind = \"{kind}\"\ntarget = \"a\"\n{extra}\nalarm = {{ trigger_percent = 2.0, clear_percent = 1.0 }}\n"
        ))
        .unwrap()
    }

    fn reading(t: f64, s: Option<Arc<TargetSpectrum>>) -> ModalReading {
        ModalReading {
            source_time_s: t,
            targets: vec![s],
            in_mm: false,
            scale: None,
        }
    }

    #[test]
    fn the_baseline_is_learnt_then_the_shift_measured() {
        let r = rule("frequency_shift", "baseline_s = 3.0");
        let mut m = ModalMeasure::new(&r);
        let k = RuleKind::FrequencyShift;
        let s3 = spectrum(3.0, 1.0);
        for t in 0..3 {
            assert_eq!(
                m.evaluate(k, Some(0), &reading(t as f64, Some(s3.clone())), false),
                ModalEval::Skip
            );
        }
        // The fourth update completes the 3 s of learning.
        assert_eq!(
            m.evaluate(k, Some(0), &reading(3.0, Some(s3.clone())), false),
            ModalEval::Skip
        );
        let b = m.baseline_hz().unwrap();
        assert!((b - 3.0).abs() < 0.003, "{b}");
        let ModalEval::Value(v) =
            m.evaluate(k, Some(0), &reading(4.0, Some(spectrum(2.91, 1.0))), false)
        else {
            panic!()
        };
        assert!((v - 3.0).abs() < 0.2, "{v}");
        // Warming up: a pause, not a value; another target: nothing.
        assert_eq!(
            m.evaluate(k, Some(0), &reading(5.0, None), false),
            ModalEval::Pause
        );
        assert_eq!(
            m.evaluate(k, Some(3), &reading(5.0, None), false),
            ModalEval::Skip
        );
        // Out of the search band (10 %): the mode is gone, a pause.
        assert_eq!(
            m.evaluate(k, Some(0), &reading(6.0, Some(spectrum(2.0, 1.0))), false),
            ModalEval::Pause
        );
    }

    /// Through the engine: the hold and the hysteresis of the level machine, in virtual time;
    /// a warming-up update restarts a hold.
    #[test]
    fn the_engine_holds_and_clears_a_frequency_shift() {
        use super::super::engine::{Engine, Observation};
        use super::super::Phase;
        let mut r = rule("frequency_shift", "baseline_hz = 3.0");
        r.fire_hold_s = 2.0;
        r.clear_hold_s = 3.0;
        let mut e = Engine::new(&[r], &["a".to_string()], None, "u", "run").unwrap();
        let (base, low, half) = (
            spectrum(3.0, 1.0),
            spectrum(2.91, 1.0),
            spectrum(2.985, 1.0),
        );
        let mut out = Vec::new();
        let feed = |e: &mut Engine, t_s: i64, s: Option<&Arc<TargetSpectrum>>| {
            let m = reading(t_s as f64, s.cloned());
            let mut o = Vec::new();
            e.observe(t_s * 1000, Observation::Modes(&m), &mut o);
            o
        };
        out.extend(feed(&mut e, 0, Some(&base)));
        out.extend(feed(&mut e, 1, Some(&low)));
        out.extend(feed(&mut e, 2, None));
        out.extend(feed(&mut e, 3, Some(&low)));
        out.extend(feed(&mut e, 4, Some(&low)));
        assert!(out.is_empty(), "the hold restarted at 3 s: {out:?}");
        let fired = feed(&mut e, 5, Some(&low));
        assert_eq!(fired.len(), 1);
        assert_eq!(fired[0].phase, Phase::Firing);
        assert_eq!(fired[0].kind, "frequency_shift");
        assert!((fired[0].value - 3.0).abs() < 0.2, "{:?}", fired[0]);
        // 0.5 % is within the clear threshold (1 %): resolved after 3 s of it.
        for t in 6..9 {
            assert!(feed(&mut e, t, Some(&half)).is_empty());
        }
        let resolved = feed(&mut e, 9, Some(&half));
        assert_eq!(resolved.len(), 1, "{resolved:?}");
        assert_eq!(resolved[0].phase, Phase::Resolved);
    }

    #[test]
    fn band_rms_of_a_sine_is_its_rms() {
        let s = spectrum(3.0, 2.0);
        let v = band_rms(&s, 2.0, 4.0, false, None).unwrap();
        assert!((v - 2.0 / 2f64.sqrt()).abs() < 0.05, "{v}");
        assert!(band_rms(&s, 6.0, 8.0, false, None).unwrap() < 0.05);
        // mm -> px with 0.5 mm/px doubles it.
        let px = band_rms(&s, 2.0, 4.0, true, Some((0.5, 0.5))).unwrap();
        assert!((px - 2.0 * v).abs() < 1e-9);
    }

    #[test]
    fn keys_are_checked() {
        let key = |kind: &str, extra: &str| check_rule(0, &rule(kind, extra)).unwrap_err().key;
        assert_eq!(key("frequency_shift", ""), "alarm[0].baseline_hz");
        assert_eq!(
            key("frequency_shift", "baseline_hz = 3.0\nbaseline_s = 10.0"),
            "alarm[0].baseline_s"
        );
        assert_eq!(
            key("frequency_shift", "baseline_s = 0.5"),
            "alarm[0].baseline_s"
        );
        assert_eq!(
            key("frequency_shift", "baseline_hz = 3.0\nband_hz = [4.0, 5.0]"),
            "alarm[0].baseline_hz"
        );
        assert_eq!(key("vibration_amplitude", ""), "alarm[0].band_hz");
        assert_eq!(
            key("vibration_amplitude", "band_hz = [3.0, 2.0]"),
            "alarm[0].band_hz"
        );
        assert_eq!(
            key(
                "vibration_amplitude",
                "band_hz = [1.0, 2.0]\nbaseline_hz = 1.5"
            ),
            "alarm[0].baseline_hz"
        );
        check_rule(0, &rule("frequency_shift", "baseline_hz = 3.0")).unwrap();
        check_rule(0, &rule("vibration_amplitude", "band_hz = [1.0, 2.0]")).unwrap();
        assert_eq!(key("abs", "band_hz = [1.0, 2.0]"), "alarm[0].band_hz");
    }
}
