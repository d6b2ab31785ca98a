//! `GET /metrics`: the Prometheus text format (version 0.0.4), written by hand.

use std::fmt::Write;
use std::sync::atomic::Ordering::Relaxed;

use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;

use super::ApiState;
use crate::pipeline::SourceState;
use crate::track::Status;

/// A label value with `\`, `"` and newlines escaped.
fn label(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

struct Out(String);

impl Out {
    fn head(&mut self, name: &str, kind: &str, help: &str) {
        let _ = writeln!(self.0, "# HELP {name} {help}\n# TYPE {name} {kind}");
    }

    fn one(&mut self, name: &str, kind: &str, help: &str, v: f64) {
        self.head(name, kind, help);
        let _ = writeln!(self.0, "{name} {v}");
    }

    /// A gauge with one series per target: `value` of its latest sample's quality.
    fn per_target(
        &mut self,
        samples: &[crate::pipeline::Sample],
        name: &str,
        help: &str,
        value: impl Fn(&crate::pipeline::SampleQuality) -> f32,
    ) {
        self.head(name, "gauge", help);
        for s in samples {
            let _ = writeln!(
                self.0,
                "{name}{{target=\"{}\"}} {}",
                label(&s.name),
                prom_f(value(&s.quality))
            );
        }
    }
}

/// The whole exposition.
pub(crate) fn render(state: &ApiState) -> String {
    let h = state.handle();
    let c = h.counters();
    let src = h.source_status();
    let st = state.stream_stats();
    let mut o = Out(String::with_capacity(4096));
    o.one(
        "dispwatch_frames_produced_total",
        "counter",
        "Frames the source delivered.",
        c.produced as f64,
    );
    o.one(
        "dispwatch_frames_tracked_total",
        "counter",
        "Frames the tracker finished.",
        c.tracked as f64,
    );
    o.one(
        "dispwatch_frames_dropped_total",
        "counter",
        "Frames evicted unseen from the ring.",
        c.dropped as f64,
    );
    o.one(
        "dispwatch_frames_invalid_total",
        "counter",
        "Frames rejected before the tracker (wrong size, all zeros, undecodable).",
        c.invalid as f64,
    );
    o.one(
        "dispwatch_ring_frames",
        "gauge",
        "Frames waiting in the ring.",
        c.ring_len as f64,
    );
    o.one(
        "dispwatch_ring_capacity_frames",
        "gauge",
        "Capacity of the ring.",
        c.ring_capacity as f64,
    );
    o.one(
        "dispwatch_tracker_errors_total",
        "counter",
        "Frames the tracker could not use.",
        c.tracker_errors as f64,
    );
    o.one(
        "dispwatch_reselections_total",
        "counter",
        "Feature point reselections after a loss.",
        c.reselections as f64,
    );
    o.one(
        "dispwatch_setups_total",
        "counter",
        "Tracker setups started (first, reselections, reloads, retries after a failure).",
        c.setups as f64,
    );
    o.one(
        "dispwatch_source_up",
        "gauge",
        "1 when the source delivers frames.",
        f64::from(u8::from(src.state == SourceState::Up)),
    );
    o.one(
        "dispwatch_source_fps",
        "gauge",
        "Frames per second measured over the last second.",
        src.fps,
    );
    o.one(
        "dispwatch_source_reconnects_total",
        "counter",
        "Times the source was reopened after a failure.",
        src.restarts as f64,
    );
    o.one(
        "dispwatch_tracker_heartbeat_age_seconds",
        "gauge",
        "Time since the tracker loop last turned.",
        h.heartbeat_age().as_secs_f64(),
    );
    o.one(
        "dispwatch_stream_lagged_batches_total",
        "counter",
        "Sample batches slow stream subscribers missed.",
        c.lagged as f64,
    );
    o.one(
        "dispwatch_ws_clients",
        "gauge",
        "WebSocket stream clients connected.",
        st.clients.load(Relaxed) as f64,
    );
    o.one(
        "dispwatch_ws_lag_notices_total",
        "counter",
        "Lag notices sent to WebSocket clients.",
        st.lag_notices.load(Relaxed) as f64,
    );
    o.one(
        "dispwatch_ws_skipped_batches_total",
        "counter",
        "Batches WebSocket clients skipped by lagging.",
        st.skipped.load(Relaxed) as f64,
    );
    o.one(
        "dispwatch_ws_closed_slow_total",
        "counter",
        "WebSocket clients closed for staying behind.",
        st.closed_slow.load(Relaxed) as f64,
    );
    o.one(
        "dispwatch_http_connections",
        "gauge",
        "HTTP connections open.",
        state.connections().load(Relaxed) as f64,
    );
    let (evicted, refused) = state.crowd_counts();
    o.one(
        "dispwatch_http_connections_evicted_total",
        "counter",
        "Idle HTTP connections closed to make room near the connection cap.",
        evicted as f64,
    );
    o.one(
        "dispwatch_http_connections_refused_total",
        "counter",
        "HTTP connections refused at once: their client address was at its cap.",
        refused as f64,
    );
    alarm_series(&mut o, state);
    if let Some(m) = state.mqtt() {
        mqtt_series(&mut o, m);
    }
    o.one(
        "dispwatch_uptime_seconds",
        "gauge",
        "Time since the API started.",
        state.uptime().as_secs_f64(),
    );

    if let Some(store) = state.store() {
        store_metrics(&mut o, &store.stats());
    }

    let batch = h.latest().borrow().clone();
    let samples = batch.as_ref().map(|b| b.samples.as_slice()).unwrap_or(&[]);
    target_series(&mut o, samples);
    super::spectrum::metrics_series(&mut o.0, state);
    o.0
}

/// Every target's series from the latest frame's samples.
fn target_series(o: &mut Out, samples: &[crate::pipeline::Sample]) {
    o.head(
        "dispwatch_target_displacement_mm",
        "gauge",
        "Latest displacement per target and axis, mm (scaled targets only).",
    );
    for s in samples {
        let n = label(&s.name);
        if let (Some(x), Some(y)) = (s.dx_mm, s.dy_mm) {
            let _ = writeln!(
                o.0,
                "dispwatch_target_displacement_mm{{target=\"{n}\",axis=\"x\"}} {x}"
            );
            let _ = writeln!(
                o.0,
                "dispwatch_target_displacement_mm{{target=\"{n}\",axis=\"y\"}} {y}"
            );
        }
    }
    o.head(
        "dispwatch_target_displacement_px",
        "gauge",
        "Latest displacement per target and axis, px.",
    );
    for s in samples {
        let n = label(&s.name);
        let _ = writeln!(
            o.0,
            "dispwatch_target_displacement_px{{target=\"{n}\",axis=\"x\"}} {}",
            s.dx_px
        );
        let _ = writeln!(
            o.0,
            "dispwatch_target_displacement_px{{target=\"{n}\",axis=\"y\"}} {}",
            s.dy_px
        );
    }
    o.head(
        "dispwatch_target_status",
        "gauge",
        "1 for the target's current status (ok, suspect, lost).",
    );
    for s in samples {
        let n = label(&s.name);
        for st in [Status::Ok, Status::Suspect, Status::Lost] {
            let v = u8::from(s.status == st);
            let _ = writeln!(
                o.0,
                "dispwatch_target_status{{target=\"{n}\",status=\"{}\"}} {v}",
                st.name()
            );
        }
    }
    o.head(
        "dispwatch_target_doubt",
        "gauge",
        "1 for each reason the target's latest sample is not ok (all 0 when it is ok).",
    );
    for s in samples {
        let n = label(&s.name);
        for (d, name) in crate::track::Doubts::ALL {
            let v = u8::from(s.quality.doubts.contains(d));
            let _ = writeln!(
                o.0,
                "dispwatch_target_doubt{{target=\"{n}\",doubt=\"{name}\"}} {v}"
            );
        }
    }
    o.per_target(
        samples,
        "dispwatch_target_sigma_px",
        "Standard error (1 sigma, radial) of the target's latest sample, px (+Inf when lost).",
        |q| q.sigma_px,
    );
    o.per_target(
        samples,
        "dispwatch_target_zncc",
        "Template correlation of the target's latest frame (NaN when not computed).",
        |q| q.zncc,
    );
    o.head(
        "dispwatch_target_inlier_ratio",
        "gauge",
        "Share of the target's feature points that agree.",
    );
    for s in samples {
        let q = s.quality;
        let r = if q.points > 0 {
            f64::from(q.inliers) / f64::from(q.points)
        } else {
            0.0
        };
        let _ = writeln!(
            o.0,
            "dispwatch_target_inlier_ratio{{target=\"{}\"}} {r}",
            label(&s.name)
        );
    }
}

/// The MQTT output's series (only when `[mqtt]` is configured).
fn mqtt_series(o: &mut Out, m: &crate::mqtt::MqttHandle) {
    use crate::mqtt::Kind;
    let s = m.snapshot();
    o.one(
        "dispwatch_mqtt_connected",
        "gauge",
        "1 while connected to the MQTT broker.",
        f64::from(u8::from(s.connected)),
    );
    o.head(
        "dispwatch_mqtt_published_total",
        "counter",
        "Messages written to the MQTT broker, by kind.",
    );
    for k in Kind::ALL {
        let _ = writeln!(
            o.0,
            "dispwatch_mqtt_published_total{{kind=\"{}\"}} {}",
            k.name(),
            m.published(k)
        );
    }
    o.one(
        "dispwatch_mqtt_acked_total",
        "counter",
        "QoS 1 publishes the MQTT broker acknowledged.",
        s.acked as f64,
    );
    o.one(
        "dispwatch_mqtt_dropped_oldest_total",
        "counter",
        "Samples evicted from the full MQTT queue.",
        s.dropped_oldest as f64,
    );
    o.one(
        "dispwatch_mqtt_lagged_batches_total",
        "counter",
        "Sample batches the MQTT output missed behind the stream.",
        s.lagged_batches as f64,
    );
    o.one(
        "dispwatch_mqtt_queue_samples",
        "gauge",
        "Messages waiting for the MQTT broker.",
        s.queue_len as f64,
    );
    o.one(
        "dispwatch_mqtt_queue_capacity_samples",
        "gauge",
        "Capacity of the MQTT queue.",
        s.queue_capacity as f64,
    );
    o.one(
        "dispwatch_mqtt_reconnects_total",
        "counter",
        "Successful reconnections to the MQTT broker.",
        s.reconnects as f64,
    );
    o.one(
        "dispwatch_mqtt_connection_errors_total",
        "counter",
        "Failed connection attempts and lost connections to the MQTT broker.",
        s.connection_errors as f64,
    );
}

/// Alarm, outbox and per-sink delivery series (present, at zero, without alarms).
fn alarm_series(o: &mut Out, state: &ApiState) {
    let status = state.alarms().map(|a| a.status());
    let sinks = status.as_ref().map(|s| s.sinks.as_slice()).unwrap_or(&[]);
    o.head(
        "dispwatch_webhook_deliveries_total",
        "counter",
        "Alarm deliveries per sink and result (delivered and rejected count transitions, retry counts failed attempts).",
    );
    if sinks.is_empty() {
        let _ = writeln!(
            o.0,
            "dispwatch_webhook_deliveries_total{{sink=\"\",result=\"delivered\"}} 0"
        );
    }
    for s in sinks {
        let n = label(&s.id);
        for (result, v) in [
            ("delivered", s.delivered),
            ("retry", s.retries),
            ("rejected", s.rejected),
        ] {
            let _ = writeln!(
                o.0,
                "dispwatch_webhook_deliveries_total{{sink=\"{n}\",result=\"{result}\"}} {v}"
            );
        }
    }
    o.head(
        "dispwatch_outbox_pending",
        "gauge",
        "Alarm transitions waiting in the outbox per sink.",
    );
    for s in sinks {
        let _ = writeln!(
            o.0,
            "dispwatch_outbox_pending{{sink=\"{}\"}} {}",
            label(&s.id),
            s.pending
        );
    }
    let (dropped, on_disk, total, firing, lagged) = match &status {
        Some(s) => (
            s.outbox.dropped as f64,
            f64::from(u8::from(s.outbox.state == "disk")),
            s.transitions as f64,
            s.firing as f64,
            s.lagged_batches as f64,
        ),
        None => (0.0, 0.0, 0.0, 0.0, 0.0),
    };
    o.one(
        "dispwatch_outbox_dropped_total",
        "counter",
        "Alarm transitions dropped because a sink's queue was full.",
        dropped,
    );
    o.one(
        "dispwatch_outbox_on_disk",
        "gauge",
        "1 when the alarm outbox is on disk, 0 when in memory (or no alarms).",
        on_disk,
    );
    o.one(
        "dispwatch_alarm_transitions_total",
        "counter",
        "Alarm transitions (firing and resolved) since start.",
        total,
    );
    o.one(
        "dispwatch_alarm_levels_firing",
        "gauge",
        "Alarm rule levels firing now.",
        firing,
    );
    o.one(
        "dispwatch_alarm_lagged_batches_total",
        "counter",
        "Sample batches the alarm evaluation missed by falling behind.",
        lagged,
    );
    o.head(
        "dispwatch_alarm_firing",
        "gauge",
        "1 while a rule's level is firing.",
    );
    if let Some(a) = state.alarms() {
        for r in a.states() {
            for l in &r.levels {
                let _ = writeln!(
                    o.0,
                    "dispwatch_alarm_firing{{target=\"{}\",rule=\"{}\",level=\"{}\"}} {}",
                    label(&r.target),
                    label(&r.rule),
                    l.level.name(),
                    u8::from(l.state.active())
                );
            }
        }
    }
}

fn store_metrics(o: &mut Out, s: &crate::store::StoreStats) {
    use crate::store::StoreState;
    o.one(
        "dispwatch_store_up",
        "gauge",
        "1 when the history store commits, 0 when degraded or starting.",
        f64::from(u8::from(s.state == StoreState::Ok)),
    );
    for (name, help, v) in [
        (
            "dispwatch_store_samples_written_total",
            "Samples committed to the history file.",
            s.samples_written,
        ),
        (
            "dispwatch_store_commits_total",
            "Transactions committed.",
            s.commits,
        ),
        (
            "dispwatch_store_transitions_written_total",
            "Alarm transitions committed.",
            s.transitions_written,
        ),
        (
            "dispwatch_store_lagged_batches_total",
            "Stream batches the store missed by falling behind.",
            s.dropped_lagged_batches,
        ),
        (
            "dispwatch_store_channel_dropped_batches_total",
            "Batches dropped because the writer's queue was full.",
            s.dropped_channel_batches,
        ),
        (
            "dispwatch_store_backlog_dropped_samples_total",
            "Samples dropped from a full backlog while the disk failed.",
            s.dropped_backlog_samples,
        ),
        (
            "dispwatch_store_dropped_transitions_total",
            "Alarm transitions dropped because the writer's queue was full.",
            s.dropped_transitions,
        ),
        (
            "dispwatch_store_backlog_dropped_transitions_total",
            "Alarm transitions dropped from a full backlog while the disk failed.",
            s.dropped_backlog_transitions,
        ),
        (
            "dispwatch_store_write_errors_total",
            "Failed opens, commits and retention steps.",
            s.write_errors,
        ),
        (
            // Base unit (promtool lint): the target-minutes as seconds (issue #21).
            "dispwatch_store_rolled_up_seconds_total",
            "Target time summarised into minute rollups, s (60 per target-minute).",
            s.minutes_rolled_up.saturating_mul(60),
        ),
        (
            "dispwatch_store_raw_deleted_total",
            "Raw samples deleted by retention.",
            s.raw_samples_deleted,
        ),
    ] {
        o.one(name, "counter", help, v as f64);
    }
    o.one(
        "dispwatch_store_backlog_samples",
        "gauge",
        "Samples waiting in memory for the disk.",
        s.backlog_samples as f64,
    );
    o.one(
        "dispwatch_store_disk_bytes",
        "gauge",
        "Size of the history file and its write-ahead log.",
        s.disk_bytes as f64,
    );
}

/// Prometheus spells the special values `NaN`, `+Inf`, `-Inf`.
fn prom_f(v: f32) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v.is_infinite() {
        if v > 0.0 {
            "+Inf".into()
        } else {
            "-Inf".into()
        }
    } else {
        v.to_string()
    }
}

