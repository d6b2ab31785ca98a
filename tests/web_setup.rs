//! Target setup from the browser (issue #17): the write endpoints over a real socket
//! (tokens and roles, Origin, bad input, the file written with comments kept and a `.bak`,
//! the reload, the audit record), and the dashboard driven in a real headless Chromium
//! through the DevTools protocol (`cdp`): a region drawn with mouse events and saved, the
//! new target's samples on the page, the 1 h range served from `/history`, and screenshots
//! into docs/img/. The browser tests need `chromium` (see `child::require_tool`).

#![allow(clippy::unwrap_used)]

mod cdp;
mod child;
mod config_toml;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use config_toml::ConfigToml;
use dispwatch::api::settings::{Credential, Role};
use dispwatch::api::{self, ApiState};
use dispwatch::config::edit::ConfigFile;
use dispwatch::config::{Config, Secret};
use dispwatch::pipeline::{self, Handle};
use dispwatch::store::{self, StoreHandle, StoreOptions};
use serde_json::{json, Value};

const ADMIN: &str = "admin-secret";
const READER: &str = "read-secret";

/// The header comment every test file starts with (it must survive an edit).
const COMMENT: &str = "# site: pier 3, east camera (keep this comment)\n";

/// A daemon's API over a pipeline, a store and a config file, on 127.0.0.1:0.
struct Rig {
    _dir: tempfile::TempDir,
    file: PathBuf,
    handle: Handle,
    store: StoreHandle,
    server: Option<ApiServerTask>,
    addr: std::net::SocketAddr,
}

struct ApiServerTask {
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<std::io::Result<()>>,
}

fn scene() -> ConfigToml {
    ConfigToml::synthetic(640, 360)
        .realtime(60.0)
        .sine(2.0, 1.0)
        .mm_per_px(0.5)
        .target("span-1", [80, 120, 96, 96])
        .target("span-2", [320, 120, 96, 96])
        .raw(
            r#"
[[alarm]]
id = "deflection"
kind = "abs"
target = "span-1"   # the midspan rule
warning = { trigger_mm = 0.8, clear_mm = 0.5 }
alarm = { trigger_mm = 1.5, clear_mm = 1.2 }
fire_hold_s = 0.1
clear_hold_s = 5.0
"#,
        )
}

