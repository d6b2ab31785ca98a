//! History on disk: every sample and alarm transition in one SQLite file (WAL), minute
//! rollups kept longer than raw samples, queries for the API and rows for export.
//!
//! ```text
//! pipeline stream --(forwarder thread: blocking_recv, try_send; Lagged and full counted)-->
//!     bounded channel --(writer thread: one transaction per batch_ms / batch_max_samples,
//!     retention steps between commits, backlog + retry when the disk fails)--> history.sqlite
//! API / export --(own read-only connection; WAL readers never wait for the writer)--> queries
//! ```
//!
//! Guarantees: a killed process loses at most the samples not yet committed (one batch:
//! `batch_ms` or `batch_max_samples`) and leaves a file that opens (WAL,
//! `synchronous=NORMAL`; a power loss can also lose the last commits, never the file). A
//! full, read-only or failing disk makes the store `degraded` with the reason; samples wait
//! in a bounded backlog (oldest dropped first, counted) and writing resumes by itself. The
//! tracker never waits for the store.
//!
//! Files: [`schema`] (connection, migrations, units), [`writer`] (batching, backlog),
//! [`retention`] (rollups, deletion), [`query`] (API reads), [`export`] (rows for
//! `dispwatch export`), [`error`].

pub mod audit;
mod error;
pub mod export;
pub mod modes;
pub mod query;
pub mod retention;
pub mod schema;
pub mod settings;
mod writer;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering::Relaxed};
use std::sync::mpsc::{self, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use serde::Serialize;

pub use error::StoreError;
pub use query::{History, RawPoint, RollupPoint};
pub use settings::StorageSection;

use crate::alarm::Transition;
use crate::pipeline::{Handle, SampleBatch, StreamItem};
use writer::{Msg, Writer, WriterConfig};

/// The history file's name in `[storage] path` (alarms keep `alarms.sqlite` beside it).
pub const HISTORY_FILE: &str = "history.sqlite";

/// Wall clock, ms since the Unix epoch (injected so tests control retention time).
pub type Clock = Arc<dyn Fn() -> i64 + Send + Sync>;

/// The system clock.
pub fn system_clock() -> Clock {
    Arc::new(|| {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis() as i64)
            .unwrap_or(0)
    })
}

/// Whether samples reach the disk.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum StoreState {
    /// The writer has not opened the file yet.
    Starting,
    /// Commits succeed.
    Ok,
    /// The last commit or open failed (see the reason); samples wait in the backlog.
    Degraded,
}

/// How the store runs (built from `[storage]` by [`StoreOptions::from_config`]).
#[derive(Clone)]
pub struct StoreOptions {
    /// The database file.
    pub path: PathBuf,
    /// Commit at least this often.
    pub batch: Duration,
    /// Commit as soon as this many samples wait.
    pub batch_max_samples: usize,
    /// Batches the channel between the stream and the writer holds.
    pub channel_capacity: usize,
    /// Samples kept in memory while the disk fails (oldest dropped first beyond).
    pub backlog_max_samples: usize,
    /// Alarm transitions kept in memory while the disk fails (oldest dropped first beyond).
    pub backlog_max_transitions: usize,
    /// Retry period of a failed disk.
    pub retry: Duration,
    /// Period of retention steps.
    pub retention_every: Duration,
    pub policy: retention::Policy,
    pub clock: Clock,
    /// SQLite page cache per connection, KiB (`[storage] cache_kib`).
    pub cache_kib: u32,
}

impl StoreOptions {
    /// Options for the database `path` with the defaults of `[storage]`.
    pub fn new(path: PathBuf) -> Self {
        let mut o = Self::from_config(&StorageSection::default());
        o.path = path;
        o
    }

    /// The options `[storage]` describes (the file is [`HISTORY_FILE`] in its folder).
    pub fn from_config(s: &StorageSection) -> Self {
        let day_ms = |d: f64| (d * 86_400_000.0) as i64;
        Self {
            path: s.dir().join(HISTORY_FILE),
            batch: Duration::from_millis(s.batch_ms),
            batch_max_samples: s.batch_max_samples,
            channel_capacity: s.channel_capacity,
            backlog_max_samples: s.backlog_max_samples,
            backlog_max_transitions: s.backlog_max_transitions,
            retry: Duration::from_secs_f64(s.retry_s),
            retention_every: Duration::from_secs(1),
            policy: retention::Policy {
                raw_ms: day_ms(s.raw_retention_days),
                rollup_ms: day_ms(s.rollup_retention_days),
                ..Default::default()
            },
            clock: system_clock(),
            cache_kib: s.cache_kib,
        }
    }
}

