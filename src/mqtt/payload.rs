//! What goes on the wire: JSON bodies of the sample, latest and status topics. Alarm
//! transitions go as [`crate::alarm::Transition`] serialises itself, the same body as the
//! webhooks (with fingerprint and idempotency key).

use serde::Serialize;

use super::stats::MqttSnapshot;
use crate::pipeline::{Counters, Sample, SourceStatus};

/// Body of `<target>/sample` and `<target>/latest`: the unit name and the pipeline's
/// [`Sample`] as is (frame index, source time s, wall time ms, dx/dy px and mm, status,
/// quality), so a message keeps its origin when bridged away from its topic.
#[derive(Serialize)]
pub struct SamplePayload<'a> {
    pub unit: &'a str,
    #[serde(flatten)]
    pub sample: &'a Sample,
}

/// `online` while connected; `offline` from the last will or a clean shutdown.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum UnitState {
    Online,
    Offline,
}

/// Body of the retained `<prefix>/<unit>/status` topic.
#[derive(Serialize)]
pub struct StatusPayload<'a> {
    pub state: UnitState,
    pub unit: &'a str,
    /// Why the unit is offline: `connection lost` (the last will) or `shutdown`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<&'a str>,
    pub version: &'static str,
    /// When this message was made, ms since the Unix epoch (absent in the last will, which
    /// the broker sends long after it was written).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub time_ms: Option<i64>,
    /// When the current (or, offline, the last) connection to the broker started, ms.
    pub online_since_ms: i64,
    /// The camera or replay, once the pipeline runs.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub source: Option<&'a SourceStatus>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub counters: Option<&'a Counters>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mqtt: Option<&'a MqttSnapshot>,
}

impl<'a> StatusPayload<'a> {
    /// The last will: registered with the broker at connect time, sent by it when the unit
    /// goes silent for 1.5 keepalives or its connection drops without a DISCONNECT.
    pub fn will(unit: &'a str, online_since_ms: i64) -> Self {
        Self {
            state: UnitState::Offline,
            unit,
            reason: Some("connection lost"),
            version: env!("CARGO_PKG_VERSION"),
            time_ms: None,
            online_since_ms,
            source: None,
            counters: None,
            mqtt: None,
        }
    }

    /// The message a clean shutdown publishes before it disconnects.
    pub fn shutdown(unit: &'a str, online_since_ms: i64, now_ms: i64) -> Self {
        Self {
            reason: Some("shutdown"),
            time_ms: Some(now_ms),
            ..Self::will(unit, online_since_ms)
        }
    }

    /// The body as JSON bytes (a struct of plain fields cannot fail to serialise; an empty
    /// object stands in if it ever did).
    pub fn to_vec(&self) -> Vec<u8> {
        serde_json::to_vec(self).unwrap_or_else(|_| b"{}".to_vec())
    }
}

/// JSON bytes of a sample body.
pub fn sample_json(unit: &str, sample: &Sample) -> Vec<u8> {
    serde_json::to_vec(&SamplePayload { unit, sample }).unwrap_or_else(|_| b"{}".to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::SampleQuality;
    use crate::track::Status;

    fn sample() -> Sample {
        Sample {
            frame_index: 7,
            source_time_s: 0.25,
            wall_time_ms: 1_700_000_000_123,
            target: 1,
            name: "midspan".into(),
            dx_px: 1.5,
            dy_px: -2.0,
            dx_mm: Some(0.75),
            dy_mm: Some(-1.0),
            status: Status::Ok,
            quality: SampleQuality {
                zncc: 0.98,
                ..Default::default()
            },
        }
    }

    #[test]
    fn sample_body_has_time_displacements_status_and_quality() {
        let j: serde_json::Value =
            serde_json::from_slice(&sample_json("pier-1", &sample())).unwrap();
        assert_eq!(j["unit"], "pier-1");
        assert_eq!(j["name"], "midspan");
        assert_eq!(j["wall_time_ms"], 1_700_000_000_123_i64);
        assert_eq!(j["source_time_s"], 0.25);
        assert_eq!(j["dx_px"], 1.5);
        assert_eq!(j["dy_mm"], -1.0);
        assert_eq!(j["status"], "ok");
        assert!(j["quality"]["zncc"].as_f64().unwrap() > 0.97);
    }

    #[test]
    fn will_and_shutdown_say_offline_and_why() {
        let w: serde_json::Value =
            serde_json::from_slice(&StatusPayload::will("u", 5).to_vec()).unwrap();
        assert_eq!(w["state"], "offline");
        assert_eq!(w["reason"], "connection lost");
        assert_eq!(w["online_since_ms"], 5);
        assert!(w.get("time_ms").is_none() && w.get("source").is_none());
        let s: serde_json::Value =
            serde_json::from_slice(&StatusPayload::shutdown("u", 5, 9).to_vec()).unwrap();
        assert_eq!(s["reason"], "shutdown");
        assert_eq!(s["time_ms"], 9);
    }

    #[test]
    fn transitions_go_as_the_webhooks_send_them() {
        let t = crate::alarm::Transition {
            target: "midspan".into(),
            rule: "abs-10".into(),
            kind: "abs".into(),
            level: crate::alarm::Level::Alarm,
            phase: crate::alarm::Phase::Firing,
            value: 11.0,
            threshold: 10.0,
            unit: "mm".into(),
            since_ms: 1,
            at_ms: 2,
            fingerprint: "fp".into(),
            idempotency_key: "ik".into(),
            unit_name: "pier-1".into(),
        };
        let j: serde_json::Value = serde_json::to_value(&t).unwrap();
        assert_eq!(j["fingerprint"], "fp");
        assert_eq!(j["idempotency_key"], "ik");
        assert_eq!(j["phase"], "firing");
    }
}
