//! The tasks that feed the broker from the pipeline: intake (stream -> decimation -> bounded
//! queue), sender (queue -> connection) and status (retained health, periodic and on change).
//!
//! The pipeline's stream is a broadcast: the tracker never waits for these tasks. If intake
//! falls behind, the missed batches are counted (`lagged_batches`); if the broker is slow or
//! down, the queue drops its oldest samples and counts them (`dropped_oldest`).

use std::sync::Arc;
use std::time::Duration;

use rumqttc::QoS;
use tokio::sync::watch;

use super::connection::{unix_ms_now, Link, Refused};
use super::decimate::PerTarget;
use super::payload::{sample_json, StatusPayload, UnitState};
use super::queue::{OutQueue, Outbound};
use super::stats::{Kind, MqttHandle};
use super::topics::Topics;
use crate::pipeline::{Handle, StreamItem};

/// How long the sender waits before offering a message again to a full connection buffer.
const FULL_RETRY: Duration = Duration::from_millis(10);

/// What the intake task publishes.
pub(crate) struct Intake {
    pub queue: Arc<OutQueue>,
    pub link: Arc<Link>,
    pub topics: Topics,
    pub unit: String,
    pub qos_samples: QoS,
    pub sample_rate_hz: f64,
    /// `None` = no latest topic.
    pub latest_rate_hz: Option<f64>,
}

async fn stopped(stop: &mut watch::Receiver<bool>) {
    let _ = stop.wait_for(|s| *s).await;
}

impl Intake {
    pub(crate) async fn run(self, pipeline: Handle, mut stop: watch::Receiver<bool>) {
        let mut sub = pipeline.subscribe();
        let mut samples = PerTarget::new(self.sample_rate_hz);
        let mut latest = self.latest_rate_hz.map(PerTarget::new);
        loop {
            let item = tokio::select! {
                _ = stopped(&mut stop) => break,
                item = sub.recv() => item,
            };
            match item {
                Some(StreamItem::Batch(batch)) => {
                    for s in &batch.samples {
                        let keep_sample = samples.keep(&s.name, s.source_time_s);
                        let keep_latest = latest
                            .as_mut()
                            .is_some_and(|l| l.keep(&s.name, s.source_time_s));
                        if !(keep_sample || keep_latest) {
                            continue;
                        }
                        let payload = sample_json(&self.unit, s);
                        if keep_latest {
                            self.queue.push(Outbound {
                                topic: self.topics.latest(&s.name),
                                payload: payload.clone(),
                                qos: QoS::AtMostOnce,
                                retain: true,
                                kind: Kind::Latest,
                            });
                        }
                        if keep_sample {
                            self.queue.push(Outbound {
                                topic: self.topics.sample(&s.name),
                                payload,
                                qos: self.qos_samples,
                                retain: false,
                                kind: Kind::Sample,
                            });
                        }
                    }
                }
                Some(StreamItem::Lagged(n)) => self.link.stats.lagged(n),
                None => break,
            }
        }
    }
}

/// Moves queued messages to the connection, oldest first, never blocking the intake.
pub(crate) async fn send(queue: Arc<OutQueue>, link: Arc<Link>, mut stop: watch::Receiver<bool>) {
    let mut epochs = link.epochs();
    loop {
        if *stop.borrow() {
            break;
        }
        let Some(m) = queue.front() else {
            tokio::select! {
                _ = stopped(&mut stop) => break,
                _ = queue.pushed() => continue,
            }
        };
        match link.publish(&m.topic, m.qos, m.retain, m.payload.clone(), m.kind, false) {
            Ok(_) => queue.pop_sent(&m),
            Err(Refused::NotConnected) => {
                tokio::select! {
                    _ = stopped(&mut stop) => break,
                    _ = epochs.wait_for(|_| link.is_connected()) => {}
                }
            }
            Err(Refused::Full) => {
                tokio::select! {
                    _ = stopped(&mut stop) => break,
                    _ = tokio::time::sleep(FULL_RETRY) => {}
                }
            }
        }
    }
}

/// The retained status body now (online).
pub(crate) fn online_status(unit: &str, pipeline: &Handle, mqtt: &MqttHandle) -> Vec<u8> {
    let source = pipeline.source_status();
    let counters = pipeline.counters();
    let snap = mqtt.snapshot();
    StatusPayload {
        state: UnitState::Online,
        unit,
        reason: None,
        version: env!("CARGO_PKG_VERSION"),
        time_ms: Some(unix_ms_now()),
        online_since_ms: mqtt.stats.online_since_ms(),
        source: Some(&source),
        counters: Some(&counters),
        mqtt: Some(&snap),
    }
    .to_vec()
}

/// Publishes the retained status every `every`, at once on every (re)connection, and when
/// the source's state changes.
pub(crate) async fn status(
    link: Arc<Link>,
    pipeline: Handle,
    mqtt: MqttHandle,
    topic: String,
    unit: String,
    every: Duration,
    mut stop: watch::Receiver<bool>,
) {
    let mut tick = tokio::time::interval(every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut epochs = link.epochs();
    let mut source = pipeline.watch_source();
    let mut last_state = source.borrow_and_update().state;
    loop {
        tokio::select! {
            _ = stopped(&mut stop) => break,
            _ = tick.tick() => {}
            r = epochs.changed() => if r.is_err() { break },
            r = source.changed() => {
                if r.is_err() {
                    break;
                }
                // fps updates once a second; only a state change is news.
                let now = source.borrow_and_update().state;
                if now == last_state {
                    continue;
                }
                last_state = now;
            }
        }
        let body = online_status(&unit, &pipeline, &mqtt);
        // Not connected: the next connection publishes a fresh one at once.
        let _ = link.publish(&topic, QoS::AtLeastOnce, true, body, Kind::Status, false);
    }
}
