//! The persistent outbox: every transition is committed here, once per sink queue, before
//! any delivery is tried; an entry leaves only when its sink delivered or rejected it.
//!
//! On disk it is one SQLite file (`alarms.sqlite` in the storage folder) in WAL mode with
//! `synchronous=FULL`: a committed entry survives a crash or a power cut, so undelivered
//! transitions are sent after a restart. Alerts are rare; durability matters more than the
//! fsync per transition.
//!
//! Bounded per sink queue ([`OutboxConfig::capacity`](super::config::OutboxConfig)): when a
//! queue is full, its oldest *resolved* entry is dropped first (a receiver that misses a
//! resolve still has the firing), then its oldest entry; every drop is counted.
//!
//! When the file cannot be opened (read-only disk, bad permissions) or a write fails, the
//! outbox keeps entries in memory (same bound) and says so in [`OutboxStatus`]: alarms still
//! evaluate and deliver, but entries in memory do not survive a restart. Entries in memory
//! go to the file within the first write that succeeds again (a new transition, a counted
//! attempt, or the retry of the delivery task reading the queue), whatever the receiver
//! answers meanwhile, and the status goes back to `disk` with them (issue #21: they stayed
//! in memory until delivered, so a receiver failing while the disk was full lost them in a
//! later crash).
//!
//! # Firing levels across a restart
//!
//! The outbox file also keeps every level that is firing now (table `firing`, one row per
//! fingerprint: the firing transition), written in the *same transaction* as the transition
//! that changed it (a firing adds the row, a resolved deletes it). So after a crash the file
//! never says "firing" for a level whose resolved was committed, nor misses a firing that was
//! queued: the engine starts those levels as firing ([`Outbox::firing`]), continues them
//! without a second `firing`, and sends the `resolved` when the condition is gone (issue #21,
//! item 3). Why here and not in the history store: the store is optional, batched and
//! lossy by design (it may drop under a full disk), while the outbox is the record of what
//! receivers were told; the level state must agree with it exactly. While writes fail, the
//! changes wait in memory with the entries and go to the file with them.

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

use rusqlite::{params, Connection, OptionalExtension};
use serde::Serialize;

use super::{Phase, Transition};

/// File name of the outbox in the storage folder.
pub const FILE_NAME: &str = "alarms.sqlite";

/// What can go wrong with the outbox file.
#[derive(Debug, thiserror::Error)]
pub enum OutboxError {
    #[error("cannot create the storage folder {path}: {reason}")]
    Folder { path: PathBuf, reason: String },
    #[error("outbox {path}: {reason}")]
    Sqlite { path: PathBuf, reason: String },
    #[error("cannot encode a transition: {0}")]
    Encode(String),
}

/// One undelivered transition for one sink.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    /// Order within the outbox (disk entries positive, memory entries negative).
    pub id: i64,
    pub sink: String,
    pub transition: Transition,
    /// Failed delivery attempts so far.
    pub attempts: u32,
}

/// Where the outbox keeps entries.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OutboxStatus {
    /// `disk`; `memory` (degraded: entries do not survive a restart); `none` (no sinks).
    pub state: &'static str,
    pub path: Option<PathBuf>,
    /// Why the outbox is in memory.
    pub reason: Option<String>,
    /// Entries per sink queue at most.
    pub capacity: usize,
    /// Entries waiting, all sinks.
    pub pending: usize,
    /// Entries dropped because a queue was full, since start.
    pub dropped: u64,
    /// Entries dropped while resolved (a subset of `dropped`).
    pub dropped_resolved: u64,
    /// Writes that failed on disk and went to memory instead.
    pub write_errors: u64,
}

struct Inner {
    db: Option<Connection>,
    /// Entries that could not go to disk, per sink, oldest first.
    memory: HashMap<String, VecDeque<Entry>>,
    next_memory_id: i64,
    reason: Option<String>,
    dropped: u64,
    dropped_resolved: u64,
    write_errors: u64,
    /// The latest write to the file failed (cleared by the next one that succeeds).
    last_write_failed: bool,
    /// Level changes not yet in the file's `firing` table: fingerprint -> the firing
    /// transition (JSON), or `None` for a resolve. At most one per configured level.
    levels: HashMap<String, Option<String>>,
}

