//! Cross-target modes: which peaks several targets share, and the operating deflection shape
//! at each shared frequency.
//!
//! Modes of different targets within `max(2 bins, 3 combined standard uncertainties)` of each
//! other are grouped; a group with two or more targets is a shared mode. At its frequency the
//! cross-spectral matrix of all components (dx and dy of every target, on the common grid,
//! Welch on the samples valid in all of them) gives, relative to the strongest component
//! `r`, the transfer `H_c = S_rc / S_rr` of every component `c` (its relative amplitude
//! `|H_c|` and phase `arg H_c`) and the coherence `|S_rc|^2 / (S_rr S_cc)`, which says how much
//! of `c` at that frequency moves with `r`.

use super::welch::{self, WelchParams};
use super::{Axis, Grid, TargetSpectrum, VibrationError};

/// One displacement component relative to the reference component.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShapeComponent {
    /// Amplitude relative to the reference component.
    pub amplitude_rel: f64,
    /// Phase relative to the reference component, degrees in (-180, 180].
    pub phase_deg: f64,
    /// Coherence with the reference component, 0 ..= 1.
    pub coherence: f64,
}

/// A target's part of a shared mode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetShape {
    /// Target index.
    pub target: usize,
    /// True when this target's own analysis found the mode.
    pub has_mode: bool,
    /// Horizontal component.
    pub dx: ShapeComponent,
    /// Vertical component.
    pub dy: ShapeComponent,
}

/// A mode seen by two or more targets.
#[derive(Clone, Debug, PartialEq)]
pub struct SharedMode {
    /// Mean of the targets' frequencies, Hz.
    pub frequency_hz: f64,
    /// Reference component (the strongest at this frequency).
    pub reference_target: usize,
    /// Its axis.
    pub reference_axis: Axis,
    /// Every target's shape component, in target order.
    pub shape: Vec<TargetShape>,
}

/// Shared modes of `grids` (one per target, same rate, start and length) whose own analyses
/// are `spectra`.
pub fn shared_modes(
    grids: &[&Grid],
    spectra: &[TargetSpectrum],
    welch_params: &WelchParams,
) -> Result<Vec<SharedMode>, VibrationError> {
    if grids.len() != spectra.len() {
        return Err(VibrationError::BadInput {
            reason: format!("{} grids but {} spectra", grids.len(), spectra.len()),
        });
    }
    if grids.len() < 2 {
        return Ok(Vec::new());
    }
    let g0 = grids[0];
    for (t, g) in grids.iter().enumerate() {
        if g.len() != g0.len() || (g.rate_hz - g0.rate_hz).abs() > 1e-9 * g0.rate_hz {
            return Err(VibrationError::BadInput {
                reason: format!(
                    "target {t} has {} samples at {} Hz, target 0 {} at {} Hz: shared modes \
                     need one common grid",
                    g.len(),
                    g.rate_hz,
                    g0.len(),
                    g0.rate_hz
                ),
            });
        }
    }
    // Group the modes by frequency.
    let mut all: Vec<(f64, f64, usize)> = spectra
        .iter()
        .enumerate()
        .flat_map(|(t, s)| {
            s.modes
                .iter()
                .map(move |m| (m.frequency_hz, m.frequency_sd_hz, t))
        })
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    let df = spectra
        .iter()
        .map(|s| s.rate_hz / s.segment_len as f64)
        .fold(0.0, f64::max);
    let mut groups: Vec<Vec<(f64, f64, usize)>> = Vec::new();
    for m in all {
        if let Some(g) = groups.last_mut() {
            let (f, sd, _) = g[g.len() - 1];
            if (m.0 - f).abs() <= (2.0 * df).max(3.0 * (sd * sd + m.1 * m.1).sqrt()) {
                g.push(m);
                continue;
            }
        }
        groups.push(vec![m]);
    }
    let groups: Vec<_> = groups
        .into_iter()
        .filter(|g| {
            let mut t: Vec<usize> = g.iter().map(|m| m.2).collect();
            t.dedup();
            t.len() >= 2
        })
        .collect();
    if groups.is_empty() {
        return Ok(Vec::new());
    }
    let valid: Vec<bool> = (0..g0.len())
        .map(|k| grids.iter().all(|g| g.valid[k]))
        .collect();
    let chans: Vec<&[f64]> = grids
        .iter()
        .flat_map(|g| [g.dx.as_slice(), g.dy.as_slice()])
        .collect();
    let sm = welch::spectral_matrix(&chans, &valid, g0.rate_hz, welch_params, true)?;
    let bin_df = sm.bin_hz();
    let mut out = Vec::with_capacity(groups.len());
    for g in groups {
        let f = g.iter().map(|m| m.0).sum::<f64>() / g.len() as f64;
        let bin = ((f / bin_df).round() as usize).min(sm.freq_hz.len() - 1);
        let r = (0..sm.channels)
            .max_by(|&a, &b| sm.cross(a, a, bin).re.total_cmp(&sm.cross(b, b, bin).re))
            .unwrap_or(0);
        let srr = sm.cross(r, r, bin).re.max(1e-300);
        let comp = |c: usize| {
            let src = sm.cross(r, c, bin);
            let scc = sm.cross(c, c, bin).re.max(1e-300);
            ShapeComponent {
                amplitude_rel: src.norm() / srr,
                phase_deg: src.arg().to_degrees(),
                coherence: (src.norm_sqr() / (srr * scc)).min(1.0),
            }
        };
        let shape = (0..grids.len())
            .map(|t| TargetShape {
                target: t,
                has_mode: g.iter().any(|m| m.2 == t),
                dx: comp(2 * t),
                dy: comp(2 * t + 1),
            })
            .collect();
        out.push(SharedMode {
            frequency_hz: f,
            reference_target: r / 2,
            reference_axis: if r % 2 == 0 { Axis::X } else { Axis::Y },
            shape,
        });
    }
    Ok(out)
}
