//! `dispwatch demo --listen` and `dispwatch run` serve the API next to the pipeline; a bad
//! token file is a config error (exit 78); the server stops with the daemon.

#![allow(clippy::unwrap_used)]

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_dispwatch");
const PATIENCE: Duration = Duration::from_secs(30);

fn free_port() -> SocketAddr {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
}

fn get(addr: SocketAddr, path: &str, token: Option<&str>) -> Option<(u16, String)> {
    let mut s = TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let auth = token
        .map(|t| format!("Authorization: Bearer {t}\r\n"))
        .unwrap_or_default();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n{auth}\r\n"
    )
    .ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    let code = out.split(' ').nth(1)?.parse().ok()?;
    Some((code, out.split_once("\r\n\r\n")?.1.to_string()))
}

fn wait_exit(child: &mut std::process::Child) -> std::process::ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(t0.elapsed() < PATIENCE, "dispwatch did not exit");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn demo_serves_the_api_and_stops_on_sigint() {
    let addr = free_port();
    // The demo keeps its history and outbox in $TMPDIR/dispwatch-demo: a folder of its own.
    let tmp = tempfile::tempdir().unwrap();
    let mut child = Command::new(BIN)
        .args(["demo", "--quiet", "--listen", &addr.to_string()])
        .env("TMPDIR", tmp.path())
        .env_remove("NOTIFY_SOCKET")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let (code, body) = loop {
        if let Some(r) = get(addr, "/api/v1/health", None) {
            break r;
        }
        assert!(t0.elapsed() < PATIENCE, "API did not come up on {addr}");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(code == 200 || code == 503, "{code}");
    assert!(body.contains("\"sources\""), "{body}");
    let (code, body) = get(addr, "/api/v1/targets", None).unwrap();
    assert_eq!(code, 200);
    assert!(body.contains("span-1"));
    let (code, body) = get(addr, "/", None).unwrap();
    assert_eq!(code, 200);
    assert!(body.contains("sample-count"));
    let ok = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok);
    assert!(wait_exit(&mut child).success());
    assert!(
        get(addr, "/api/v1/health", None).is_none(),
        "server stopped"
    );
}

#[test]
fn run_with_token_file_and_bad_token_file() {
    let dir = tempfile::tempdir().unwrap();
    let addr = free_port();
    let tok = dir.path().join("token");
    std::fs::write(&tok, "file-token\n").unwrap();
    let cfg = dir.path().join("d.toml");
    let text = dispwatch::config::DEMO_TOML.replace(
        "listen = \"127.0.0.1:8080\"",
        &format!("listen = \"{addr}\"\ntoken_file = \"{}\"", tok.display()),
    );
    std::fs::write(&cfg, &text).unwrap();
    let mut child = Command::new(BIN)
        .args(["run", "--config"])
        .arg(&cfg)
        .env_remove("NOTIFY_SOCKET")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while get(addr, "/api/v1/health", None).is_none() {
        assert!(t0.elapsed() < PATIENCE, "API did not come up on {addr}");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(get(addr, "/metrics", None).unwrap().0, 401);
    assert_eq!(get(addr, "/metrics", Some("file-token")).unwrap().0, 200);
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    assert!(wait_exit(&mut child).success());

    std::fs::remove_file(&tok).unwrap();
    let out = Command::new(BIN)
        .args(["run", "--config"])
        .arg(&cfg)
        .env_remove("NOTIFY_SOCKET")
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(78),
        "a missing token file is a config error"
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("token"), "{err}");
}
