//! The `dispwatch` binary: check-config, exit code 78, and `demo`/`run` as systemd would see
//! them (NOTIFY_SOCKET, WATCHDOG_USEC, SIGTERM, SIGHUP).

#![allow(clippy::unwrap_used)]

use std::io::{BufRead, BufReader};
use std::os::unix::net::UnixDatagram;
use std::process::{Command, Stdio};
use std::time::Duration;

const BIN: &str = env!("CARGO_BIN_EXE_dispwatch");
const PATIENCE: Duration = Duration::from_secs(30);

fn signal(pid: u32, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill {sig} {pid}");
}

fn wait_exit(child: &mut std::process::Child) -> std::process::ExitStatus {
    let t0 = std::time::Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(t0.elapsed() < PATIENCE, "dispwatch did not exit");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn recv_until(sock: &UnixDatagram, want: &str) {
    sock.set_read_timeout(Some(PATIENCE)).unwrap();
    let mut buf = [0u8; 1024];
    loop {
        let n = sock.recv(&mut buf).expect(want);
        if String::from_utf8_lossy(&buf[..n]).contains(want) {
            return;
        }
    }
}

#[test]
fn check_config_accepts_the_examples() {
    for f in ["demo.toml", "replay.toml", "v4l2-camera.toml"] {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config")
            .join(f);
        let out = Command::new(BIN)
            .arg("check-config")
            .arg(&p)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{f}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(String::from_utf8_lossy(&out.stdout).contains("ok"));
    }
}

#[test]
fn a_bad_config_exits_78_naming_key_line_and_expectation() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.toml");
    std::fs::write(
        &p,
        "[source]\nkind = \"synthetic\"\n\n[[target]]\nname = \"a\"\nroi = [0, 0, 32, 32]\n\n[pipeline]\nring_capacity = 0\n",
    )
    .unwrap();
    for cmd in [vec!["check-config"], vec!["run", "--config"]] {
        let out = Command::new(BIN).args(&cmd).arg(&p).output().unwrap();
        assert_eq!(out.status.code(), Some(78), "{cmd:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("pipeline.ring_capacity")
                && err.contains("line 9")
                && err.contains("1 to 1024"),
            "{err}"
        );
    }
    let out = Command::new(BIN)
        .args(["run", "--config", "/nonexistent/dispwatch.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(78));
}

#[test]
fn demo_notifies_systemd_and_stops_on_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&path).unwrap();
    let mut child = Command::new(BIN)
        .args(["demo", "--quiet", "--listen", "127.0.0.1:0"])
        .env("TMPDIR", dir.path())
        .env("NOTIFY_SOCKET", &path)
        .env("WATCHDOG_USEC", "200000")
        .env_remove("WATCHDOG_PID")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    recv_until(&sock, "READY=1");
    recv_until(&sock, "WATCHDOG=1");
    signal(child.id(), "-TERM");
    let status = wait_exit(&mut child);
    assert!(status.success(), "{status}");
    recv_until(&sock, "STOPPING=1");
}

#[test]
fn run_reloads_on_sighup_and_logs_json() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("d.toml");
    // Port 0: the HTTP API now binds `[server] listen`, and 8080 may be taken.
    let demo = dispwatch::config::DEMO_TOML.replace("127.0.0.1:8080", "127.0.0.1:0");
    std::fs::write(&cfg, &demo).unwrap();
    let mut child = Command::new(BIN)
        .args(["run", "--log-format", "json", "--config"])
        .arg(&cfg)
        .env("RUST_LOG", "info")
        .env_remove("NOTIFY_SOCKET")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let wait_for = |needle: &str| loop {
        let line = rx
            .recv_timeout(PATIENCE)
            .unwrap_or_else(|_| panic!("no '{needle}' logged"));
        let v: serde_json::Value = serde_json::from_str(&line).expect("JSON log lines");
        if line.contains(needle) {
            return v;
        }
    };
    wait_for("starting");
    std::fs::write(&cfg, demo.replace("span-3", "pier")).unwrap();
    signal(child.id(), "-HUP");
    let v = wait_for("config reloaded");
    assert_eq!(v["level"], "INFO");
    signal(child.id(), "-INT");
    assert!(wait_exit(&mut child).success());
}
