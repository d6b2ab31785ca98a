//! The running alarms: an evaluation thread subscribed to the pipeline's stream, the outbox,
//! and one delivery task per sink. [`AlarmsHandle`] is what the API (and the store and MQTT
//! branches) use.
//!
//! ```text
//! pipeline broadcast --(alarm thread: Engine, outbox commit)--> Outbox --(task per sink)--> Sink
//!                                  \--> states, recent transitions, transition broadcast
//! ```
//!
//! The evaluation thread only reads the broadcast stream, so it can never block the tracker;
//! if it falls behind, the batches it missed are counted (`lagged_batches`) and evaluation
//! goes on with the oldest batch still kept. It owns its own single-threaded runtime, so
//! the outbox's fsync never stalls an async worker.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use serde::Serialize;
use tokio::sync::{broadcast, watch, Notify};

use super::config::{AlarmSettings, WebhookConfig};
use super::delivery::{self, DeliveryOptions, SinkStats, SinkStatus};
use super::engine::{Engine, EngineError, FrameReading, Observation, Recent, RuleStatus};
use super::outbox::{Outbox, OutboxStatus};
use super::webhook::{WebhookError, WebhookSink};
use super::{Sink, Transition};
use crate::pipeline::{Handle, SourceState, StreamItem};

/// Transitions kept for `GET /api/v1/alarms`.
pub const RECENT_CAPACITY: usize = 200;

/// How often duration rules are re-evaluated without frames, and frame drops sampled.
const TICK: Duration = Duration::from_millis(250);

/// What can stop the alarms from starting.
#[derive(Debug, thiserror::Error)]
pub enum AlarmError {
    #[error(transparent)]
    Engine(#[from] EngineError),
    #[error(transparent)]
    Webhook(#[from] WebhookError),
    #[error("cannot start the alarm thread: {0}")]
    Thread(String),
}

/// The `[[webhook]]` sinks of a config (secrets read now, so a bad `secret_file` is found
/// before the pipeline starts).
pub fn webhook_sinks(hooks: &[WebhookConfig]) -> Result<Vec<Arc<dyn Sink>>, WebhookError> {
    hooks
        .iter()
        .map(|w| WebhookSink::new(w).map(|s| Arc::new(s) as Arc<dyn Sink>))
        .collect()
}

struct SinkSlot {
    id: String,
    stats: Arc<SinkStats>,
    wake: Arc<Notify>,
}

struct Shared {
    enabled: bool,
    states: Mutex<Vec<RuleStatus>>,
    recent: Mutex<Recent>,
    transitions: broadcast::Sender<Transition>,
    outbox: Arc<Outbox>,
    sinks: Vec<SinkSlot>,
    total: AtomicU64,
    lagged: AtomicU64,
    vibration_updates: AtomicU64,
    stop: watch::Sender<bool>,
    tasks: Mutex<Vec<tokio::task::JoinHandle<()>>>,
    thread: Mutex<Option<std::thread::JoinHandle<()>>>,
}

/// The alarms as the rest of the daemon sees them; cheap to clone.
#[derive(Clone)]
pub struct AlarmsHandle {
    inner: Arc<Shared>,
}

/// Alarm and delivery figures for health and `/metrics`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AlarmsStatus {
    /// Whether any rule is configured.
    pub enabled: bool,
    /// Levels firing now.
    pub firing: usize,
    /// Transitions since start.
    pub transitions: u64,
    /// Sample batches the evaluation missed by falling behind.
    pub lagged_batches: u64,
    /// Vibration updates evaluated (their transitions are queued when this counts them).
    pub vibration_updates: u64,
    pub outbox: OutboxStatus,
    pub sinks: Vec<SinkStatus>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The rules' time lines. Frames are observed at their event time
/// ([`SampleBatch::event_time_ms`]: the wall clock, except in a fast replay, where it is the
/// recording's clock). Ticks (the `source_lost` count-down, the drop rate) and the source's
/// state run on the wall clock shifted by the last frame's lead of its event time over its
/// wall time, so a fast replay that stops counts on from where its recording was. Each kind
/// of observation feeds its own rules, so each line only has to be monotonic in itself: a tick
/// must not hold the frames back (in a fast replay, frames wait in the ring, so the wall time
/// since a frame's capture runs ahead of the next frame's recorded time).
///
/// [`SampleBatch::event_time_ms`]: crate::pipeline::SampleBatch
#[derive(Debug, Default)]
struct EngineClock {
    /// Event time minus wall time of the last frame (0 live; the recording's lead in a fast
    /// replay).
    offset_ms: i64,
    frames_ms: i64,
    ticks_ms: i64,
    modes_ms: i64,
}

impl EngineClock {
    fn frame(&mut self, b: &crate::pipeline::SampleBatch) -> i64 {
        self.offset_ms = b.event_time_ms.saturating_sub(b.wall_time_ms);
        self.frames_ms = self.frames_ms.max(b.event_time_ms);
        self.frames_ms
    }

    /// A vibration update made from frames up to one of wall time `wall_ms`.
    fn modes(&mut self, wall_ms: i64) -> i64 {
        self.modes_ms = self.modes_ms.max(wall_ms.saturating_add(self.offset_ms));
        self.modes_ms
    }

    /// Now, for ticks and the source's state.
    fn now(&mut self) -> i64 {
        self.ticks_ms = self
            .ticks_ms
            .max(unix_ms_now().saturating_add(self.offset_ms));
        self.ticks_ms
    }
}

fn unix_ms_now() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// A string unique to this run of the process (part of every idempotency key).
/// The vibration updates and the `[scale]` factors their rules read.
type ModalFeed = (
    tokio::sync::broadcast::Receiver<Arc<crate::modal::ModalUpdate>>,
    Option<(f64, f64)>,
);

fn run_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    format!("{:x}{:x}", nanos, std::process::id())
}

impl AlarmsHandle {
    /// Starts evaluation of `cfg`'s rules over `pipeline` and one delivery task per sink
    /// (takes a `&Config`; the daemon passes the storage folder, `[storage]`'s, as `storage`)
    /// (webhooks from [`webhook_sinks`], plus any other sink such as MQTT), with the outbox in
    /// `storage`. Must be called inside a Tokio runtime (the delivery tasks run on it).
    pub fn start(
        cfg: impl Into<AlarmSettings>,
        pipeline: &Handle,
        sinks: Vec<Arc<dyn Sink>>,
        storage: &Path,
    ) -> Result<Self, AlarmError> {
        Self::start_with_modal(cfg, pipeline, None, sinks, storage)
    }

