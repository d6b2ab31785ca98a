//! The real binary as a child process: spawning, free ports and its health endpoint.
#![allow(dead_code, clippy::unwrap_used)]

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

pub const BIN: &str = env!("CARGO_BIN_EXE_dispwatch");

/// Flags every headless Chromium of the tests starts with: no sandbox (root in CI), no GPU,
/// and none of the background connections this machine's closed network refuses, many at a
/// time, at every start.
pub const CHROMIUM_FLAGS: &[&str] = &[
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--no-first-run",
];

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

/// `GET path` over HTTP/1.1 on a fresh connection: the body (None while the server does not
/// answer).
pub fn get(addr: SocketAddr, path: &str) -> Option<String> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(200)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(2))).ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut text = String::new();
    s.read_to_string(&mut text).ok()?;
    Some(text[text.find("\r\n\r\n")? + 4..].to_string())
}

/// `GET /api/v1/health` as JSON (None while the server does not answer).
pub fn health(addr: SocketAddr) -> Option<serde_json::Value> {
    serde_json::from_str(&get(addr, "/api/v1/health")?).ok()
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

/// The Debian package that provides `tool` (what `.ci/run` installs).
fn package_of(tool: &str) -> &str {
    match tool {
        "ffprobe" => "ffmpeg",
        "promtool" => "prometheus",
        "prlimit" => "util-linux",
        other => other,
    }
}

/// Where `tool` is installed: the first executable file of that name on `PATH`, then in
/// `/usr/sbin` and `/sbin` (mosquitto lives there and is not always on a user's `PATH`).
pub fn tool_path(tool: &str) -> Option<PathBuf> {
    use std::os::unix::fs::PermissionsExt;
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .chain(["/usr/sbin", "/sbin"].map(PathBuf::from))
        .map(|d| d.join(tool))
        .find(|p| {
            p.metadata()
                .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
        })
}

/// The running test's name (libtest names each test's thread after it).
fn test_name() -> String {
    match std::thread::current().name() {
        Some(n) if n != "main" => n.to_string(),
        _ => "this test".to_string(),
    }
}

/// The one gate for tests that need a system tool (ffmpeg, chromium, mosquitto, openssl,
/// promtool, prlimit, ...). True when `tool` is installed. When it is not: panics if the `CI`
/// environment variable is set (CI installs every tool, so a missing one is a broken CI, not a
/// skip), and otherwise prints `SKIPPED: <test> needs <tool>` and returns false, so the caller
/// returns early. The line is written past libtest's output capture, so a plain `cargo test`
/// shows it, and `cargo test 2>&1 | grep SKIPPED` lists every skip.
pub fn require_tool(tool: &str) -> bool {
    if tool_path(tool).is_some() {
        return true;
    }
    let pkg = package_of(tool);
    if std::env::var_os("CI").is_some() {
        let test = test_name();
        panic!("{test} needs {tool}, which is not installed, and CI is set (apt-get install {pkg}; .ci/run does)");
    }
    skipped(&format!("needs {tool} (apt-get install {pkg})"));
    false
}

/// Prints `SKIPPED: <test> <why>` for a test that returns without testing (a missing tool
/// through [`require_tool`]; hardware such as a camera, which CI does not have, directly).
pub fn skipped(why: &str) {
    // Straight to the process's stderr: libtest captures `eprintln!` of passing tests, and a
    // skip must show in a plain `cargo test`.
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "SKIPPED: {} {why}", test_name());
}

/// [`require_tool`] for every tool in `tools` (all are checked, so one run names them all).
pub fn require_tools(tools: &[&str]) -> bool {
    tools.iter().fold(true, |ok, t| require_tool(t) & ok)
}
