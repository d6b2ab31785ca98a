//! Tests with exact truth on generated series (no frames: those are in tests/vibration_*.rs).

use super::*;
use std::f64::consts::TAU;

/// xorshift64* uniform in (0, 1) and Box–Muller normals.
struct Rng(u64);
impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let v = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D);
        ((v >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        (-2.0 * self.uniform().ln()).sqrt() * (TAU * self.uniform()).cos()
    }
}

/// The response of a mode (natural frequency `f` Hz, damping `z`) to white noise, sampled at
/// `rate`: the impulse-invariant resonator, whose poles are exactly the mode's, scaled to
/// `rms`.
fn resonator(rng: &mut Rng, n: usize, rate: f64, f: f64, z: f64, rms: f64) -> Vec<f64> {
    let wn = TAU * f;
    let (a, wd) = (z * wn, wn * (1.0 - z * z).sqrt());
    let r = (-a / rate).exp();
    let c1 = 2.0 * r * (wd / rate).cos();
    let c2 = -r * r;
    let warm = (20.0 / (a / rate)) as usize;
    let (mut y1, mut y2) = (0.0, 0.0);
    let mut out = Vec::with_capacity(n);
    for k in 0..n + warm {
        let y = c1 * y1 + c2 * y2 + rng.normal();
        y2 = y1;
        y1 = y;
        if k >= warm {
            out.push(y);
        }
    }
    let s = (out.iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt();
    out.iter_mut().for_each(|v| *v *= rms / s);
    out
}

fn white(rng: &mut Rng, n: usize, sigma: f64) -> Vec<f64> {
    (0..n).map(|_| sigma * rng.normal()).collect()
}

fn add(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x + y).collect()
}

/// The mode nearest `f`.
fn near(s: &TargetSpectrum, f: f64) -> Option<&Mode> {
    s.modes
        .iter()
        .filter(|m| (m.frequency_hz / f - 1.0).abs() < 0.05)
        .min_by(|a, b| {
            (a.frequency_hz - f)
                .abs()
                .total_cmp(&(b.frequency_hz - f).abs())
        })
}

const RATE: f64 = 30.0;

fn brief(s: &TargetSpectrum) -> Vec<(f64, f64, f64, &'static str)> {
    s.modes
        .iter()
        .map(|m| (m.frequency_hz, m.damping, m.snr, m.damping_method.name()))
        .collect()
}

fn random_record(seed: u64, noise_px: f64) -> Grid {
    let n = 3600;
    let mut rng = Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
    let m1 = resonator(&mut rng, n, RATE, 1.8, 0.02, 0.3);
    let m2 = resonator(&mut rng, n, RATE, 5.2, 0.02, 0.05);
    let dy = add(&add(&m1, &m2), &white(&mut rng, n, noise_px));
    let dx = white(&mut rng, n, noise_px);
    Grid::uniform(dx, dy, RATE).unwrap()
}

#[test]
fn free_decay_of_two_modes_within_the_floors() {
    let n = 1800;
    let mut rng = Rng(7);
    let modes = [(1.8, 0.01, 1.0), (5.2, 0.02, 0.3)];
    let dy: Vec<f64> = (0..n)
        .map(|k| {
            let t = k as f64 / RATE;
            modes
                .iter()
                .map(|&(f, z, a)| {
                    let wn = TAU * f;
                    a * (-z * wn * t).exp() * (wn * (1.0f64 - z * z).sqrt() * t).cos()
                })
                .sum::<f64>()
                + 0.01 * rng.normal()
        })
        .collect();
    let dx = white(&mut rng, n, 0.01);
    let s = analyze(
        &Grid::uniform(dx, dy, RATE).unwrap(),
        &AnalysisParams::default(),
    )
    .unwrap();
    assert_eq!(s.modes.len(), 2, "{:?}", brief(&s));
    for (f, z, _) in modes {
        let m = near(&s, f).unwrap();
        assert!((m.frequency_hz / f - 1.0).abs() < 0.002, "{f}: {m:?}");
        assert!((m.damping / z - 1.0).abs() < 0.15, "{f}: {m:?}");
        assert_eq!(m.damping_method, DampingMethod::SdofFit);
        assert!(m.fit.unwrap().transient);
        assert_eq!(m.axis, Axis::Y);
        // The claimed uncertainty covers the error.
        assert!(
            (m.frequency_hz - f).abs() < 3.0 * m.frequency_sd_hz + 1e-4 * f,
            "{m:?}"
        );
    }
}

