//! Protocol manners (issue #21, item 8, the rest): the answers hyper makes by itself to a
//! request it cannot parse (400 malformed request line, 414 URI too long, 431 headers too
//! large) have JSON bodies like every other error. Raw sockets, a real server.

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

/// Writes `request` as is; returns the status code, the headers (lower case) and the body.
fn send(addr: SocketAddr, request: &[u8]) -> (u16, String, String) {
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    // The server may answer (and close) before it has read everything.
    let _ = s.write_all(request);
    let mut buf = Vec::new();
    let mut chunk = [0u8; 8192];
    loop {
        match s.read(&mut chunk) {
            Ok(0) | Err(_) => break,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
        }
    }
    let text = String::from_utf8_lossy(&buf).to_string();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let code = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (code, head.to_ascii_lowercase(), body.to_string())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hypers_own_400_414_431_have_json_bodies() {
    let toml = ConfigToml::synthetic(160, 120)
        .realtime(10.0)
        .target("span-1", [40, 30, 48, 48]);
    let cfg = Config::parse(&toml.text(), "test").unwrap();
    let handle = pipeline::start(&cfg).unwrap();
    let api = ApiServer::start(ApiState::new(handle.clone(), &cfg.server, None)).await;
    let a = api.addr;
    let results = tokio::task::spawn_blocking(move || {
        let long_uri = format!(
            "GET /api/v1/targets?x={} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n",
            "a".repeat(70_000)
        );
        let mut many = String::from("GET /api/v1/targets HTTP/1.1\r\nHost: 127.0.0.1\r\n");
        for i in 0..300 {
            many.push_str(&format!("X-H{i}: v\r\n"));
        }
        many.push_str("\r\n");
        let big = format!(
            "GET /api/v1/targets HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: {}\r\n\r\n",
            "b".repeat(600_000)
        );
        [
            (400, send(a, b"GARBAGE\r\n\r\n")),
            (400, send(a, b"GET / HTTP/1.1\r\nBad Header Line\r\n\r\n")),
            (414, send(a, long_uri.as_bytes())),
            (431, send(a, many.as_bytes())),
            (431, send(a, big.as_bytes())),
        ]
    })
    .await
    .unwrap();
    for (want, (code, head, body)) in results {
        assert_eq!(code, want, "{head}\n{body}");
        assert!(head.contains("content-type: application/json"), "{head}");
        let j: serde_json::Value = serde_json::from_str(&body)
            .unwrap_or_else(|e| panic!("{want}: body {body:?} is not JSON: {e}"));
        assert!(j["error"].as_str().is_some_and(|m| !m.is_empty()), "{j}");
    }
    api.stop(Duration::from_secs(5)).await;
    handle.shutdown(Duration::from_secs(5)).await;
}
