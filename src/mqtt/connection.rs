//! The broker connection: rumqttc's event loop driven in its own task, reconnected with
//! capped exponential backoff, and the bookkeeping that turns PUBACKs into answers for the
//! publishes that wait for them.
//!
//! Every connection attempt gets a fresh `AsyncClient` + `EventLoop` (clean session). When a
//! connection ends, whatever was queued in it dies with it: each waiting publish is told
//! `Err(reason)` and retried by its owner (the alarm outbox through [`super::MqttSink`]), and
//! nothing stale is sent on the next connection (that would shift the acknowledgements).
//!
//! Acknowledgements: rumqttc assigns packet ids inside the event loop and reports them as
//! `Outgoing::Publish(pkid)`, in the order the requests were handed over, then
//! `Incoming::PubAck(pkid)` when the broker acknowledges. [`Link::publish`] hands a request
//! over and records its waiter in the same critical section, so the n-th recorded waiter is
//! the n-th `Outgoing::Publish` of that connection.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use rumqttc::{AsyncClient, Event, Incoming, MqttOptions, Outgoing, QoS};
use tokio::sync::{oneshot, watch};

use super::stats::{Kind, MqttStats};
use crate::capture::backoff::Backoff;

/// Requests rumqttc buffers between the client handle and its event loop. Beyond this,
/// publishes are refused with [`Refused::Full`] and stay in their owner's queue.
pub(crate) const REQUEST_CAPACITY: usize = 256;

/// What a publish that waits for the broker learns: `Ok` on PUBACK (QoS 1) or once written
/// (QoS 0), `Err(reason)` when the connection ended first.
pub(crate) type AckResult = Result<(), String>;

/// Why [`Link::publish`] did not take a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Refused {
    /// No connection to the broker right now.
    NotConnected,
    /// The connection's request buffer is full (the broker or the network is slow).
    Full,
}

struct Entry {
    kind: Kind,
    ack: Option<oneshot::Sender<AckResult>>,
}

/// The current connection: its client and, in order, one entry per request handed to it and
/// not yet reported written by the event loop.
struct Live {
    client: AsyncClient,
    sent: VecDeque<Entry>,
}

/// Shared between the driver task and every publisher.
pub(crate) struct Link {
    live: Mutex<Option<Live>>,
    pub(crate) stats: Arc<MqttStats>,
    /// Bumped on every CONNACK: publishers waiting for a connection watch it.
    epochs: watch::Sender<u64>,
    /// Set at shutdown: the driver stops reconnecting.
    closing: watch::Sender<bool>,
}

fn lock(m: &Mutex<Option<Live>>) -> MutexGuard<'_, Option<Live>> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

pub(crate) fn unix_ms_now() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

impl Link {
    pub(crate) fn new(stats: Arc<MqttStats>) -> Self {
        Self {
            live: Mutex::new(None),
            stats,
            epochs: watch::channel(0).0,
            closing: watch::channel(false).0,
        }
    }

    /// Hands one publish to the current connection without waiting. With `want_ack`, the
    /// receiver answers once the broker acknowledged it (QoS 1) or it was written (QoS 0).
    pub(crate) fn publish(
        &self,
        topic: &str,
        qos: QoS,
        retain: bool,
        payload: Vec<u8>,
        kind: Kind,
        want_ack: bool,
    ) -> Result<Option<oneshot::Receiver<AckResult>>, Refused> {
        let mut guard = lock(&self.live);
        let Some(live) = guard.as_mut() else {
            return Err(Refused::NotConnected);
        };
        // The only refusals are a full buffer and an invalid topic (ours are checked).
        if live
            .client
            .try_publish(topic, qos, retain, payload)
            .is_err()
        {
            return Err(Refused::Full);
        }
        let (tx, rx) = if want_ack {
            let (tx, rx) = oneshot::channel();
            (Some(tx), Some(rx))
        } else {
            (None, None)
        };
        live.sent.push_back(Entry { kind, ack: tx });
        Ok(rx)
    }

    pub(crate) fn is_connected(&self) -> bool {
        lock(&self.live).is_some()
    }

    /// Changes on every new connection.
    pub(crate) fn epochs(&self) -> watch::Receiver<u64> {
        self.epochs.subscribe()
    }

    /// Stops reconnecting; the current connection stays until [`Link::disconnect`].
    pub(crate) fn close(&self) {
        self.closing.send_replace(true);
    }

    fn closing(&self) -> bool {
        *self.closing.borrow()
    }

    /// Sends DISCONNECT on the current connection (the broker then does not send the will).
    pub(crate) fn disconnect(&self) {
        if let Some(live) = lock(&self.live).as_ref() {
            let _ = live.client.try_disconnect();
        }
    }

    fn install(&self, client: AsyncClient) {
        *lock(&self.live) = Some(Live {
            client,
            sent: VecDeque::new(),
        });
        self.epochs.send_modify(|e| *e = e.wrapping_add(1));
    }

    /// The event loop wrote the next publish handed over; returns its waiter, if any.
    fn written(&self) -> Option<Entry> {
        lock(&self.live).as_mut().and_then(|l| l.sent.pop_front())
    }

    /// The connection ended: every waiter of it fails with `reason`.
    fn lost(&self, inflight: &mut HashMap<u16, oneshot::Sender<AckResult>>, reason: &str) {
        if let Some(live) = lock(&self.live).take() {
            for e in live.sent {
                if let Some(tx) = e.ack {
                    let _ = tx.send(Err(format!("not sent: {reason}")));
                }
            }
        }
        for (_, tx) in inflight.drain() {
            let _ = tx.send(Err(format!("connection lost before PUBACK: {reason}")));
        }
    }
}

