//! Scripted streams through the engine, in virtual time (the sample times are the clock).

use super::*;
use crate::alarm::{Phase, Transition};

fn rules(toml_text: &str) -> Vec<RuleConfig> {
    #[derive(serde::Deserialize)]
    struct Doc {
        alarm: Vec<RuleConfig>,
    }
    toml::from_str::<Doc>(toml_text).unwrap().alarm
}

fn engine(toml_text: &str) -> Engine {
    let targets = ["a".to_string(), "b".to_string()];
    Engine::new(
        &rules(toml_text),
        &targets,
        Some((0.5, 0.5)),
        "unit-1",
        "run1",
    )
    .unwrap()
}

fn reading(status: Status, dx_mm: f64, dy_mm: f64) -> Reading {
    Reading {
        status,
        dx_px: dx_mm * 2.0,
        dy_px: dy_mm * 2.0,
        dx_mm: Some(dx_mm),
        dy_mm: Some(dy_mm),
    }
}

fn frame(a: Reading) -> FrameReading {
    FrameReading {
        readings: vec![a, reading(Status::Ok, 0.0, 0.0)],
        frame_digest: 0,
        reference_px: None,
    }
}

/// Feeds target `a`'s dy every `step_ms` from t=0; returns (t, level, phase).
fn run_dy(e: &mut Engine, step_ms: i64, values: &[(Status, f64)]) -> Vec<(i64, Level, Phase)> {
    let mut out = Vec::new();
    for (i, &(st, v)) in values.iter().enumerate() {
        e.observe(
            i as i64 * step_ms,
            Observation::Frame(&frame(reading(st, 0.0, v))),
            &mut out,
        );
    }
    out.iter().map(|t| (t.at_ms, t.level, t.phase)).collect()
}

const ABS: &str = r#"
[[alarm]]
id = "deflection"
kind = "abs"
target = "a"
warning = { trigger_mm = 2.0, clear_mm = 1.5 }
alarm = { trigger_mm = 5.0, clear_mm = 4.0 }
fire_hold_s = 0.5
clear_hold_s = 1.0
"#;

#[test]
fn abs_rule_walks_both_levels_up_and_down() {
    let mut e = engine(ABS);
    use Status::Ok;
    // 100 ms steps: 0 for 0.5 s, 3 mm for 1 s, 6 mm for 1 s, 3 mm for 2 s, 0 for 2 s.
    let mut v = vec![(Ok, 0.0); 5];
    v.extend([(Ok, 3.0); 10]);
    v.extend([(Ok, 6.0); 10]);
    v.extend([(Ok, 3.0); 20]);
    v.extend([(Ok, 0.0); 20]);
    let got = run_dy(&mut e, 100, &v);
    assert_eq!(
        got,
        [
            (1000, Level::Warning, Phase::Firing),
            (2000, Level::Alarm, Phase::Firing),
            (3500, Level::Alarm, Phase::Resolved),
            (5500, Level::Warning, Phase::Resolved),
        ]
    );
}

#[test]
fn transitions_carry_everything_a_receiver_needs() {
    let mut e = engine(ABS);
    let mut out: Vec<Transition> = Vec::new();
    for i in 0..10 {
        e.observe(
            1_000 + i * 100,
            Observation::Frame(&frame(reading(Status::Ok, 1.8, 2.4))),
            &mut out,
        );
    }
    let t = &out[0];
    assert_eq!(
        (t.target.as_str(), t.rule.as_str(), t.kind.as_str()),
        ("a", "deflection", "abs")
    );
    assert_eq!(
        (t.level, t.phase, t.unit.as_str()),
        (Level::Warning, Phase::Firing, "mm")
    );
    assert!((t.value - 3.0).abs() < 1e-12);
    assert_eq!((t.threshold, t.since_ms, t.at_ms), (2.0, 1_000, 1_500));
    assert_eq!(
        t.fingerprint,
        fingerprint("unit-1", "a", "deflection", Level::Warning)
    );
    assert!(t.idempotency_key.starts_with(&t.fingerprint));
    assert_eq!(t.unit_name, "unit-1");
    let states = e.states();
    assert_eq!(states[0].levels[0].state, State::Firing);
    assert_eq!(states[0].levels[1].state, State::Normal);
}

