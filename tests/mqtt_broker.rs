//! The MQTT output against a real Mosquitto broker (Debian's `mosquitto`, started here on a
//! free port on 127.0.0.1 with a config written to a temporary folder): the sample rate after
//! decimation, the retained status, the last will when the daemon is killed, a broker that is
//! down when the daemon starts, and the alarm sink across a broker restart.
//!
//! Every test needs `mosquitto` (and the TLS one `openssl`): without it a test fails when `CI`
//! is set and prints `SKIPPED: <test> needs mosquitto` otherwise (`.ci/run` installs both).

#![allow(clippy::unwrap_used)]

mod child;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use dispwatch::alarm::{Delivery, Level, Phase, Sink, Transition};
use dispwatch::config::Config;
use dispwatch::mqtt::MqttOutput;
use rumqttc::{AsyncClient, Event, Incoming, MqttOptions, QoS};
use tokio::sync::{mpsc, watch};

/// Bound for things that happen within milliseconds; never a timing assertion.
const PATIENCE: Duration = Duration::from_secs(20);

/// The broker executable, or returns from the test (see [`child::require_tool`]: a failure
/// under `CI`, a printed skip otherwise).
macro_rules! require_mosquitto {
    () => {
        match child::require_tool("mosquitto")
            .then(|| child::tool_path("mosquitto"))
            .flatten()
        {
            Some(p) => p,
            None => return,
        }
    };
}

/// One Mosquitto process; killed on drop.
struct Broker {
    exe: PathBuf,
    conf: PathBuf,
    port: u16,
    child: Option<Child>,
    _dir: tempfile::TempDir,
}

impl Broker {
    fn start(exe: PathBuf, port: u16) -> Self {
        Self::start_with(
            exe,
            port,
            &format!("listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n"),
        )
    }

