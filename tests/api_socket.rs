//! The API on a real socket (127.0.0.1:0) with real WebSocket clients: the synthetic scene
//! runs, samples arrive filtered and decimated, a slow client gets lag notices and is closed
//! while the tracker and a fast client carry on, auth works on REST and WebSocket, the
//! stream-client and connection caps hold, and shutdown closes the streams.

#![allow(clippy::unwrap_used)]

mod api_server;
mod config_toml;

use std::net::SocketAddr;
use std::sync::atomic::Ordering;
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
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::{Error as WsError, Message};

const TOKEN: &str = "s3cret-token";

/// The scene of these tests; callers add `[server]` keys and parse it with [`parse`].
fn scene(fps: f64) -> ConfigToml {
    ConfigToml::synthetic(320, 240)
        .realtime(fps)
        .mm_per_px(0.5)
        .target("span-1", [40, 60, 48, 48])
        .target("span-2", [160, 60, 48, 48])
        .set("pipeline", "broadcast_capacity", 16)
        .set("server", "token", TOKEN)
}

fn parse(c: ConfigToml) -> Config {
    Config::parse(&c.text(), "test").unwrap()
}

struct Server {
    addr: SocketAddr,
    handle: Handle,
    state: ApiState,
    api: ApiServer,
}

async fn start(cfg: &Config) -> Server {
    let handle = pipeline::start(cfg).unwrap();
    let state = ApiState::new(
        handle.clone(),
        &cfg.server,
        cfg.server.load_token().unwrap(),
    );
    let api = ApiServer::start(state.clone()).await;
    Server {
        addr: api.addr,
        handle,
        state,
        api,
    }
}

/// One HTTP/1.1 GET on a fresh connection: (status, body).
async fn http_get(addr: SocketAddr, path: &str, token: Option<&str>) -> (u16, String) {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let auth = token
        .map(|t| format!("Authorization: Bearer {t}\r\n"))
        .unwrap_or_default();
    let req = format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n{auth}\r\n");
    s.write_all(req.as_bytes()).await.unwrap();
    let mut out = Vec::new();
    s.read_to_end(&mut out).await.unwrap();
    let text = String::from_utf8_lossy(&out).to_string();
    let code = text.split(' ').nth(1).unwrap().parse().unwrap();
    let body = text
        .split_once("\r\n\r\n")
        .map(|b| b.1.to_string())
        .unwrap_or_default();
    (code, body)
}

/// A stream client whose receive buffer is fixed at 64 KiB (no autotuning), so it backs up soon.
async fn slow_client(addr: SocketAddr) -> Ws {
    let sock = TcpSocket::new_v4().unwrap();
    sock.set_recv_buffer_size(64 * 1024).unwrap();
    let tcp = sock.connect(addr).await.unwrap();
    let tcp = tokio_tungstenite::MaybeTlsStream::Plain(tcp);
    let (mut ws, _) = tokio_tungstenite::client_async(ws_request(addr, "", Some(TOKEN)), tcp)
        .await
        .unwrap();
    assert_eq!(next_json(&mut ws).await.unwrap()["type"], "hello");
    ws
}

type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<TcpStream>>;

fn ws_request(
    addr: SocketAddr,
    query: &str,
    token: Option<&str>,
) -> tokio_tungstenite::tungstenite::handshake::client::Request {
    let mut req = format!("ws://{addr}/api/v1/stream{query}")
        .into_client_request()
        .unwrap();
    if let Some(t) = token {
        req.headers_mut()
            .insert("authorization", format!("Bearer {t}").parse().unwrap());
    }
    req
}

async fn ws_connect(addr: SocketAddr, query: &str, token: Option<&str>) -> Result<Ws, WsError> {
    tokio_tungstenite::connect_async(ws_request(addr, query, token))
        .await
        .map(|(ws, _)| ws)
}

async fn next_json<S>(ws: &mut S) -> Option<Value>
where
    S: futures_util::Stream<Item = Result<Message, WsError>> + Unpin,
{
    loop {
        match tokio::time::timeout(Duration::from_secs(10), ws.next())
            .await
            .ok()??
        {
            Ok(Message::Text(t)) => return Some(serde_json::from_str(&t).unwrap()),
            Ok(Message::Close(_)) | Err(_) => return None,
            Ok(_) => continue,
        }
    }
}