    /// As [`AlarmsHandle::start`], with the vibration updates of `modal` for the
    /// `frequency_shift` and `vibration_amplitude` rules.
    pub fn start_with_modal(
        cfg: impl Into<AlarmSettings>,
        pipeline: &Handle,
        modal: Option<&crate::modal::ModalHandle>,
        sinks: Vec<Arc<dyn Sink>>,
        storage: &Path,
    ) -> Result<Self, AlarmError> {
        let cfg: AlarmSettings = cfg.into();
        let cfg = &cfg;
        let mut engine = Engine::new(
            &cfg.alarms,
            &pipeline.targets(),
            cfg.scale,
            &cfg.unit,
            &run_id(),
        )?;
        let outbox = Arc::new(if sinks.is_empty() {
            Outbox::unused(cfg.outbox.capacity)
        } else {
            Outbox::open(storage, cfg.outbox.capacity)
        });
        for orphan in outbox
            .sinks()
            .into_iter()
            .filter(|s| !sinks.iter().any(|k| k.id() == s))
        {
            tracing::warn!(sink = %orphan, pending = outbox.len(&orphan),
                "the outbox holds alerts for a sink that is no longer configured; kept, not sent");
        }
        // Levels firing before a restart go on firing (issue #21, item 3); a firing of a
        // level no longer configured is resolved now.
        let orphans = engine.restore(&outbox.firing(), unix_ms_now());
        for t in &orphans {
            tracing::warn!(target_name = %t.target, rule = %t.rule, level = t.level.name(),
                "a level firing before the restart is no longer configured: resolving it");
        }
        let modal = modal.map(|m| (m.subscribe(), cfg.scale));
        let handle = Self::start_with(cfg, engine, pipeline, modal, sinks, outbox, orphans)?;
        Ok(handle)
    }

