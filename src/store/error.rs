//! What can go wrong in the history store.

use std::path::PathBuf;

/// One error type for the store. The writer thread never returns these to the pipeline: it
/// turns them into the `degraded` state (see [`super::StoreState`]); queries, export and
/// start-up return them to the caller.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("cannot create the storage folder {path}: {reason}")]
    Folder { path: PathBuf, reason: String },
    #[error("cannot open {path}: {reason}")]
    Open { path: PathBuf, reason: String },
    #[error("{path} has schema version {found}, newer than this program's {supported}")]
    TooNew {
        path: PathBuf,
        found: i64,
        supported: i64,
    },
    #[error("{what}: {source}")]
    Sql {
        what: &'static str,
        #[source]
        source: rusqlite::Error,
    },
    #[error("no target '{target}' in {path}, expected one of: {known}")]
    UnknownTarget {
        target: String,
        path: PathBuf,
        known: String,
    },
    #[error("cannot start the {thread} thread: {reason}")]
    Thread {
        thread: &'static str,
        reason: String,
    },
    #[error("the store's writer has stopped")]
    Stopped,
}

impl StoreError {
    /// Wraps a SQLite error with what was being done.
    pub(crate) fn sql(what: &'static str) -> impl FnOnce(rusqlite::Error) -> StoreError {
        move |source| StoreError::Sql { what, source }
    }

    /// True for errors of the disk (full, read-only, I/O, locked) rather than of the data:
    /// the writer retries those by itself.
    pub fn is_disk_error(&self) -> bool {
        use rusqlite::ErrorCode as C;
        match self {
            StoreError::Sql {
                source: rusqlite::Error::SqliteFailure(e, _),
                ..
            } => matches!(
                e.code,
                C::DiskFull
                    | C::ReadOnly
                    | C::SystemIoFailure
                    | C::CannotOpen
                    | C::DatabaseBusy
                    | C::DatabaseLocked
                    | C::PermissionDenied
                    | C::DatabaseCorrupt
            ),
            StoreError::Folder { .. } | StoreError::Open { .. } => true,
            _ => false,
        }
    }
}