/// The outbox; share it behind an `Arc`. Every method is a short blocking call (an fsync
/// at most): call it from a plain thread or `spawn_blocking`.
pub struct Outbox {
    path: Option<PathBuf>,
    capacity: usize,
    inner: Mutex<Inner>,
}

fn sql(path: &Path, e: rusqlite::Error) -> OutboxError {
    OutboxError::Sqlite {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

fn open_db(path: &Path) -> Result<Connection, OutboxError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| OutboxError::Folder {
            path: dir.to_path_buf(),
            reason: e.to_string(),
        })?;
    }
    let db = Connection::open(path).map_err(|e| sql(path, e))?;
    db.busy_timeout(std::time::Duration::from_secs(5))
        .map_err(|e| sql(path, e))?;
    db.pragma_update(None, "journal_mode", "WAL")
        .map_err(|e| sql(path, e))?;
    db.pragma_update(None, "synchronous", "FULL")
        .map_err(|e| sql(path, e))?;
    db.execute_batch(
        "CREATE TABLE IF NOT EXISTS outbox (
            id INTEGER PRIMARY KEY AUTOINCREMENT,
            sink TEXT NOT NULL,
            phase TEXT NOT NULL,
            idempotency_key TEXT NOT NULL,
            created_ms INTEGER NOT NULL,
            attempts INTEGER NOT NULL DEFAULT 0,
            body TEXT NOT NULL,
            UNIQUE (sink, idempotency_key)
        );
        CREATE INDEX IF NOT EXISTS outbox_sink ON outbox (sink, id);
        CREATE TABLE IF NOT EXISTS firing (
            fingerprint TEXT PRIMARY KEY,
            body TEXT NOT NULL
        );",
    )
    .map_err(|e| sql(path, e))?;
    Ok(db)
}