/// Reads for `d`; returns the sample messages.
async fn collect_for(ws: &mut Ws, d: Duration) -> Vec<Value> {
    let end = tokio::time::Instant::now() + d;
    let mut got = Vec::new();
    while let Ok(Some(Ok(m))) = tokio::time::timeout_at(end, ws.next()).await {
        if let Message::Text(t) = m {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["type"] == "sample" {
                got.push(v);
            }
        }
    }
    got
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stream_auth_and_a_slow_client() {
    let cfg = parse(scene(300.0).set("server", "ws_max_behind_s", 2.0));
    let mut srv = start(&cfg).await;
    let addr = srv.addr;

    // Auth: health is open, everything else wants the token, also the WebSocket.
    let (code, body) = http_get(addr, "/api/v1/health", None).await;
    assert!(code == 200 || code == 503, "{code} {body}");
    assert!(body.contains("\"sources\""));
    let (code, body) = http_get(addr, "/api/v1/targets", None).await;
    assert_eq!(code, 401);
    assert!(body.contains("\"error\""));
    assert!(!body.contains(TOKEN));
    assert_eq!(http_get(addr, "/api/v1/targets", Some("nope")).await.0, 401);
    assert_eq!(http_get(addr, "/api/v1/targets", Some(TOKEN)).await.0, 200);
    match ws_connect(addr, "", None).await {
        Err(WsError::Http(r)) => assert_eq!(r.status(), 401),
        other => panic!(
            "unauthenticated stream must be refused, got {:?}",
            other.map(|_| ())
        ),
    }
    match ws_connect(addr, "?hz=0", Some(TOKEN)).await {
        Err(WsError::Http(r)) => assert_eq!(r.status(), 400),
        other => panic!("hz=0 must be refused, got {:?}", other.map(|_| ())),
    }
    // Browsers pass the token in the query.
    let mut q = ws_connect(addr, &format!("?token={TOKEN}&targets=span-2"), None)
        .await
        .unwrap();
    assert_eq!(next_json(&mut q).await.unwrap()["type"], "hello");
    drop(q);

    // Every sample of both targets, in order.
    let mut all = ws_connect(addr, "", Some(TOKEN)).await.unwrap();
    let hello = next_json(&mut all).await.unwrap();
    assert_eq!(hello["type"], "hello");
    assert_eq!(hello["targets"], serde_json::json!(["span-1", "span-2"]));
    let got = collect_for(&mut all, Duration::from_millis(500)).await;
    assert!(got.len() > 20, "samples arrive ({})", got.len());
    assert!(got.iter().any(|s| s["name"] == "span-1") && got.iter().any(|s| s["name"] == "span-2"));
    assert!(got
        .iter()
        .all(|s| s["dx_mm"].is_number() && s["status"].is_string()));
    drop(all);

    // Filtered and decimated.
    let mut fast = ws_connect(addr, "?targets=span-1&hz=20", Some(TOKEN))
        .await
        .unwrap();
    next_json(&mut fast).await.unwrap();
    let got = collect_for(&mut fast, Duration::from_secs(1)).await;
    assert!(got.iter().all(|s| s["name"] == "span-1"));
    assert!(
        (8..=30).contains(&got.len()),
        "about 20 samples in 1 s at hz=20, got {}",
        got.len()
    );

    // Two slow clients with small receive buffers: one stops reading (stuck), one reads far
    // slower than the 600 samples/s (behind). Both must be closed in bounded time.
    let stuck = slow_client(addr).await;
    let mut slow = slow_client(addr).await;
    let tracked0 = srv.handle.counters().tracked;
    let t0 = Instant::now();
    // Meanwhile the fast client keeps getting its samples.
    let fast_task = tokio::spawn(async move {
        let n = collect_for(&mut fast, Duration::from_secs(3)).await.len();
        (n, fast)
    });
    let stuck_task = tokio::spawn(async move {
        let mut stuck = stuck;
        tokio::time::sleep(Duration::from_secs(5)).await;
        // Drain what the kernel still holds; the stream must end soon after.
        let t = Instant::now();
        loop {
            assert!(
                t.elapsed() < Duration::from_secs(15),
                "a stuck client was never closed"
            );
            match tokio::time::timeout(Duration::from_secs(10), stuck.next()).await {
                Ok(Some(Ok(Message::Close(_)))) | Ok(Some(Err(_))) | Ok(None) => break,
                Ok(Some(Ok(_))) => {}
                Err(_) => panic!("a stuck client was never closed"),
            }
        }
        t.elapsed()
    });
    let mut lag_skipped = 0u64;
    let mut close_code = None;
    let deadline = Instant::now() + Duration::from_secs(30);
    while Instant::now() < deadline {
        match tokio::time::timeout(Duration::from_secs(10), slow.next()).await {
            Ok(Some(Ok(Message::Text(t)))) => {
                let v: Value = serde_json::from_str(&t).unwrap();
                if v["type"] == "lag" {
                    assert!(v["skipped"].as_u64().unwrap() > 0);
                    lag_skipped += v["skipped"].as_u64().unwrap();
                }
                tokio::time::sleep(Duration::from_millis(3)).await;
            }
            Ok(Some(Ok(Message::Close(f)))) => {
                close_code = Some(f.map(|f| f.code));
                break;
            }
            Ok(Some(Ok(_))) => {}
            // The close frame may not get through a full buffer: a reset counts too.
            Ok(Some(Err(_))) | Ok(None) => {
                close_code = Some(None);
                break;
            }
            Err(_) => panic!("slow client neither served nor closed"),
        }
    }
    let closed_after = t0.elapsed();
    assert!(lag_skipped > 0, "the slow client was told what it skipped");
    let code = close_code.expect("the slow client was closed");
    assert!(matches!(code, None | Some(CloseCode::Policy)), "{code:?}");
    assert!(closed_after < Duration::from_secs(30));
    let drained = stuck_task.await.unwrap();
    assert!(
        drained < Duration::from_secs(10),
        "stuck client closed ({drained:?})"
    );
    let (fast_n, mut fast) = fast_task.await.unwrap();
    assert!(
        fast_n >= 20,
        "the fast client was not slowed ({fast_n} in 3 s at hz=20)"
    );
    let tracked = srv.handle.counters().tracked - tracked0;
    assert!(
        tracked as f64 > 300.0 * 2.0 * 0.3,
        "the tracker was not slowed ({tracked} frames)"
    );
    let stats = srv.state.handle().counters();
    assert!(stats.lagged > 0);
    let (_, metrics) = http_get(addr, "/metrics", Some(TOKEN)).await;
    let value = |name: &str| -> f64 {
        metrics
            .lines()
            .find(|l| l.starts_with(&format!("{name} ")))
            .unwrap()
            .rsplit(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    assert!(value("dispwatch_ws_closed_slow_total") >= 2.0, "{metrics}");
    assert!(value("dispwatch_ws_lag_notices_total") >= 1.0);
    assert!(value("dispwatch_ws_clients") >= 1.0);

    // Shutdown closes the remaining stream with 1001 and ends the server.
    next_json(&mut fast).await.unwrap();
    srv.api.begin_stop();
    let mut code = None;
    while let Ok(Some(m)) = tokio::time::timeout(Duration::from_secs(5), fast.next()).await {
        if let Ok(Message::Close(f)) = m {
            code = f.map(|f| f.code);
            break;
        }
    }
    assert_eq!(code, Some(CloseCode::Away));
    drop(fast);
    srv.api.stop(Duration::from_secs(5)).await;
    srv.handle.shutdown(Duration::from_secs(5)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stream_clients_and_connections_are_capped() {
    let cfg = parse(scene(30.0).set("server", "max_ws_clients", 1).set(
        "server",
        "max_connections",
        3,
    ));
    let srv = start(&cfg).await;
    let addr = srv.addr;
    let mut first = ws_connect(addr, "", Some(TOKEN)).await.unwrap();
    next_json(&mut first).await.unwrap();
    match ws_connect(addr, "", Some(TOKEN)).await {
        Err(WsError::Http(r)) => {
            assert_eq!(r.status(), 503);
            let body = String::from_utf8(r.body().clone().unwrap_or_default()).unwrap();
            assert!(body.contains("too many stream clients"), "{body}");
        }
        other => panic!(
            "a second stream client must be refused, got {:?}",
            other.map(|_| ())
        ),
    }
    futures_util::SinkExt::close(&mut first).await.unwrap();
    drop(first);
    // The slot comes back once the server has seen the close.
    let t0 = Instant::now();
    let mut again = loop {
        match ws_connect(addr, "", Some(TOKEN)).await {
            Ok(ws) => break ws,
            Err(_) if t0.elapsed() < Duration::from_secs(5) => {
                tokio::time::sleep(Duration::from_millis(50)).await
            }
            Err(e) => panic!("slot not released: {e}"),
        }
    };
    next_json(&mut again).await.unwrap();
    drop(again);

    // Connections: wait until all are gone, hold 3 idle ones, and a 4th waits for a slot.
    let open = srv.state.connections().clone();
    let t0 = Instant::now();
    while open.load(Ordering::Relaxed) > 0 && t0.elapsed() < Duration::from_secs(5) {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let mut idle = Vec::new();
    for _ in 0..3 {
        idle.push(TcpStream::connect(addr).await.unwrap());
    }
    let waiting = tokio::spawn(http_get(addr, "/api/v1/health", None));
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(!waiting.is_finished(), "a 4th connection must wait");
    assert_eq!(open.load(Ordering::Relaxed), 3);
    idle.pop();
    let (code, _) = tokio::time::timeout(Duration::from_secs(5), waiting)
        .await
        .unwrap()
        .unwrap();
    assert!(code == 200 || code == 503);
    srv.handle.shutdown(Duration::from_secs(5)).await;
}
