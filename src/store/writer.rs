//! The writer thread: the only connection that writes. It takes batches from a bounded
//! channel, commits them together (every `batch_ms` or `batch_max_samples`, whichever comes
//! first) in one transaction with one prepared statement, and runs retention steps between
//! commits.
//!
//! When a commit fails (disk full, read-only, I/O error, the file cannot be opened) the
//! batches stay in a bounded backlog (oldest dropped first, counted), the store is marked
//! `degraded` with the reason, and the commit is tried again every `retry` until it succeeds;
//! the state then goes back to `ok` by itself. Nothing here ever blocks the pipeline: its
//! side only does `try_send`.

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::Ordering::Relaxed;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rusqlite::{params, Connection};

use super::retention::{self, Policy};
use super::schema::{self, to_fixed, E3, E4, NM_PER_MM, UPX_PER_PX, US_PER_S};
use super::{Shared, StoreError, StoreState};
use crate::alarm::Transition;
use crate::pipeline::SampleBatch;
use crate::track::Status;

/// What the writer is sent.
pub(crate) enum Msg {
    Batch(Arc<SampleBatch>),
    Transition(Box<Transition>),
    /// Commit what is pending now and answer (tests, benchmarks, shutdown).
    Flush(std::sync::mpsc::Sender<()>),
    /// Caps the database at this many pages (`PRAGMA max_page_count`); `None` lifts the cap.
    PageLimit(Option<u64>),
    /// Commit what is pending and end.
    Stop,
}

/// The writer's settings.
pub(crate) struct WriterConfig {
    pub path: PathBuf,
    pub batch: Duration,
    pub batch_max_samples: usize,
    pub backlog_max_samples: usize,
    pub backlog_max_transitions: usize,
    pub retry: Duration,
    pub retention_every: Duration,
    pub policy: Policy,
    pub clock: super::Clock,
    /// SQLite page cache, KiB.
    pub cache_kib: u32,
}

struct Open {
    conn: Connection,
    run: i64,
    /// Target name -> (row id, config index last written).
    targets: HashMap<Arc<str>, (i64, i64)>,
}

pub(crate) struct Writer {
    cfg: WriterConfig,
    shared: Arc<Shared>,
    rx: Receiver<Msg>,
    db: Option<Open>,
    /// Batches not committed yet (pending and, when degraded, the backlog), oldest first.
    queue: VecDeque<Arc<SampleBatch>>,
    queued_samples: usize,
    transitions: Vec<Transition>,
    page_limit: Option<u64>,
    next_retry: Instant,
    next_retention: Instant,
}

fn status_code(s: Status) -> u8 {
    match s {
        Status::Ok => 0,
        Status::Suspect => 1,
        Status::Lost => 2,
    }
}

impl Writer {
    pub(crate) fn new(cfg: WriterConfig, shared: Arc<Shared>, rx: Receiver<Msg>) -> Self {
        let now = Instant::now();
        Self {
            cfg,
            shared,
            rx,
            db: None,
            queue: VecDeque::new(),
            queued_samples: 0,
            transitions: Vec::new(),
            page_limit: None,
            next_retry: now,
            next_retention: now,
        }
    }

    /// Runs until `Msg::Stop` or every sender is gone.
    pub(crate) fn run(mut self) {
        self.try_open();
        let mut deadline = Instant::now() + self.cfg.batch;
        loop {
            let wait = deadline.saturating_duration_since(Instant::now());
            match self.rx.recv_timeout(wait) {
                Ok(Msg::Batch(b)) => {
                    self.queued_samples += b.samples.len();
                    self.queue.push_back(b);
                    self.trim_backlog();
                    if self.pending_samples() >= self.cfg.batch_max_samples {
                        self.commit();
                        deadline = Instant::now() + self.cfg.batch;
                    }
                }
                Ok(Msg::Transition(t)) => self.push_transition(*t),
                Ok(Msg::Flush(done)) => {
                    self.commit();
                    let _ = done.send(());
                }
                Ok(Msg::PageLimit(limit)) => {
                    self.page_limit = limit;
                    self.apply_page_limit();
                }
                Ok(Msg::Stop) | Err(RecvTimeoutError::Disconnected) => {
                    self.commit();
                    if let Some(db) = self.db.take() {
                        // A clean close checkpoints the log into the main file.
                        if let Err((_, e)) = db.conn.close() {
                            tracing::warn!(error = %e, "closing the history database");
                        }
                    }
                    return;
                }
                Err(RecvTimeoutError::Timeout) => {}
            }
            let now = Instant::now();
            if now >= deadline {
                self.commit();
                deadline = now + self.cfg.batch;
            }
            if now >= self.next_retention {
                self.retention();
            }
        }
    }

    /// Samples waiting; when degraded they all wait for the retry.
    fn pending_samples(&self) -> usize {
        if self.shared.state() == StoreState::Ok {
            self.queued_samples
        } else {
            0
        }
    }