#[derive(Default)]
struct Counters {
    samples_written: AtomicU64,
    commits: AtomicU64,
    transitions_written: AtomicU64,
    backlog_samples: AtomicU64,
    dropped_lagged_batches: AtomicU64,
    dropped_channel_batches: AtomicU64,
    dropped_backlog_samples: AtomicU64,
    dropped_transitions: AtomicU64,
    dropped_backlog_transitions: AtomicU64,
    write_errors: AtomicU64,
    minutes_rolled: AtomicU64,
    raw_deleted: AtomicU64,
    last_commit_ms: AtomicI64,
    run: AtomicI64,
}

struct Status {
    state: StoreState,
    reason: Option<String>,
    since_ms: i64,
}

/// What the writer, the forwarder and the handle share.
pub(crate) struct Shared {
    status: Mutex<Status>,
    stats: Counters,
    clock: Clock,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Shared {
    pub(crate) fn state(&self) -> StoreState {
        lock(&self.status).state
    }

    /// Marks the store ok; true when that is a change from degraded.
    pub(crate) fn set_ok(&self) -> bool {
        let mut s = lock(&self.status);
        let was = s.state;
        if was != StoreState::Ok {
            *s = Status {
                state: StoreState::Ok,
                reason: None,
                since_ms: (self.clock)(),
            };
        }
        was == StoreState::Degraded
    }

    /// Marks the store degraded; true when it was not already (or for another reason).
    pub(crate) fn set_degraded(&self, reason: &str) -> bool {
        let mut s = lock(&self.status);
        let changed = s.state != StoreState::Degraded || s.reason.as_deref() != Some(reason);
        if s.state != StoreState::Degraded {
            s.since_ms = (self.clock)();
        }
        s.state = StoreState::Degraded;
        s.reason = Some(reason.to_string());
        changed
    }
}

/// Every figure of the store, for health and `/metrics`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StoreStats {
    pub state: StoreState,
    /// Why the store is degraded (the last error), else `None`.
    pub reason: Option<String>,
    /// When the state last changed, ms since the Unix epoch.
    pub since_ms: i64,
    pub path: PathBuf,
    /// Id of this run in the file's `runs` table (0 before the file opened).
    pub run: i64,
    pub samples_written: u64,
    /// Transactions committed.
    pub commits: u64,
    pub transitions_written: u64,
    /// Samples waiting in memory (pending batch and, when degraded, the backlog).
    pub backlog_samples: u64,
    pub backlog_max_samples: u64,
    /// Stream batches the store missed because it fell behind the broadcast (`Lagged`).
    pub dropped_lagged_batches: u64,
    /// Batches dropped because the writer's channel was full.
    pub dropped_channel_batches: u64,
    /// Samples dropped from a full backlog (oldest first).
    pub dropped_backlog_samples: u64,
    pub dropped_transitions: u64,
    /// Transitions dropped from a full backlog (oldest first) while the disk failed.
    pub dropped_backlog_transitions: u64,
    /// Failed opens, commits and retention steps.
    pub write_errors: u64,
    pub minutes_rolled_up: u64,
    pub raw_samples_deleted: u64,
    /// Time of the last commit, ms since the Unix epoch.
    pub last_commit_ms: Option<i64>,
    /// Database file plus its write-ahead log, bytes.
    pub disk_bytes: u64,
}

struct HandleInner {
    tx: SyncSender<Msg>,
    shared: Arc<Shared>,
    writer: Mutex<Option<JoinHandle<()>>>,
    /// The threads feeding the store from a pipeline's stream ([`StoreHandle::follow`]).
    feeds: Mutex<Vec<JoinHandle<()>>>,
    /// One read-only connection for queries, opened on first use.
    reader: Mutex<Option<rusqlite::Connection>>,
    opts: StoreOptions,
}

/// The running store; cheap to clone. Queries block (call them off async workers).
#[derive(Clone)]
pub struct StoreHandle {
    inner: Arc<HandleInner>,
}

