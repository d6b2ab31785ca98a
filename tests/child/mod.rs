//! The real binary as a child process: spawning, free ports and its health endpoint.
#![allow(dead_code, clippy::unwrap_used)]

use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

pub const BIN: &str = env!("CARGO_BIN_EXE_dispwatch");

/// A port nobody listens on right now (the daemon binds it a moment later).
pub fn free_port() -> SocketAddr {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
}

/// `dispwatch run --config cfg`, optionally behind a wrapper such as `prlimit --fsize=N --`.
pub fn spawn(wrapper: &[&str], cfg: &Path) -> Child {
    let mut cmd = match wrapper.split_first() {
        Some((w, rest)) => {
            let mut c = Command::new(w);
            c.args(rest).arg(BIN);
            c
        }
        None => Command::new(BIN),
    };
    cmd.args(["run", "--config"])
        .arg(cfg)
        .env("RUST_LOG", "error")
        .env_remove("NOTIFY_SOCKET")
        .env_remove("STATE_DIRECTORY")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

/// `GET /api/v1/health` as JSON (None while the server does not answer).
pub fn health(addr: SocketAddr) -> Option<serde_json::Value> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(200)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(2))).ok()?;
    s.write_all(b"GET /api/v1/health HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .ok()?;
    let mut body = String::new();
    s.read_to_string(&mut body).ok()?;
    serde_json::from_str(&body[body.find("\r\n\r\n")? + 4..]).ok()
}

/// Frames tracked so far (None while the server does not answer).
pub fn tracked(addr: SocketAddr) -> Option<u64> {
    health(addr)?["ring"]["tracked"].as_u64()
}

/// A displacement rule on `target` that fires and resolves within tens of milliseconds
/// (thresholds 0.5 / 0.3 mm), and [`webhook_toml`].
pub fn fast_alarm_toml(target: &str, url: &str) -> String {
    format!(
        r#"
[[alarm]]
id = "deflection"
kind = "abs"
target = "{target}"
warning = {{ trigger_mm = 0.5, clear_mm = 0.3 }}
fire_hold_s = 0.02
clear_hold_s = 0.02
"#
    ) + &webhook_toml(url)
}

/// A webhook `ops` to `url`, and a fast-retrying outbox.
pub fn webhook_toml(url: &str) -> String {
    format!(
        r#"
[[webhook]]
name = "ops"
url = "{url}"
timeout_s = 1.0

[outbox]
initial_s = 0.05
max_s = 0.2
"#
    )
}

/// Polls `GET /api/v1/health` until `pred` holds (panics naming `what` after `patience`).
pub async fn wait_health(
    addr: SocketAddr,
    what: &str,
    patience: Duration,
    pred: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let t0 = std::time::Instant::now();
    loop {
        if let Some(h) = health(addr) {
            if pred(&h) {
                return h;
            }
        }
        assert!(t0.elapsed() < patience, "never {what}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// True when ffmpeg and ffprobe run; otherwise says the test is skipped and why.
pub fn have_ffmpeg() -> bool {
    let ok = |p: &str| {
        Command::new(p)
            .arg("-version")
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if ok("ffmpeg") && ok("ffprobe") {
        true
    } else {
        eprintln!("skipped: ffmpeg/ffprobe not installed (apt-get install ffmpeg)");
        false
    }
}
