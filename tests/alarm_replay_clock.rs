//! Alarms on a fast replay run on the recording's clock: the synthetic scene (stamped
//! `index / fps`, like a replayed recording) paced `fast` goes through the tracker many times
//! faster than it was "recorded", yet a displacement rule fires once per swing of the sine,
//! spaced by the sine's recorded half period, and a rate rule set above the sine's largest
//! speed never fires (on the wall clock the replay's speed-up would multiply every rate).

#![allow(clippy::unwrap_used)]

mod config_toml;

use std::time::{Duration, Instant};

use config_toml::ConfigToml;
use dispwatch::alarm::AlarmsHandle;
use dispwatch::config::Config;

/// 1 mm amplitude (2 px at 0.5 mm/px) at 0.5 Hz, 30 frames/s of source time, paced fast.
fn config() -> Config {
    let text = ConfigToml::synthetic(320, 240)
        .source("fps", 30.0)
        .fast()
        .sine(2.0, 0.5)
        .source("direction_deg", 90.0)
        .mm_per_px(0.5)
        // As `config/replay.toml`: a replay waits for the tracker, every frame is tracked.
        .set("pipeline", "drop_policy", "block")
        .target("span-1", [100, 80, 64, 64])
        .listen("127.0.0.1:0")
        .raw(ALARMS)
        .text();
    Config::parse(&text, "t").unwrap()
}

// |d| passes 0.8 mm on both lobes of the sine: once a second of source time. The sine's
// largest speed is 2 pi 0.5 Hz 1 mm = 3.14 mm/s, under the rate rule's 6 mm/s.
const ALARMS: &str = r#"
[[alarm]]
id = "deflection"
kind = "abs"
target = "span-1"
warning = { trigger_mm = 0.8, clear_mm = 0.5 }
fire_hold_s = 0.1
clear_hold_s = 0.1

[[alarm]]
id = "speed"
kind = "rate"
target = "span-1"
window_s = 0.2
warning = { trigger_mm_s = 6.0, clear_mm_s = 4.0 }
"#;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fast_replay_keeps_the_recordings_time_for_holds_and_rates() {
    let cfg = config();
    // At most about 300 frames/s, 10 times the recording's rate: fast enough to show the
    // wall clock's error, slow enough that the alarm thread never lags behind the stream on
    // a busy 2-core machine (a lag skips batches, and with them swings).
    let opts = dispwatch::pipeline::PipelineOptions {
        throttle: Duration::from_millis(3),
        ..Default::default()
    };
    let h = dispwatch::pipeline::start_with(&cfg, dispwatch::pipeline::open_source(&cfg), opts)
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let alarms = AlarmsHandle::start(&cfg, &h, Vec::new(), dir.path()).unwrap();
    let mut feed = alarms.subscribe_transitions();
    let started = Instant::now();
    let mut fired_at = Vec::new();
    while fired_at.len() < 6 {
        let t = tokio::time::timeout(Duration::from_secs(60), feed.recv())
            .await
            .expect("a transition within 60 s")
            .unwrap();
        assert_ne!(
            t.rule.as_str(),
            "speed",
            "the rate rule fired: its speed was taken on the wall clock ({t:?})"
        );
        if t.rule.as_str() == "deflection" && t.phase.name() == "firing" {
            fired_at.push(t.at_ms);
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    let gaps: Vec<i64> = fired_at.windows(2).map(|w| w[1] - w[0]).collect();
    for g in &gaps {
        assert!(
            (900..=1100).contains(g),
            "firings {gaps:?} ms apart, expected the sine's 1000 ms half period"
        );
    }
    // The replay ran faster than recorded (otherwise the test shows nothing).
    let recorded_s = (fired_at[5] - fired_at[0]) as f64 / 1e3;
    eprintln!("{recorded_s:.2} s of recording replayed in {wall_s:.2} s");
    assert!(
        recorded_s > 2.0 * wall_s,
        "the replay was not faster than the recording: {recorded_s:.2} s in {wall_s:.2} s"
    );
    alarms.shutdown(Duration::from_secs(5)).await;
    h.shutdown(Duration::from_secs(5)).await;
}
