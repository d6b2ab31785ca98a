//! The JSON shapes of modes and shared modes (docs/vibration-live.md, the contract the
//! dashboard reads): the same objects on `/spectrum`, `/modes`, the WebSocket and MQTT.
//! NaN and infinities become `null`.

use serde::Serialize;

use super::{ModalUpdate, TargetModal};
use crate::vibration::{Mode, SharedMode};

/// A finite number or `null`.
pub fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// Every value of `v`, NaN as `null`.
pub fn finite_all(v: &[f64]) -> Vec<Option<f64>> {
    v.iter().map(|x| finite(*x)).collect()
}

/// One mode of one target.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ModeView {
    pub frequency_hz: Option<f64>,
    pub frequency_sd_hz: Option<f64>,
    pub damping: Option<f64>,
    pub damping_sd: Option<f64>,
    /// `sdof_fit`, `half_power` or `none`.
    pub damping_method: &'static str,
    /// RMS of the mode over the window, in the target's unit (mm with `[scale]`, else px).
    pub amplitude_rms: Option<f64>,
    /// `x` or `y`: the component with more of the mode.
    pub axis: &'static str,
    pub snr: Option<f64>,
}

impl From<&Mode> for ModeView {
    fn from(m: &Mode) -> Self {
        Self {
            frequency_hz: finite(m.frequency_hz),
            frequency_sd_hz: finite(m.frequency_sd_hz),
            damping: finite(m.damping),
            damping_sd: finite(m.damping_sd),
            damping_method: m.damping_method.name(),
            amplitude_rms: finite(m.amplitude_rms),
            axis: m.axis.name(),
            snr: finite(m.snr),
        }
    }
}

/// The modes of one target (empty while warming up).
pub fn modes_of(t: &TargetModal) -> Vec<ModeView> {
    t.spectrum
        .as_ref()
        .map(|s| s.modes.iter().map(ModeView::from).collect())
        .unwrap_or_default()
}

/// One target's part of a shared mode.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ShapeView {
    pub target: String,
    /// Amplitude relative to the reference component (the strongest target and axis).
    pub amplitude: Option<f64>,
    /// Phase relative to the reference component, degrees.
    pub phase_deg: Option<f64>,
    /// Coherence with the reference component (0 to 1).
    pub coherence: Option<f64>,
    /// `x` or `y`: the component reported (the one with the larger amplitude).
    pub axis: &'static str,
    /// Whether this target's own analysis found the mode.
    pub has_mode: bool,
}

/// A mode several targets share.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SharedModeView {
    pub frequency_hz: Option<f64>,
    pub targets: Vec<ShapeView>,
}

impl SharedModeView {
    /// `m`'s view; `names` are the names of the targets in the shape's order (`shape[i]
    /// .target` indexes it).
    pub fn new(m: &SharedMode, names: &[String]) -> Self {
        Self {
            frequency_hz: finite(m.frequency_hz),
            targets: m
                .shape
                .iter()
                .map(|s| {
                    let (c, axis) = if s.dx.amplitude_rel >= s.dy.amplitude_rel {
                        (&s.dx, "x")
                    } else {
                        (&s.dy, "y")
                    };
                    ShapeView {
                        target: names.get(s.target).cloned().unwrap_or_default(),
                        amplitude: finite(c.amplitude_rel),
                        phase_deg: finite(c.phase_deg),
                        coherence: finite(c.coherence),
                        axis,
                        has_mode: s.has_mode,
                    }
                })
                .collect(),
        }
    }
}

/// The WebSocket message of one target's update: `{"type": "modes", ...}`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ModesMessage<'a> {
    #[serde(rename = "type")]
    pub kind: &'static str,
    pub target: &'a str,
    pub updated_wall_ms: Option<i64>,
    /// `ready` or `warming_up`.
    pub state: &'static str,
    pub unit: &'static str,
    pub modes: Vec<ModeView>,
}

/// One message per target of `u`.
pub fn messages(u: &ModalUpdate) -> Vec<ModesMessage<'_>> {
    u.targets
        .iter()
        .map(|t| ModesMessage {
            kind: "modes",
            target: &t.name,
            updated_wall_ms: t.updated_wall_ms,
            state: t.state.name(),
            unit: t.unit,
            modes: modes_of(t),
        })
        .collect()
}
