//! Webhook delivery against a real HTTP receiver on 127.0.0.1:0 that answers 200, 500, 400
//! or hangs: retries with backoff, 4xx not retried, timeouts retried, a dead receiver does
//! not delay another, a receiver down for a while gets everything afterwards, grouping, and
//! HMAC signatures that verify with the documented recipe.

#![allow(clippy::unwrap_used)]

mod receiver;

use std::sync::atomic::Ordering::Relaxed;
use std::sync::Arc;
use std::time::Duration;

use dispwatch::alarm::config::WebhookConfig;
use dispwatch::alarm::delivery::{self, DeliveryOptions, SinkStats};
use dispwatch::alarm::outbox::Outbox;
use dispwatch::alarm::webhook::WebhookSink;
use dispwatch::alarm::{Level, Phase, Sink, Transition};
use dispwatch::config::Secret;
use hmac::{Hmac, Mac};
use receiver::{Receiver, HANG};
use sha2::Sha256;
use tokio::sync::{watch, Notify};

const PATIENCE: Duration = Duration::from_secs(20);

fn transition(key: &str, phase: Phase) -> Transition {
    Transition {
        target: "span-1".into(),
        rule: "deflection".into(),
        kind: "abs".into(),
        level: Level::Alarm,
        phase,
        value: 5.5,
        threshold: 5.0,
        unit: "mm".into(),
        since_ms: 1_700_000_000_000,
        at_ms: 1_700_000_001_000,
        fingerprint: "0123456789abcdef".into(),
        idempotency_key: key.into(),
        unit_name: "test-unit".into(),
    }
}

/// One webhook sink with its own delivery task over a shared outbox.
struct Queue {
    id: String,
    stats: Arc<SinkStats>,
    wake: Arc<Notify>,
}

struct Harness {
    outbox: Arc<Outbox>,
    queues: Vec<Queue>,
    stop: watch::Sender<bool>,
    _dir: tempfile::TempDir,
}

fn hook(
    name: &str,
    url: String,
    timeout_s: f64,
    secret: Option<&str>,
    group_s: f64,
) -> WebhookConfig {
    WebhookConfig {
        name: name.into(),
        url,
        timeout_s,
        secret: secret.map(Secret::new),
        secret_file: None,
        group_window_s: group_s,
    }
}