    fn start_with(
        cfg: &AlarmSettings,
        engine: Engine,
        pipeline: &Handle,
        modal: Option<ModalFeed>,
        sinks: Vec<Arc<dyn Sink>>,
        outbox: Arc<Outbox>,
        mut restored: Vec<Transition>,
    ) -> Result<Self, AlarmError> {
        let (stop, _) = watch::channel(false);
        let slots: Vec<SinkSlot> = sinks
            .iter()
            .map(|s| SinkSlot {
                id: s.id().to_string(),
                stats: Arc::new(SinkStats::default()),
                wake: Arc::new(Notify::new()),
            })
            .collect();
        let group = |id: &str| {
            cfg.webhooks
                .iter()
                .find(|w| format!("webhook:{}", w.name) == id)
                .map(|w| Duration::from_secs_f64(w.group_window_s))
                .unwrap_or_default()
        };
        let mut tasks = Vec::new();
        for (sink, slot) in sinks.into_iter().zip(&slots) {
            let opts = DeliveryOptions {
                retry_initial: Duration::from_secs_f64(cfg.outbox.initial_s),
                retry_max: Duration::from_secs_f64(cfg.outbox.max_s),
                group_window: group(&slot.id),
            };
            tasks.push(tokio::spawn(delivery::run(
                sink,
                outbox.clone(),
                slot.wake.clone(),
                opts,
                slot.stats.clone(),
                stop.subscribe(),
            )));
        }
        let handle = Self {
            inner: Arc::new(Shared {
                enabled: !engine.is_empty(),
                states: Mutex::new(engine.states()),
                recent: Mutex::new(Recent::new(RECENT_CAPACITY)),
                transitions: broadcast::channel(256).0,
                outbox,
                sinks: slots,
                total: AtomicU64::new(0),
                lagged: AtomicU64::new(0),
                vibration_updates: AtomicU64::new(0),
                stop,
                tasks: Mutex::new(tasks),
                thread: Mutex::new(None),
            }),
        };
        handle.publish(&engine, &mut restored);
        if !engine.is_empty() {
            let h = handle.clone();
            let p = pipeline.clone();
            // Subscribe before the thread starts, so no batch from now on is missed.
            let sub = p.subscribe();
            let join = std::thread::Builder::new()
                .name("dispwatch-alarm".into())
                .spawn(move || h.evaluate(engine, p, sub, modal))
                .map_err(|e| AlarmError::Thread(e.to_string()))?;
            *lock(&handle.inner.thread) = Some(join);
        }
        Ok(handle)
    }

    /// The evaluation loop (its own thread and current-thread runtime).
    fn evaluate(
        self,
        mut engine: Engine,
        pipeline: Handle,
        mut sub: crate::pipeline::Subscriber,
        modal: Option<ModalFeed>,
    ) {
        let scale = modal.as_ref().and_then(|m| m.1);
        let mut modal = modal.map(|m| m.0);
        let rt = match tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
        {
            Ok(rt) => rt,
            Err(e) => {
                tracing::error!(error = %e, "alarm evaluation cannot start");
                return;
            }
        };
        let mut source = pipeline.watch_source();
        let mut stop = self.inner.stop.subscribe();
        rt.block_on(async move {
            let mut out = Vec::new();
            let mut tick = tokio::time::interval(TICK);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            let mut last_drops = std::time::Instant::now();
            let mut modal_seen = false;
            let up = |s: &crate::pipeline::SourceStatus| s.state == SourceState::Up;
            let first = up(&source.borrow_and_update());
            let mut clock = EngineClock::default();
            engine.observe(clock.now(), Observation::Source { up: first }, &mut out);
            loop {
                tokio::select! {
                    item = sub.recv() => match item {
                        Some(StreamItem::Batch(b)) => {
                            let reading = FrameReading::from(&*b);
                            let t = clock.frame(&b);
                            engine.observe(t, Observation::Frame(&reading), &mut out);
                        }
                        Some(StreamItem::Lagged(n)) => {
                            self.inner.lagged.fetch_add(n, Relaxed);
                        }
                        None => break,
                    },
                    r = source.changed() => {
                        if r.is_err() { break; }
                        let s = up(&source.borrow_and_update());
                        engine.observe(clock.now(), Observation::Source { up: s }, &mut out);
                    }
                    _ = tick.tick() => {
                        let now = clock.now();
                        engine.observe(now, Observation::Tick, &mut out);
                        if last_drops.elapsed() >= Duration::from_secs(1) {
                            last_drops = std::time::Instant::now();
                            let d = pipeline.counters().dropped;
                            engine.observe(now, Observation::Drops { dropped_total: d }, &mut out);
                        }
                    }
                    r = stop.changed() => if r.is_err() || *stop.borrow() { break },
                    u = super::modal::next_update(&mut modal) => {
                        let reading = super::modal::ModalReading { scale, ..(&*u).into() };
                        let t = clock.modes(u.wall_time_ms);
                        engine.observe(t, Observation::Modes(&reading), &mut out);
                        modal_seen = true;
                    }
                }
                self.publish(&engine, &mut out);
                if std::mem::take(&mut modal_seen) {
                    self.inner.vibration_updates.fetch_add(1, Relaxed);
                }
            }
        });
    }