/// One record: the frequency floors hold; the damping of one 120 s record scatters by about
/// 30 % at 1.8 Hz (the statistical limit, see the Monte-Carlo test, which asserts the floor on
/// the scatter), so here it must be within three of its own stated standard uncertainties.
#[test]
fn random_response_within_the_floors_and_the_weak_mode_is_found() {
    let s = analyze(&random_record(1, 0.01), &AnalysisParams::default()).unwrap();
    let m1 = near(&s, 1.8).unwrap();
    let m2 = near(&s, 5.2).unwrap();
    assert!((m1.frequency_hz / 1.8 - 1.0).abs() < 0.01, "{m1:?}");
    assert!((m2.frequency_hz / 5.2 - 1.0).abs() < 0.02, "{m2:?}");
    for m in [m1, m2] {
        assert!((m.damping - 0.02).abs() < 3.0 * m.damping_sd, "{m:?}");
        assert!(m.damping_sd < 0.5 * m.damping, "{m:?}");
        assert!(!m.fit.unwrap().transient);
    }
    // Amplitudes are the band RMS: 0.3 and 0.05 px, within the statistics of a 120 s record.
    assert!((m1.amplitude_rms / 0.3 - 1.0).abs() < 0.15, "{m1:?}");
    assert!((m2.amplitude_rms / 0.05 - 1.0).abs() < 0.15, "{m2:?}");
    assert_eq!(s.modes.len(), 2, "{:?}", brief(&s));
}

/// Over many records, the errors scatter as the uncertainties say. Prints the scatter, which
/// docs/vibration.md quotes (`cargo test --lib vibration::tests::monte -- --nocapture`).
#[test]
fn monte_carlo_scatter_matches_the_stated_uncertainty() {
    let runs = 40;
    let mut stats = [(0.0, 0.0, 0.0, 0.0, 0usize); 2];
    for seed in 0..runs {
        let s = analyze(&random_record(100 + seed, 0.01), &AnalysisParams::default()).unwrap();
        for (i, f) in [1.8, 5.2].into_iter().enumerate() {
            let m = near(&s, f).unwrap();
            let ef = m.frequency_hz / f - 1.0;
            let ez = m.damping / 0.02 - 1.0;
            if ez.abs() > 0.5 {
                println!(
                    "seed {seed} f {f}: {:?} peak {} hp {:?}",
                    brief(&s),
                    m.peak_frequency_hz,
                    m.half_power_damping
                );
            }
            stats[i].0 += ef * ef;
            stats[i].1 += ez * ez;
            stats[i].2 += ((m.frequency_hz - f) / m.frequency_sd_hz).powi(2);
            stats[i].3 += ((m.damping - 0.02) / m.damping_sd).powi(2);
            stats[i].4 += usize::from((m.frequency_hz - f).abs() < 2.0 * m.frequency_sd_hz);
        }
    }
    for (i, f) in [1.8, 5.2].into_iter().enumerate() {
        let r = runs as f64;
        let (sf, sz, zf, zz, within) = stats[i];
        println!(
            "{f} Hz: rms freq error {:.3} %, rms damping error {:.1} %, rms z-score freq {:.2}, \
             damping {:.2}, within 2 sd {within}/{runs}",
            100.0 * (sf / r).sqrt(),
            100.0 * (sz / r).sqrt(),
            (zf / r).sqrt(),
            (zz / r).sqrt()
        );
        // The floors, on the scatter: frequency within 1 % (first mode) and 2 %
        // (second), damping within 30 %.
        let floor_f = if i == 0 { 0.01 } else { 0.02 };
        assert!((sf / r).sqrt() < floor_f, "{f}: {}", (sf / r).sqrt());
        assert!((sz / r).sqrt() < 0.30, "{f}: {}", (sz / r).sqrt());
        // z-scores about 1: the uncertainty is neither hidden nor inflated tenfold.
        assert!(
            (0.5..1.6).contains(&(zf / r).sqrt()),
            "{f}: {}",
            (zf / r).sqrt()
        );
        assert!(
            (0.5..1.6).contains(&(zz / r).sqrt()),
            "{f}: {}",
            (zz / r).sqrt()
        );
        assert!(within as f64 >= 0.8 * r, "{f}: {within}");
    }
}

#[test]
fn pure_noise_gives_no_mode() {
    // White, and red (a random walk low-passed: tracker drift), 40 records each.
    for seed in 0..40u64 {
        let mut rng = Rng(seed * 31 + 5);
        let n = 3600;
        let dx = white(&mut rng, n, 0.01);
        let mut acc = 0.0;
        let dy: Vec<f64> = (0..n)
            .map(|_| {
                acc = 0.98 * acc + 0.01 * rng.normal();
                acc
            })
            .collect();
        let s = analyze(
            &Grid::uniform(dx, dy, RATE).unwrap(),
            &AnalysisParams::default(),
        )
        .unwrap();
        assert!(s.modes.is_empty(), "seed {seed}: {:#?}", s.modes);
    }
}