/// Starts the writer thread (it opens the file; a failure is the `degraded` state, never an
/// error here) without feeding it: batches come through [`StoreHandle::record_batch`].
pub fn start(opts: StoreOptions) -> Result<StoreHandle, StoreError> {
    if let Some(dir) = opts.path.parent().filter(|d| !d.as_os_str().is_empty()) {
        // A folder that cannot be made shows as the degraded state once the writer runs.
        if let Err(e) = std::fs::create_dir_all(dir) {
            tracing::warn!(path = %dir.display(), error = %e, "cannot create the storage folder");
        }
    }
    let (tx, rx) = mpsc::sync_channel(opts.channel_capacity.max(1));
    let shared = Arc::new(Shared {
        status: Mutex::new(Status {
            state: StoreState::Starting,
            reason: None,
            since_ms: (opts.clock)(),
        }),
        stats: Counters::default(),
        clock: opts.clock.clone(),
    });
    let w = Writer::new(
        WriterConfig {
            path: opts.path.clone(),
            batch: opts.batch,
            batch_max_samples: opts.batch_max_samples.max(1),
            backlog_max_samples: opts.backlog_max_samples.max(1),
            backlog_max_transitions: opts.backlog_max_transitions.max(1),
            retry: opts.retry,
            retention_every: opts.retention_every,
            policy: opts.policy,
            clock: opts.clock.clone(),
            cache_kib: opts.cache_kib,
        },
        shared.clone(),
        rx,
    );
    let join = std::thread::Builder::new()
        .name("dispwatch-store".into())
        .spawn(move || w.run())
        .map_err(|e| StoreError::Thread {
            thread: "store writer",
            reason: e.to_string(),
        })?;
    Ok(StoreHandle {
        inner: Arc::new(HandleInner {
            tx,
            shared,
            writer: Mutex::new(Some(join)),
            feeds: Mutex::new(Vec::new()),
            reader: Mutex::new(None),
            opts,
        }),
    })
}

/// Starts the store and a forwarder thread that feeds it every batch of `pipeline`'s stream.
pub fn start_with_pipeline(
    opts: StoreOptions,
    pipeline: &Handle,
) -> Result<StoreHandle, StoreError> {
    let store = start(opts)?;
    store.follow(pipeline)?;
    Ok(store)
}

impl StoreHandle {
    /// Feeds the store from `pipeline`'s stream on a dedicated thread until the stream or
    /// the store ends. Lag and a full channel are counted, never waited for.
    pub fn follow(&self, pipeline: &Handle) -> Result<(), StoreError> {
        let mut sub = pipeline.subscribe();
        let store = self.clone();
        std::thread::Builder::new()
            .name("dispwatch-store-feed".into())
            .spawn(move || {
                // Until the stream has ended and every batch it still held is passed on.
                while let Some(item) = sub.blocking_recv() {
                    match item {
                        StreamItem::Batch(b) => {
                            if !store.record_batch(b) {
                                break;
                            }
                        }
                        StreamItem::Lagged(n) => {
                            store
                                .inner
                                .shared
                                .stats
                                .dropped_lagged_batches
                                .fetch_add(n, Relaxed);
                        }
                    }
                }
            })
            .map(|join| lock(&self.inner.feeds).push(join))
            .map_err(|e| StoreError::Thread {
                thread: "store feed",
                reason: e.to_string(),
            })
    }