fn lock(m: &Mutex<Inner>) -> MutexGuard<'_, Inner> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Outbox {
    /// Opens (or creates) `folder/alarms.sqlite`. Never fails: when the file cannot be
    /// opened the outbox works in memory and [`Outbox::status`] says why (also logged).
    pub fn open(folder: &Path, capacity: usize) -> Self {
        let path = folder.join(FILE_NAME);
        match open_db(&path) {
            Ok(db) => Self {
                path: Some(path),
                capacity,
                inner: Mutex::new(Inner::new(Some(db), None)),
            },
            Err(e) => {
                tracing::error!(error = %e, "alarm outbox unavailable: undelivered alerts are kept in memory only");
                Self {
                    path: Some(path),
                    capacity,
                    inner: Mutex::new(Inner::new(None, Some(e.to_string()))),
                }
            }
        }
    }

    /// An outbox in memory only (tests, or when there is nowhere to write).
    pub fn memory(capacity: usize, reason: &str) -> Self {
        Self {
            path: None,
            capacity,
            inner: Mutex::new(Inner::new(None, Some(reason.to_string()))),
        }
    }

    /// The outbox of a config without sinks: nothing is ever queued, no file is opened, and
    /// the status says `none` (not degraded).
    pub fn unused(capacity: usize) -> Self {
        Self {
            path: None,
            capacity,
            inner: Mutex::new(Inner::new(None, None)),
        }
    }

    /// Commits `t` once for every sink in `sinks` (one transaction on disk), dropping the
    /// oldest resolved (then oldest) entries of full queues. Returns how many were dropped.
    pub fn push(&self, sinks: &[&str], t: &Transition) -> Result<u64, OutboxError> {
        let body = serde_json::to_string(t).map_err(|e| OutboxError::Encode(e.to_string()))?;
        let mut g = lock(&self.inner);
        let inner = &mut *g;
        inner.levels.insert(
            t.fingerprint.clone(),
            (t.phase == Phase::Firing).then(|| body.clone()),
        );
        let mut dropped = 0;
        if let Some(db) = inner.db.as_mut() {
            let path = self.path.clone().unwrap_or_default();
            let memory = &inner.memory;
            let levels = &inner.levels;
            let r = (|| -> Result<(u64, u64), rusqlite::Error> {
                let tx = db.transaction()?;
                // Older entries that could not be written go first, so order is kept.
                insert_memory(&tx, memory)?;
                write_levels(&tx, levels)?;
                let mut dropped = 0u64;
                let mut dropped_resolved = 0u64;
                for sink in sinks {
                    let n: i64 = tx.query_row(
                        "SELECT COUNT(*) FROM outbox WHERE sink = ?1",
                        params![sink],
                        |r| r.get(0),
                    )?;
                    for _ in 0..(n + 1).saturating_sub(self.capacity as i64).max(0) {
                        let victim: Option<(i64, String)> = tx
                            .query_row(
                                "SELECT id, phase FROM outbox WHERE sink = ?1
                                 ORDER BY (phase = 'resolved') DESC, id LIMIT 1",
                                params![sink],
                                |r| Ok((r.get(0)?, r.get(1)?)),
                            )
                            .optional()?;
                        if let Some((id, phase)) = victim {
                            tx.execute("DELETE FROM outbox WHERE id = ?1", params![id])?;
                            dropped += 1;
                            dropped_resolved += u64::from(phase == Phase::Resolved.name());
                        }
                    }
                    tx.execute(
                        "INSERT OR IGNORE INTO outbox (sink, phase, idempotency_key, created_ms, body)
                         VALUES (?1, ?2, ?3, ?4, ?5)",
                        params![sink, t.phase.name(), t.idempotency_key, t.at_ms, body],
                    )?;
                }
                tx.commit()?;
                Ok((dropped, dropped_resolved))
            })();
            match r {
                Ok((d, dr)) => {
                    inner.last_write_failed = false;
                    inner.memory.clear();
                    inner.levels.clear();
                    inner.dropped += d;
                    inner.dropped_resolved += dr;
                    return Ok(d);
                }
                Err(e) => {
                    inner.write_errors += 1;
                    inner.last_write_failed = true;
                    tracing::error!(error = %sql(&path, e), "alarm outbox write failed: keeping the transition in memory");
                }
            }
        }
        for sink in sinks {
            let id = inner.next_memory_id;
            inner.next_memory_id -= 1;
            let q = inner.memory.entry((*sink).to_string()).or_default();
            while q.len() >= self.capacity.max(1) {
                let victim = q
                    .iter()
                    .position(|e| e.transition.phase == Phase::Resolved)
                    .unwrap_or(0);
                if let Some(e) = q.remove(victim) {
                    dropped += 1;
                    inner.dropped += 1;
                    inner.dropped_resolved += u64::from(e.transition.phase == Phase::Resolved);
                }
            }
            q.push_back(Entry {
                id,
                sink: (*sink).to_string(),
                transition: t.clone(),
                attempts: 0,
            });
        }
        Ok(dropped)
    }

    /// Up to `limit` entries of `sink`, oldest first (disk entries, then memory ones).
    pub fn pending(&self, sink: &str, limit: usize) -> Vec<Entry> {
        let mut g = lock(&self.inner);
        g.move_memory_to_disk();
        let mut out = Vec::new();
        if let Some(db) = g.db.as_ref() {
            let r = (|| -> Result<Vec<Entry>, rusqlite::Error> {
                let mut st = db.prepare_cached(
                    "SELECT id, body, attempts FROM outbox WHERE sink = ?1 ORDER BY id LIMIT ?2",
                )?;
                let rows = st.query_map(params![sink, limit as i64], |r| {
                    Ok((
                        r.get::<_, i64>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, i64>(2)?,
                    ))
                })?;
                let mut v = Vec::new();
                for row in rows {
                    let (id, body, attempts) = row?;
                    match serde_json::from_str::<Transition>(&body) {
                        Ok(transition) => v.push(Entry {
                            id,
                            sink: sink.to_string(),
                            transition,
                            attempts: attempts.clamp(0, i64::from(u32::MAX)) as u32,
                        }),
                        // An entry this version cannot read (hand-edited file): skip it,
                        // loudly, rather than block the queue for ever.
                        Err(e) => {
                            tracing::error!(id, error = %e, "unreadable outbox entry skipped")
                        }
                    }
                }
                Ok(v)
            })();
            match r {
                Ok(v) => out = v,
                Err(e) => tracing::error!(error = %e, "alarm outbox read failed"),
            }
        }
        if let Some(q) = g.memory.get(sink) {
            out.extend(q.iter().take(limit.saturating_sub(out.len())).cloned());
        }
        out
    }

    /// Removes delivered (or rejected) entries.
    pub fn remove(&self, ids: &[i64]) {
        let mut g = lock(&self.inner);
        if let Some(db) = g.db.as_mut() {
            let r = (|| -> Result<(), rusqlite::Error> {
                let tx = db.transaction()?;
                for id in ids.iter().filter(|&&i| i > 0) {
                    tx.execute("DELETE FROM outbox WHERE id = ?1", params![id])?;
                }
                tx.commit()
            })();
            if let Err(e) = r {
                // The entries stay and are sent again: at-least-once, never lost.
                tracing::error!(error = %e, "alarm outbox delete failed");
            }
        }
        for q in g.memory.values_mut() {
            q.retain(|e| !ids.contains(&e.id));
        }
    }

    /// Counts a failed attempt for the entries.
    pub fn record_attempt(&self, ids: &[i64]) {
        let mut g = lock(&self.inner);
        if let Some(db) = g.db.as_mut() {
            for id in ids.iter().filter(|&&i| i > 0) {
                if let Err(e) = db.execute(
                    "UPDATE outbox SET attempts = attempts + 1 WHERE id = ?1",
                    params![id],
                ) {
                    tracing::warn!(error = %e, "alarm outbox update failed");
                }
            }
        }
        for q in g.memory.values_mut() {
            for e in q.iter_mut().filter(|e| ids.contains(&e.id)) {
                e.attempts = e.attempts.saturating_add(1);
            }
        }
        // A failing receiver must not keep entries in memory: try the file again now.
        g.move_memory_to_disk();
    }

    /// Entries waiting for `sink`.
    pub fn len(&self, sink: &str) -> usize {
        let g = lock(&self.inner);
        let disk =
            g.db.as_ref()
                .and_then(|db| {
                    db.query_row(
                        "SELECT COUNT(*) FROM outbox WHERE sink = ?1",
                        params![sink],
                        |r| r.get::<_, i64>(0),
                    )
                    .ok()
                })
                .unwrap_or(0) as usize;
        disk + g.memory.get(sink).map_or(0, VecDeque::len)
    }

    /// Sink ids with entries waiting (also those of sinks no longer configured).
    pub fn sinks(&self) -> Vec<String> {
        let g = lock(&self.inner);
        let mut v: Vec<String> =
            g.db.as_ref()
                .and_then(|db| {
                    let mut st = db.prepare("SELECT DISTINCT sink FROM outbox").ok()?;
                    let rows = st.query_map([], |r| r.get::<_, String>(0)).ok()?;
                    Some(rows.filter_map(Result::ok).collect())
                })
                .unwrap_or_default();
        for (k, q) in &g.memory {
            if !q.is_empty() && !v.contains(k) {
                v.push(k.clone());
            }
        }
        v.sort();
        v
    }

    /// The firing transition of every level that is firing (as committed with its
    /// transitions; see the module doc), oldest first. Empty without a file.
    pub fn firing(&self) -> Vec<Transition> {
        let g = lock(&self.inner);
        let mut rows: HashMap<String, String> = HashMap::new();
        if let Some(db) = g.db.as_ref() {
            let r = (|| -> Result<Vec<(String, String)>, rusqlite::Error> {
                let mut st = db.prepare("SELECT fingerprint, body FROM firing")?;
                let rows = st.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?;
                rows.collect()
            })();
            match r {
                Ok(v) => rows.extend(v),
                Err(e) => {
                    tracing::error!(error = %e, "alarm outbox: cannot read the firing levels")
                }
            }
        }
        for (f, body) in &g.levels {
            match body {
                Some(b) => rows.insert(f.clone(), b.clone()),
                None => rows.remove(f),
            };
        }
        let mut out: Vec<Transition> = rows
            .into_iter()
            .filter_map(|(f, body)| match serde_json::from_str::<Transition>(&body) {
                Ok(t) => Some(t),
                Err(e) => {
                    tracing::error!(fingerprint = %f, error = %e, "unreadable firing level skipped");
                    None
                }
            })
            .collect();
        out.sort_by(|a, b| (a.at_ms, &a.fingerprint).cmp(&(b.at_ms, &b.fingerprint)));
        out
    }

    /// Where entries are kept and the counts.
    pub fn status(&self) -> OutboxStatus {
        let pending = self.sinks().iter().map(|s| self.len(s)).sum();
        let g = lock(&self.inner);
        // In memory while the file fails or entries it could not take are still waiting;
        // back on disk by itself once writes succeed again and those are delivered.
        let in_memory = g.memory.values().any(|q| !q.is_empty());
        let state = match (&g.db, &g.reason) {
            (None, None) => "none",
            (None, Some(_)) => "memory",
            (Some(_), _) if g.last_write_failed || in_memory => "memory",
            (Some(_), _) => "disk",
        };
        OutboxStatus {
            state,
            path: self.path.clone(),
            reason: g.reason.clone().or_else(|| {
                (state == "memory").then(|| "writes to the outbox file failed".to_string())
            }),
            capacity: self.capacity,
            pending,
            dropped: g.dropped,
            dropped_resolved: g.dropped_resolved,
            write_errors: g.write_errors,
        }
    }
}

