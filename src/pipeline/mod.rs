//! The daemon's pipeline: a capture thread feeds a bounded ring, a tracker worker thread
//! turns frames into samples, a fan-out publishes them. Wiring only: no math, no HTTP.
//!
//! ```text
//! FrameSource --(capture thread: pacing, backoff)--> Ring (drop-oldest | block)
//!     --(tracker thread: Tracker, heartbeat)--> Fanout: watch per target, broadcast stream
//! ```
//!
//! [`Handle`] is the in-process API the HTTP and alarm modules use: latest sample per target
//! (`watch`), the stream (`broadcast`, lag counted), counters, source state, reload and
//! shutdown.

mod capture;
mod fanout;
pub mod notify;
pub mod priority;
mod ring;
mod sample;
pub mod settings;
mod stop;
mod validate;
mod worker;

use std::sync::atomic::AtomicU64;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use serde::Serialize;
use tokio::sync::watch;

pub use capture::{SourceState, SourceStatus};
pub use fanout::{LatestFrame, StreamItem, Subscriber};
pub use ring::{Popped, Pushed, Ring, RingCounters};
pub use sample::{CameraSample, Sample, SampleBatch, SampleQuality};
pub use settings::{DropPolicy, PipelineSection, Settings};
pub use validate::InvalidFrame;
pub use worker::frame_digest;

use crate::capture::FrameSource;
use capture::{Capture, CaptureOptions, RingFrame};
use fanout::Fanout;
use stop::StopSignal;
use worker::{Heartbeat, TrackSetup, Worker, WorkerCommand, WorkerStats};

/// What can go wrong starting the pipeline (never the source: a failing source is "down").
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("cannot start the {thread} thread: {reason}")]
    Thread {
        thread: &'static str,
        reason: String,
    },
}

/// Extra knobs that are not config keys.
#[derive(Clone, Debug, Default)]
pub struct PipelineOptions {
    /// Time the tracker worker wastes per frame: an artificially slow tracker for tests and
    /// benchmarks of the drop policy. Zero in production.
    pub throttle: Duration,
    /// Time every tracker setup waits on its thread before it starts: an artificially slow
    /// setup, so tests of start and reload without drops do not depend on how fast the
    /// machine sets up a region compared with tracking it. Zero in production.
    pub setup_delay: Duration,
}

/// Every counter of the pipeline. `produced == tracked + dropped + in_flight` holds exactly
/// in every snapshot. Frames rejected before the ring are counted in `invalid` only: a frame
/// the source delivered is either invalid or produced, never both.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Counters {
    /// Frames the source delivered into the ring.
    pub produced: u64,
    /// Frames the tracker finished (with or without samples).
    pub tracked: u64,
    /// Frames evicted unseen (drop-oldest) or left waiting at shutdown.
    pub dropped: u64,
    /// Frames waiting in the ring or held by the tracker.
    pub in_flight: u64,
    pub ring_len: usize,
    pub ring_capacity: usize,
    /// Most frames ever waiting at once.
    pub ring_high_water: usize,
    /// Batches that slow stream subscribers missed, summed over subscribers.
    pub lagged: u64,
    /// Frames the tracker could not use (no texture at start, size change, ...).
    pub tracker_errors: u64,
    /// Times feature points were chosen again because a target was lost.
    pub reselections: u64,
    /// Tracker setups started: the first, reselections, reloads, and the retries of failed
    /// ones (which wait longer after each failure in a row, up to 63 frames).
    pub setups: u64,
    /// Frames rejected on the capture thread before the ring (wrong size, all zeros,
    /// undecodable file): they never reach the tracker and are not part of `produced`. The
    /// latest reason is [`SourceStatus::last_invalid`].
    pub invalid: u64,
}

/// What a reload changed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReloadReport {
    /// The `[source]` section changed, so the source was closed and the new one opened.
    pub source_restarted: bool,
    /// Keys that changed but only take effect at the next start.
    pub needs_restart: Vec<&'static str>,
}

/// How shutdown went.
#[derive(Clone, Debug, PartialEq)]
pub struct ShutdownReport {
    /// Every thread ended before the deadline.
    pub clean: bool,
    pub counters: Counters,
}

struct CaptureThread {
    stop: StopSignal,
    join: JoinHandle<()>,
}

