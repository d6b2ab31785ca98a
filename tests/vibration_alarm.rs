//! The vibration alarms end to end, from frames: a generated scene whose mode (3 Hz) steps down
//! 3 % fires the `frequency_shift` webhook within one window (plus the hold, here 0, plus one
//! update) of the step and never before it; a 0.5 % wobble of the same mode never fires it.
//! A `vibration_amplitude` rule over the same band fires on the 1.5 px sine (RMS 1.06 px) at
//! 0.8 px and stays quiet at 2 px.
//!
//! The frames come from the synthetic scene rendered at a warped time
//! (`synth::modal_shift`), tracked by the in-process daemon as fast as it goes; times are the
//! source clock (30 frames/s), so the test takes seconds, not the minute it shows.

#![allow(clippy::unwrap_used)]

mod receiver;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use dispwatch::capture::synthetic::SyntheticScene;
use dispwatch::capture::{
    CapturedFrame, FrameSource, Pace, SourceError, SourceInfo, SyntheticConfig,
};
use dispwatch::config::Config;
use dispwatch::daemon::{Daemon, Parts};
use dispwatch::pipeline::StreamItem;
use dispwatch::synth::modal_shift::FrequencyProgram;
use dispwatch::track::Roi;
use receiver::Receiver;

const FPS: f64 = 30.0;
const F0_HZ: f64 = 3.0;
const WINDOW_S: f64 = 10.0;
const UPDATE_S: f64 = 1.0;
const STEP_AT_S: f64 = 20.0;
const PATIENCE: Duration = Duration::from_secs(120);

fn scene_config() -> SyntheticConfig {
    SyntheticConfig {
        width_px: 160,
        height_px: 120,
        fps: FPS,
        pace: Pace::Fast,
        amplitude_px: 1.5,
        frequency_hz: F0_HZ,
        direction_deg: 90.0,
        noise_sigma: 1.0,
        seed: 7,
        ..Default::default()
    }
}

const ROI: [u32; 4] = [48, 28, 64, 64];

/// The scene at warped time: frames `0..frames` at `FPS`, then the end of the input.
struct ProgramSource {
    scene: Option<SyntheticScene>,
    program: FrequencyProgram,
    index: u64,
    frames: u64,
}

impl FrameSource for ProgramSource {
    fn describe(&self) -> String {
        format!("frequency program {:?}", self.program)
    }

    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        let roi = Roi {
            x: ROI[0],
            y: ROI[1],
            w: ROI[2],
            h: ROI[3],
        };
        self.scene
            .get_or_insert_with(|| SyntheticScene::new(&scene_config(), &[roi], None, None));
        Ok(SourceInfo {
            width: 160,
            height: 120,
            fps: Some(FPS),
            pace: Pace::Fast,
            coding: dispwatch::capture::Coding::Raw,
        })
    }

    fn next_frame(&mut self, _timeout: Duration) -> Result<Option<CapturedFrame>, SourceError> {
        if self.index >= self.frames {
            std::thread::sleep(Duration::from_millis(20));
            return Ok(None);
        }
        let t = self.index as f64 / FPS;
        let scene = self.scene.as_mut().unwrap();
        let frame = scene.render_at(self.index, self.program.scene_time_s(t));
        self.index += 1;
        Ok(Some(CapturedFrame {
            frame: Arc::new(frame),
            source_time_s: t,
        }))
    }

    fn close(&mut self) {}
}

fn config(url: &str, storage: &std::path::Path) -> Config {
    let text = format!(
        r#"
unit = "vib-test"

[source]
kind = "synthetic"
width_px = 160
height_px = 120
fps = 30.0
pace = "fast"

[[target]]
name = "a"
roi = [{}, {}, {}, {}]

[pipeline]
drop_policy = "block"

[storage]
path = "{}"

[vibration]
enabled = true
window_s = {WINDOW_S}
update_s = {UPDATE_S}
min_frequency_hz = 1.0
max_frequency_hz = 10.0

[[alarm]]
id = "stiffness"
kind = "frequency_shift"
target = "a"
baseline_s = 5.0
band_hz = [2.0, 4.0]
alarm = {{ trigger_percent = 2.0, clear_percent = 1.0 }}

[[alarm]]
id = "galloping"
kind = "vibration_amplitude"
target = "a"
band_hz = [2.0, 4.0]
warning = {{ trigger_px = 0.8, clear_px = 0.6 }}
alarm = {{ trigger_px = 2.0, clear_px = 1.5 }}

[[webhook]]
name = "ops"
url = "{url}"
timeout_s = 2.0
"#,
        ROI[0],
        ROI[1],
        ROI[2],
        ROI[3],
        storage.display()
    );
    Config::parse(&text, "vib-test.toml").unwrap()
}

