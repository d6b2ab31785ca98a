//! `kind = "stream"` end to end: the real daemon against a real RTSP server (GStreamer's, from
//! `tests/data/rtsp/serve.py`) on 127.0.0.1 serving H.264 frames of a target with known
//! motion: samples arrive and move as served, a killed server makes the source down with the
//! reason, a restarted one is picked up without restarting the daemon, a wrong password is a
//! clear error, and the password is in none of health, metrics or the API.
//!
//! Needs ffmpeg and a python3 with GStreamer's RTSP server (Debian:
//! `gir1.2-gst-rtsp-server-1.0 gstreamer1.0-plugins-base gstreamer1.0-plugins-good
//! gstreamer1.0-plugins-ugly gstreamer1.0-rtsp python3-gi`); fails under `CI` without them.
#![allow(clippy::unwrap_used)]

mod child;
mod frames;

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use dispwatch::config::Config;

const PASSWORD: &str = "s3cret-pw";
const SERVER: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/rtsp/serve.py");

/// A python3 that has GStreamer's RTSP server bindings (Debian's python3-gi is for
/// /usr/bin/python3, which a pyenv or venv python3 on PATH may shadow).
fn gst_python() -> Option<PathBuf> {
    let probe = "import gi; gi.require_version('GstRtspServer', '1.0'); \
                 from gi.repository import GstRtspServer; \
                 gi.require_version('Gst', '1.0'); from gi.repository import Gst; Gst.init(None); \
                 import sys; sys.exit(0 if all(Gst.ElementFactory.find(e) for e in \
                 ['multifilesrc', 'pngdec', 'x264enc', 'rtph264pay']) else 1)";
    ["/usr/bin/python3", "python3"]
        .into_iter()
        .map(PathBuf::from)
        .find(|p| {
            Command::new(p)
                .args(["-c", probe])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        })
}

fn tools() -> Option<PathBuf> {
    if !child::require_tool("ffmpeg") {
        return None;
    }
    match gst_python() {
        Some(p) => Some(p),
        None => {
            let pkgs = "gir1.2-gst-rtsp-server-1.0 gstreamer1.0-plugins-base gstreamer1.0-plugins-good gstreamer1.0-plugins-ugly gstreamer1.0-rtsp python3-gi";
            if std::env::var_os("CI").is_some() {
                panic!("the RTSP test needs GStreamer's RTSP server for python3 and CI is set (apt-get install {pkgs}; .ci/run does)");
            }
            child::skipped(&format!(
                "needs GStreamer's RTSP server for python3 (apt-get install {pkgs})"
            ));
            None
        }
    }
}