struct Inner {
    ring: Arc<Ring<RingFrame>>,
    fanout: Arc<Fanout>,
    status: Arc<watch::Sender<SourceStatus>>,
    heartbeat: Arc<Heartbeat>,
    stats: Arc<WorkerStats>,
    commands: Mutex<mpsc::Sender<WorkerCommand>>,
    worker_stop: StopSignal,
    capture: Mutex<Option<CaptureThread>>,
    worker: Mutex<Option<JoinHandle<()>>>,
    /// What the pipeline runs with now (replaced whole by a reload; readers clone the Arc).
    settings: Mutex<Arc<Settings>>,
    next_index: Arc<AtomicU64>,
    invalid: Arc<AtomicU64>,
}

/// The running pipeline; cheap to clone, every clone drives the same pipeline.
#[derive(Clone)]
pub struct Handle {
    inner: Arc<Inner>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn capture_options(cfg: &Settings) -> CaptureOptions {
    CaptureOptions {
        stall_timeout: Duration::from_secs_f64(cfg.pipeline.stall_timeout_s),
        retry_initial: Duration::from_secs_f64(cfg.pipeline.retry_initial_s),
        retry_max: Duration::from_secs_f64(cfg.pipeline.retry_max_s),
        realtime_priority: cfg.pipeline.realtime_priority,
    }
}

/// The source the settings name (not opened yet). Takes a `&Config` too.
pub fn open_source(cfg: impl Into<Settings>) -> Box<dyn FrameSource> {
    let cfg: Settings = cfg.into();
    let rois: Vec<_> = cfg.targets.iter().map(|t| t.roi()).collect();
    crate::capture::open_source(&cfg.source, &rois, cfg.reference(), cfg.scale.factors())
}

/// Starts the pipeline on the source the config names.
pub fn start(cfg: impl Into<Settings>) -> Result<Handle, PipelineError> {
    let cfg: Settings = cfg.into();
    start_with(&cfg, open_source(&cfg), PipelineOptions::default())
}

/// Starts the pipeline on a given source (tests, benchmarks, in-memory replays).
pub fn start_with(
    cfg: impl Into<Settings>,
    source: Box<dyn FrameSource>,
    opts: PipelineOptions,
) -> Result<Handle, PipelineError> {
    prepare(cfg, source, opts)?.start()
}

/// A pipeline whose tracker is running but whose source is not opened yet: subscribe
/// through [`Prepared::handle`] first to see every frame from the first one.
pub struct Prepared {
    handle: Handle,
    source: Box<dyn FrameSource>,
    capture: CaptureOptions,
}

impl Prepared {
    /// The handle (subscribe, watch) before any frame flows.
    pub fn handle(&self) -> &Handle {
        &self.handle
    }

    /// Opens the source on its capture thread.
    pub fn start(self) -> Result<Handle, PipelineError> {
        self.handle.spawn_capture(self.source, self.capture)?;
        Ok(self.handle)
    }
}

/// Builds the pipeline and starts the tracker thread; [`Prepared::start`] starts capture.
pub fn prepare(
    cfg: impl Into<Settings>,
    source: Box<dyn FrameSource>,
    opts: PipelineOptions,
) -> Result<Prepared, PipelineError> {
    let cfg: Settings = cfg.into();
    let setup = TrackSetup::from_settings(&cfg);
    let ring = Arc::new(Ring::new(
        cfg.pipeline.ring_capacity,
        cfg.pipeline.drop_policy,
    ));
    let fanout = Arc::new(Fanout::new(&setup.names, cfg.pipeline.broadcast_capacity));
    let status = Arc::new(watch::channel(SourceStatus::starting(source.describe())).0);
    let heartbeat = Arc::new(Heartbeat::new());
    let stats = Arc::new(WorkerStats::default());
    let (tx, rx) = mpsc::channel();
    let worker_stop = StopSignal::default();
    let worker = Worker {
        ring: ring.clone(),
        fanout: fanout.clone(),
        setup,
        commands: rx,
        stop: worker_stop.clone(),
        heartbeat: heartbeat.clone(),
        stats: stats.clone(),
        throttle: opts.throttle,
        setup_delay: opts.setup_delay,
        realtime_priority: cfg.pipeline.realtime_priority,
    };
    let worker = std::thread::Builder::new()
        .name("dispwatch-track".into())
        .spawn(move || worker.run())
        .map_err(|e| PipelineError::Thread {
            thread: "tracker",
            reason: e.to_string(),
        })?;
    let handle = Handle {
        inner: Arc::new(Inner {
            ring,
            fanout,
            status,
            heartbeat,
            stats,
            commands: Mutex::new(tx),
            worker_stop,
            capture: Mutex::new(None),
            worker: Mutex::new(Some(worker)),
            settings: Mutex::new(Arc::new(cfg.clone())),
            next_index: Arc::new(AtomicU64::new(0)),
            invalid: Arc::new(AtomicU64::new(0)),
        }),
    };
    Ok(Prepared {
        handle,
        source,
        capture: capture_options(&cfg),
    })
}

impl Handle {
    fn spawn_capture(
        &self,
        source: Box<dyn FrameSource>,
        opts: CaptureOptions,
    ) -> Result<(), PipelineError> {
        let stop = StopSignal::default();
        let cap = Capture {
            source,
            ring: self.inner.ring.clone(),
            status: self.inner.status.clone(),
            stop: stop.clone(),
            opts,
            next_index: self.inner.next_index.clone(),
            invalid: self.inner.invalid.clone(),
        };
        let join = std::thread::Builder::new()
            .name("dispwatch-capture".into())
            .spawn(move || cap.run())
            .map_err(|e| PipelineError::Thread {
                thread: "capture",
                reason: e.to_string(),
            })?;
        *lock(&self.inner.capture) = Some(CaptureThread { stop, join });
        Ok(())
    }