impl Harness {
    fn start(hooks: &[WebhookConfig], initial_ms: u64, max_ms: u64) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let outbox = Arc::new(Outbox::open(dir.path(), 100));
        let (stop, _) = watch::channel(false);
        let mut queues = Vec::new();
        for h in hooks {
            let sink: Arc<dyn Sink> = Arc::new(WebhookSink::new(h).unwrap());
            let q = Queue {
                id: sink.id().to_string(),
                stats: Arc::default(),
                wake: Arc::default(),
            };
            tokio::spawn(delivery::run(
                sink,
                outbox.clone(),
                q.wake.clone(),
                DeliveryOptions {
                    retry_initial: Duration::from_millis(initial_ms),
                    retry_max: Duration::from_millis(max_ms),
                    group_window: Duration::from_secs_f64(h.group_window_s),
                },
                q.stats.clone(),
                stop.subscribe(),
            ));
            queues.push(q);
        }
        Self {
            outbox,
            queues,
            stop,
            _dir: dir,
        }
    }

    fn push(&self, t: &Transition) {
        let ids: Vec<&str> = self.queues.iter().map(|q| q.id.as_str()).collect();
        self.outbox.push(&ids, t).unwrap();
        self.queues.iter().for_each(|q| q.wake.notify_one());
    }

    async fn wait_empty(&self, q: usize) -> bool {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < PATIENCE {
            if self.outbox.len(&self.queues[q].id) == 0 {
                return true;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        false
    }
}

/// Polls `cond` every 10 ms for up to 5 s (counters trail the outbox by a few instructions).
async fn eventually(cond: impl Fn() -> bool) -> bool {
    for _ in 0..500 {
        if cond() {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    cond()
}

impl Drop for Harness {
    fn drop(&mut self) {
        self.stop.send_replace(true);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn server_errors_are_retried_with_growing_delays_until_delivered() {
    let rx = Receiver::start(500).await;
    let h = Harness::start(&[hook("a", rx.url(), 2.0, None, 0.0)], 40, 1000);
    h.push(&transition("k1", Phase::Firing));
    assert!(rx.wait_for(PATIENCE, |g| g.len() >= 5).await);
    rx.set(200);
    assert!(
        h.wait_empty(0).await,
        "delivered after the receiver recovered"
    );
    let got = rx.got();
    let gaps: Vec<Duration> = got.windows(2).map(|w| w[1].at - w[0].at).collect();
    // Nominal 40, 80, 160, 320 ms with jitter in [d/2, d]: each at least half its nominal,
    // and the later gaps longer than the first (loose: scheduling noise on a busy machine).
    for (i, g) in gaps.iter().take(4).enumerate() {
        assert!(
            *g >= Duration::from_millis(20 << i),
            "gap {i}: {g:?} in {gaps:?}"
        );
    }
    assert!(gaps[3] > gaps[0], "{gaps:?}");
    assert_eq!(rx.accepted().len(), 1, "delivered exactly once");
    assert!(got
        .iter()
        .all(|g| g.header("idempotency-key").as_deref() == Some("k1")));
    let s = &h.queues[0].stats;
    // The counter follows the outbox removal that wait_empty saw.
    assert!(eventually(|| s.delivered.load(Relaxed) == 1).await);
    assert!(s.retries.load(Relaxed) >= 4);
    assert_eq!(s.consecutive_failures.load(Relaxed), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn client_errors_are_not_retried() {
    let rx = Receiver::start(400).await;
    let h = Harness::start(&[hook("a", rx.url(), 2.0, None, 0.0)], 20, 100);
    h.push(&transition("k1", Phase::Firing));
    h.push(&transition("k2", Phase::Resolved));
    assert!(h.wait_empty(0).await);
    // Well past several retry delays: still one request per transition.
    tokio::time::sleep(Duration::from_millis(400)).await;
    assert_eq!(rx.got().len(), 2);
    let s = &h.queues[0].stats;
    assert!(eventually(|| s.rejected.load(Relaxed) == 2).await);
    assert_eq!((s.rejected.load(Relaxed), s.retries.load(Relaxed)), (2, 0));
    assert!(s
        .last_error
        .lock()
        .unwrap()
        .as_deref()
        .unwrap()
        .contains("400"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hanging_receiver_times_out_and_is_retried() {
    let rx = Receiver::start(HANG).await;
    let h = Harness::start(&[hook("a", rx.url(), 0.3, None, 0.0)], 50, 200);
    h.push(&transition("k1", Phase::Firing));
    assert!(
        rx.wait_for(PATIENCE, |g| g.len() >= 2).await,
        "retried after the timeout"
    );
    let got = rx.got();
    assert!(
        got[1].at - got[0].at >= Duration::from_millis(300),
        "waited the timeout"
    );
    assert!(h.queues[0]
        .stats
        .last_error
        .lock()
        .unwrap()
        .as_deref()
        .unwrap()
        .contains("timed out"));
    rx.set(200);
    assert!(h.wait_empty(0).await);
    assert_eq!(rx.accepted().len(), 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dead_receiver_does_not_delay_another() {
    let dead = Receiver::start(HANG).await;
    let live = Receiver::start(200).await;
    let h = Harness::start(
        &[
            hook("dead", dead.url(), 5.0, None, 0.0),
            hook("live", live.url(), 5.0, None, 0.0),
        ],
        50,
        1000,
    );
    let t0 = std::time::Instant::now();
    for i in 0..5 {
        h.push(&transition(&format!("k{i}"), Phase::Firing));
    }
    assert!(h.wait_empty(1).await);
    assert!(
        t0.elapsed() < Duration::from_secs(4),
        "not held up by the 5 s timeout"
    );
    let keys: Vec<String> = live
        .accepted()
        .iter()
        .map(|g| g.json()["idempotency_key"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(keys, ["k0", "k1", "k2", "k3", "k4"], "in order");
    assert_eq!(
        h.outbox.len(&h.queues[0].id),
        5,
        "the dead one keeps its queue"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_receiver_down_for_a_while_gets_every_transition_afterwards() {
    let rx = Receiver::start(500).await;
    let h = Harness::start(&[hook("a", rx.url(), 1.0, None, 0.0)], 30, 150);
    for i in 0..6 {
        let phase = if i % 2 == 0 {
            Phase::Firing
        } else {
            Phase::Resolved
        };
        h.push(&transition(&format!("k{i}"), phase));
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(rx.wait_for(PATIENCE, |g| g.len() >= 4).await);
    assert_eq!(h.outbox.len(&h.queues[0].id), 6);
    rx.set(200);
    assert!(h.wait_empty(0).await);
    let keys: Vec<String> = rx
        .accepted()
        .iter()
        .map(|g| g.json()["idempotency_key"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(
        keys,
        ["k0", "k1", "k2", "k3", "k4", "k5"],
        "each once, in order"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn signatures_verify_with_the_documented_recipe() {
    let rx = Receiver::start(200).await;
    let h = Harness::start(&[hook("a", rx.url(), 2.0, Some("topsecret"), 0.0)], 50, 100);
    h.push(&transition("k1", Phase::Firing));
    assert!(h.wait_empty(0).await);
    let g = &rx.got()[0];
    // The receiver's side: HMAC-SHA256(secret, timestamp + "." + raw body), hex, "sha256=".
    let ts = g.header("x-dispwatch-timestamp").unwrap();
    let sig = g.header("x-dispwatch-signature").unwrap();
    let mut mac = Hmac::<Sha256>::new_from_slice(b"topsecret").unwrap();
    mac.update(ts.as_bytes());
    mac.update(b".");
    mac.update(&g.body);
    let hex: String = mac
        .finalize()
        .into_bytes()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    assert_eq!(sig, format!("sha256={hex}"));
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs();
    assert!(now.abs_diff(ts.parse::<u64>().unwrap()) < 60);
    // A wrong secret does not verify.
    let mut bad = Hmac::<Sha256>::new_from_slice(b"wrong").unwrap();
    bad.update(ts.as_bytes());
    bad.update(b".");
    bad.update(&g.body);
    assert!(bad
        .verify_slice(sig.trim_start_matches("sha256=").as_bytes())
        .is_err());
    let body = g.json();
    assert_eq!(body["idempotency_key"], "k1");
    assert_eq!(body["fingerprint"], "0123456789abcdef");
    assert_eq!(body["phase"], "firing");
    assert_eq!(
        g.header("content-type").as_deref(),
        Some("application/json")
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn transitions_within_the_group_window_go_in_one_post() {
    let rx = Receiver::start(200).await;
    let h = Harness::start(&[hook("a", rx.url(), 2.0, None, 0.3)], 50, 100);
    for i in 0..3 {
        h.push(&transition(&format!("k{i}"), Phase::Firing));
    }
    assert!(h.wait_empty(0).await);
    let got = rx.got();
    assert_eq!(got.len(), 1, "one POST");
    let body = got[0].json();
    assert_eq!(body["count"], 3);
    assert_eq!(body["unit_name"], "test-unit");
    assert_eq!(body["transitions"][2]["idempotency_key"], "k2");
    assert!(got[0]
        .header("idempotency-key")
        .unwrap()
        .starts_with("group-"));
}