#[test]
fn idempotency_keys_are_unique_across_runs_and_transitions() {
    let mut keys = std::collections::HashSet::new();
    for run in ["r1", "r2"] {
        let targets = ["a".to_string(), "b".to_string()];
        let mut e = Engine::new(&rules(ABS), &targets, Some((0.5, 0.5)), "u", run).unwrap();
        let mut out = Vec::new();
        for i in 0..200 {
            let v = if (i / 20) % 2 == 0 { 6.0 } else { 0.0 };
            e.observe(
                i * 100,
                Observation::Frame(&frame(reading(Status::Ok, 0.0, v))),
                &mut out,
            );
        }
        assert!(out.len() >= 8);
        for t in out {
            assert!(
                keys.insert(t.idempotency_key.clone()),
                "{}",
                t.idempotency_key
            );
        }
    }
}

#[test]
fn suspect_and_lost_samples_neither_fire_nor_resolve() {
    let mut e = engine(ABS);
    use Status::{Lost, Ok, Suspect};
    // Beyond the trigger but suspect: nothing, however long.
    let mut v = vec![(Suspect, 6.0); 30];
    // Ok for 0.4 s, one lost sample (the hold starts over), then ok for 0.6 s: fires at the
    // end of the second run only.
    v.extend([(Ok, 6.0); 4]);
    v.push((Lost, 6.0));
    v.extend([(Ok, 6.0); 6]);
    let got = run_dy(&mut e, 100, &v);
    assert_eq!(
        got,
        [
            (3000 + 500 + 500, Level::Warning, Phase::Firing),
            (4000, Level::Alarm, Phase::Firing)
        ]
    );
    // Within clear but lost: stays firing.
    let mut more: Vec<Transition> = Vec::new();
    for i in 0..50 {
        e.observe(
            4100 + i * 100,
            Observation::Frame(&frame(reading(Lost, 0.0, 0.0))),
            &mut more,
        );
    }
    assert!(more.is_empty());
    assert!(e.states()[0]
        .levels
        .iter()
        .all(|l| l.state == State::Firing));
}

#[test]
fn component_rules_are_signed() {
    let mut e = engine(
        r#"
[[alarm]]
id = "sag"
kind = "component"
component = "dy"
target = "a"
alarm = { trigger_mm = -3.0, clear_mm = -2.0 }
"#,
    );
    use Status::Ok;
    let got = run_dy(
        &mut e,
        100,
        &[(Ok, 5.0), (Ok, -2.9), (Ok, -3.1), (Ok, -2.5), (Ok, -1.9)],
    );
    assert_eq!(
        got,
        [
            (200, Level::Alarm, Phase::Firing),
            (400, Level::Alarm, Phase::Resolved)
        ]
    );
}

#[test]
fn peak_to_peak_over_the_window() {
    let mut e = engine(
        r#"
[[alarm]]
id = "vibration"
kind = "peak_to_peak"
target = "a"
window_s = 1.0
alarm = { trigger_mm = 2.0, clear_mm = 1.0 }
"#,
    );
    use Status::Ok;
    // ±1.2 mm square wave at 5 Hz (range 2.4), then still at 0.3 mm.
    let mut v: Vec<_> = (0..20)
        .map(|i| (Ok, if i % 2 == 0 { 1.2 } else { -1.2 }))
        .collect();
    v.extend([(Ok, 0.3); 20]);
    let got = run_dy(&mut e, 100, &v);
    // Range reaches 2.4 at the second sample; the swing leaves the 1 s window 1 s after it
    // stopped (last -1.2 at 1900 ms, gone at 3000 ms).
    assert_eq!(
        got,
        [
            (100, Level::Alarm, Phase::Firing),
            (3000, Level::Alarm, Phase::Resolved)
        ]
    );
}

#[test]
fn rate_in_mm_per_s() {
    let mut e = engine(
        r#"
[[alarm]]
id = "fast"
kind = "rate"
target = "a"
window_s = 1.0
alarm = { trigger_mm_s = 4.0, clear_mm_s = 1.0 }
"#,
    );
    use Status::Ok;
    // Ramp at 5 mm/s for 2 s, then still.
    let mut v: Vec<_> = (0..=20).map(|i| (Ok, i as f64 * 0.5)).collect();
    v.extend([(Ok, 10.0); 20]);
    let got = run_dy(&mut e, 100, &v);
    assert_eq!(got[0], (500, Level::Alarm, Phase::Firing), "{got:?}");
    assert_eq!(got[1].2, Phase::Resolved);
    assert!(got[1].0 > 2000 && got[1].0 <= 3000, "{got:?}");
}