    /// Queues a batch without waiting; a full channel drops it (counted). False once the
    /// writer has ended.
    pub fn record_batch(&self, batch: Arc<SampleBatch>) -> bool {
        match self.inner.tx.try_send(Msg::Batch(batch)) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                self.inner
                    .shared
                    .stats
                    .dropped_channel_batches
                    .fetch_add(1, Relaxed);
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        }
    }

    /// Stores an alarm transition (through the same writer, in the next commit). Never
    /// waits; a full channel drops it (counted in `dropped_transitions`).
    pub fn record_transition(&self, t: &Transition) {
        if self
            .inner
            .tx
            .try_send(Msg::Transition(Box::new(t.clone())))
            .is_err()
        {
            self.inner
                .shared
                .stats
                .dropped_transitions
                .fetch_add(1, Relaxed);
        }
    }

    /// Commits what is queued now and waits for it (at most `limit`); false on timeout or
    /// when the writer has ended. For tests, benchmarks and shutdown.
    pub fn flush_blocking(&self, limit: Duration) -> bool {
        let (tx, rx) = mpsc::channel();
        if self.inner.tx.send(Msg::Flush(tx)).is_err() {
            return false;
        }
        rx.recv_timeout(limit).is_ok()
    }

    /// Caps the database at `pages` pages (`PRAGMA max_page_count`; `None` lifts the cap).
    /// A disk quota for the file; tests simulate a full disk with it.
    pub fn set_page_limit(&self, pages: Option<u64>) {
        let _ = self.inner.tx.send(Msg::PageLimit(pages));
    }

    /// Commits what is queued, closes the file and ends the writer, waiting at most
    /// `deadline`; false when the writer did not end in time.
    ///
    /// A store fed from a pipeline ([`StoreHandle::follow`]) first waits for its feed to pass
    /// on the batches the ended stream still holds (a stop under load had the writer stop
    /// while the last frame's batch was still in the stream: tracked, published, not
    /// stored). Close it after the pipeline has stopped; with the stream still open the wait
    /// lasts the deadline.
    pub fn close(&self, deadline: Duration) -> bool {
        let t0 = std::time::Instant::now();
        let feeds = std::mem::take(&mut *lock(&self.inner.feeds));
        if !feeds.is_empty() {
            let (tx, rx) = mpsc::channel();
            std::thread::spawn(move || {
                for f in feeds {
                    let _ = f.join();
                }
                let _ = tx.send(());
            });
            if rx.recv_timeout(deadline).is_err() {
                tracing::warn!("the history store's feed did not end: closing without it");
            }
        }
        let deadline = deadline.saturating_sub(t0.elapsed());
        let _ = self.inner.tx.send(Msg::Stop);
        let Some(join) = lock(&self.inner.writer).take() else {
            return true;
        };
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let _ = join.join();
            let _ = tx.send(());
        });
        rx.recv_timeout(deadline).is_ok()
    }

    pub fn state(&self) -> StoreState {
        self.inner.shared.state()
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.inner.opts.path
    }

    /// The retention in effect.
    pub fn policy(&self) -> retention::Policy {
        self.inner.opts.policy
    }

    pub fn stats(&self) -> StoreStats {
        let c = &self.inner.shared.stats;
        let s = lock(&self.inner.shared.status);
        let path = &self.inner.opts.path;
        let size = |p: &Path| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
        let mut wal = path.as_os_str().to_owned();
        wal.push("-wal");
        let last = c.last_commit_ms.load(Relaxed);
        StoreStats {
            state: s.state,
            reason: s.reason.clone(),
            since_ms: s.since_ms,
            path: path.clone(),
            run: c.run.load(Relaxed),
            samples_written: c.samples_written.load(Relaxed),
            commits: c.commits.load(Relaxed),
            transitions_written: c.transitions_written.load(Relaxed),
            backlog_samples: c.backlog_samples.load(Relaxed),
            backlog_max_samples: self.inner.opts.backlog_max_samples as u64,
            dropped_lagged_batches: c.dropped_lagged_batches.load(Relaxed),
            dropped_channel_batches: c.dropped_channel_batches.load(Relaxed),
            dropped_backlog_samples: c.dropped_backlog_samples.load(Relaxed),
            dropped_transitions: c.dropped_transitions.load(Relaxed),
            dropped_backlog_transitions: c.dropped_backlog_transitions.load(Relaxed),
            write_errors: c.write_errors.load(Relaxed),
            minutes_rolled_up: c.minutes_rolled.load(Relaxed),
            raw_samples_deleted: c.raw_deleted.load(Relaxed),
            last_commit_ms: (c.commits.load(Relaxed) > 0).then_some(last),
            disk_bytes: size(path) + size(Path::new(&wal)),
        }
    }

    /// Runs `f` on the read connection (opened on first use, reopened after an error).
    fn read<T>(
        &self,
        f: impl FnOnce(&rusqlite::Connection) -> Result<T, StoreError>,
    ) -> Result<T, StoreError> {
        let mut slot = lock(&self.inner.reader);
        if slot.is_none() {
            let conn = schema::open_ro(&self.inner.opts.path)?;
            schema::set_cache_kib(&conn, self.inner.opts.cache_kib)?;
            *slot = Some(conn);
        }
        let Some(conn) = slot.as_ref() else {
            return Err(StoreError::Stopped);
        };
        let r = f(conn);
        if r.is_err() {
            *slot = None;
        }
        r
    }

    /// The history of target `name` with `from_ms <= t <= to_ms` (see [`query::history`]).
    pub fn history(
        &self,
        name: &str,
        from_ms: i64,
        to_ms: i64,
        max_points: usize,
    ) -> Result<History, StoreError> {
        self.read(|c| query::history(c, name, from_ms, to_ms, max_points))
    }

    /// Alarm transitions with `from_ms <= at_ms <= to_ms`, newest first, at most `limit`.
    pub fn transitions(
        &self,
        from_ms: i64,
        to_ms: i64,
        limit: usize,
    ) -> Result<Vec<Transition>, StoreError> {
        self.read(|c| query::transitions(c, from_ms, to_ms, limit))
    }
}

/// The daemon's store: started on `pipeline`'s stream as `[storage]` says, or `None` when
/// storage is disabled or its threads cannot start (logged; monitoring goes on without it).
/// A file that cannot be opened is not a failure here: the store runs degraded and retries.
pub fn start_for_daemon(section: &StorageSection, pipeline: &Handle) -> Option<StoreHandle> {
    if !section.enabled {
        tracing::info!("history store disabled ([storage] enabled = false)");
        return None;
    }
    let opts = StoreOptions::from_config(section);
    tracing::info!(path = %opts.path.display(), raw_retention_days = section.raw_retention_days,
        "history store at {}", opts.path.display());
    match start_with_pipeline(opts, pipeline) {
        Ok(s) => Some(s),
        Err(e) => {
            tracing::error!(error = %e, "history store not started; serving memory only");
            None
        }
    }
}

#[cfg(test)]
mod tests;