    /// The source's state now.
    pub fn source_status(&self) -> SourceStatus {
        self.inner.status.borrow().clone()
    }

    /// Changes of the source's state (up, down with the reason, ended; fps once a second).
    pub fn watch_source(&self) -> watch::Receiver<SourceStatus> {
        self.inner.status.subscribe()
    }

    /// The latest batch (every target's latest sample of one frame).
    pub fn latest(&self) -> watch::Receiver<Option<Arc<SampleBatch>>> {
        self.inner.fanout.latest()
    }

    /// The latest sample of the target called `name`; `None` for an unknown name. The
    /// receiver stays valid across reloads that keep the name.
    pub fn watch_target(&self, name: &str) -> Option<watch::Receiver<Option<Sample>>> {
        self.inner.fanout.watch_target(name)
    }

    /// As [`Handle::watch_target`], by index in the `[[target]]` list.
    pub fn watch_target_index(&self, index: usize) -> Option<watch::Receiver<Option<Sample>>> {
        self.inner.fanout.watch_index(index)
    }

    /// The last frame the tracker finished (published just before its batch).
    pub fn latest_frame(&self) -> watch::Receiver<Option<LatestFrame>> {
        self.inner.fanout.latest_frame()
    }

    /// Target names, in order.
    pub fn targets(&self) -> Vec<String> {
        lock(&self.inner.settings)
            .targets
            .iter()
            .map(|t| t.name.clone())
            .collect()
    }

    /// The settings in effect (after reloads): a shared snapshot, cheap to take per request.
    pub fn settings(&self) -> Arc<Settings> {
        lock(&self.inner.settings).clone()
    }

    /// The stream of batches from now on.
    pub fn subscribe(&self) -> Subscriber {
        self.inner.fanout.subscribe()
    }

    /// Capacity of the stream: a subscriber more than this many batches behind lags.
    pub fn stream_capacity(&self) -> usize {
        self.inner.fanout.capacity()
    }

    /// Every counter, as one consistent snapshot of the ring's books.
    pub fn counters(&self) -> Counters {
        use std::sync::atomic::Ordering::Relaxed;
        let r = self.inner.ring.counters();
        Counters {
            produced: r.produced,
            tracked: r.tracked,
            dropped: r.dropped,
            in_flight: r.in_flight,
            ring_len: r.len,
            ring_capacity: r.capacity,
            ring_high_water: r.high_water,
            lagged: self.inner.fanout.lagged(),
            tracker_errors: self.inner.stats.tracker_errors.load(Relaxed),
            reselections: self.inner.stats.reselections.load(Relaxed),
            setups: self.inner.stats.setups.load(Relaxed),
            invalid: self.inner.invalid.load(Relaxed),
        }
    }

    /// The tracker's last error (cleared when the tracker starts), e.g. "no texture".
    pub fn tracker_error(&self) -> Option<String> {
        lock(&self.inner.stats.last_error).clone()
    }

    /// Turns of the tracker loop so far (it turns at least every 200 ms, frames or not).
    pub fn heartbeat(&self) -> u64 {
        self.inner.heartbeat.beats()
    }