    /// Commits new transitions to every sink's queue, then wakes the sinks and updates what
    /// the API shows.
    fn publish(&self, engine: &Engine, out: &mut Vec<Transition>) {
        *lock(&self.inner.states) = engine.states();
        if out.is_empty() {
            return;
        }
        let ids: Vec<&str> = self.inner.sinks.iter().map(|s| s.id.as_str()).collect();
        for t in out.drain(..) {
            tracing::info!(target_name = %t.target, rule = %t.rule, level = t.level.name(),
                phase = t.phase.name(), value = t.value, threshold = t.threshold, unit = %t.unit,
                "alarm transition");
            if !ids.is_empty() {
                if let Err(e) = self.inner.outbox.push(&ids, &t) {
                    tracing::error!(error = %e, "alarm transition not queued");
                }
            }
            self.inner.total.fetch_add(1, Relaxed);
            lock(&self.inner.recent).push(t.clone());
            // No receiver is fine: nobody listens to the transition feed.
            let _ = self.inner.transitions.send(t);
        }
        for s in &self.inner.sinks {
            s.wake.notify_one();
        }
    }

    /// Every rule's state now.
    pub fn states(&self) -> Vec<RuleStatus> {
        lock(&self.inner.states).clone()
    }

    /// The latest transitions (at most [`RECENT_CAPACITY`]), newest first.
    pub fn recent(&self) -> Vec<Transition> {
        lock(&self.inner.recent).iter().rev().cloned().collect()
    }

    /// Every transition from now on (for the history store); a slow receiver gets
    /// `Lagged` and goes on.
    pub fn subscribe_transitions(&self) -> broadcast::Receiver<Transition> {
        self.inner.transitions.subscribe()
    }

    /// Counters and the outbox's state.
    pub fn status(&self) -> AlarmsStatus {
        let states = self.states();
        AlarmsStatus {
            enabled: self.inner.enabled,
            firing: states
                .iter()
                .flat_map(|r| &r.levels)
                .filter(|l| l.state.active())
                .count(),
            transitions: self.inner.total.load(Relaxed),
            lagged_batches: self.inner.lagged.load(Relaxed),
            vibration_updates: self.inner.vibration_updates.load(Relaxed),
            outbox: self.inner.outbox.status(),
            sinks: self
                .inner
                .sinks
                .iter()
                .map(|s| s.stats.snapshot(&s.id, self.inner.outbox.len(&s.id)))
                .collect(),
        }
    }

    /// Stops evaluation and delivery; undelivered entries stay in the outbox. Waits up to
    /// `deadline` for the tasks.
    pub async fn shutdown(&self, deadline: Duration) {
        self.inner.stop.send_replace(true);
        let tasks: Vec<_> = lock(&self.inner.tasks).drain(..).collect();
        let thread = lock(&self.inner.thread).take();
        let all = async move {
            for t in tasks {
                let _ = t.await;
            }
            if let Some(j) = thread {
                let _ = tokio::task::spawn_blocking(move || j.join()).await;
            }
        };
        if tokio::time::timeout(deadline, all).await.is_err() {
            tracing::warn!("alarm tasks did not stop within the deadline");
        }
    }
}