pub(crate) async fn metrics(State(state): State<ApiState>) -> impl IntoResponse {
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        render(&state),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_and_specials_are_escaped() {
        assert_eq!(label("a\"b\\c\nd"), "a\\\"b\\\\c\\nd");
        assert_eq!(prom_f(f32::NAN), "NaN");
        assert_eq!(prom_f(f32::INFINITY), "+Inf");
        assert_eq!(prom_f(0.5), "0.5");
    }

    #[test]
    fn a_sample_s_doubts_are_each_a_series() {
        use crate::pipeline::{Sample, SampleQuality};
        use crate::track::{Doubts, Status};
        let s = Sample {
            frame_index: 1,
            source_time_s: 0.0,
            wall_time_ms: 0,
            target: 0,
            name: "north".into(),
            dx_px: 0.0,
            dy_px: 0.0,
            dx_mm: None,
            dy_mm: None,
            status: Status::Suspect,
            quality: SampleQuality {
                sigma_px: 0.05,
                doubts: Doubts::PERIOD | Doubts::IMPRECISE,
                ..Default::default()
            },
        };
        let mut o = Out(String::new());
        target_series(&mut o, &[s]);
        let t = o.0;
        for (d, name) in Doubts::ALL {
            let want = u8::from(d == Doubts::PERIOD || d == Doubts::IMPRECISE);
            let line =
                format!("dispwatch_target_doubt{{target=\"north\",doubt=\"{name}\"}} {want}\n");
            assert!(t.contains(&line), "{line} in\n{t}");
        }
        assert!(
            t.contains("dispwatch_target_sigma_px{target=\"north\"} 0.05\n"),
            "{t}"
        );
    }
}