    /// Keeps at most `backlog_max_transitions` waiting (the writer cannot commit while the
    /// disk fails): the oldest go first, counted.
    fn push_transition(&mut self, t: Transition) {
        let max = self.cfg.backlog_max_transitions.max(1);
        if self.transitions.len() >= max {
            let n = self.transitions.len() + 1 - max;
            self.transitions.drain(..n);
            self.shared
                .stats
                .dropped_backlog_transitions
                .fetch_add(n as u64, Relaxed);
        }
        self.transitions.push(t);
    }

    fn trim_backlog(&mut self) {
        while self.queued_samples > self.cfg.backlog_max_samples {
            let Some(old) = self.queue.pop_front() else {
                break;
            };
            self.queued_samples -= old.samples.len();
            self.shared
                .stats
                .dropped_backlog_samples
                .fetch_add(old.samples.len() as u64, Relaxed);
        }
        self.shared
            .stats
            .backlog_samples
            .store(self.queued_samples as u64, Relaxed);
    }

    fn try_open(&mut self) {
        if self.db.is_some() {
            return;
        }
        let known_run = self.shared.stats.run.load(Relaxed);
        let opened = (|| {
            let conn = schema::open_rw(&self.cfg.path)?;
            schema::set_cache_kib(&conn, self.cfg.cache_kib)?;
            // A reopen after a disk error stays in the same run: frame indices go on.
            let run = if known_run > 0 {
                known_run
            } else {
                schema::begin_run(&conn, (self.cfg.clock)())?
            };
            Ok::<_, StoreError>(Open {
                conn,
                run,
                targets: HashMap::new(),
            })
        })();
        match opened {
            Ok(db) => {
                tracing::info!(path = %self.cfg.path.display(), run = db.run, "history store open");
                self.shared.stats.run.store(db.run, Relaxed);
                self.db = Some(db);
                self.apply_page_limit();
                self.shared.set_ok();
            }
            Err(e) => self.degrade(&e),
        }
    }

    fn apply_page_limit(&mut self) {
        if let Some(db) = &self.db {
            // SQLite never lowers the cap below the file's current size; "lifting" it sets the
            // largest value it accepts.
            let n = self.page_limit.unwrap_or(4_294_967_294);
            if let Err(e) = db
                .conn
                .query_row(&format!("PRAGMA max_page_count = {n}"), [], |r| {
                    r.get::<_, i64>(0)
                })
            {
                tracing::warn!(error = %e, "setting max_page_count");
            }
        }
    }

    fn degrade(&mut self, e: &StoreError) {
        let reason = e.to_string();
        if self.shared.set_degraded(&reason) {
            tracing::warn!(path = %self.cfg.path.display(), reason = %reason,
                backlog = self.queued_samples, "history store degraded; samples are kept in memory and writing is retried");
        }
        self.shared.stats.write_errors.fetch_add(1, Relaxed);
        self.next_retry = Instant::now() + self.cfg.retry;
        // A connection that failed for another reason than space may be stale: reopen it.
        let full = matches!(e, StoreError::Sql { source: rusqlite::Error::SqliteFailure(f, _), .. }
            if f.code == rusqlite::ErrorCode::DiskFull);
        if !full {
            self.db = None;
        }
    }

    /// Writes the queue and transitions in one transaction (when due: at once when ok, at
    /// the retry time when degraded).
    fn commit(&mut self) {
        if self.queue.is_empty() && self.transitions.is_empty() {
            return;
        }
        if self.shared.state() != StoreState::Ok && Instant::now() < self.next_retry {
            return;
        }
        self.try_open();
        let Some(db) = self.db.as_mut() else {
            return;
        };
        match write(db, &self.queue, &self.transitions) {
            Ok(n) => {
                let st = &self.shared.stats;
                st.samples_written.fetch_add(n as u64, Relaxed);
                st.commits.fetch_add(1, Relaxed);
                st.transitions_written
                    .fetch_add(self.transitions.len() as u64, Relaxed);
                st.last_commit_ms.store((self.cfg.clock)(), Relaxed);
                self.queue.clear();
                self.queued_samples = 0;
                self.transitions.clear();
                st.backlog_samples.store(0, Relaxed);
                if self.shared.set_ok() {
                    tracing::info!(path = %self.cfg.path.display(), "history store writing again");
                }
            }
            Err(e) => self.degrade(&e),
        }
    }

    fn retention(&mut self) {
        self.next_retention = Instant::now() + self.cfg.retention_every;
        if self.shared.state() != StoreState::Ok {
            return;
        }
        let Some(db) = self.db.as_ref() else {
            return;
        };
        match retention::step(&db.conn, &self.cfg.policy, (self.cfg.clock)()) {
            Ok(r) => {
                let st = &self.shared.stats;
                st.minutes_rolled.fetch_add(r.minutes_rolled, Relaxed);
                st.raw_deleted.fetch_add(r.raw_deleted, Relaxed);
                if r.more {
                    // Catching up (after a restart or a long outage): go on at the next turn.
                    self.next_retention = Instant::now();
                }
            }
            Err(e) => self.degrade(&e),
        }
    }
}

