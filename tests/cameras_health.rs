//! `sources[].controls`, `warnings` and `clock` in health: a camera-like source that sets its
//! controls through `capture::v4l2::controls` on a fake device at every open, behind the real
//! pipeline and router.
#![allow(clippy::unwrap_used)]

mod frames;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use axum::body::Body;
use axum::http::Request;
use dispwatch::api::{self, ApiState};
use dispwatch::capture::settings::ControlSetting;
use dispwatch::capture::v4l2::controls::{configure, ControlDevice, ControlInfo, ControlKind};
use dispwatch::capture::{CapturedFrame, FrameSource, Pace, SourceError, SourceInfo, SourceReport};
use dispwatch::config::Config;
use dispwatch::pipeline;
use dispwatch::track::Frame;
use tower::ServiceExt;

const FOCUS_AUTO: u32 = 0x009a_090c;
const FOCUS_ABSOLUTE: u32 = 0x009a_090a;
const GAIN: u32 = 0x0098_0913;

/// A camera with autofocus (on at power-up) and a gain that only goes to 100.
struct Camera {
    values: BTreeMap<u32, i64>,
}

fn info(id: u32, label: &str, kind: ControlKind, max: i64) -> ControlInfo {
    ControlInfo {
        id,
        label: label.into(),
        kind,
        minimum: 0,
        maximum: max,
        step: 1,
        default: 0,
        menu: Vec::new(),
        inactive: false,
        read_only: false,
    }
}

impl ControlDevice for Camera {
    fn controls(&mut self) -> std::io::Result<Vec<ControlInfo>> {
        Ok(vec![
            info(
                FOCUS_AUTO,
                "Focus, Automatic Continuous",
                ControlKind::Boolean,
                1,
            ),
            info(FOCUS_ABSOLUTE, "Focus, Absolute", ControlKind::Integer, 250),
            info(GAIN, "Gain", ControlKind::Integer, 100),
        ])
    }
    fn get(&mut self, id: u32) -> std::io::Result<i64> {
        Ok(self.values.get(&id).copied().unwrap_or(0))
    }
    fn set(&mut self, i: &ControlInfo, v: i64) -> std::io::Result<()> {
        self.values.insert(i.id, v);
        Ok(())
    }
}

struct Source {
    frame: Arc<Frame>,
    requested: BTreeMap<String, ControlSetting>,
    report: SourceReport,
    index: u64,
}

impl FrameSource for Source {
    fn describe(&self) -> String {
        "fake camera".into()
    }
    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        let mut cam = Camera {
            values: [(FOCUS_AUTO, 1)].into_iter().collect(),
        };
        let (controls, warnings) =
            configure(&mut cam, &self.requested).map_err(|e| SourceError::Open {
                what: self.describe(),
                reason: e.to_string(),
            })?;
        self.report = SourceReport {
            controls,
            warnings,
            clock: Some("driver"),
            coding: None,
        };
        Ok(SourceInfo {
            width: self.frame.width(),
            height: self.frame.height(),
            fps: Some(50.0),
            pace: Pace::Realtime,
            coding: dispwatch::capture::Coding::Raw,
        })
    }
    fn next_frame(&mut self, _t: Duration) -> Result<Option<CapturedFrame>, SourceError> {
        self.index += 1;
        Ok(Some(CapturedFrame {
            frame: self.frame.clone(),
            source_time_s: self.index as f64 / 50.0,
        }))
    }
    fn close(&mut self) {}
    fn report(&self) -> SourceReport {
        self.report.clone()
    }
}

async fn health(requested: &[(&str, ControlSetting)]) -> serde_json::Value {
    let text = "[source]\nkind = \"synthetic\"\nwidth_px = 160\nheight_px = 120\n[[target]]\nname = \"t\"\nroi = [40, 30, 48, 48]\n";
    let cfg = Config::parse(text, "t").unwrap();
    let frame = Arc::new(frames::scene_frames(&cfg, 1).remove(0));
    let src = Source {
        frame,
        requested: requested
            .iter()
            .map(|(k, v)| (k.to_string(), v.clone()))
            .collect(),
        report: SourceReport::default(),
        index: 0,
    };
    let p = pipeline::prepare(&cfg, Box::new(src), Default::default()).unwrap();
    let h = p.start().unwrap();
    let app = api::app(ApiState::new(
        h.clone(),
        &cfg.server,
        cfg.server.load_token().unwrap(),
    ));
    let mut doc = serde_json::Value::Null;
    for _ in 0..200 {
        let resp = app
            .clone()
            .oneshot(Request::get("/api/v1/health").body(Body::empty()).unwrap())
            .await
            .unwrap();
        let body = axum::body::to_bytes(resp.into_body(), 1 << 20)
            .await
            .unwrap();
        doc = serde_json::from_slice(&body).unwrap();
        let state = doc["sources"][0]["state"]
            .as_str()
            .unwrap_or("")
            .to_string();
        if state == "up" || (state == "down" && !doc["sources"][0]["reason"].is_null()) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    h.shutdown(Duration::from_secs(10)).await;
    doc
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_reports_controls_requested_vs_actual_and_the_warnings() {
    let doc = health(&[
        ("focus_automatic_continuous", ControlSetting::Bool(false)),
        ("focus_absolute", ControlSetting::Int(35)),
        ("gain", ControlSetting::Int(180)),
    ])
    .await;
    let src = &doc["sources"][0];
    assert_eq!(src["state"], "up", "{doc:#}");
    assert_eq!(src["clock"], "driver");
    let names: Vec<&str> = src["controls"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        ["focus_automatic_continuous", "focus_absolute", "gain"]
    );
    assert_eq!(src["controls"][0]["outcome"], "set");
    assert_eq!(src["controls"][1]["actual"], 35);
    // Out of the camera's range: refused, a warning in health, the source still up.
    assert_eq!(src["controls"][2]["outcome"], "refused");
    let warnings = src["warnings"].as_array().unwrap();
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(
        warnings[0].as_str().unwrap().contains("gain = 180")
            && warnings[0].as_str().unwrap().contains("0 to 100"),
        "{warnings:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn autofocus_left_on_is_a_warning_and_an_unknown_name_is_down_with_the_offer() {
    let doc = health(&[]).await;
    let src = &doc["sources"][0];
    assert_eq!(src["state"], "up", "{doc:#}");
    let w = src["warnings"][0].as_str().unwrap();
    assert!(
        w.starts_with("autofocus is on (focus_automatic_continuous = true)")
            && w.contains("focus_automatic_continuous = false and focus_absolute"),
        "{w}"
    );

    let doc = health(&[("focus_auto_mode", ControlSetting::Bool(false))]).await;
    let src = &doc["sources"][0];
    assert_eq!(src["state"], "down", "{doc:#}");
    let reason = src["reason"].as_str().unwrap();
    assert!(
        reason.contains("source.controls.focus_auto_mode")
            && reason.contains("focus_absolute, focus_automatic_continuous, gain"),
        "{reason}"
    );
}