    /// Time since the tracker loop's last turn.
    pub fn heartbeat_age(&self) -> Duration {
        self.inner.heartbeat.age()
    }

    /// Applies a new config: targets, tracker parameters, scale and reselection take effect
    /// on the next frame (feature points are chosen again; unchanged targets carry on from
    /// their last displacement); the source is reopened only when `[source]` changed.
    /// Ring, stream and priority keys are reported in `needs_restart` (the daemon adds the
    /// sections outside the pipeline). A restarted source is the one the new settings name
    /// (also for a pipeline started on a custom source). Takes a `&Config` too.
    pub fn reload(&self, new: impl Into<Settings>) -> Result<ReloadReport, PipelineError> {
        let new: Settings = new.into();
        let old = self.settings();
        let mut report = ReloadReport::default();
        let p = (&old.pipeline, &new.pipeline);
        if p.0.ring_capacity != p.1.ring_capacity {
            report.needs_restart.push("pipeline.ring_capacity");
        }
        if p.0.drop_policy != p.1.drop_policy {
            report.needs_restart.push("pipeline.drop_policy");
        }
        if p.0.broadcast_capacity != p.1.broadcast_capacity {
            report.needs_restart.push("pipeline.broadcast_capacity");
        }
        let setup = TrackSetup::from_settings(&new);
        if setup != TrackSetup::from_settings(&old) {
            self.inner.fanout.set_targets(&setup.names);
            // The worker only ends at shutdown; a send error then is harmless.
            let _ = lock(&self.inner.commands).send(WorkerCommand::Setup(setup));
        }
        // A synthetic scene draws the targets, so its targets are part of the source.
        let synthetic_moved = new.source.kind() == "synthetic"
            && (old.targets != new.targets
                || old.reference_roi != new.reference_roi
                || old.references != new.references);
        let restart_source = old.source != new.source
            || synthetic_moved
            || capture_options(&old).stall_timeout != capture_options(&new).stall_timeout
            || old.pipeline.retry_initial_s != new.pipeline.retry_initial_s
            || old.pipeline.retry_max_s != new.pipeline.retry_max_s;
        if old.pipeline.realtime_priority != new.pipeline.realtime_priority {
            report.needs_restart.push("pipeline.realtime_priority");
        }
        *lock(&self.inner.settings) = Arc::new(new.clone());
        if restart_source {
            if let Some(old) = lock(&self.inner.capture).take() {
                old.stop.stop();
                let _ = old.join.join();
            }
            let source = open_source(&new);
            self.inner
                .status
                .send_replace(SourceStatus::starting(source.describe()));
            self.spawn_capture(source, capture_options(&new))?;
            report.source_restarted = true;
        }
        Ok(report)
    }

    fn stop_all(&self) -> Vec<JoinHandle<()>> {
        let mut joins = Vec::new();
        if let Some(c) = lock(&self.inner.capture).take() {
            c.stop.stop();
            joins.push(c.join);
        }
        self.inner.worker_stop.stop();
        self.inner.ring.close();
        if let Some(w) = lock(&self.inner.worker).take() {
            joins.push(w);
        }
        joins
    }

    /// Stops capture and tracking; waits for both threads up to `deadline`, then gives up on
    /// them (the process is about to exit).
    pub async fn shutdown(&self, deadline: Duration) -> ShutdownReport {
        let joins = self.stop_all();
        let all = tokio::task::spawn_blocking(move || {
            for j in joins {
                let _ = j.join();
            }
        });
        let clean = matches!(tokio::time::timeout(deadline, all).await, Ok(Ok(())));
        ShutdownReport {
            clean,
            counters: self.counters(),
        }
    }

    /// As [`Handle::shutdown`], for code outside a runtime.
    pub fn shutdown_blocking(&self, deadline: Duration) -> ShutdownReport {
        let joins = self.stop_all();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for j in joins {
                let _ = j.join();
            }
            let _ = tx.send(());
        });
        let clean = rx.recv_timeout(deadline).is_ok();
        ShutdownReport {
            clean,
            counters: self.counters(),
        }
    }

    /// Waits (polling every 2 ms of real time) until a finite source has ended and every
    /// frame it produced has been tracked or dropped.
    pub fn wait_drained_blocking(&self, limit: Duration) -> bool {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < limit {
            if self.source_status().state == SourceState::Ended && self.counters().in_flight == 0 {
                return true;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        false
    }
}