/// The RTSP server on `port` (0: any); returns it and the port it listens on.
fn serve(python: &Path, frames: &Path, port: u16) -> (Child, u16) {
    let mut c = Command::new(python)
        .arg(SERVER)
        .arg(frames)
        .args(["10", &port.to_string(), "cam", PASSWORD])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(c.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let port = line
        .strip_prefix("PORT ")
        .and_then(|p| p.trim().parse().ok())
        .unwrap_or_else(|| panic!("the RTSP server said {line:?}"));
    (c, port)
}

/// Polls health until `want` holds (60 s at most, a generous deadline for a loaded machine).
fn wait_for(
    addr: SocketAddr,
    what: &str,
    want: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let end = Instant::now() + Duration::from_secs(60);
    let mut last = serde_json::Value::Null;
    while Instant::now() < end {
        if let Some(h) = child::health(addr) {
            if want(&h) {
                return h;
            }
            last = h;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("{what} did not happen within 60 s; last health: {last:#}");
}

fn daemon(dir: &Path, name: &str, port: u16, password: &str) -> (Child, SocketAddr) {
    let pw = dir.join(format!("{name}.pw"));
    std::fs::write(&pw, format!("{password}\n")).unwrap();
    let addr = child::free_port();
    let cfg = dir.join(format!("{name}.toml"));
    let text = format!(
        "[source]\nkind = \"stream\"\nurl = \"rtsp://cam@127.0.0.1:{port}/cam\"\npassword_file = \"{}\"\ntimeout_s = 5.0\n\
         [[target]]\nname = \"t\"\nroi = [56, 36, 48, 48]\n\
         [pipeline]\nstall_timeout_s = 6.0\nretry_initial_s = 0.2\nretry_max_s = 1.0\n\
         [server]\nlisten = \"{addr}\"\n[storage]\npath = \"{}\"\n",
        pw.display(),
        dir.join(format!("{name}.sqlite")).display()
    );
    std::fs::write(&cfg, &text).unwrap();
    Config::load(&cfg).unwrap();
    (child::spawn(&[], &cfg), addr)
}

/// Kills its processes when dropped, so a failing assertion leaves no server or daemon behind.
struct Reaper(Vec<Child>);

impl Drop for Reaper {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn up(h: &serde_json::Value) -> bool {
    h["sources"][0]["state"] == "up"
}

#[test]
fn an_rtsp_camera_is_tracked_survives_a_server_restart_and_hides_its_password() {
    let Some(python) = tools() else { return };
    let tmp = tempfile::tempdir().unwrap();
    // One period of a 3 px vertical sine at 10 frames/s, looped by the server.
    let scene = Config::parse(
        "[source]\nkind = \"synthetic\"\nwidth_px = 160\nheight_px = 120\nfps = 10.0\namplitude_px = 3.0\nfrequency_hz = 1.0\ndirection_deg = 90.0\nseed = 3\n[[target]]\nname = \"t\"\nroi = [56, 36, 48, 48]\n",
        "scene",
    )
    .unwrap();
    let dir = tmp.path().join("frames");
    frames::write_frames(&dir, &frames::scene_frames(&scene, 10));
    let (server, port) = serve(&python, &dir, 0);
    let server = Reaper(vec![server]);
    let (d, addr) = daemon(tmp.path(), "good", port, PASSWORD);
    let _daemons = Reaper(vec![d]);

    let h = wait_for(addr, "the stream up", up);
    let src = &h["sources"][0];
    assert_eq!(src["clock"], "receive");
    assert_eq!(
        (src["width_px"].as_u64(), src["height_px"].as_u64()),
        (Some(160), Some(120))
    );
    let desc = src["description"].as_str().unwrap();
    assert!(
        desc.starts_with("stream rtsp://cam:***@127.0.0.1:"),
        "{desc}"
    );

    // Samples move as served: over a few periods the vertical displacement spans the sine.
    let mut dy = Vec::new();
    let end = Instant::now() + Duration::from_secs(60);
    while Instant::now() < end && dy.len() < 80 {
        if let Some(body) = child::get(addr, "/api/v1/targets/t/latest") {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&body) {
                if let Some(y) = v["dy_px"].as_f64() {
                    dy.push(y);
                }
            }
        }
        std::thread::sleep(Duration::from_millis(40));
    }
    let (lo, hi) = dy
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &y| (a.min(y), b.max(y)));
    assert!(dy.len() >= 40, "{} samples", dy.len());
    assert!(
        (4.5..7.0).contains(&(hi - lo)),
        "peak to peak {:.3} px, served 6 px: {dy:?}",
        hi - lo
    );

    // Nothing the daemon shows holds the password.
    for path in [
        "/api/v1/health",
        "/metrics",
        "/api/v1/targets",
        "/api/v1/targets/t/latest",
    ] {
        let body = child::get(addr, path).unwrap_or_default();
        assert!(!body.contains(PASSWORD), "{path}: {body}");
    }

    // The server goes away: down, with a reason.
    drop(server);
    let h = wait_for(addr, "the stream down", |h| {
        h["sources"][0]["state"] == "down"
    });
    let reason = h["sources"][0]["reason"].as_str().unwrap().to_string();
    assert!(
        reason.contains("ffmpeg") || reason.contains("no frame"),
        "{reason}"
    );
    assert!(!reason.contains(PASSWORD), "{reason}");

    // It comes back on the same port: the same daemon picks it up.
    let _server = Reaper(vec![serve(&python, &dir, port).0]);
    let h = wait_for(addr, "the stream up again", up);
    assert!(
        h["sources"][0]["reconnects"].as_u64().unwrap() >= 1,
        "{h:#}"
    );

    // A wrong password: down, saying so, and not showing it.
    let (bad, bad_addr) = daemon(tmp.path(), "bad", port, "wrong-pw");
    let _bad = Reaper(vec![bad]);
    let h = wait_for(bad_addr, "the wrong password refused", |h| {
        h["sources"][0]["reason"]
            .as_str()
            .is_some_and(|r| r.contains("401"))
    });
    let reason = h["sources"][0]["reason"].as_str().unwrap();
    assert!(reason.contains("Unauthorized"), "{reason}");
    assert!(!reason.contains("wrong-pw"), "{reason}");
}