#[test]
fn holes_do_not_fake_peaks() {
    // Every 10th sample lost (a 3 Hz comb if filled with zeros) and a 10 s outage.
    let g = random_record(3, 0.01);
    let t: Vec<f64> = (0..g.len()).map(|k| k as f64 / RATE).collect();
    let obs: Vec<Observation> = (0..g.len())
        .map(|k| Observation {
            time_s: t[k],
            dx: if k % 10 == 0 { 0.0 } else { g.dx[k] },
            dy: if k % 10 == 0 { 0.0 } else { g.dy[k] },
            usable: k % 10 != 0 && !(1200..1500).contains(&k),
        })
        .collect();
    let grid = resample(&obs, RATE, 2).unwrap();
    assert!(grid.invalid() >= 299 && grid.bridged > 300);
    let s = analyze(&grid, &AnalysisParams::default()).unwrap();
    assert!(s.segments_skipped > 0);
    assert!(near(&s, 3.0).is_none(), "{:?}", brief(&s));
    assert_eq!(s.modes.len(), 2, "{:?}", brief(&s));
    let m1 = near(&s, 1.8).unwrap();
    assert!((m1.frequency_hz / 1.8 - 1.0).abs() < 0.01, "{m1:?}");
    // Zero-filling instead would have made the comb: check that the test can fail.
    let zero = Grid::uniform(
        obs.iter().map(|o| o.dx).collect(),
        obs.iter().map(|o| o.dy).collect(),
        RATE,
    )
    .unwrap();
    // (The zeros multiply the record by a 3 Hz comb: sidebands at 3 k +- 1.8 Hz.)
    let bad = analyze(&zero, &AnalysisParams::default()).unwrap();
    assert!(
        bad.modes.iter().any(|m| [1.8, 5.2]
            .iter()
            .all(|f| (m.frequency_hz / f - 1.0).abs() > 0.05)),
        "{:?}",
        brief(&bad)
    );
}

#[test]
fn plain_welch_peak_misses_the_floor_that_sub_bin_meets() {
    // The maximum bin of a 1024-sample Welch PSD is up to half a bin (1.5 % at 1.8 Hz) off.
    let f = 1.8 + 0.45 * RATE / 1024.0 - (1.8 % (RATE / 1024.0));
    let n = 3600;
    let dy: Vec<f64> = (0..n)
        .map(|k| (TAU * f * k as f64 / RATE).sin() * 0.5)
        .collect();
    let s = analyze(
        &Grid::uniform(vec![0.0; n], dy, RATE).unwrap(),
        &AnalysisParams::default(),
    )
    .unwrap();
    let m = &s.modes[0];
    let plain = s.freq_hz[(m.peak_frequency_hz / (RATE / 1024.0)).round() as usize];
    assert!((plain / f - 1.0).abs() > 0.005, "{plain} vs {f}");
    assert!((m.peak_frequency_hz / f - 1.0).abs() < 0.002, "{m:?}");
}

#[test]
fn shared_mode_has_the_relative_amplitude_and_phase() {
    let a = random_record(9, 0.005);
    let mut rng = Rng(77);
    // Target 1 moves opposite to target 0 with half its amplitude, plus its own noise.
    let dy1: Vec<f64> =
        a.dy.iter()
            .map(|v| -0.5 * v + 0.005 * rng.normal())
            .collect();
    let b = Grid::uniform(white(&mut rng, a.len(), 0.005), dy1, RATE).unwrap();
    let p = AnalysisParams::default();
    let sa = analyze(&a, &p).unwrap();
    let sb = analyze(&b, &p).unwrap();
    let (sa2, sb2) = (sa.clone(), sb.clone());
    let shared = shared_modes(&[&a, &b], &[sa, sb], &p.welch).unwrap();
    assert_eq!(
        shared.len(),
        2,
        "{:?} {:?}",
        shared.iter().map(|m| m.frequency_hz).collect::<Vec<_>>(),
        (brief(&sa2), brief(&sb2))
    );
    let m = shared
        .iter()
        .find(|m| (m.frequency_hz - 1.8).abs() < 0.05)
        .unwrap();
    assert_eq!((m.reference_target, m.reference_axis), (0, Axis::Y));
    let c = m.shape[1].dy;
    assert!((c.amplitude_rel - 0.5).abs() < 0.02, "{c:?}");
    assert!((c.phase_deg.abs() - 180.0).abs() < 3.0, "{c:?}");
    assert!(c.coherence > 0.95, "{c:?}");
    assert!(m.shape[1].dx.coherence < 0.5, "{:?}", m.shape[1].dx);
}

#[test]
fn bad_params_are_named() {
    let g = random_record(1, 0.01);
    let mut p = AnalysisParams::default();
    p.peaks.max_modes = 0;
    assert!(analyze(&g, &p)
        .unwrap_err()
        .to_string()
        .contains("max_modes"));
    let mut p = AnalysisParams::default();
    p.peaks.max_frequency_hz = 0.1;
    assert!(analyze(&g, &p)
        .unwrap_err()
        .to_string()
        .contains("max_frequency_hz"));
}