#[test]
fn px_rules_work_without_a_scale_and_mm_rules_do_not() {
    let targets = ["a".to_string()];
    let px = rules(
        r#"
[[alarm]]
id = "d"
kind = "abs"
target = "a"
alarm = { trigger_px = 4.0, clear_px = 2.0 }
"#,
    );
    let mut e = Engine::new(&px, &targets, None, "u", "r").unwrap();
    let mut out = Vec::new();
    let r = Reading {
        status: Status::Ok,
        dx_px: 0.0,
        dy_px: 5.0,
        dx_mm: None,
        dy_mm: None,
    };
    let f = FrameReading {
        readings: vec![r],
        ..Default::default()
    };
    e.observe(0, Observation::Frame(&f), &mut out);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].unit, "px");
    let mm = rules(ABS);
    assert!(matches!(
        Engine::new(&mm, &targets, None, "u", "r"),
        Err(EngineError::Rule { index: 0, .. })
    ));
}

#[test]
fn source_lost_fires_after_its_duration_on_ticks_and_resolves_when_up() {
    let mut e = engine(
        r#"
[[alarm]]
id = "camera"
kind = "source_lost"
warning = { trigger_s = 2.0 }
alarm = { trigger_s = 10.0 }
clear_hold_s = 1.0
"#,
    );
    let mut out = Vec::new();
    e.observe(0, Observation::Source { up: true }, &mut out);
    e.observe(1000, Observation::Source { up: false }, &mut out);
    for t in (1250..=12_000).step_by(250) {
        e.observe(t, Observation::Tick, &mut out);
    }
    e.observe(12_100, Observation::Source { up: true }, &mut out);
    for t in (12_250..=14_000).step_by(250) {
        e.observe(t, Observation::Tick, &mut out);
    }
    let got: Vec<_> = out
        .iter()
        .map(|t| (t.at_ms, t.level, t.phase, t.target.as_str()))
        .collect();
    assert_eq!(
        got,
        [
            (3000, Level::Warning, Phase::Firing, "source"),
            (11_000, Level::Alarm, Phase::Firing, "source"),
            // Up at 12.1 s, clear hold 1 s: the first tick after 13.1 s resolves.
            (13_250, Level::Warning, Phase::Resolved, "source"),
            (13_250, Level::Alarm, Phase::Resolved, "source"),
        ]
    );
    assert_eq!(out[0].unit, "s");
    assert_eq!(
        out[0].since_ms, 3000,
        "since = when the level's own condition began"
    );
}

#[test]
fn frozen_frame_counts_identical_digests() {
    let mut e = engine(
        r#"
[[alarm]]
id = "frozen"
kind = "frozen_frame"
alarm = { trigger_s = 1.0 }
"#,
    );
    let mut out = Vec::new();
    for i in 0..40 {
        // Live for 1 s, frozen for 2 s, live again.
        let digest = if (10..30).contains(&i) {
            7
        } else {
            i as u64 + 100
        };
        let f = FrameReading {
            frame_digest: digest,
            ..frame(reading(Status::Ok, 0.0, 0.0))
        };
        e.observe(i * 100, Observation::Frame(&f), &mut out);
    }
    let got: Vec<_> = out.iter().map(|t| (t.at_ms, t.phase)).collect();
    // The first repeat is at 1100 ms: frozen 1 s at 2100 ms; live again at 3000 ms.
    assert_eq!(got, [(2100, Phase::Firing), (3000, Phase::Resolved)]);
}

#[test]
fn target_lost_needs_lost_for_its_duration() {
    let mut e = engine(
        r#"
[[alarm]]
id = "lost"
kind = "target_lost"
target = "a"
alarm = { trigger_s = 0.5 }
"#,
    );
    use Status::{Lost, Ok, Suspect};
    let mut v = vec![(Lost, 0.0); 4]; // 0.3 s only: no firing
    v.push((Suspect, 0.0));
    v.extend([(Lost, 0.0); 8]);
    v.push((Ok, 0.0));
    let got = run_dy(&mut e, 100, &v);
    assert_eq!(
        got,
        [
            (1000, Level::Alarm, Phase::Firing),
            (1300, Level::Alarm, Phase::Resolved)
        ]
    );
}

