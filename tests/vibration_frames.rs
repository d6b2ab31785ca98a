//! Vibration analysis end to end from frames: generated sequences with exactly known modes
//! (`dispwatch::synth::modal`) are rendered, tracked by the library's tracker exactly as
//! `dispwatch analyze` tracks them (`cmd::analyze::analyze_frames`), and the tracked series go
//! through `vibration::analyze`. The assertions are issue #15's floors.
//!
//! Frames are small (96 x 96, one 48 x 48 target) so that a 120 s record at 30 fps (3,600
//! frames) renders and tracks in seconds; the tracker's noise floor is real (sensor noise 1
//! grey level).

#![allow(clippy::unwrap_used)]

use dispwatch::cmd::analyze::analyze_frames;
use dispwatch::synth::modal::{self, ModeSpec, FREE_DECAY_MODES, RANDOM_MODES};
use dispwatch::synth::Sequence;
use dispwatch::track::{Status, TrackParams};
use dispwatch::vibration::{self, AnalysisParams, Mode, Observation, TargetSpectrum};

const SIDE: usize = 96;
const FPS: f64 = 30.0;

/// Tracks `seq` and returns its one target's samples (suspect/lost marked unusable) and the
/// share of samples that were ok.
fn track(seq: &Sequence) -> (Vec<Observation>, f64) {
    let mut obs = Vec::with_capacity(seq.len());
    analyze_frames(
        seq.frames().map(Ok),
        seq.rois(),
        seq.reference_roi().as_slice(),
        &TrackParams::default(),
        seq.fps(),
        |row| {
            obs.push(Observation {
                time_s: row.time_s,
                dx: row.sample.dx_px,
                dy: row.sample.dy_px,
                usable: row.sample.status == Status::Ok,
            });
            Ok(())
        },
        |_| {},
    )
    .unwrap();
    let ok = obs.iter().filter(|o| o.usable).count() as f64 / obs.len() as f64;
    (obs, ok)
}

fn spectrum(obs: &[Observation]) -> TargetSpectrum {
    let p = AnalysisParams::default();
    let grid = vibration::resample(obs, FPS, p.max_bridge_samples).unwrap();
    vibration::analyze(&grid, &p).unwrap()
}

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

fn brief(s: &TargetSpectrum) -> Vec<(f64, f64, f64)> {
    s.modes
        .iter()
        .map(|m| (m.frequency_hz, m.damping, m.amplitude_rms))
        .collect()
}

fn report(label: &str, truth: &[ModeSpec], s: &TargetSpectrum) {
    for t in truth {
        if let Some(m) = near(s, t.frequency_hz) {
            println!(
                "{label}: {} Hz -> {:.4} Hz ({:+.3} %, sd {:.3} %), damping {:.4} ({:+.1} %, sd \
                 {:.1} %, {}), amplitude {:.4} px (truth {} px)",
                t.frequency_hz,
                m.frequency_hz,
                100.0 * (m.frequency_hz / t.frequency_hz - 1.0),
                100.0 * m.frequency_sd_hz / t.frequency_hz,
                m.damping,
                100.0 * (m.damping / t.damping - 1.0),
                100.0 * m.damping_sd / t.damping,
                m.damping_method.name(),
                m.amplitude_rms,
                t.amplitude_px
            );
        }
    }
}

/// Free decay of 1.8 Hz / 1 % / 1 px and 5.2 Hz / 2 % / 0.3 px, 60 s: frequency within 0.2 %
/// and damping within 15 % for both.
#[test]
fn free_decay_from_frames_meets_the_floors() {
    let seq = modal::free_decay(SIDE, FPS, 1800).unwrap();
    let (obs, ok) = track(&seq);
    assert!(ok > 0.99, "ok share {ok}");
    let s = spectrum(&obs);
    report("free decay", &FREE_DECAY_MODES, &s);
    assert_eq!(s.modes.len(), 2, "{:?}", brief(&s));
    for t in FREE_DECAY_MODES {
        let m = near(&s, t.frequency_hz).unwrap();
        assert!(
            (m.frequency_hz / t.frequency_hz - 1.0).abs() < 0.002,
            "{t:?}: {m:?}"
        );
        assert!((m.damping / t.damping - 1.0).abs() < 0.15, "{t:?}: {m:?}");
        assert!(m.fit.unwrap().transient);
    }
}

/// White-noise response of 1.8 Hz and 5.2 Hz (2 % each; 0.3 px and 0.05 px RMS), 120 s:
/// frequency within 1 % and 2 %; the weak 0.05 px mode is found above the tracker's noise
/// floor; the damping is within 30 % or, where one 120 s record cannot promise that (the
/// statistical scatter of a 2 %-damped 1.8 Hz mode is ~30 %, see docs/vibration.md), within
/// three of its stated standard uncertainties, which are checked to be honest over 40 records
/// in `vibration::tests`.
#[test]
fn random_response_from_frames_meets_the_floors() {
    for seed in [15u64, 16] {
        let seq = modal::random_response(SIDE, FPS, 3600, seed).unwrap();
        let (obs, ok) = track(&seq);
        assert!(ok > 0.99, "ok share {ok}");
        let s = spectrum(&obs);
        report(&format!("random, seed {seed}"), &RANDOM_MODES, &s);
        assert_eq!(s.modes.len(), 2, "seed {seed}: {:?}", brief(&s));
        for (i, t) in RANDOM_MODES.iter().enumerate() {
            let m = near(&s, t.frequency_hz).unwrap();
            let floor = if i == 0 { 0.01 } else { 0.02 };
            assert!(
                (m.frequency_hz / t.frequency_hz - 1.0).abs() < floor,
                "seed {seed} {t:?}: {m:?}"
            );
            let dz = (m.damping - t.damping).abs();
            assert!(
                dz < 0.3 * t.damping || dz < 3.0 * m.damping_sd,
                "seed {seed} {t:?}: {m:?}"
            );
            assert!(
                (m.amplitude_rms / t.amplitude_px - 1.0).abs() < 0.25,
                "seed {seed} {t:?}: {m:?}"
            );
        }
    }
}

/// The same speckle standing still: the tracker's own noise makes no mode.
#[test]
fn still_scene_from_frames_has_no_mode() {
    for seed in 0..3u64 {
        let seq = modal::still(SIDE, FPS, 1800, seed).unwrap();
        let (obs, _) = track(&seq);
        let s = spectrum(&obs);
        assert!(s.modes.is_empty(), "seed {seed}: {:?}", brief(&s));
    }
}
