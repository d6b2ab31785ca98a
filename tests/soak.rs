//! Soak test, run by hand (issue #8): the daemon's pipeline and API for an hour of wall time
//! with the synthetic scene at 4x real time (so four hours of source time), with faults
//! injected on a 20 s schedule: the source down for 2 s, a second of invalid frames
//! (all-zero and wrong-size), a reload of the tracker parameters, a stream client that
//! never reads. At the end: the counters add up, nothing panicked, the healthy stream client
//! saw no gap, and open files and memory did not grow beyond a small slack.
//!
//! ```sh
//! cargo test --release --test soak -- --ignored --nocapture                  # 1 h
//! DISPWATCH_SOAK_S=20 cargo test --release --test soak -- --ignored --nocapture
//! ```
//!
//! `DISPWATCH_SOAK_S` is the wall time, s (default 3600).

#![allow(clippy::unwrap_used)]

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use dispwatch::api::{self, ApiState};
use dispwatch::capture::replay::MemoryReplay;
use dispwatch::capture::synthetic::SyntheticScene;
use dispwatch::capture::{CapturedFrame, FrameSource, SourceError, SourceInfo};
use dispwatch::config::{Config, Pace, SourceConfig};
use dispwatch::pipeline::{self, PipelineOptions, SourceState};
use dispwatch::track::{Frame, Roi};
use futures_util::StreamExt;
use tokio::net::{TcpListener, TcpSocket};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

/// Source time runs this many times faster than the wall clock.
const SPEEDUP: f64 = 4.0;
/// Nominal frame rate of the scene, frames/s of source time.
const SCENE_FPS: f64 = 30.0;

const MODE_OK: u8 = 0;
const MODE_DOWN: u8 = 1;
const MODE_GARBAGE: u8 = 2;

/// The scene replayed from memory at `SPEEDUP` x real time, with faults switched by `mode`.
struct Faulty {
    inner: MemoryReplay,
    mode: Arc<AtomicU8>,
    black: Arc<Frame>,
    small: Arc<Frame>,
    n: u64,
}

impl FrameSource for Faulty {
    fn describe(&self) -> String {
        "soak scene".into()
    }
    fn open(&mut self) -> Result<SourceInfo, SourceError> {
        if self.mode.load(Ordering::SeqCst) == MODE_DOWN {
            return Err(SourceError::Open {
                what: self.describe(),
                reason: "injected: camera unplugged".into(),
            });
        }
        self.inner.open()
    }
    fn next_frame(&mut self, t: Duration) -> Result<Option<CapturedFrame>, SourceError> {
        let mode = self.mode.load(Ordering::SeqCst);
        if mode == MODE_DOWN {
            return Err(SourceError::Read {
                what: self.describe(),
                reason: "injected: camera unplugged".into(),
            });
        }
        let mut f = self.inner.next_frame(t)?;
        self.n += 1;
        if let (MODE_GARBAGE, Some(f)) = (mode, f.as_mut()) {
            // Two of three frames bad, so the source stays up (a valid frame within the
            // stall timeout) while invalid frames are counted.
            match self.n % 3 {
                0 => f.frame = self.black.clone(),
                1 => f.frame = self.small.clone(),
                _ => {}
            }
        }
        Ok(f)
    }
    fn close(&mut self) {}
}

fn config() -> Config {
    let text = format!(
        r#"
[source]
kind = "synthetic"
width_px = 320
height_px = 240
fps = {SCENE_FPS}
pace = "realtime"
amplitude_px = 2.0
frequency_hz = 0.5
noise_sigma = 1.0
[[target]]
name = "a"
roi = [40, 60, 64, 64]
[[target]]
name = "b"
roi = [200, 60, 64, 64]
[pipeline]
stall_timeout_s = 0.5
retry_initial_s = 0.05
retry_max_s = 0.5
broadcast_capacity = 1024
[server]
max_ws_clients = 16
ws_max_behind_s = 1.0
send_buffer_bytes = 4096
header_read_timeout_s = 2.0
"#
    );
    Config::parse(&text, "soak").unwrap()
}