/// What a run gives: the webhook's transitions (as JSON) and the source time of each frame's
/// wall clock (to place a transition's `at_ms` on the source clock).
struct Run {
    transitions: Vec<serde_json::Value>,
    clock: Vec<(i64, f64)>,
    baseline_updates: u64,
    /// The stored frequency of the target's lowest mode at every ready update.
    frequencies_hz: Vec<f64>,
    /// Each rule's last value (`None`: never computed).
    last_values: Vec<(String, Option<f64>)>,
}

impl Run {
    /// The latest source time whose frame carries wall time `at_ms` (an upper bound of when
    /// the update that fired was made).
    fn source_time_of(&self, at_ms: i64) -> f64 {
        self.clock
            .iter()
            .filter(|(w, _)| *w == at_ms)
            .map(|(_, s)| *s)
            .fold(f64::NAN, f64::max)
    }

    fn firings(&self, rule: &str) -> Vec<&serde_json::Value> {
        self.transitions
            .iter()
            .filter(|t| t["rule"] == rule && t["phase"] == "firing")
            .collect()
    }
}

async fn run(program: FrequencyProgram, seconds: f64) -> Run {
    let hook = Receiver::start(200).await;
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(&hook.url(), dir.path());
    let frames = (seconds * FPS) as u64;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let daemon = Daemon::start(
        &cfg,
        Parts {
            listener: Some(listener),
            source: Some(Box::new(ProgramSource {
                scene: None,
                program,
                index: 0,
                frames,
            })),
            ..Default::default()
        },
    )
    .await
    .unwrap();
    let clock = Arc::new(Mutex::new(Vec::new()));
    let mut sub = daemon.pipeline().subscribe();
    let record = {
        let clock = clock.clone();
        std::thread::spawn(move || {
            while let Some(item) = sub.blocking_recv() {
                if let StreamItem::Batch(b) = item {
                    let mut c = clock.lock().unwrap();
                    c.push((b.wall_time_ms, b.source_time_s));
                    if c.len() as u64 >= frames {
                        return;
                    }
                }
            }
        })
    };
    // Every frame analysed: the last update is the one of the last frame.
    let modal = daemon.modal().cloned().unwrap();
    let last_update_s = ((frames - 1) as f64 / FPS / UPDATE_S).floor() * UPDATE_S;
    let t0 = std::time::Instant::now();
    while modal
        .latest()
        .is_none_or(|u| u.source_time_s + 1e-6 < last_update_s)
    {
        assert!(
            t0.elapsed() < PATIENCE,
            "the analysis did not reach the end"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    record.join().unwrap();
    let alarms = daemon.alarms().cloned().unwrap();
    let updates = modal.stats().updates;
    while alarms.status().vibration_updates < updates {
        assert!(
            t0.elapsed() < PATIENCE,
            "the alarms did not see every update"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // Deliveries are asynchronous: wait until every transition made has reached the hook.
    let made = alarms.status().transitions as usize;
    assert!(
        hook.wait_for(PATIENCE, |g| g.len() >= made).await,
        "{made} transitions, {} delivered",
        hook.got().len()
    );
    let transitions = hook.got().iter().map(|g| g.json()).collect();
    let last_values = alarms
        .states()
        .into_iter()
        .map(|s| (s.rule, s.value))
        .collect();
    let baseline_updates = modal.stats().updates;
    // The first full window is at WINDOW_S: every update from there has its rows.
    let ready = updates - (WINDOW_S / UPDATE_S) as u64;
    let store = daemon.store().cloned().unwrap();
    let frequencies_hz = loop {
        let s = store.clone();
        let rows = tokio::task::spawn_blocking(move || s.mode_history("a", 0, i64::MAX))
            .await
            .unwrap()
            .unwrap_or_default();
        let f: Vec<f64> = rows
            .iter()
            .filter(|r| r.mode == 0)
            .filter_map(|r| r.frequency_hz)
            .collect();
        if f.len() as u64 >= ready {
            break f;
        }
        assert!(
            t0.elapsed() < PATIENCE,
            "{} of {ready} updates stored",
            f.len()
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    daemon.stop().await;
    let clock = clock.lock().unwrap().clone();
    Run {
        transitions,
        clock,
        baseline_updates,
        frequencies_hz,
        last_values,
    }
}

impl Run {
    fn last_value(&self, rule: &str) -> f64 {
        self.last_values
            .iter()
            .find(|(r, _)| r == rule)
            .and_then(|(_, v)| *v)
            .unwrap_or_else(|| panic!("{rule} never had a value"))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_3_percent_drop_fires_within_one_window_and_the_galloping_warning_fires() {
    let r = run(
        FrequencyProgram::Step {
            at_s: STEP_AT_S,
            percent: -3.0,
        },
        STEP_AT_S + WINDOW_S + 4.0,
    )
    .await;
    assert!(r.baseline_updates >= 20, "{}", r.baseline_updates);
    let fired = r.firings("stiffness");
    assert_eq!(fired.len(), 1, "{:#?}", r.transitions);
    let t = fired[0];
    assert_eq!(t["kind"], "frequency_shift");
    assert_eq!(t["unit"], "%");
    let v = t["value"].as_f64().unwrap();
    assert!((2.0..4.0).contains(&v), "{t}");
    let at_s = r.source_time_of(t["at_ms"].as_i64().unwrap());
    eprintln!("frequency_shift fired at {at_s:.2} s of source time with {v:.2} %");
    // The shift stays (the window holds only the new frequency at the end).
    assert!(
        (r.last_value("stiffness") - 3.0).abs() < 0.5,
        "{:?}",
        r.last_values
    );
    assert!(
        at_s > STEP_AT_S && at_s <= STEP_AT_S + WINDOW_S + UPDATE_S + 1.0 / FPS,
        "fired at {at_s} s of source time, the step was at {STEP_AT_S} s: {t}"
    );
    // The sine's RMS is 1.5 / sqrt(2) = 1.06 px: the warning level, not the alarm.
    let gallop = r.firings("galloping");
    assert_eq!(gallop.len(), 1, "{:#?}", r.transitions);
    assert_eq!(gallop[0]["level"], "warning");
    let rms = gallop[0]["value"].as_f64().unwrap();
    assert!((rms - 1.06).abs() < 0.1, "{}", gallop[0]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_half_percent_wobble_never_fires() {
    let r = run(
        // A period longer than the window: each window sees the frequency drift, not its
        // average.
        FrequencyProgram::Wobble {
            percent: 0.5,
            period_s: 25.0,
        },
        60.0,
    )
    .await;
    assert!(r.baseline_updates >= 20, "{}", r.baseline_updates);
    assert!(r.firings("stiffness").is_empty(), "{:#?}", r.transitions);
    // The rule was evaluated (its baseline learnt): the wobble shows, far below 2 %.
    let v = r.last_value("stiffness");
    eprintln!("frequency_shift's last value under the wobble: {v:.3} %");
    assert!(v < 1.0, "{v}");
    // The estimates follow the wobble (they are that precise), but stay far from 2 %.
    let f = &r.frequencies_hz;
    let (lo, hi) = f
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(*x), b.max(*x)));
    let spread = (hi - lo) / F0_HZ * 100.0;
    eprintln!(
        "wobble: {} updates, frequency {lo:.4} to {hi:.4} Hz ({spread:.2} % peak to peak)",
        f.len()
    );
    assert!(spread > 0.2 && spread < 1.5, "{spread} % in {f:?}");
}