/// Inserts every memory entry (keeping its attempts) into the file, in `tx`.
fn insert_memory(
    tx: &rusqlite::Transaction<'_>,
    memory: &HashMap<String, VecDeque<Entry>>,
) -> Result<(), rusqlite::Error> {
    for (sink, q) in memory {
        for e in q {
            let body = serde_json::to_string(&e.transition)
                .map_err(|err| rusqlite::Error::ToSqlConversionFailure(Box::new(err)))?;
            tx.execute(
                "INSERT OR IGNORE INTO outbox
                 (sink, phase, idempotency_key, created_ms, attempts, body)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![
                    sink,
                    e.transition.phase.name(),
                    e.transition.idempotency_key,
                    e.transition.at_ms,
                    i64::from(e.attempts),
                    body
                ],
            )?;
        }
    }
    Ok(())
}

/// Applies the pending level changes to the `firing` table, in `tx`.
fn write_levels(
    tx: &rusqlite::Transaction<'_>,
    levels: &HashMap<String, Option<String>>,
) -> Result<(), rusqlite::Error> {
    for (fingerprint, body) in levels {
        match body {
            Some(b) => tx.execute(
                "INSERT OR REPLACE INTO firing (fingerprint, body) VALUES (?1, ?2)",
                params![fingerprint, b],
            )?,
            None => tx.execute(
                "DELETE FROM firing WHERE fingerprint = ?1",
                params![fingerprint],
            )?,
        };
    }
    Ok(())
}

