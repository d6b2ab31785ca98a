//! A small Chrome DevTools Protocol client over tokio-tungstenite, enough to drive the
//! dashboard in Debian's headless `chromium`: start it on `--remote-debugging-port=0`, read
//! the port from `DevToolsActivePort` in its profile folder, attach to the page, then
//! `Page.navigate`, `Runtime.evaluate`, `Input.dispatchMouseEvent`,
//! `Emulation.setDeviceMetricsOverride` and `Page.captureScreenshot`.
//!
//! The browser is killed when the [`Browser`] is dropped (also when a test panics). A test
//! file using it also has `mod child;` (the shared Chromium flags).
#![allow(dead_code, clippy::unwrap_used)]

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::Message;

/// The browser (Debian package `chromium`).
pub const CHROMIUM: &str = "chromium";

type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// One headless Chromium with one page.
pub struct Browser {
    child: Child,
    _profile: tempfile::TempDir,
    ws: Socket,
    next_id: u64,
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Decodes standard base64 (the screenshot's encoding).
fn base64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        } as u32)
    };
    let mut out = Vec::with_capacity(s.len() * 3 / 4);
    let (mut acc, mut bits) = (0u32, 0);
    for v in s.bytes().filter_map(val) {
        acc = (acc << 6) | v;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    out
}