/// How to (re)connect.
pub(crate) struct Connector {
    /// Options for an attempt starting at the given time (ms); the last will carries it.
    pub options: Box<dyn Fn(i64) -> MqttOptions + Send>,
    pub connect_timeout_s: u64,
    pub retry_initial: Duration,
    pub retry_max: Duration,
    /// For logs.
    pub broker: String,
}

/// Runs connections until [`Link::close`] and a clean disconnect (or the task is aborted).
pub(crate) async fn drive(link: Arc<Link>, connector: Connector) {
    let mut backoff = Backoff::new(connector.retry_initial, connector.retry_max);
    let mut first = true;
    let mut closing = link.closing.subscribe();
    let broker = connector.broker.as_str();
    loop {
        if link.closing() {
            break;
        }
        let started_ms = unix_ms_now();
        let (client, mut eventloop) =
            AsyncClient::new((connector.options)(started_ms), REQUEST_CAPACITY);
        eventloop
            .network_options
            .set_connection_timeout(connector.connect_timeout_s);
        let mut client = Some(client);
        let mut inflight: HashMap<u16, oneshot::Sender<AckResult>> = HashMap::new();
        // `None`: a clean disconnect we asked for; `Some(error)` otherwise.
        let ended: Option<String> = loop {
            match eventloop.poll().await {
                Ok(Event::Incoming(Incoming::ConnAck(_))) => {
                    backoff.success();
                    link.stats.connected(first, unix_ms_now());
                    if first {
                        tracing::info!(%broker, "MQTT connected");
                    } else {
                        tracing::info!(%broker, "MQTT reconnected");
                    }
                    first = false;
                    if let Some(c) = client.take() {
                        link.install(c);
                    }
                }
                Ok(Event::Outgoing(Outgoing::Publish(pkid))) => {
                    if let Some(entry) = link.written() {
                        link.stats.published(entry.kind);
                        if let Some(tx) = entry.ack {
                            if pkid == 0 {
                                let _ = tx.send(Ok(()));
                            } else {
                                inflight.insert(pkid, tx);
                            }
                        }
                    }
                }
                Ok(Event::Incoming(Incoming::PubAck(ack))) => {
                    link.stats.acked();
                    if let Some(tx) = inflight.remove(&ack.pkid) {
                        let _ = tx.send(Ok(()));
                    }
                }
                Ok(Event::Outgoing(Outgoing::Disconnect)) => break None,
                Ok(_) => {}
                Err(e) => break Some(e.to_string()),
            }
        };
        match &ended {
            None => {
                link.lost(&mut inflight, "disconnected");
                link.stats.disconnected();
                tracing::info!(%broker, "MQTT disconnected");
                break;
            }
            Some(error) => {
                link.lost(&mut inflight, error);
                link.stats.failed(error.clone());
            }
        }
        if link.closing() {
            break;
        }
        let wait = backoff.failure();
        tracing::warn!(%broker, error = ended.as_deref().unwrap_or(""),
            retry_in_s = wait.as_secs_f64(), failures = backoff.failures(),
            "MQTT connection failed; retrying");
        tokio::select! {
            _ = tokio::time::sleep(wait) => {}
            _ = closing.wait_for(|c| *c) => break,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn without_a_connection_publishes_are_refused_not_queued() {
        let link = Link::new(Arc::new(MqttStats::default()));
        let r = link.publish("a/b", QoS::AtLeastOnce, false, vec![1], Kind::Alarm, true);
        assert_eq!(r.unwrap_err(), Refused::NotConnected);
        assert!(!link.is_connected());
    }

    #[tokio::test]
    async fn waiters_of_a_lost_connection_fail_with_the_reason_in_order() {
        let link = Link::new(Arc::new(MqttStats::default()));
        let (client, _eventloop) = AsyncClient::new(MqttOptions::new("t", "127.0.0.1", 1), 8);
        link.install(client);
        let first = link
            .publish("a/b", QoS::AtLeastOnce, false, vec![1], Kind::Alarm, true)
            .unwrap()
            .unwrap();
        let second = link
            .publish("a/b", QoS::AtLeastOnce, false, vec![2], Kind::Alarm, true)
            .unwrap()
            .unwrap();
        // The event loop wrote the first (packet id 1); the second is still queued.
        let mut inflight = HashMap::new();
        let e = link.written().unwrap();
        inflight.insert(1, e.ack.unwrap());
        link.lost(&mut inflight, "broker gone");
        let a = first.await.unwrap().unwrap_err();
        let b = second.await.unwrap().unwrap_err();
        assert!(
            a.contains("before PUBACK") && a.contains("broker gone"),
            "{a}"
        );
        assert!(b.contains("not sent") && b.contains("broker gone"), "{b}");
        assert!(!link.is_connected());
    }

    #[tokio::test]
    async fn a_full_request_buffer_refuses_without_recording_a_waiter() {
        let link = Link::new(Arc::new(MqttStats::default()));
        let (client, _eventloop) = AsyncClient::new(MqttOptions::new("t", "127.0.0.1", 1), 1);
        link.install(client);
        assert!(link
            .publish("a", QoS::AtMostOnce, false, vec![], Kind::Sample, false)
            .is_ok());
        let r = link.publish("a", QoS::AtMostOnce, false, vec![], Kind::Sample, true);
        assert_eq!(r.unwrap_err(), Refused::Full);
        assert!(link.written().is_some());
        assert!(
            link.written().is_none(),
            "only the accepted publish was recorded"
        );
    }
}