    /// A broker with the given config; `port` is the one waited for.
    fn start_with(exe: PathBuf, port: u16, conf_text: &str) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let conf = dir.path().join("mosquitto.conf");
        std::fs::write(&conf, conf_text).unwrap();
        let mut b = Broker {
            exe,
            conf,
            port,
            child: None,
            _dir: dir,
        };
        b.restart();
        b
    }

    fn restart(&mut self) {
        assert!(self.child.is_none());
        let child = Command::new(&self.exe)
            .arg("-c")
            .arg(&self.conf)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        self.child = Some(child);
        let t0 = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            assert!(t0.elapsed() < PATIENCE, "mosquitto did not listen");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn stop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Broker {
    fn drop(&mut self) {
        self.stop();
    }
}

#[derive(Clone, Debug)]
struct Msg {
    topic: String,
    json: serde_json::Value,
    retain: bool,
    at: Instant,
}

/// A test subscriber that subscribes again after every (re)connection.
struct Subscriber {
    rx: mpsc::UnboundedReceiver<Msg>,
    subacks: watch::Receiver<u64>,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for Subscriber {
    fn drop(&mut self) {
        self.task.abort();
    }
}

async fn subscribe(port: u16, filter: &str) -> Subscriber {
    static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let mut o = MqttOptions::new(
        format!("test-sub-{}-{n}", std::process::id()),
        "127.0.0.1",
        port,
    );
    o.set_keep_alive(Duration::from_secs(5));
    let (client, mut el) = AsyncClient::new(o, 64);
    let (tx, rx) = mpsc::unbounded_channel();
    let (sa_tx, subacks) = watch::channel(0u64);
    let filter = filter.to_string();
    let task = tokio::spawn(async move {
        loop {
            match el.poll().await {
                Ok(Event::Incoming(Incoming::ConnAck(_))) => {
                    let _ = client.try_subscribe(filter.clone(), QoS::AtLeastOnce);
                }
                Ok(Event::Incoming(Incoming::SubAck(_))) => sa_tx.send_modify(|n| *n += 1),
                Ok(Event::Incoming(Incoming::Publish(p))) => {
                    let _ = tx.send(Msg {
                        topic: p.topic.clone(),
                        json: serde_json::from_slice(&p.payload).unwrap_or_default(),
                        retain: p.retain,
                        at: Instant::now(),
                    });
                }
                Ok(_) => {}
                Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
            }
        }
    });
    let mut s = Subscriber { rx, subacks, task };
    s.subscribed(1).await;
    s
}

impl Subscriber {
    /// Waits until the broker confirmed `n` subscriptions (one per connection).
    async fn subscribed(&mut self, n: u64) {
        tokio::time::timeout(PATIENCE, self.subacks.wait_for(|c| *c >= n))
            .await
            .expect("no SUBACK")
            .unwrap();
    }

    /// The next message satisfying `want`, within `limit`.
    async fn next_where(&mut self, limit: Duration, want: impl Fn(&Msg) -> bool) -> Option<Msg> {
        let deadline = tokio::time::Instant::now() + limit;
        loop {
            match tokio::time::timeout_at(deadline, self.rx.recv()).await {
                Ok(Some(m)) if want(&m) => return Some(m),
                Ok(Some(_)) => {}
                _ => return None,
            }
        }
    }
}

fn config(port: u16, mqtt_extra: &str) -> Config {
    let text = format!(
        r#"
unit = "pier-1"

[source]
kind = "synthetic"
width_px = 320
height_px = 240
fps = 30.0
pace = "realtime"

[[target]]
name = "north"
roi = [40, 40, 64, 64]

[[target]]
name = "south"
roi = [180, 120, 64, 64]

[server]
listen = "127.0.0.1:0"

[mqtt]
url = "mqtt://127.0.0.1:{port}"
topic_prefix = "site"
retry_initial_s = 0.1
retry_max_s = 0.5
{mqtt_extra}
"#
    );
    Config::parse(&text, "test").unwrap()
}

async fn wait_connected(out: &MqttOutput, want: bool) {
    let t0 = Instant::now();
    while out.handle().snapshot().connected != want {
        assert!(t0.elapsed() < PATIENCE, "connected never became {want}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn samples_arrive_at_the_decimated_rate_and_the_status_is_retained() {
    let exe = require_mosquitto!();
    let port = child::free_port().port();
    let _broker = Broker::start(exe, port);
    let mut samples = subscribe(port, "site/pier-1/+/sample").await;
    let cfg = config(port, "sample_rate_hz = 10.0\nstatus_interval_s = 1.0\n");
    let out = MqttOutput::start(cfg.mqtt.as_ref().unwrap(), &cfg.unit_name()).unwrap();
    let pipeline = dispwatch::pipeline::start(&cfg).unwrap();
    out.follow(pipeline.clone());

    // Count over 3 s of wall time once samples flow (30 frames/s decimated to 10 Hz).
    let first = samples
        .next_where(PATIENCE, |_| true)
        .await
        .expect("no sample arrived");
    assert!(first.topic.ends_with("/sample"), "{}", first.topic);
    let window = Duration::from_secs(3);
    let t0 = Instant::now();
    let mut by_target: std::collections::BTreeMap<String, Vec<f64>> = Default::default();
    while let Some(m) = samples
        .next_where(window.saturating_sub(t0.elapsed()), |_| true)
        .await
    {
        assert!(!m.retain, "samples are not retained");
        assert_eq!(m.json["unit"], "pier-1");
        let name = m.json["name"].as_str().unwrap().to_string();
        assert_eq!(m.topic, format!("site/pier-1/{name}/sample"));
        assert!(m.json["dx_px"].is_number() && m.json["status"].is_string());
        by_target
            .entry(name)
            .or_default()
            .push(m.json["source_time_s"].as_f64().unwrap());
    }
    assert_eq!(by_target.len(), 2, "{:?}", by_target.keys());
    for (name, times) in &by_target {
        eprintln!(
            "{name}: {} samples in {window:?} (10 Hz expected)",
            times.len()
        );
        // 30 expected; loose, because 2 cores are shared with other builds.
        assert!(
            (15..=40).contains(&times.len()),
            "{name}: {} samples in 3 s, expected about 30",
            times.len()
        );
        // On the source clock the decimation is exact: 0.1 s apart (the ring may drop frames
        // under load, which only widens a gap).
        for w in times.windows(2) {
            assert!(w[1] - w[0] >= 0.099, "{name}: samples {:?} too close", w);
        }
    }
    let snap = out.handle().snapshot();
    assert!(snap.connected);
    assert!(snap.published_samples >= 30, "{snap:?}");
    assert_eq!(snap.dropped_oldest, 0, "{snap:?}");

    // A late subscriber gets the retained status (online) and the retained latest samples.
    let mut status = subscribe(port, "site/pier-1/status").await;
    let s = status
        .next_where(PATIENCE, |_| true)
        .await
        .expect("no retained status");
    assert!(s.retain, "status is retained");
    assert_eq!(s.json["state"], "online");
    assert_eq!(s.json["unit"], "pier-1");
    assert_eq!(s.json["source"]["state"], "up");
    assert!(s.json["counters"]["produced"].as_u64().unwrap() > 0);
    let mut latest = subscribe(port, "site/pier-1/north/latest").await;
    let l = latest
        .next_where(PATIENCE, |_| true)
        .await
        .expect("no retained latest");
    assert!(l.retain);
    assert_eq!(l.json["name"], "north");

    // A clean shutdown sets the retained status offline itself.
    pipeline.shutdown(Duration::from_secs(5)).await;
    out.shutdown(Duration::from_secs(5)).await;
    let off = status
        .next_where(PATIENCE, |m| m.json["state"] == "offline")
        .await
        .expect("no offline status at shutdown");
    assert_eq!(off.json["reason"], "shutdown");
}

fn write_daemon_config(dir: &Path, port: u16) -> PathBuf {
    let p = dir.join("d.toml");
    let demo = dispwatch::config::DEMO_TOML.replace("127.0.0.1:8080", "127.0.0.1:0");
    let demo = demo.replace("# unit = \"pier3-east\"", "unit = \"cam-7\"");
    std::fs::write(
        &p,
        format!(
            "{demo}\n[mqtt]\nurl = \"mqtt://127.0.0.1:{port}\"\nkeepalive_s = 1\nretry_initial_s = 0.1\nretry_max_s = 0.5\nsample_rate_hz = 5.0\n"
        ),
    )
    .unwrap();
    p
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_down_broker_does_not_stop_the_daemon_and_the_last_will_fires_when_it_is_killed() {
    let exe = require_mosquitto!();
    let port = child::free_port().port();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_daemon_config(dir.path(), port);
    let mut child = Command::new(child::BIN)
        .args(["run", "--config"])
        .arg(&cfg)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // No broker yet: the daemon runs on, retrying.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    assert!(
        child.try_wait().unwrap().is_none(),
        "the daemon stopped without a broker"
    );
    let _broker = Broker::start(exe, port);
    let mut status = subscribe(port, "dispwatch/cam-7/status").await;
    status
        .next_where(PATIENCE, |m| m.json["state"] == "online")
        .await
        .expect("the daemon never came online after the broker started");
    let mut samples = subscribe(port, "dispwatch/cam-7/+/sample").await;
    samples
        .next_where(PATIENCE, |_| true)
        .await
        .expect("no sample from the daemon");

    child.kill().unwrap(); // SIGKILL: no chance to say goodbye
    let killed = Instant::now();
    let _ = child.wait();
    let will = status
        .next_where(Duration::from_secs(10), |m| m.json["state"] == "offline")
        .await
        .expect("no last will");
    let took = will.at.duration_since(killed);
    eprintln!("last will {took:?} after SIGKILL (keepalive 1 s)");
    // keepalive 1 s: the broker gives up after 1.5 keepalives at the latest (a closed socket
    // is noticed at once); 2 s of margin for a loaded machine.
    assert!(took < Duration::from_millis(3500), "the will took {took:?}");
    assert_eq!(will.json["reason"], "connection lost");
    assert_eq!(will.json["unit"], "cam-7");
    // It is retained: a dashboard that connects later learns the unit is offline.
    let mut late = subscribe(port, "dispwatch/cam-7/status").await;
    let r = late.next_where(PATIENCE, |_| true).await.unwrap();
    assert!(r.retain && r.json["state"] == "offline", "{r:?}");
}

fn transition(i: u32) -> Transition {
    Transition {
        target: "north".into(),
        rule: "abs-5mm".into(),
        kind: "abs".into(),
        level: Level::Alarm,
        phase: if i % 2 == 0 {
            Phase::Firing
        } else {
            Phase::Resolved
        },
        value: 5.0 + f64::from(i),
        threshold: 5.0,
        unit: "mm".into(),
        since_ms: 1_700_000_000_000,
        at_ms: 1_700_000_000_000 + i64::from(i),
        fingerprint: "pier-1/north/abs-5mm/alarm".into(),
        idempotency_key: format!("key-{i}"),
        unit_name: "pier-1".into(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_sink_delivers_on_puback_retries_while_down_and_loses_nothing_across_a_restart() {
    let exe = require_mosquitto!();
    let port = child::free_port().port();
    let mut broker = Broker::start(exe, port);
    let mut alarms = subscribe(port, "site/pier-1/+/alarm").await;
    let cfg = config(port, "ack_timeout_s = 2.0\n");
    let out = MqttOutput::start(cfg.mqtt.as_ref().unwrap(), "pier-1").unwrap();
    let sink = out.sink();
    assert_eq!(sink.id(), "mqtt");
    wait_connected(&out, true).await;

    assert_eq!(sink.deliver(&[transition(0)]).await, Delivery::Delivered);
    let m = alarms.next_where(PATIENCE, |_| true).await.unwrap();
    assert_eq!(m.topic, "site/pier-1/north/alarm");
    assert_eq!(m.json["idempotency_key"], "key-0");
    assert_eq!(m.json["fingerprint"], "pier-1/north/abs-5mm/alarm");
    assert!(out.handle().snapshot().acked >= 1);

    broker.stop();
    wait_connected(&out, false).await;
    let batch = [transition(1), transition(2), transition(3)];
    match sink.deliver(&batch).await {
        Delivery::Retry(reason) => assert!(reason.contains("not connected"), "{reason}"),
        other => panic!("expected Retry with the broker down, got {other:?}"),
    }

    // What the outbox does: retry until delivered. The broker comes back meanwhile.
    broker.restart();
    alarms.subscribed(2).await;
    let t0 = Instant::now();
    let mut attempts = 0;
    loop {
        attempts += 1;
        match sink.deliver(&batch).await {
            Delivery::Delivered => break,
            Delivery::Retry(_) => {
                assert!(t0.elapsed() < PATIENCE, "never delivered after the restart");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            other => panic!("{other:?}"),
        }
    }
    assert!(attempts >= 1);
    let mut seen = BTreeSet::new();
    while seen.len() < 3 {
        let m = alarms
            .next_where(PATIENCE, |_| true)
            .await
            .unwrap_or_else(|| panic!("only {seen:?} arrived"));
        seen.insert(m.json["idempotency_key"].as_str().unwrap().to_string());
    }
    assert_eq!(
        seen,
        ["key-1", "key-2", "key-3"]
            .map(String::from)
            .into_iter()
            .collect()
    );
    let snap = out.handle().snapshot();
    assert!(snap.reconnects >= 1, "{snap:?}");
    assert!(snap.connection_errors >= 1, "{snap:?}");
    out.shutdown(Duration::from_secs(5)).await;
}

/// Runs `openssl` with `args` in `dir`; false when it fails.
fn openssl(dir: &Path, args: &[&str]) -> bool {
    Command::new("openssl")
        .args(args)
        .current_dir(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// A test CA and a server certificate for `localhost` (openssl CLI), or `None`.
fn make_certs(dir: &Path) -> Option<()> {
    let ec = [
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
    ];
    let ca = [
        &["req", "-x509"][..],
        &ec,
        &["-keyout", "ca.key", "-out", "ca.pem"],
    ]
    .concat();
    let ca = [&ca[..], &["-days", "2", "-subj", "/CN=dispwatch-test-ca"]].concat();
    let csr = [
        &["req"][..],
        &ec,
        &["-keyout", "server.key", "-out", "server.csr"],
    ]
    .concat();
    let csr = [&csr[..], &["-subj", "/CN=localhost"]].concat();
    std::fs::write(
        dir.join("ext.cnf"),
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth\n",
    )
    .ok()?;
    let sign = [
        "x509",
        "-req",
        "-in",
        "server.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-out",
        "server.pem",
        "-days",
        "2",
        "-extfile",
        "ext.cnf",
    ];
    if !(openssl(dir, &ca) && openssl(dir, &csr) && openssl(dir, &sign)) {
        return None;
    }
    // Mosquitto started as root drops to its own user before it reads the key files.
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o755)).ok()?;
    for f in ["ca.pem", "server.pem", "server.key"] {
        std::fs::set_permissions(dir.join(f), std::fs::Permissions::from_mode(0o644)).ok()?;
    }
    Some(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn alarms_go_over_tls_with_rustls_on_ring() {
    let exe = require_mosquitto!();
    if !child::require_tool("openssl") {
        return;
    }
    let certs = tempfile::tempdir().unwrap();
    assert!(
        make_certs(certs.path()).is_some(),
        "openssl is installed but could not make the test certificates"
    );
    let (plain, tls) = (child::free_port().port(), child::free_port().port());
    let d = certs.path().display();
    let conf = format!(
        "allow_anonymous true\npersistence false\nlistener {plain} 127.0.0.1\n\
         listener {tls} 127.0.0.1\ncafile {d}/ca.pem\ncertfile {d}/server.pem\nkeyfile {d}/server.key\n"
    );
    let _broker = Broker::start_with(exe, tls, &conf);
    let mut alarms = subscribe(plain, "site/pier-1/+/alarm").await;
    let cfg = config(tls, "ack_timeout_s = 5.0\n");
    let mut section = cfg.mqtt.clone().unwrap();
    section.url = format!("mqtts://localhost:{tls}");
    section.ca_file = Some(certs.path().join("ca.pem"));
    section.check().unwrap();
    let out = MqttOutput::start(&section, "pier-1").unwrap();
    wait_connected(&out, true).await;
    assert_eq!(
        out.sink().deliver(&[transition(7)]).await,
        Delivery::Delivered
    );
    let m = alarms.next_where(PATIENCE, |_| true).await.unwrap();
    assert_eq!(m.json["idempotency_key"], "key-7");
    out.shutdown(Duration::from_secs(5)).await;

    // A broker whose certificate the CA did not sign is refused, and deliveries retry.
    let other = tempfile::tempdir().unwrap();
    assert!(make_certs(other.path()).is_some());
    section.ca_file = Some(other.path().join("ca.pem"));
    let out = MqttOutput::start(&section, "pier-1").unwrap();
    let t0 = Instant::now();
    while out.handle().snapshot().connection_errors == 0 {
        assert!(t0.elapsed() < PATIENCE, "no TLS failure reported");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let snap = out.handle().snapshot();
    assert!(!snap.connected);
    let err = snap.last_error.unwrap_or_default();
    assert!(err.to_lowercase().contains("cert"), "{err}");
    assert!(matches!(
        out.sink().deliver(&[transition(8)]).await,
        Delivery::Retry(_)
    ));
    out.shutdown(Duration::from_secs(2)).await;
}
