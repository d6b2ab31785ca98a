//! [`MqttSink`]: alarm transitions to `<prefix>/<unit>/<target>/alarm` with QoS 1, delivered
//! only once the broker acknowledged them (PUBACK).
//!
//! Retries, backoff and persistence are the alarm outbox's: this sink answers each attempt
//! with `Delivered` (every transition of the batch acknowledged), `Retry(reason)` (no
//! connection, connection lost before the PUBACK, no PUBACK in time) or `Rejected` (a
//! transition that cannot be serialised). Delivery is at least once: a retried batch may
//! reach subscribers twice; they drop duplicates by `idempotency_key`.

use std::sync::Arc;
use std::time::Duration;

use rumqttc::QoS;

use super::connection::{Link, Refused};
use super::stats::Kind;
use super::topics::Topics;
use crate::alarm::sink::DeliveryFuture;
use crate::alarm::{Delivery, Sink, Transition};

/// Pause before offering a transition again to a full connection buffer.
const FULL_RETRY: Duration = Duration::from_millis(10);

/// The MQTT delivery channel of the alarm outbox (id `mqtt`); cheap to clone.
#[derive(Clone)]
pub struct MqttSink {
    pub(crate) link: Arc<Link>,
    pub(crate) topics: Topics,
    pub(crate) ack_timeout: Duration,
}

impl std::fmt::Debug for MqttSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MqttSink")
            .field("topics", &self.topics)
            .field("ack_timeout", &self.ack_timeout)
            .finish_non_exhaustive()
    }
}

impl MqttSink {
    fn not_connected(&self) -> Delivery {
        let why = self
            .link
            .stats
            .last_error()
            .unwrap_or_else(|| "not connected yet".into());
        Delivery::Retry(format!("MQTT broker not connected: {why}"))
    }

    async fn deliver_all(&self, batch: &[Transition]) -> Delivery {
        let deadline = tokio::time::Instant::now() + self.ack_timeout;
        let mut acks = Vec::with_capacity(batch.len());
        for t in batch {
            let payload = match serde_json::to_vec(t) {
                Ok(p) => p,
                Err(e) => return Delivery::Rejected(format!("cannot serialise transition: {e}")),
            };
            let topic = self.topics.alarm(&t.target);
            loop {
                match self.link.publish(
                    &topic,
                    QoS::AtLeastOnce,
                    false,
                    payload.clone(),
                    Kind::Alarm,
                    true,
                ) {
                    Ok(Some(rx)) => {
                        acks.push(rx);
                        break;
                    }
                    Ok(None) => break,
                    Err(Refused::NotConnected) => return self.not_connected(),
                    Err(Refused::Full) => {
                        if tokio::time::Instant::now() >= deadline {
                            return Delivery::Retry(
                                "MQTT connection buffer stayed full (broker slow)".into(),
                            );
                        }
                        tokio::time::sleep(FULL_RETRY).await;
                    }
                }
            }
        }
        for rx in acks {
            match tokio::time::timeout_at(deadline, rx).await {
                Ok(Ok(Ok(()))) => {}
                Ok(Ok(Err(reason))) => return Delivery::Retry(reason),
                Ok(Err(_)) => {
                    return Delivery::Retry("MQTT connection closed before PUBACK".into())
                }
                Err(_) => {
                    return Delivery::Retry(format!(
                        "no PUBACK within {:.1} s",
                        self.ack_timeout.as_secs_f64()
                    ))
                }
            }
        }
        Delivery::Delivered
    }
}

impl Sink for MqttSink {
    fn id(&self) -> &str {
        "mqtt"
    }

    fn deliver<'a>(&'a self, batch: &'a [Transition]) -> DeliveryFuture<'a> {
        Box::pin(self.deliver_all(batch))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mqtt::stats::MqttStats;

    #[tokio::test]
    async fn no_connection_means_retry_with_the_last_error() {
        let stats = Arc::new(MqttStats::default());
        stats.failed("connection refused".into());
        let sink = MqttSink {
            link: Arc::new(Link::new(stats)),
            topics: Topics::new("dispwatch", "u"),
            ack_timeout: Duration::from_secs(1),
        };
        assert_eq!(sink.id(), "mqtt");
        let t = crate::alarm::Transition {
            target: "a".into(),
            rule: "r".into(),
            kind: "abs".into(),
            level: crate::alarm::Level::Warning,
            phase: crate::alarm::Phase::Firing,
            value: 1.0,
            threshold: 0.5,
            unit: "mm".into(),
            since_ms: 0,
            at_ms: 1,
            fingerprint: "f".into(),
            idempotency_key: "k".into(),
            unit_name: "u".into(),
        };
        match sink.deliver(&[t]).await {
            Delivery::Retry(r) => assert!(r.contains("connection refused"), "{r}"),
            other => panic!("{other:?}"),
        }
        assert_eq!(sink.deliver(&[]).await, Delivery::Delivered);
    }
}