fn open_fds() -> usize {
    std::fs::read_dir("/proc/self/fd").unwrap().count()
}

fn rss_bytes() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap();
    statm
        .split_whitespace()
        .nth(1)
        .unwrap()
        .parse::<u64>()
        .unwrap()
        * 4096
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A stream client that connects and then never reads.
async fn stalled_client(addr: SocketAddr) -> Ws {
    let sock = TcpSocket::new_v4().unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    let tcp = sock.connect(addr).await.unwrap();
    let req = format!("ws://{addr}/api/v1/stream")
        .into_client_request()
        .unwrap();
    let (ws, _) =
        tokio_tungstenite::client_async(req, tokio_tungstenite::MaybeTlsStream::Plain(tcp))
            .await
            .unwrap();
    ws
}

#[derive(Default)]
struct Follow {
    samples: AtomicU64,
    gaps: AtomicU64,
    lags: AtomicU64,
}

/// A healthy stream client on target `a`: counts samples, gaps in frame indices, lag notices.
async fn healthy_client(addr: SocketAddr, stats: Arc<Follow>, stop: Arc<AtomicBool>) {
    let req = format!("ws://{addr}/api/v1/stream?targets=a")
        .into_client_request()
        .unwrap();
    let (mut ws, _) = tokio_tungstenite::connect_async(req).await.unwrap();
    let mut last: Option<u64> = None;
    while !stop.load(Ordering::SeqCst) {
        let msg = match tokio::time::timeout(Duration::from_millis(200), ws.next()).await {
            Err(_) => continue,
            Ok(Some(Ok(Message::Text(t)))) => t,
            Ok(Some(Ok(_))) => continue,
            Ok(_) => break,
        };
        let j: serde_json::Value = serde_json::from_str(&msg).unwrap();
        match j["type"].as_str() {
            Some("sample") => {
                let i = j["frame_index"].as_u64().unwrap();
                if last.is_some_and(|l| i != l + 1) {
                    stats.gaps.fetch_add(1, Ordering::Relaxed);
                }
                last = Some(i);
                stats.samples.fetch_add(1, Ordering::Relaxed);
            }
            Some("lag") => {
                stats.lags.fetch_add(1, Ordering::Relaxed);
            }
            _ => {}
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "soak test, run by hand: see the file's doc"]
async fn soak_at_4x_real_time_with_injected_faults() {
    let wall_s: f64 = std::env::var("DISPWATCH_SOAK_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3600.0);
    let cfg = config();
    let SourceConfig::Synthetic(syn) = &cfg.source else {
        unreachable!()
    };
    let rois: Vec<Roi> = cfg.targets.iter().map(|t| t.roi()).collect();
    let mut scene = SyntheticScene::new(syn, &rois, None, None);
    // Two seconds of scene, looped (its motion period), replayed 4x faster than real time.
    let frames: Vec<Frame> = (0..(2.0 * SCENE_FPS) as u64)
        .map(|i| scene.render(i))
        .collect();
    let mode = Arc::new(AtomicU8::new(MODE_OK));
    let src = Faulty {
        inner: MemoryReplay::new(frames, SCENE_FPS * SPEEDUP, Pace::Realtime, None),
        mode: mode.clone(),
        black: Arc::new(Frame::from_u8(320, 240, vec![0; 320 * 240]).unwrap()),
        small: Arc::new(Frame::from_u8(160, 120, vec![77; 160 * 120]).unwrap()),
        n: 0,
    };
    let handle = pipeline::start_with(&cfg, Box::new(src), PipelineOptions::default()).unwrap();
    let state = ApiState::new(handle.clone(), &cfg.server, None);
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(api::serve(listener, state, async move {
        let _ = stop_rx.await;
    }));

    let follow = Arc::new(Follow::default());
    let stop = Arc::new(AtomicBool::new(false));
    let healthy = tokio::spawn(healthy_client(addr, follow.clone(), stop.clone()));
    let mut stalled = Some(stalled_client(addr).await);

    // Warm up before the baseline: buffers, pyramids and the history fill first.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let (fds0, rss0) = (open_fds(), rss_bytes());
    println!(
        "soak: {wall_s} s wall at {SPEEDUP}x; start: {fds0} fds, {} MiB RSS",
        rss0 >> 20
    );
    let t0 = Instant::now();
    let (mut downs, mut garbage, mut reloads, mut stalls) = (0u32, 0u32, 0u32, 0u32);
    let mut window_px = 21u32;
    let mut tick = 0u64;
    while t0.elapsed().as_secs_f64() < wall_s {
        // A fault schedule on a 20 s period (so a 20 s run sees each fault once).
        match tick % 20 {
            3 => {
                mode.store(MODE_DOWN, Ordering::SeqCst);
                downs += 1;
            }
            5 => mode.store(MODE_OK, Ordering::SeqCst),
            9 => {
                mode.store(MODE_GARBAGE, Ordering::SeqCst);
                garbage += 1;
            }
            10 => mode.store(MODE_OK, Ordering::SeqCst),
            13 => {
                let mut new = (*handle.settings()).clone();
                window_px = if window_px == 21 { 25 } else { 21 };
                new.tracker.window_px = Some(window_px);
                let report = handle.reload(new).unwrap();
                assert!(!report.source_restarted);
                reloads += 1;
            }
            16 => {
                // A fresh stalled client; the previous one was closed as slow by now.
                stalled = Some(stalled_client(addr).await);
                stalls += 1;
            }
            _ => {}
        }
        tick += 1;
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
    mode.store(MODE_OK, Ordering::SeqCst);
    let mut rx = handle.watch_source();
    tokio::time::timeout(
        Duration::from_secs(10),
        rx.wait_for(|s| s.state == SourceState::Up),
    )
    .await
    .expect("the source came back up after the last fault")
    .unwrap();
    stop.store(true, Ordering::SeqCst);
    healthy.await.unwrap();
    drop(stalled);
    let _ = stop_tx.send(());
    tokio::time::timeout(Duration::from_secs(30), server)
        .await
        .expect("the server stops")
        .unwrap()
        .unwrap();
    let report = handle.shutdown(Duration::from_secs(10)).await;
    let (fds1, rss1) = (open_fds(), rss_bytes());
    let c = report.counters;
    let st = handle.source_status();
    println!(
        "soak: end after {:.0} s: {fds1} fds, {} MiB RSS (start {fds0} fds, {} MiB)",
        t0.elapsed().as_secs_f64(),
        rss1 >> 20,
        rss0 >> 20
    );
    println!(
        "soak: faults: {downs} down, {garbage} garbage, {reloads} reloads, {stalls} stalled \
         clients; source restarts {}",
        st.restarts
    );
    println!("soak: counters {c:?}");
    println!(
        "soak: healthy client: {} samples, {} gaps, {} lag notices",
        follow.samples.load(Ordering::Relaxed),
        follow.gaps.load(Ordering::Relaxed),
        follow.lags.load(Ordering::Relaxed)
    );
    assert!(report.clean, "threads stopped in time");
    assert_eq!(c.produced, c.tracked + c.dropped + c.in_flight);
    assert!(c.produced > 0 && c.invalid > 0, "{c:?}");
    assert!(st.restarts >= u64::from(downs), "{st:?}");
    assert!(follow.samples.load(Ordering::Relaxed) > 0);
    assert_eq!(
        follow.lags.load(Ordering::Relaxed),
        0,
        "the healthy client lagged"
    );
    // Batches skipped by a slow stream client or a restart are not gaps the healthy client
    // may see; frames the ring dropped are (the frame index jumps), so allow those.
    assert!(
        follow.gaps.load(Ordering::Relaxed) <= c.dropped,
        "gaps beyond the ring's drops"
    );
    assert!(fds1 <= fds0 + 8, "descriptors grew: {fds0} -> {fds1}");
    assert!(
        rss1 <= rss0 + 64 * 1024 * 1024,
        "memory grew: {} -> {} MiB",
        rss0 >> 20,
        rss1 >> 20
    );
}
