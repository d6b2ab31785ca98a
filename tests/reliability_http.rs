//! HTTP hardening over real sockets on 127.0.0.1:0 (issue #8): oversized bodies get 413,
//! clients that trickle headers (or send nothing) are disconnected and cannot hold the
//! connection slots, malformed query parameters get 400 naming the parameter, and 200 stream
//! clients with one that never reads: the others miss nothing, the stalled one is dropped.
//!
//! Wrong and missing tokens (401 on REST and WebSocket) and the connection and stream-client
//! caps are covered in `tests/api_socket.rs`.

#![allow(clippy::unwrap_used)]

mod api_server;
mod config_toml;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use api_server::ApiServer;
use config_toml::ConfigToml;
use dispwatch::api::ApiState;
use dispwatch::config::Config;
use dispwatch::pipeline::{self, Handle};
use futures_util::StreamExt;
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpSocket, TcpStream};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::{Error as WsError, Message};

/// Generous bound for things that happen within a second or two; never a timing assertion.
const PATIENCE: Duration = Duration::from_secs(30);

/// The scene of these tests; callers add `[server]` keys and parse it with [`parse`].
fn scene(fps: f64) -> ConfigToml {
    ConfigToml::synthetic(160, 120)
        .realtime(fps)
        .target("a", [20, 20, 40, 40])
        .target("b", [90, 50, 40, 40])
        .set("pipeline", "broadcast_capacity", 256)
}

fn parse(c: ConfigToml) -> Config {
    Config::parse(&c.text(), "test").unwrap()
}

struct Server {
    addr: SocketAddr,
    handle: Handle,
    api: ApiServer,
}

async fn start(cfg: &Config) -> Server {
    let handle = pipeline::start(cfg).unwrap();
    let state = ApiState::new(
        handle.clone(),
        &cfg.server,
        cfg.server.load_token().unwrap(),
    );
    let api = ApiServer::start(state).await;
    Server {
        addr: api.addr,
        handle,
        api,
    }
}

impl Server {
    async fn stop(self) {
        self.api.stop(PATIENCE).await;
        self.handle.shutdown(PATIENCE).await;
    }
}

/// Sends `raw` on a fresh connection and reads the answer to the end: (status, body).
async fn raw_request(addr: SocketAddr, raw: &[u8]) -> (u16, String) {
    let mut s = TcpStream::connect(addr).await.unwrap();
    // The server may answer and close before reading everything we send.
    let _ = s.write_all(raw).await;
    let mut out = Vec::new();
    let _ = tokio::time::timeout(PATIENCE, s.read_to_end(&mut out)).await;
    let text = String::from_utf8_lossy(&out).to_string();
    let code = text
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map(|b| b.1.to_string())
        .unwrap_or_default();
    (code, body)
}

