//! Cross-site access to a tokenless daemon (issue #21, item 5): a DNS-rebinding request
//! (`Host: evil.example` sent to 127.0.0.1) gets 421 naming the header, and a WebSocket
//! upgrade from a foreign page (`Origin: http://evil.example`) gets 403; the same origin,
//! IP literals, `localhost`, `[server] allowed_hosts` and `cors_origins` still get in.

#![allow(clippy::unwrap_used)]

mod api_server;
mod config_toml;

use std::io::{Read, Write};
use std::net::SocketAddr;
use std::time::Duration;

use api_server::ApiServer;
use config_toml::ConfigToml;
use dispwatch::api::ApiState;
use dispwatch::config::Config;
use dispwatch::pipeline;

/// Sends `head` (request line and headers, without the blank line) and returns the status
/// code and the body read until close or the end of the response head for upgrades.
fn raw(addr: SocketAddr, head: &str) -> (u16, String) {
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(s, "{head}\r\n\r\n").unwrap();
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    // An accepted upgrade keeps the connection open: stop at the end of the head then.
    loop {
        match s.read(&mut chunk) {
            Ok(0) | Err(_) => break,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
        }
        let text = String::from_utf8_lossy(&buf);
        if text.starts_with("HTTP/1.1 101") && text.contains("\r\n\r\n") {
            break;
        }
    }
    let text = String::from_utf8_lossy(&buf).to_string();
    let code = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    (code, body)
}

fn get(addr: SocketAddr, path: &str, host: &str) -> (u16, String) {
    raw(
        addr,
        &format!("GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close"),
    )
}

fn upgrade(addr: SocketAddr, host: &str, origin: Option<&str>) -> (u16, String) {
    let origin = origin
        .map(|o| format!("\r\nOrigin: {o}"))
        .unwrap_or_default();
    raw(
        addr,
        &format!(
            "GET /api/v1/stream HTTP/1.1\r\nHost: {host}\r\nConnection: Upgrade\r\n\
             Upgrade: websocket\r\nSec-WebSocket-Version: 13\r\n\
             Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ=={origin}"
        ),
    )
}

async fn server() -> (pipeline::Handle, ApiServer) {
    let toml = ConfigToml::synthetic(160, 120)
        .realtime(10.0)
        .target("span-1", [40, 30, 48, 48])
        .set("server", "allowed_hosts", ["unit-7.site.example"])
        .set("server", "cors_origins", ["http://scada.site.example"]);
    let cfg = Config::parse(&toml.text(), "test").unwrap();
    let handle = pipeline::start(&cfg).unwrap();
    let state = ApiState::new(handle.clone(), &cfg.server, None);
    (handle, ApiServer::start(state).await)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rebinding_host_gets_421_naming_the_header() {
    let (handle, api) = server().await;
    let a = api.addr;
    let r = tokio::task::spawn_blocking(move || {
        [
            get(a, "/api/v1/targets", "evil.example"),
            get(a, "/api/v1/health", &format!("evil.example:{}", a.port())),
            get(a, "/api/v1/targets", &a.to_string()),
            get(a, "/api/v1/targets", &format!("localhost:{}", a.port())),
            get(a, "/api/v1/targets", "unit-7.site.example"),
            get(a, "/api/v1/targets", "[::1]:8080"),
        ]
    })
    .await
    .unwrap();
    for (code, body) in &r[..2] {
        assert_eq!(*code, 421, "{body}");
        let j: serde_json::Value = serde_json::from_str(body).unwrap();
        let msg = j["error"].as_str().unwrap();
        assert!(
            msg.contains("Host") && msg.contains("evil.example"),
            "{msg}"
        );
    }
    for (code, body) in &r[2..] {
        assert_eq!(*code, 200, "{body}");
    }
    api.stop(Duration::from_secs(5)).await;
    handle.shutdown(Duration::from_secs(5)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_foreign_origin_websocket_gets_403() {
    let (handle, api) = server().await;
    let a = api.addr;
    let host = a.to_string();
    let r = tokio::task::spawn_blocking(move || {
        [
            upgrade(a, &host, Some("http://evil.example")),
            upgrade(
                a,
                &host,
                Some(&format!("http://127.0.0.1:{}", a.port() + 1)),
            ),
            upgrade(a, &host, Some("null")),
            upgrade(a, &host, Some(&format!("http://{host}"))),
            upgrade(a, &host, Some("http://scada.site.example")),
            upgrade(a, &host, None),
        ]
    })
    .await
    .unwrap();
    for (code, body) in &r[..3] {
        assert_eq!(*code, 403, "{body}");
        let j: serde_json::Value = serde_json::from_str(body).unwrap();
        let msg = j["error"].as_str().unwrap();
        assert!(msg.contains("Origin"), "{msg}");
    }
    for (code, body) in &r[3..] {
        assert_eq!(*code, 101, "{body}");
    }
    api.stop(Duration::from_secs(5)).await;
    handle.shutdown(Duration::from_secs(5)).await;
}