impl Browser {
    /// Starts Chromium with a `width` x `height` window and attaches to its page.
    pub async fn launch(width: u32, height: u32) -> Self {
        let profile = tempfile::tempdir().unwrap();
        let child = Command::new(CHROMIUM)
            .args(crate::child::CHROMIUM_FLAGS)
            .args(["--remote-debugging-port=0", "--remote-allow-origins=*"])
            .arg(format!("--window-size={width},{height}"))
            .arg(format!("--user-data-dir={}", profile.path().display()))
            .arg("about:blank")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let port_file = profile.path().join("DevToolsActivePort");
        let t0 = Instant::now();
        let port: u16 = loop {
            if let Ok(t) = std::fs::read_to_string(&port_file) {
                if let Some(p) = t.lines().next().and_then(|l| l.trim().parse().ok()) {
                    break p;
                }
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "chromium wrote no DevToolsActivePort within 30 s"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        // The page target's socket (the list may be empty for a moment).
        let list_url = format!("http://127.0.0.1:{port}/json/list");
        let ws_url = loop {
            if let Ok(r) = reqwest::get(&list_url).await {
                if let Ok(v) = r.json::<Value>().await {
                    let page = v.as_array().and_then(|a| {
                        a.iter()
                            .find(|t| t["type"] == "page")
                            .and_then(|t| t["webSocketDebuggerUrl"].as_str().map(str::to_string))
                    });
                    if let Some(u) = page {
                        break u;
                    }
                }
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "chromium listed no page within 30 s"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        let (ws, _) = tokio_tungstenite::connect_async(ws_url.as_str())
            .await
            .unwrap();
        let mut b = Self {
            child,
            _profile: profile,
            ws,
            next_id: 1,
        };
        b.call("Page.enable", json!({})).await;
        b.call("Runtime.enable", json!({})).await;
        b.viewport(width, height, false).await;
        b
    }

    /// Sends one command and waits for its answer (events meanwhile are skipped).
    pub async fn call(&mut self, method: &str, params: Value) -> Value {
        let id = self.next_id;
        self.next_id += 1;
        let msg = json!({"id": id, "method": method, "params": params}).to_string();
        self.ws.send(Message::text(msg)).await.unwrap();
        let deadline = Duration::from_secs(60);
        let answer = tokio::time::timeout(deadline, async {
            while let Some(m) = self.ws.next().await {
                let Ok(Message::Text(t)) = m else { continue };
                let v: Value = serde_json::from_str(t.as_str()).unwrap();
                if v["id"] == id {
                    return v;
                }
            }
            panic!("the DevTools socket closed during {method}");
        })
        .await
        .unwrap_or_else(|_| panic!("{method}: no answer within {deadline:?}"));
        assert!(answer.get("error").is_none(), "{method}: {answer}");
        answer["result"].clone()
    }

    /// Loads `url` and waits for its `load` event's readiness (document complete).
    pub async fn navigate(&mut self, url: &str) {
        self.call("Page.navigate", json!({"url": url})).await;
        self.wait_for(
            "document.readyState === 'complete'",
            Duration::from_secs(20),
        )
        .await;
    }

    /// Evaluates `expr` in the page; its value (exceptions fail the test).
    pub async fn eval(&mut self, expr: &str) -> Value {
        let r = self
            .call(
                "Runtime.evaluate",
                json!({"expression": expr, "returnByValue": true}),
            )
            .await;
        assert!(r.get("exceptionDetails").is_none(), "{expr}: {r}");
        r["result"]["value"].clone()
    }

    /// As [`Browser::eval`], awaiting the promise `expr` gives.
    pub async fn eval_async(&mut self, expr: &str) -> Value {
        let r = self
            .call(
                "Runtime.evaluate",
                json!({"expression": expr, "returnByValue": true, "awaitPromise": true}),
            )
            .await;
        assert!(r.get("exceptionDetails").is_none(), "{expr}: {r}");
        r["result"]["value"].clone()
    }

    /// Polls `expr` until it is true (panics with the page's `#status-line` after `patience`).
    pub async fn wait_for(&mut self, expr: &str, patience: Duration) {
        let t0 = Instant::now();
        loop {
            let r = self
                .call(
                    "Runtime.evaluate",
                    json!({"expression": format!("!!({expr})"), "returnByValue": true}),
                )
                .await;
            if r["result"]["value"] == json!(true) {
                return;
            }
            if t0.elapsed() > patience {
                let why = self
                    .call(
                        "Runtime.evaluate",
                        json!({"expression": "document.body ? document.body.dataset.lastError || '' : ''", "returnByValue": true}),
                    )
                    .await;
                panic!(
                    "never true within {patience:?}: {expr} (page error: {})",
                    why["result"]["value"]
                );
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    async fn mouse(&mut self, kind: &str, x: f64, y: f64, buttons: u32) {
        self.call(
            "Input.dispatchMouseEvent",
            json!({"type": kind, "x": x, "y": y, "button": "left", "buttons": buttons, "clickCount": 1}),
        )
        .await;
    }

    /// Presses the left button at `from`, moves to `to` in steps and releases there.
    pub async fn drag(&mut self, from: (f64, f64), to: (f64, f64)) {
        self.mouse("mouseMoved", from.0, from.1, 0).await;
        self.mouse("mousePressed", from.0, from.1, 1).await;
        for k in 1..=8 {
            let t = f64::from(k) / 8.0;
            let (x, y) = (from.0 + (to.0 - from.0) * t, from.1 + (to.1 - from.1) * t);
            self.mouse("mouseMoved", x, y, 1).await;
        }
        self.mouse("mouseReleased", to.0, to.1, 0).await;
    }

    /// Sets the page's size (`mobile`: a phone's viewport and touch emulation off).
    pub async fn viewport(&mut self, width: u32, height: u32, mobile: bool) {
        self.call(
            "Emulation.setDeviceMetricsOverride",
            json!({"width": width, "height": height, "deviceScaleFactor": 1, "mobile": mobile}),
        )
        .await;
    }

    /// A PNG of the page as it is now, written to `path`.
    pub async fn screenshot(&mut self, path: &Path) {
        let r = self
            .call("Page.captureScreenshot", json!({"format": "png"}))
            .await;
        let png = base64_decode(r["data"].as_str().unwrap());
        if let Some(d) = path.parent() {
            std::fs::create_dir_all(d).unwrap();
        }
        std::fs::write(path, &png).unwrap();
    }

    /// Closes the browser (killed: nothing of its profile is kept).
    pub async fn close(self) {
        drop(self);
    }
}