async fn get(addr: SocketAddr, path: &str) -> (u16, Value) {
    let req = format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n");
    let (code, body) = raw_request(addr, req.as_bytes()).await;
    (code, serde_json::from_str(&body).unwrap_or(Value::Null))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_oversized_body_gets_413_and_the_server_carries_on() {
    let srv = start(&parse(scene(20.0))).await;
    for method in ["POST", "PUT", "GET"] {
        let mut req = format!(
            "{method} /api/v1/targets HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n\
             Content-Length: 10000000\r\n\r\n"
        )
        .into_bytes();
        req.extend(std::iter::repeat_n(b'x', 64 * 1024));
        let (code, body) = raw_request(srv.addr, &req).await;
        assert_eq!(code, 413, "{method}: {body}");
        let j: Value = serde_json::from_str(&body).unwrap();
        let msg = j["error"].as_str().unwrap();
        assert!(
            msg.contains("10000000") && msg.contains("16384"),
            "{method}: {msg}"
        );
    }
    // A small body on a GET route is not an error of size (the route ignores it).
    let (code, _) = raw_request(
        srv.addr,
        b"GET /api/v1/targets HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\nContent-Length: 2\r\n\r\n{}",
    )
    .await;
    assert_eq!(code, 200);
    assert_eq!(get(srv.addr, "/api/v1/targets").await.0, 200);
    srv.stop().await;
}

/// Writes one header byte every `gap` until the server closes the connection; the time it
/// took, or `None` when it was still open after `give_up`.
async fn trickle(addr: SocketAddr, gap: Duration, give_up: Duration) -> Option<Duration> {
    let s = TcpStream::connect(addr).await.unwrap();
    let (mut rd, mut wr) = s.into_split();
    let closed = Arc::new(AtomicBool::new(false));
    let c = closed.clone();
    let reader = tokio::spawn(async move {
        let mut buf = [0u8; 1024];
        loop {
            match rd.read(&mut buf).await {
                Ok(0) | Err(_) => break,
                Ok(_) => {}
            }
        }
        c.store(true, Ordering::SeqCst);
    });
    let t0 = Instant::now();
    let head = b"GET /api/v1/health HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ";
    let mut i = 0usize;
    while t0.elapsed() < give_up {
        if closed.load(Ordering::SeqCst) {
            return Some(t0.elapsed());
        }
        let b = head.get(i).copied().unwrap_or(b'a');
        i += 1;
        if wr.write_all(&[b]).await.is_err() {
            let _ = tokio::time::timeout(Duration::from_secs(1), reader).await;
            return Some(t0.elapsed());
        }
        tokio::time::sleep(gap).await;
    }
    reader.abort();
    None
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_that_trickle_headers_are_cut_off_and_cannot_hold_the_slots() {
    let srv = start(&parse(
        scene(20.0)
            .set("server", "header_read_timeout_s", 1.0)
            .set("server", "max_connections", 4),
    ))
    .await;
    let took = trickle(
        srv.addr,
        Duration::from_millis(200),
        Duration::from_secs(15),
    )
    .await;
    let took = took.expect("a client trickling headers for 15 s was never disconnected");
    println!("trickling client cut off after {took:?} (header_read_timeout_s = 1)");

    // Four silent connections take every slot; they are cut off, so a real request is
    // served after them instead of waiting forever.
    let mut idle = Vec::new();
    for _ in 0..4 {
        idle.push(TcpStream::connect(srv.addr).await.unwrap());
    }
    let t0 = Instant::now();
    let (code, _) = tokio::time::timeout(PATIENCE, get(srv.addr, "/api/v1/targets"))
        .await
        .expect("silent connections held the slots");
    assert_eq!(code, 200);
    println!(
        "request served {:?} after the slots were taken",
        t0.elapsed()
    );
    for mut s in idle {
        let mut b = [0u8; 64];
        let n = tokio::time::timeout(PATIENCE, s.read(&mut b))
            .await
            .expect("a silent connection stays open")
            .unwrap_or(0);
        // Closed, possibly after a 408 the server may send first.
        let _ = n;
    }
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_query_parameters_get_400_naming_the_parameter() {
    let srv = start(&parse(scene(20.0))).await;
    let cases = [
        ("from=abc", "from", "'abc'"),
        ("to=12.5", "to", "whole number"),
        ("max_points=-1", "max_points", "'-1'"),
        (
            "max_points=99999999999999999999999",
            "max_points",
            "4 to 100000",
        ),
        ("max_points=1", "max_points", "out of range"),
        ("from=99999999999999999999", "from", "out of range"),
        ("from=1&from=2", "from", "twice"),
        ("from=%zz", "from", "'%zz'"),
        ("colour=red", "colour", "unknown query parameter"),
        ("from=9&to=1", "from", "after"),
    ];
    for (q, param, detail) in cases {
        let (code, j) = get(srv.addr, &format!("/api/v1/targets/a/history?{q}")).await;
        assert_eq!(code, 400, "{q}: {j}");
        let msg = j["error"].as_str().unwrap();
        assert!(msg.contains(param) && msg.contains(detail), "{q}: {msg}");
    }
    let (code, _) = get(srv.addr, "/api/v1/targets/a/history?from=0&max_points=8").await;
    assert_eq!(code, 200);
    for q in ["hz=abc", "hz=-1", "hz=1e400", "targets=nope"] {
        let req = format!("ws://{}/api/v1/stream?{q}", srv.addr)
            .into_client_request()
            .unwrap();
        match tokio_tungstenite::connect_async(req).await {
            Err(WsError::Http(r)) => {
                assert_eq!(r.status(), 400, "{q}");
                let body = String::from_utf8(r.body().clone().unwrap_or_default()).unwrap();
                let want = if q.starts_with("hz") { "hz" } else { "targets" };
                assert!(body.contains(want), "{q}: {body}");
            }
            other => panic!("{q} must be refused, got {:?}", other.map(|_| ())),
        }
    }
    srv.stop().await;
}

type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<TcpStream>>;

#[derive(Debug, Default)]
struct Seen {
    samples: u64,
    lags: u64,
    gaps: u64,
    first: Option<u64>,
    last: Option<u64>,
}

async fn follow(mut ws: Ws, stop: Arc<AtomicBool>) -> Seen {
    let mut seen = Seen::default();
    while !stop.load(Ordering::SeqCst) {
        let msg = match tokio::time::timeout(Duration::from_millis(200), ws.next()).await {
            Err(_) => continue,
            Ok(Some(Ok(Message::Text(t)))) => t,
            Ok(Some(Ok(_))) => continue,
            Ok(_) => break,
        };
        let j: Value = serde_json::from_str(&msg).unwrap();
        match j["type"].as_str() {
            Some("sample") => {
                let i = j["frame_index"].as_u64().unwrap();
                if seen.last.is_some_and(|l| i != l + 1) {
                    seen.gaps += 1;
                }
                seen.first.get_or_insert(i);
                seen.last = Some(i);
                seen.samples += 1;
            }
            Some("lag") => seen.lags += 1,
            _ => {}
        }
    }
    seen
}

fn rss_bytes() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap();
    statm
        .split_whitespace()
        .nth(1)
        .unwrap()
        .parse::<u64>()
        .unwrap()
        * 4096
}

async fn metric(addr: SocketAddr, name: &str) -> f64 {
    let req = "GET /metrics HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n";
    let (_, body) = raw_request(addr, req.as_bytes()).await;
    body.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_hundred_stream_clients_with_one_stalled() {
    let srv = start(&parse(
        scene(20.0)
            .set("server", "max_ws_clients", 256)
            .set("server", "max_connections", 512)
            // 200 clients from one address (127.0.0.1): above the per-address default of 64.
            .set("server", "max_connections_per_client", 512)
            .set("server", "ws_max_behind_s", 1.0)
            .set("server", "send_buffer_bytes", 4096),
    ))
    .await;
    let rss0 = rss_bytes();
    // The stalled client: a tiny receive buffer, reads the handshake and then nothing.
    let sock = TcpSocket::new_v4().unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    let tcp = sock.connect(srv.addr).await.unwrap();
    let req = format!("ws://{}/api/v1/stream", srv.addr)
        .into_client_request()
        .unwrap();
    let (stalled, _) =
        tokio_tungstenite::client_async(req, tokio_tungstenite::MaybeTlsStream::Plain(tcp))
            .await
            .unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let mut clients = Vec::new();
    for _ in 0..199 {
        let req = format!("ws://{}/api/v1/stream?targets=a", srv.addr)
            .into_client_request()
            .unwrap();
        let (ws, _) = tokio_tungstenite::connect_async(req).await.unwrap();
        clients.push(tokio::spawn(follow(ws, stop.clone())));
    }
    let t0 = Instant::now();
    while metric(srv.addr, "dispwatch_ws_closed_slow_total").await < 1.0 {
        assert!(
            t0.elapsed() < PATIENCE,
            "the stalled client was never dropped"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    println!(
        "stalled client dropped {:?} after the others connected",
        t0.elapsed()
    );
    // Run on a while with the stalled one gone, then note the newest frame.
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(metric(srv.addr, "dispwatch_ws_clients").await, 199.0);
    let newest = srv
        .handle
        .latest()
        .borrow()
        .as_ref()
        .map(|b| b.frame_index)
        .unwrap();
    // Give every client time to receive up to `newest`, then stop them.
    let t0 = Instant::now();
    tokio::time::sleep(Duration::from_secs(2)).await;
    stop.store(true, Ordering::SeqCst);
    let mut total = 0;
    for c in clients {
        let seen = c.await.unwrap();
        assert_eq!(seen.lags, 0, "a healthy client lagged: {seen:?}");
        assert_eq!(seen.gaps, 0, "a healthy client missed samples: {seen:?}");
        assert!(
            seen.last.is_some_and(|l| l >= newest),
            "a healthy client fell behind (newest {newest}): {seen:?}"
        );
        total += seen.samples;
    }
    println!(
        "199 clients got {total} samples; {:?} to drain; RSS {} -> {} MiB",
        t0.elapsed(),
        rss0 >> 20,
        rss_bytes() >> 20
    );
    // Bounded: nothing queues per client beyond the broadcast ring and socket buffers.
    assert!(rss_bytes() < rss0 + 256 * 1024 * 1024);
    drop(stalled);
    srv.stop().await;
}
