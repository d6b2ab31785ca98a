//! Connection exhaustion without a token (issue #21, item 4): hundreds of idle TCP
//! connections from 127.0.0.1 against small, configured caps, and a health poller (and a
//! client with the token) beside them: no poll ever fails.
//!
//! On loopback every client would be 127.0.0.1, one address for the per-address cap. So the
//! first run polls from 127.0.0.2 (also loopback on Linux): the flood from 127.0.0.1 is held
//! to its 8 connections and the poller is another client. The second run takes the
//! per-address cap out of the way and polls from the flood's own address: the flood fills
//! the global cap, and what lets the poller in is the reserve and the closing of the
//! idlest connections (the poller's is new and busy, the flood's idle).

#![allow(clippy::unwrap_used)]

mod api_server;
mod config_toml;

use std::io::Read;
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use api_server::ApiServer;
use config_toml::ConfigToml;
use dispwatch::api::ApiState;
use dispwatch::config::Config;
use dispwatch::pipeline;

const TOKEN: &str = "rel4-token";
const FLOOD: usize = 300;
/// Rounds of polling (a health and a token request each, 100 ms apart) beside the flood: a
/// count, not a duration, so a slow machine polls as often as a fast one.
const POLL_ROUNDS: usize = 30;

/// Keeps `FLOOD` idle connections open (reopening those the server closes) until `stop`.
fn flood(addr: SocketAddr, stop: Arc<AtomicBool>, reopened: Arc<AtomicUsize>) {
    let connect = || {
        let s = TcpStream::connect(addr).ok()?;
        s.set_nonblocking(true).ok()?;
        Some(s)
    };
    let mut socks: Vec<Option<TcpStream>> = (0..FLOOD).map(|_| connect()).collect();
    let mut b = [0u8; 64];
    while !stop.load(Ordering::Relaxed) {
        for s in socks.iter_mut() {
            let closed = match s {
                None => true,
                Some(t) => match t.read(&mut b) {
                    Ok(_) => true,
                    Err(e) => e.kind() != std::io::ErrorKind::WouldBlock,
                },
            };
            if closed {
                *s = connect();
                reopened.fetch_add(1, Ordering::Relaxed);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// How long one poll may take. The second run's poller shares its address with the flood.
/// Before the listener's waiting room, its connection waited in the kernel's accept queue
/// behind the flood's reconnections (the server took them in order, one slot at a time): up
/// to 4.9 s on a slow 2-core machine, and in some runs every poll timed out, so that run was
/// ignored on CI. Now the room drains the queue and serves the poller's request first; the
/// limit stays generous for slow machines.
const POLL_TIMEOUT: Duration = Duration::from_secs(15);

/// One request on a fresh connection from `from` (any port): the status (0 when it failed
/// or took over [`POLL_TIMEOUT`]).
async fn poll(addr: SocketAddr, from: [u8; 4], path: &str, token: Option<&str>) -> u16 {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let r = async {
        let sock = tokio::net::TcpSocket::new_v4()?;
        sock.bind(SocketAddr::from((from, 0)))?;
        let mut s = sock.connect(addr).await?;
        let auth = token
            .map(|t| format!("Authorization: Bearer {t}\r\n"))
            .unwrap_or_default();
        s.write_all(
            format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n{auth}\r\n")
                .as_bytes(),
        )
        .await?;
        let mut text = Vec::new();
        s.read_to_end(&mut text).await?;
        let text = String::from_utf8_lossy(&text).to_string();
        Ok::<u16, std::io::Error>(
            text.split_whitespace()
                .nth(1)
                .and_then(|c| c.parse().ok())
                .unwrap_or(0),
        )
    };
    match tokio::time::timeout(POLL_TIMEOUT, r).await {
        Ok(Ok(code)) => code,
        _ => 0,
    }
}

async fn run(per_client: usize, poller: [u8; 4]) {
    let toml = ConfigToml::synthetic(160, 120)
        .realtime(10.0)
        .target("span-1", [40, 30, 48, 48])
        .set("server", "token", TOKEN)
        .set("server", "max_connections", 32)
        .set("server", "reserve_connections", 4)
        .set("server", "max_connections_per_client", per_client)
        .set("server", "crowded_idle_s", 0.2);
    let cfg = Config::parse(&toml.text(), "test").unwrap();
    let handle = pipeline::start(&cfg).unwrap();
    let api = ApiServer::start(ApiState::new(
        handle.clone(),
        &cfg.server,
        cfg.server.load_token().unwrap(),
    ))
    .await;
    let addr = api.addr;
    let stop = Arc::new(AtomicBool::new(false));
    let reopened = Arc::new(AtomicUsize::new(0));
    let f = {
        let (stop, reopened) = (stop.clone(), reopened.clone());
        std::thread::spawn(move || flood(addr, stop, reopened))
    };
    // Let the flood take every slot first.
    std::thread::sleep(Duration::from_millis(500));
    let mut results = Vec::new();
    for _ in 0..POLL_ROUNDS {
        results.push(("health", poll(addr, poller, "/api/v1/health", None).await));
        results.push((
            "token",
            poll(addr, poller, "/api/v1/targets", Some(TOKEN)).await,
        ));
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    stop.store(true, Ordering::Relaxed);
    let reopened = reopened.load(Ordering::Relaxed);
    // The server goes first, then the flood is joined: a flood connection waiting behind a
    // full accept queue (a plain `connect`, whose SYN the kernel retries for about two
    // minutes) is refused at once when the listener closes. Joined before, 300 of those in
    // a row kept the test waiting past 18 minutes once on a slow machine.
    api.stop(Duration::from_secs(10)).await;
    f.join().unwrap();
    handle.shutdown(Duration::from_secs(5)).await;
    let failed: Vec<_> = results.iter().filter(|(_, c)| *c != 200).collect();
    println!(
        "per_client {per_client}: {} polls, {} failed, flood reopened {reopened} connections",
        results.len(),
        failed.len(),
    );
    assert!(
        failed.is_empty(),
        "polls failed under the flood: {failed:?}"
    );
    assert!(
        reopened > 0,
        "the flood was never pushed out: it did not exhaust anything"
    );
}

/// A run that hangs fails instead (the polls alone could take 60 x 15 s at worst): once both
/// of the server's workers deadlocked in the connection registry and this test waited until
/// CI's own limit. The test's future runs on its own thread, not a worker, so the limit fires
/// even when every worker is stuck.
async fn within_limit(run: impl std::future::Future<Output = ()>) {
    if tokio::time::timeout(Duration::from_secs(300), run)
        .await
        .is_err()
    {
        panic!("the flood test did not finish within 300 s: the server hung");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_idle_connections_from_one_address_never_blocks_health_or_the_token() {
    // The poller comes from 127.0.0.2 (still loopback): another client address.
    within_limit(run(8, [127, 0, 0, 2])).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_at_the_global_cap_leaves_the_reserve_to_health_and_the_token() {
    // Same address as the flood: only the reserve and the closing of idle ones help.
    within_limit(run(10_000, [127, 0, 0, 1])).await;
}