fn target_id(db: &mut Open, name: &Arc<str>, idx: usize) -> Result<i64, StoreError> {
    let idx = idx as i64;
    if let Some(&(id, seen)) = db.targets.get(name) {
        if seen == idx {
            return Ok(id);
        }
    }
    let id: i64 = db
        .conn
        .query_row(
            "INSERT INTO targets (name, idx) VALUES (?1, ?2)
             ON CONFLICT (name) DO UPDATE SET idx = excluded.idx RETURNING id",
            params![&**name, idx],
            |r| r.get(0),
        )
        .map_err(StoreError::sql("record a target"))?;
    db.targets.insert(name.clone(), (id, idx));
    Ok(id)
}

const INSERT_SAMPLE: &str = "INSERT OR IGNORE INTO samples VALUES
    (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18, ?19)";

const INSERT_TRANSITION: &str = "INSERT OR IGNORE INTO transitions
    (at_ms, target, rule, kind, level, phase, value, threshold, unit, since_ms, fingerprint,
     idempotency_key, unit_name) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13)";

/// One transaction: every sample of `batches`, every transition. Returns the samples written.
pub(crate) fn write_batches<'a>(
    conn: &Connection,
    run: i64,
    ids: &HashMap<Arc<str>, i64>,
    batches: impl IntoIterator<Item = &'a Arc<SampleBatch>>,
    transitions: &[Transition],
) -> Result<usize, StoreError> {
    let tx = conn
        .unchecked_transaction()
        .map_err(StoreError::sql("begin a batch"))?;
    let mut n = 0;
    // Earliest time written per target, to re-summarise minutes already rolled up.
    let mut earliest: HashMap<i64, i64> = HashMap::new();
    {
        let mut ins = tx
            .prepare_cached(INSERT_SAMPLE)
            .map_err(StoreError::sql("prepare the insert"))?;
        for b in batches {
            for s in &b.samples {
                // Every name was resolved by the caller; a missing one is skipped, not guessed.
                let Some(&id) = ids.get(&s.name) else {
                    continue;
                };
                let q = &s.quality;
                ins.execute(params![
                    id,
                    s.wall_time_ms,
                    run,
                    s.frame_index as i64,
                    to_fixed(s.source_time_s, US_PER_S).unwrap_or(0),
                    to_fixed(s.dx_px, UPX_PER_PX),
                    to_fixed(s.dy_px, UPX_PER_PX),
                    s.dx_mm.and_then(|v| to_fixed(v, NM_PER_MM)),
                    s.dy_mm.and_then(|v| to_fixed(v, NM_PER_MM)),
                    status_code(s.status),
                    to_fixed(f64::from(q.zncc), E4),
                    q.inliers,
                    q.points,
                    to_fixed(f64::from(q.residual), E3),
                    to_fixed(f64::from(q.crosscheck_px), E4),
                    to_fixed(f64::from(q.fb_error_px), E4),
                    q.reacquired,
                    to_fixed(f64::from(q.sigma_px), E4),
                    q.doubts.bits(),
                ])
                .map_err(StoreError::sql("insert a sample"))?;
                n += 1;
                earliest
                    .entry(id)
                    .and_modify(|t| *t = (*t).min(s.wall_time_ms))
                    .or_insert(s.wall_time_ms);
            }
        }
        let mut ins = tx
            .prepare_cached(INSERT_TRANSITION)
            .map_err(StoreError::sql("prepare the transition insert"))?;
        for t in transitions {
            ins.execute(params![
                t.at_ms,
                t.target,
                t.rule,
                t.kind,
                t.level.name(),
                t.phase.name(),
                t.value,
                t.threshold,
                t.unit,
                t.since_ms,
                t.fingerprint,
                t.idempotency_key,
                t.unit_name,
            ])
            .map_err(StoreError::sql("insert a transition"))?;
        }
    }
    for (id, t) in earliest {
        retention::invalidate_from(&tx, id, t)?;
    }
    tx.commit().map_err(StoreError::sql("commit a batch"))?;
    Ok(n)
}

fn write(
    db: &mut Open,
    batches: &VecDeque<Arc<SampleBatch>>,
    transitions: &[Transition],
) -> Result<usize, StoreError> {
    // Resolve target ids first (outside the borrow of the connection by the transaction).
    let mut ids: HashMap<Arc<str>, i64> = HashMap::new();
    for b in batches {
        for s in &b.samples {
            if !ids.contains_key(&s.name) {
                let id = target_id(db, &s.name, s.target)?;
                ids.insert(s.name.clone(), id);
            }
        }
    }
    write_batches(&db.conn, db.run, &ids, batches, transitions)
}