#[test]
fn reference_motion_in_px() {
    let mut e = engine(
        r#"
[[alarm]]
id = "camera-moved"
kind = "reference_motion"
alarm = { trigger_px = 3.0, clear_px = 1.0 }
"#,
    );
    let mut out = Vec::new();
    for (i, r) in [Some((0.0, 0.5)), Some((3.0, 0.5)), None, Some((0.5, 0.5))]
        .into_iter()
        .enumerate()
    {
        let f = FrameReading {
            reference_px: r,
            ..frame(reading(Status::Ok, 0.0, 0.0))
        };
        e.observe(i as i64 * 100, Observation::Frame(&f), &mut out);
    }
    let got: Vec<_> = out
        .iter()
        .map(|t| (t.at_ms, t.phase, t.target.as_str()))
        .collect();
    assert_eq!(
        got,
        [
            (100, Phase::Firing, "reference"),
            (300, Phase::Resolved, "reference")
        ]
    );
}

#[test]
fn frame_drop_rate_over_the_window() {
    let mut e = engine(
        r#"
[[alarm]]
id = "drops"
kind = "frame_drop"
window_s = 2.0
alarm = { trigger_per_s = 5.0, clear_per_s = 1.0 }
"#,
    );
    let mut out = Vec::new();
    let mut total = 0u64;
    for s in 0..12 {
        // 10 drops/s during seconds 2..5, none otherwise.
        if (2..5).contains(&s) {
            total += 10;
        }
        e.observe(
            s * 1000,
            Observation::Drops {
                dropped_total: total,
            },
            &mut out,
        );
    }
    let got: Vec<_> = out.iter().map(|t| (t.at_ms, t.phase)).collect();
    assert_eq!(
        got,
        [(2000, Phase::Firing), (6000, Phase::Resolved)],
        "{out:?}"
    );
}

#[test]
fn flapping_around_a_threshold_gives_one_firing_and_one_resolve_per_hold() {
    let mut e = engine(ABS);
    use Status::Ok;
    // dy flips between 5.1 and 3.9 every 100 ms for 20 s: the alarm level's clear hold (1 s)
    // never completes, so it fires once and stays firing; warning fires once.
    let v: Vec<_> = (0..200)
        .map(|i| (Ok, if i % 2 == 0 { 5.1 } else { 3.9 }))
        .collect();
    let got = run_dy(&mut e, 100, &v);
    assert_eq!(
        got.iter().filter(|g| g.1 == Level::Alarm).count(),
        0,
        "5.1/3.9 never holds 0.5 s"
    );
    assert_eq!(got, [(500, Level::Warning, Phase::Firing)]);
}

#[test]
fn a_restart_continues_a_firing_and_resolves_it_or_an_orphan() {
    // First run: the warning level fires (6 mm for 1 s).
    let mut first = engine(ABS);
    let fired: Vec<Transition> = {
        let mut out = Vec::new();
        for i in 0..10 {
            first.observe(
                i * 100,
                Observation::Frame(&frame(reading(Status::Ok, 0.0, 3.0))),
                &mut out,
            );
        }
        out
    };
    assert_eq!(fired.len(), 1, "{fired:?}");
    let mut orphan = fired[0].clone();
    orphan.fingerprint = "0123456789abcdef".into();
    orphan.rule = "removed".into();

    // Second run: still beyond the trigger: no second firing; then back to 0: resolved,
    // with the same fingerprint.
    let targets = ["a".to_string(), "b".to_string()];
    let mut second =
        Engine::new(&rules(ABS), &targets, Some((0.5, 0.5)), "unit-1", "run2").unwrap();
    let resolved = second.restore(&[fired[0].clone(), orphan.clone()], 5_000);
    assert_eq!(resolved.len(), 1, "only the orphan is resolved at once");
    assert_eq!(
        (
            resolved[0].phase,
            &resolved[0].fingerprint,
            resolved[0].at_ms
        ),
        (Phase::Resolved, &orphan.fingerprint, 5_000)
    );
    assert_ne!(resolved[0].idempotency_key, orphan.idempotency_key);
    let st = second.states();
    assert_eq!(st[0].levels[0].state, State::Firing);
    assert_eq!(st[0].levels[0].since_ms, Some(fired[0].at_ms));
    let mut out = Vec::new();
    for i in 0..20 {
        second.observe(
            10_000 + i * 100,
            Observation::Frame(&frame(reading(Status::Ok, 0.0, 3.0))),
            &mut out,
        );
    }
    assert!(out.is_empty(), "a continued firing fires again: {out:?}");
    for i in 0..20 {
        second.observe(
            20_000 + i * 100,
            Observation::Frame(&frame(reading(Status::Ok, 0.0, 0.0))),
            &mut out,
        );
    }
    assert_eq!(out.len(), 1, "{out:?}");
    assert_eq!(out[0].phase, Phase::Resolved);
    assert_eq!(out[0].fingerprint, fired[0].fingerprint);
}
