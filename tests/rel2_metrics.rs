//! `/metrics` of the demo passes `promtool check metrics` (Prometheus' own parser and
//! linter, Debian package `prometheus`) with no problem reported (issue #21, item 8: the
//! store's rollup counter was in minutes, not the base unit). Under `CI` a missing promtool
//! fails the test; elsewhere it says it skipped.

#![allow(clippy::unwrap_used)]

mod child;

use std::io::Write;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use child::{free_port, BIN};

fn have_promtool() -> bool {
    let ok = Command::new("promtool")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var_os("CI").is_none(),
            "promtool is required under CI (apt-get install prometheus)"
        );
        eprintln!("skipped: promtool not installed (apt-get install prometheus)");
    }
    ok
}

#[test]
fn demo_metrics_pass_promtool_lint() {
    if !have_promtool() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let addr = free_port();
    let mut demo = Command::new(BIN)
        .args(["demo", "--quiet", "--listen", &addr.to_string()])
        .env("TMPDIR", tmp.path())
        .env("RUST_LOG", "error")
        .env_remove("NOTIFY_SOCKET")
        .env_remove("STATE_DIRECTORY")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Every family present: frames tracked and the store has committed.
    let t0 = Instant::now();
    let text = loop {
        if let Some(m) = child::get(addr, "/metrics") {
            let committed = m
                .lines()
                .find(|l| l.starts_with("dispwatch_store_commits_total"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse::<f64>().ok())
                .is_some_and(|v| v > 0.0);
            if committed {
                break m;
            }
        }
        if t0.elapsed() > Duration::from_secs(60) {
            let _ = demo.kill();
            panic!("the demo's /metrics never showed a store commit");
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let _ = demo.kill();
    let _ = demo.wait();
    assert!(
        !text.contains("minutes_rolled_up"),
        "the rollup counter is in base units now"
    );
    assert!(text.contains("dispwatch_store_rolled_up_seconds_total"));

    let mut p = Command::new("promtool")
        .args(["check", "metrics"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    p.stdin.take().unwrap().write_all(text.as_bytes()).unwrap();
    let out = p.wait_with_output().unwrap();
    let report = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success() && report.trim().is_empty(),
        "promtool check metrics: {report}"
    );
}
