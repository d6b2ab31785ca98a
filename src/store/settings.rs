//! `[storage]`: the history store's section of the config, checked here.

use std::path::PathBuf;

use serde::Deserialize;

use crate::section::{range, Checked, Problem};

/// `[storage]`: the history on disk (`history.sqlite` in `path`).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StorageSection {
    /// Folder for history and state. Default: `$STATE_DIRECTORY` (set by systemd's
    /// StateDirectory=), else `/var/lib/dispwatch`. A leading `$TMPDIR` is the system temp
    /// folder (the demo uses `$TMPDIR/dispwatch-demo`).
    pub path: Option<PathBuf>,
    /// Keep samples on disk; `false` keeps only the in-memory window of the API.
    pub enabled: bool,
    /// Raw samples are kept this long, days (then only their minute rollups).
    pub raw_retention_days: f64,
    /// Minute rollups and alarm transitions are kept this long, days.
    pub rollup_retention_days: f64,
    /// Samples are committed at least this often, ms: a killed process loses at most this
    /// much (or `batch_max_samples`).
    pub batch_ms: u64,
    /// Samples are committed as soon as this many wait.
    pub batch_max_samples: usize,
    /// Sample batches (frames) queued between the stream and the writer; more are dropped
    /// and counted.
    pub channel_capacity: usize,
    /// Samples kept in memory while the disk is full or failing (about 200 bytes each);
    /// beyond, the oldest are dropped and counted.
    pub backlog_max_samples: usize,
    /// Alarm transitions kept in memory while the disk is full or failing (10 to
    /// 10_000_000, about 300 bytes each); beyond, the oldest are dropped and counted
    /// (`dispwatch_store_backlog_dropped_transitions_total`). The outbox, not the store, is
    /// what delivers them: this is the history's copy.
    pub backlog_max_transitions: usize,
    /// A failing disk is tried again this often, s.
    pub retry_s: f64,
    /// SQLite page cache per connection (writer, reader), KiB (64 to 1048576). The cache
    /// fills as the file grows and stays full: this is resident memory.
    pub cache_kib: u32,
}

impl Default for StorageSection {
    fn default() -> Self {
        Self {
            path: None,
            enabled: true,
            raw_retention_days: 7.0,
            rollup_retention_days: 3650.0,
            batch_ms: 100,
            batch_max_samples: 1000,
            channel_capacity: 4096,
            backlog_max_samples: 500_000,
            backlog_max_transitions: 10_000,
            retry_s: 5.0,
            cache_kib: 2048,
        }
    }
}

impl StorageSection {
    /// The folder in effect (see `path`). The alarm outbox lives here too.
    pub fn dir(&self) -> PathBuf {
        match &self.path {
            Some(p) => match p.strip_prefix("$TMPDIR") {
                Ok(rest) => std::env::temp_dir().join(rest),
                Err(_) => p.clone(),
            },
            None => std::env::var_os("STATE_DIRECTORY")
                .filter(|v| !v.is_empty())
                // systemd passes a colon-separated list when there are several.
                .and_then(|v| {
                    v.to_str()
                        .and_then(|s| s.split(':').next())
                        .map(PathBuf::from)
                })
                .unwrap_or_else(|| PathBuf::from("/var/lib/dispwatch")),
        }
    }

    /// Every range of `[storage]`.
    pub fn check(&self) -> Checked {
        if self.path.as_ref().is_some_and(|p| p.as_os_str().is_empty()) {
            return Err(Problem::new(
                "storage.path",
                "expected a folder, got an empty path",
            ));
        }
        range(
            "storage.raw_retention_days",
            self.raw_retention_days,
            0.001,
            36500.0,
            " days",
        )?;
        range(
            "storage.rollup_retention_days",
            self.rollup_retention_days,
            self.raw_retention_days,
            36500.0,
            " days (at least raw_retention_days)",
        )?;
        range(
            "storage.batch_ms",
            self.batch_ms as f64,
            1.0,
            10_000.0,
            " ms",
        )?;
        range(
            "storage.batch_max_samples",
            self.batch_max_samples as f64,
            1.0,
            1_000_000.0,
            " samples",
        )?;
        range(
            "storage.channel_capacity",
            self.channel_capacity as f64,
            1.0,
            1_048_576.0,
            " batches",
        )?;
        range(
            "storage.backlog_max_transitions",
            self.backlog_max_transitions as f64,
            10.0,
            10_000_000.0,
            " transitions",
        )?;
        range(
            "storage.backlog_max_samples",
            self.backlog_max_samples as f64,
            1000.0,
            100_000_000.0,
            " samples",
        )?;
        range("storage.retry_s", self.retry_s, 0.01, 3600.0, " s")?;
        range(
            "storage.cache_kib",
            f64::from(self.cache_kib),
            64.0,
            1_048_576.0,
            " KiB",
        )
    }
}