impl Inner {
    /// Moves the memory entries into the file when it takes a write again (one
    /// transaction: all or none). An entry whose delivery is in flight under its memory id
    /// may then be sent twice, under the same idempotency key: at least once, never lost.
    fn move_memory_to_disk(&mut self) {
        if self.memory.values().all(VecDeque::is_empty) && self.levels.is_empty() {
            self.memory.clear();
            return;
        }
        let Some(db) = self.db.as_mut() else {
            return;
        };
        let memory = &self.memory;
        let levels = &self.levels;
        let r = (|| -> Result<usize, rusqlite::Error> {
            let tx = db.transaction()?;
            insert_memory(&tx, memory)?;
            write_levels(&tx, levels)?;
            tx.commit()?;
            Ok(memory.values().map(VecDeque::len).sum())
        })();
        match r {
            Ok(n) => {
                tracing::info!(
                    entries = n,
                    "alarm outbox writable again: entries kept in memory are on disk now"
                );
                self.memory.clear();
                self.levels.clear();
                self.last_write_failed = false;
            }
            Err(e) => {
                self.last_write_failed = true;
                tracing::debug!(error = %e, "alarm outbox still not writable");
            }
        }
    }

    fn new(db: Option<Connection>, reason: Option<String>) -> Self {
        Self {
            db,
            memory: HashMap::new(),
            next_memory_id: -1,
            reason,
            dropped: 0,
            dropped_resolved: 0,
            write_errors: 0,
            last_write_failed: false,
            levels: HashMap::new(),
        }
    }
}

#[cfg(test)]
#[path = "outbox_tests.rs"]
mod tests;