impl Rig {
    /// `tokens`: with an admin and a read token (else none, and `open_demo` decides).
    async fn start(tokens: bool, open_demo: bool) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let text = format!("{COMMENT}{}", scene().text());
        let file = dir.path().join("dispwatch.toml");
        std::fs::write(&file, &text).unwrap();
        let cfg = Config::parse(&text, "rig").unwrap();
        let handle = pipeline::start(&cfg).unwrap();
        let mut rx = handle.latest();
        tokio::time::timeout(Duration::from_secs(20), rx.wait_for(|b| b.is_some()))
            .await
            .expect("a batch within 20 s")
            .unwrap();
        let store =
            store::start_with_pipeline(StoreOptions::new(dir.path().join("h.sqlite")), &handle)
                .unwrap();
        let creds = if tokens {
            vec![
                Credential {
                    name: "crew".into(),
                    secret: Secret::new(ADMIN),
                    role: Role::Admin,
                },
                Credential {
                    name: "viewer".into(),
                    secret: Secret::new(READER),
                    role: Role::Read,
                },
            ]
        } else {
            Vec::new()
        };
        let alarms =
            dispwatch::alarm::AlarmsHandle::start(&cfg, &handle, Vec::new(), dir.path()).unwrap();
        let state = ApiState::new(handle.clone(), &cfg.server, None)
            .with_alarms(alarms)
            .with_credentials(creds)
            .with_store(store.clone())
            .with_setup(Arc::new(ConfigFile::on_disk(file.clone())), open_demo);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (stop, rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(api::serve(listener, state, async move {
            let _ = rx.await;
        }));
        Self {
            _dir: dir,
            file,
            handle,
            store,
            server: Some(ApiServerTask { stop, task }),
            addr,
        }
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    fn text(&self) -> String {
        std::fs::read_to_string(&self.file).unwrap()
    }

    fn backup(&self) -> PathBuf {
        self.file.with_file_name("dispwatch.toml.bak")
    }

    async fn stop(mut self) {
        if let Some(s) = self.server.take() {
            let _ = s.stop.send(());
            let _ = tokio::time::timeout(Duration::from_secs(5), s.task).await;
        }
        self.handle.shutdown(Duration::from_secs(5)).await;
        self.store.close(Duration::from_secs(5));
    }
}

/// `method url` with an optional bearer token, `Origin` and JSON body: status and JSON.
async fn call(
    method: reqwest::Method,
    url: &str,
    token: Option<&str>,
    origin: Option<&str>,
    body: Option<&Value>,
) -> (u16, Value) {
    let mut req = reqwest::Client::new().request(method, url);
    if let Some(t) = token {
        req = req.bearer_auth(t);
    }
    if let Some(o) = origin {
        req = req.header("Origin", o);
    }
    if let Some(b) = body {
        req = req.json(b);
    }
    let resp = req.send().await.unwrap();
    let status = resp.status().as_u16();
    let text = resp.text().await.unwrap();
    (
        status,
        serde_json::from_str(&text).unwrap_or(Value::String(text)),
    )
}

fn put_body(extra: Option<(&str, [u32; 4])>) -> Value {
    let mut targets = vec![
        json!({"name": "span-1", "roi": [80, 120, 96, 96]}),
        json!({"name": "span-2", "roi": [320, 120, 96, 96]}),
    ];
    if let Some((n, r)) = extra {
        targets.push(json!({"name": n, "roi": r}));
    }
    json!({ "targets": targets, "reference_roi": null })
}

const PUT: reqwest::Method = reqwest::Method::PUT;
const POST: reqwest::Method = reqwest::Method::POST;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn writes_need_an_admin_token_and_this_origin_and_change_nothing_otherwise() {
    let rig = Rig::start(true, false).await;
    let before = rig.text();
    let url = rig.url("/api/v1/targets");
    let body = put_body(Some(("span-3", [480, 200, 96, 96])));
    let (s, j) = call(PUT, &url, None, None, Some(&body)).await;
    assert_eq!(s, 401, "{j}");
    let (s, j) = call(PUT, &url, Some("wrong"), None, Some(&body)).await;
    assert_eq!(s, 401, "{j}");
    let (s, j) = call(PUT, &url, Some(READER), None, Some(&body)).await;
    assert_eq!(s, 403, "{j}");
    assert!(j["error"].as_str().unwrap().contains("role read"), "{j}");
    let (s, j) = call(
        PUT,
        &url,
        Some(ADMIN),
        Some("http://evil.example"),
        Some(&body),
    )
    .await;
    assert_eq!(s, 403, "{j}");
    assert!(j["error"].as_str().unwrap().contains("Origin"), "{j}");
    // Suggest is a setup endpoint too.
    let (s, _) = call(
        POST,
        &rig.url("/api/v1/suggest"),
        Some(READER),
        None,
        Some(&json!({"size_px": [64, 64]})),
    )
    .await;
    assert_eq!(s, 403);
    // A read token still reads.
    let (s, _) = call(reqwest::Method::GET, &url, Some(READER), None, None).await;
    assert_eq!(s, 200);
    assert_eq!(rig.text(), before, "nothing was written");
    assert!(!rig.backup().exists());
    assert!(rig.store.flush_blocking(Duration::from_secs(10)));
    assert!(rig.store.changes(10).unwrap().is_empty());
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_gets_400_naming_the_field_and_nothing_is_written() {
    let rig = Rig::start(true, false).await;
    let before = rig.text();
    let url = rig.url("/api/v1/targets");
    let cases = [
        (
            json!({"targets": [{"name": "span-1", "roi": [80, 120, 96, 96]}, {"name": "span-1", "roi": [320, 120, 96, 96]}]}),
            "targets[1].name",
        ),
        (
            json!({"targets": [{"name": "span-1", "roi": [80, 120, 96, 96]}, {"name": "span-2", "roi": [600, 120, 96, 96]}]}),
            "targets[1].roi",
        ),
        (
            json!({"targets": [{"name": "span-1", "roi": [80, 120, 96, 96]}], "reference_roi": [0, 0, 4000, 10]}),
            "reference_roi",
        ),
        // Renaming span-1 would orphan its alarm rule.
        (
            json!({"targets": [{"name": "mid", "roi": [80, 120, 96, 96]}, {"name": "span-2", "roi": [320, 120, 96, 96]}]}),
            "targets",
        ),
        (json!({"targets": [{"name": "x"}]}), "request body"),
        (
            json!({"targets": [{"name": "span-1", "roi": [80, 120, 96, 96]}, {"name": "span-2", "roi": [320, 120, 96, 96]}], "references": [{"roi": [480, 200, 96, 96]}, {"roi": [600, 300, 64, 64]}]}),
            "references[1].roi",
        ),
        (
            json!({"targets": [{"name": "span-1", "roi": [80, 120, 96, 96]}, {"name": "span-2", "roi": [320, 120, 96, 96]}], "reference_roi": [8, 280, 64, 64], "references": [{"roi": [560, 280, 64, 64]}]}),
            "references",
        ),
    ];
    for (body, field) in cases {
        let (s, j) = call(PUT, &url, Some(ADMIN), None, Some(&body)).await;
        assert_eq!(s, 400, "{body}: {j}");
        let e = j["error"].as_str().unwrap();
        assert!(e.starts_with(&format!("{field}:")), "{field}: {e}");
    }
    let (s, j) = call(
        POST,
        &rig.url("/api/v1/suggest"),
        Some(ADMIN),
        None,
        Some(&json!({"size_px": [64, 64], "count": 99})),
    )
    .await;
    assert_eq!(s, 400);
    assert!(j["error"].as_str().unwrap().starts_with("count:"), "{j}");
    // Over the body limit: 413 before routing.
    let huge = json!({"targets": [], "pad": "x".repeat(20_000)});
    let (s, _) = call(PUT, &url, Some(ADMIN), None, Some(&huge)).await;
    assert_eq!(s, 413);
    assert_eq!(rig.text(), before, "nothing was written");
    assert!(!rig.backup().exists());
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_good_edit_is_written_with_comments_kept_reloaded_and_recorded() {
    let rig = Rig::start(true, false).await;
    let before = rig.text();
    // The tracker's opinion first, as the page asks it.
    let (s, j) = call(
        POST,
        &rig.url("/api/v1/trackability"),
        Some(ADMIN),
        None,
        Some(&json!({"regions": [[80, 120, 96, 96], [0, 0, 40, 40]]})),
    )
    .await;
    assert_eq!(s, 200, "{j}");
    let first = &j["regions"][0];
    assert_eq!(first["trackable"], true, "{j}");
    assert!(!first["points"].as_array().unwrap().is_empty());
    assert!(first["min_eig"].as_f64().unwrap() > 0.0);
    assert!(j["regions"][1]["edge_warning"].is_string(), "{j}");
    let (s, j) = call(
        POST,
        &rig.url("/api/v1/suggest"),
        Some(ADMIN),
        None,
        Some(&json!({"size_px": [64, 64], "count": 3})),
    )
    .await;
    assert_eq!(s, 200, "{j}");
    assert!(!j["candidates"].as_array().unwrap().is_empty(), "{j}");

    let body = put_body(Some(("span-3", [480, 200, 96, 96])));
    let (s, j) = call(
        PUT,
        &rig.url("/api/v1/targets"),
        Some(ADMIN),
        None,
        Some(&body),
    )
    .await;
    assert_eq!(s, 200, "{j}");
    assert_eq!(j["by"], "crew");
    assert_eq!(j["recorded"], true);
    let now = rig.text();
    assert!(now.starts_with(COMMENT), "comment kept:\n{now}");
    assert!(now.contains("# the midspan rule"), "{now}");
    assert!(now.contains("name = \"span-3\""), "{now}");
    assert!(now.contains("roi = [480, 200, 96, 96]"), "{now}");
    assert_eq!(std::fs::read_to_string(rig.backup()).unwrap(), before);
    Config::parse(&now, "written").unwrap();
    // Reloaded: the new target's samples arrive.
    let rx = tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            if let Some(rx) = rig.handle.watch_target("span-3") {
                return rx;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("span-3 in the pipeline");
    let mut rx = rx;
    tokio::time::timeout(Duration::from_secs(20), rx.wait_for(|s| s.is_some()))
        .await
        .expect("a span-3 sample within 20 s")
        .unwrap();
    let changes = rig.store.changes(10).unwrap();
    assert_eq!(changes.len(), 1);
    assert_eq!(changes[0].who, "crew");
    assert_eq!(changes[0].action, "put_targets");
    assert!(changes[0].detail.contains("span-3"));
    // The audit trail is served too (a read token may look).
    let (s, j) = call(
        reqwest::Method::GET,
        &rig.url("/api/v1/changes?limit=5"),
        Some(READER),
        None,
        None,
    )
    .await;
    assert_eq!(s, 200, "{j}");
    assert_eq!(j["changes"][0]["who"], "crew", "{j}");
    assert_eq!(j["changes"][0]["action"], "put_targets", "{j}");
    assert_eq!(
        j["changes"][0]["detail"]["targets"][2]["name"], "span-3",
        "{j}"
    );
    let (s, j) = call(
        reqwest::Method::GET,
        &rig.url("/api/v1/changes?limit=0"),
        Some(READER),
        None,
        None,
    )
    .await;
    assert_eq!(s, 400, "{j}");
    assert!(j["error"].as_str().unwrap().contains("limit '0'"), "{j}");
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn several_reference_regions_are_saved_as_reference_tables_and_tracked() {
    let rig = Rig::start(true, false).await;
    // Two textured regions away from the targets: where span-3 goes in the test above, and
    // the best the page's "suggest" finds elsewhere (the demo scene's background is mostly
    // flat).
    let (s, j) = call(
        POST,
        &rig.url("/api/v1/suggest"),
        Some(ADMIN),
        None,
        Some(&json!({"size_px": [64, 64], "count": 1, "avoid": [[80, 120, 96, 96], [320, 120, 96, 96], [480, 200, 96, 96]]})),
    )
    .await;
    assert_eq!(s, 200, "{j}");
    let roi = |i: usize| -> Vec<u64> {
        j["candidates"][i]["roi"]
            .as_array()
            .unwrap_or_else(|| panic!("a suggestion: {j}"))
            .iter()
            .map(|v| v.as_u64().unwrap())
            .collect()
    };
    let (left, right) = (roi(0), vec![480, 200, 96, 96]);
    let mut body = put_body(None);
    body["references"] = json!([
        {"name": "left pier", "roi": left},
        {"roi": right},
    ]);
    let (s, j) = call(
        PUT,
        &rig.url("/api/v1/targets"),
        Some(ADMIN),
        None,
        Some(&body),
    )
    .await;
    assert_eq!(s, 200, "{j}");
    assert_eq!(j["references"].as_array().map(Vec::len), Some(2), "{j}");
    let now = rig.text();
    assert_eq!(now.matches("[[reference]]").count(), 2, "{now}");
    assert!(now.contains("# the midspan rule"), "{now}");
    let cfg = Config::parse(&now, "written").unwrap();
    assert_eq!(cfg.references[0].name.as_deref(), Some("left pier"));
    assert_eq!(cfg.references[1].roi.map(u64::from).to_vec(), right);
    // The pipeline runs with both, and the API lists them.
    assert_eq!(rig.handle.settings().reference_rois().len(), 2);
    let (s, list) = call(
        reqwest::Method::GET,
        &rig.url("/api/v1/targets"),
        Some(READER),
        None,
        None,
    )
    .await;
    assert_eq!(s, 200);
    assert_eq!(list["references"][0]["name"], "left pier", "{list}");
    assert_eq!(list["references"][1]["roi"]["x"], right[0], "{list}");
    // Back to none: every [[reference]] table goes.
    body["references"] = json!([]);
    let (s, j) = call(
        PUT,
        &rig.url("/api/v1/targets"),
        Some(ADMIN),
        None,
        Some(&body),
    )
    .await;
    assert_eq!(s, 200, "{j}");
    assert!(!rig.text().contains("[[reference]]"), "{}", rig.text());
    assert!(rig.handle.settings().reference_rois().is_empty());
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_an_admin_token_the_setup_endpoints_do_not_exist() {
    let rig = Rig::start(false, false).await;
    let body = put_body(None);
    let (s, _) = call(PUT, &rig.url("/api/v1/targets"), None, None, Some(&body)).await;
    assert_eq!(s, 405, "GET only");
    let (s, _) = call(
        POST,
        &rig.url("/api/v1/suggest"),
        None,
        None,
        Some(&json!({"size_px": [64, 64]})),
    )
    .await;
    assert_eq!(s, 404);
    let (s, j) = call(
        reqwest::Method::GET,
        &rig.url("/api/v1/setup"),
        None,
        None,
        None,
    )
    .await;
    assert_eq!(s, 200);
    assert_eq!(j["enabled"], false);
    assert!(j["why"].as_str().unwrap().contains("admin token"));
    rig.stop().await;
    // The demo on loopback: open without a token.
    let demo = Rig::start(false, true).await;
    let (s, j) = call(
        PUT,
        &demo.url("/api/v1/targets"),
        None,
        None,
        Some(&put_body(None)),
    )
    .await;
    assert_eq!(s, 200, "{j}");
    assert_eq!(j["by"], "anonymous");
    demo.stop().await;
}

/// Where the screenshots go (docs/img/ of the repository).
fn img_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/img")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn setup_and_ranges_in_chromium() {
    if !child::require_tool(cdp::CHROMIUM) {
        return;
    }
    let rig = Rig::start(true, false).await;
    let before = rig.text();
    let mut b = cdp::Browser::launch(1280, 900).await;
    let page = format!("http://{}/?token={ADMIN}", rig.addr);
    b.navigate(&page).await;
    b.wait_for("document.body.dataset.samples > 0", Duration::from_secs(20))
        .await;
    b.wait_for(
        "document.querySelectorAll('#plots canvas').length >= 2",
        Duration::from_secs(10),
    )
    .await;
    // 1 h range: the plots' points come from /history.
    b.eval("document.querySelector('[data-range=\"3600\"]').click()")
        .await;
    b.wait_for(
        "Number(document.body.dataset.historyPoints) > 0 && document.body.dataset.range === '3600'",
        Duration::from_secs(20),
    )
    .await;
    let fetched = b
        .eval("JSON.stringify(window.dispwatch.historyRequests.slice(-2))")
        .await;
    assert!(
        fetched
            .as_str()
            .unwrap()
            .contains("/api/v1/targets/span-1/history"),
        "{fetched}"
    );
    b.eval("document.querySelector('[data-range=\"live\"]').click()")
        .await;
    // A few seconds of the live sine and the alarm's transitions, for the screenshot.
    b.wait_for(
        "document.querySelectorAll('#transitions td.firing').length > 0 && document.body.dataset.samples > 600",
        Duration::from_secs(30),
    )
    .await;
    b.screenshot(&img_dir().join("dashboard-desktop.png")).await;
    // A suspect sample's line says why, and its standard error.
    let line = b
        .eval(
            "(() => { push({name: 'span-1', wall_time_ms: Date.now(), dx_px: 0.5, dy_px: 0.25, dx_mm: null, dy_mm: null, status: 'suspect', quality: {sigma_px: 0.05, doubts: ['period', 'camera_lost']}}); drawAll(); return [...document.querySelectorAll('#plots .now')].map((e) => e.textContent).join('|'); })()",
        )
        .await;
    let line = line.as_str().unwrap_or_default();
    assert!(
        line.contains("σ 0.0500 px suspect period, camera lost"),
        "{line}"
    );

    // Setup: draw a region on the snapshot with the mouse, name it, save.
    b.eval("document.querySelector('#setup-toggle').click()")
        .await;
    b.wait_for(
        "window.dispwatch.setup && window.dispwatch.setup.ready",
        Duration::from_secs(15),
    )
    .await;
    // The snapshot's box on the page, to turn frame px into page coordinates.
    let r = b
        .eval("JSON.stringify(window.dispwatch.setup.frameToPage(480, 200).concat(window.dispwatch.setup.frameToPage(576, 296)))")
        .await;
    let r: Vec<f64> = serde_json::from_str(r.as_str().unwrap()).unwrap();
    b.drag((r[0], r[1]), (r[2], r[3])).await;
    b.wait_for(
        "window.dispwatch.setup.regions.length === 3 && window.dispwatch.setup.checked === 3",
        Duration::from_secs(15),
    )
    .await;
    b.eval("window.dispwatch.setup.rename(2, 'span-3')").await;
    b.screenshot(&img_dir().join("setup.png")).await;
    b.eval("document.querySelector('#setup-save').click()")
        .await;
    b.wait_for(
        "document.querySelector('#setup-status').dataset.state === 'saved'",
        Duration::from_secs(20),
    )
    .await;
    let now = rig.text();
    assert_ne!(now, before);
    assert!(now.starts_with(COMMENT), "{now}");
    let cfg = Config::parse(&now, "after").unwrap();
    assert_eq!(cfg.targets.len(), 3);
    assert_eq!(cfg.targets[2].name, "span-3");
    let roi = cfg.targets[2].roi;
    for (got, want) in roi.iter().zip([480, 200, 96, 96]) {
        assert!((*got as i64 - want).abs() <= 2, "{roi:?}");
    }
    // The new target's samples arrive on the page.
    b.wait_for(
        "(window.dispwatch.sampleCounts['span-3'] || 0) > 0",
        Duration::from_secs(30),
    )
    .await;

    // Without the token, and from a foreign origin, nothing changes.
    let after = rig.text();
    let status = b
        .eval_async(
            "fetch('/api/v1/targets', {method: 'PUT', headers: {'Content-Type': 'application/json'}, body: JSON.stringify({targets: []})}).then(r => r.status)",
        )
        .await;
    assert_eq!(status, json!(401));
    assert_eq!(rig.text(), after);
    let (s, _) = call(
        PUT,
        &rig.url("/api/v1/targets"),
        Some(ADMIN),
        Some("http://evil.example"),
        Some(&put_body(None)),
    )
    .await;
    assert_eq!(s, 403);
    assert_eq!(rig.text(), after);

    // Phone width.
    b.viewport(390, 844, true).await;
    b.navigate(&page).await;
    b.wait_for("document.body.dataset.samples > 0", Duration::from_secs(20))
        .await;
    let overflow = b
        .eval("document.documentElement.scrollWidth <= window.innerWidth + 1")
        .await;
    assert_eq!(
        overflow,
        json!(true),
        "no sideways scrolling at phone width"
    );
    b.screenshot(&img_dir().join("dashboard-phone.png")).await;
    b.close().await;
    rig.stop().await;
}

/// The real binary: `dispwatch run` with a named admin token passes its config file to the
/// setup endpoints, and a PUT rewrites that file and reloads it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_daemon_edits_its_own_config_file() {
    let dir = tempfile::tempdir().unwrap();
    let tok = dir.path().join("crew.token");
    std::fs::write(&tok, format!("{ADMIN}\n")).unwrap();
    let addr = child::free_port();
    let listen_line = format!("listen = \"{addr}\"");
    let base = scene()
        .listen(addr.to_string().as_str())
        .storage(&dir.path().join("state"))
        .text();
    assert!(base.contains(&listen_line), "{base}");
    let tokens = format!(
        "{listen_line}\ntokens = [{{ name = \"crew\", token_file = \"{}\", role = \"admin\" }}]",
        tok.display()
    );
    let text = format!("{COMMENT}{}", base.replace(&listen_line, &tokens));
    let file = dir.path().join("dispwatch.toml");
    std::fs::write(&file, &text).unwrap();
    Config::parse(&text, "daemon test").unwrap();
    // Killed on drop, also when an assertion below fails.
    struct Killed(std::process::Child);
    impl Drop for Killed {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let _daemon = Killed(child::spawn(&[], &file));
    child::wait_health(addr, "up", Duration::from_secs(30), |h| {
        h["targets"][0]["status"] == "ok"
    })
    .await;
    let url = format!("http://{addr}/api/v1/targets");
    let (s, j) = call(
        PUT,
        &url,
        Some(ADMIN),
        None,
        Some(&put_body(Some(("span-3", [480, 200, 96, 96])))),
    )
    .await;
    assert_eq!(s, 200, "{j}");
    assert_eq!(j["by"], "crew");
    let now = std::fs::read_to_string(&file).unwrap();
    assert!(now.starts_with(COMMENT) && now.contains("span-3"), "{now}");
    assert_eq!(
        std::fs::read_to_string(dir.path().join("dispwatch.toml.bak")).unwrap(),
        text
    );
    // The new target's samples arrive (its status is the tracker's business).
    let t0 = std::time::Instant::now();
    let mut last = Value::Null;
    let tracked = loop {
        if let Some(h) = child::health(addr) {
            let seen = h["targets"].as_array().is_some_and(|t| {
                t.iter()
                    .any(|t| t["name"] == "span-3" && t["frame_index"].is_u64())
            });
            last = h;
            if seen {
                break true;
            }
        }
        if t0.elapsed() > Duration::from_secs(30) {
            break false;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert!(tracked, "span-3 never sampled; last health: {last}");
}

/// Not a check, a measurement (ignored by default; nothing here is asserted on time): 16
/// targets at 60 frames/s into the page at desktop size for 20 s, then the page's own
/// figures: samples received, draws, mean and worst cost of drawing every plot, and the
/// longest gap between two animation frames. Run with
/// `cargo test --test web_setup -- --ignored sixteen_targets --nocapture`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "a measurement: run it by name with --ignored --nocapture"]
async fn sixteen_targets_at_60_fps_in_chromium() {
    if !child::require_tool(cdp::CHROMIUM) {
        return;
    }
    let mut c = ConfigToml::synthetic(1280, 720)
        .realtime(60.0)
        .sine(2.0, 1.0)
        .mm_per_px(0.5);
    for i in 0..16u32 {
        c = c.target(
            &format!("t{i:02}"),
            [20 + (i % 8) * 156, 100 + (i / 8) * 300, 96, 96],
        );
    }
    let cfg = Config::parse(&c.text(), "sixteen").unwrap();
    let handle = pipeline::start(&cfg).unwrap();
    let state = ApiState::new(handle.clone(), &cfg.server, None);
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, rx) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(api::serve(listener, state, async move {
        let _ = rx.await;
    }));
    let mut b = cdp::Browser::launch(1280, 900).await;
    b.navigate(&format!("http://{addr}/")).await;
    b.wait_for("document.body.dataset.samples > 0", Duration::from_secs(20))
        .await;
    b.eval("window.dispwatch.draw = {count: 0, totalMs: 0, maxMs: 0, maxFrameGapMs: 0}; window.dispwatch.t0 = [Date.now(), Number(document.body.dataset.samples)]").await;
    tokio::time::sleep(Duration::from_secs(20)).await;
    let r = b
        .eval("JSON.stringify(Object.assign({}, window.dispwatch.draw, {samples: Number(document.body.dataset.samples) - window.dispwatch.t0[1], seconds: (Date.now() - window.dispwatch.t0[0]) / 1000}))")
        .await;
    let v: Value = serde_json::from_str(r.as_str().unwrap()).unwrap();
    let draws = v["count"].as_f64().unwrap();
    eprintln!(
        "16 targets: {:.0} samples/s received, {} draws, drawing all plots {:.2} ms mean, {:.2} ms worst, longest frame gap {:.1} ms",
        v["samples"].as_f64().unwrap() / v["seconds"].as_f64().unwrap(),
        draws,
        v["totalMs"].as_f64().unwrap() / draws.max(1.0),
        v["maxMs"].as_f64().unwrap(),
        v["maxFrameGapMs"].as_f64().unwrap(),
    );
    assert!(v["samples"].as_f64().unwrap() > 0.0);
    drop(b);
    let _ = stop.send(());
    let _ = task.await;
    handle.shutdown(Duration::from_secs(5)).await;
}
