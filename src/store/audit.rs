//! Who changed the configuration from the API, and when: the `changes` table.
//!
//! Not a numbered migration: the table is created `IF NOT EXISTS` whenever the writer opens
//! the file (one line in [`super::schema::open_rw`]), so it stays out of the schema's
//! version history and a file without it is still read by older programs. Changes are rare
//! (a person saving targets), so each one is written on a short-lived connection of its own
//! (WAL: it waits for the writer's commit at most the busy timeout).

use rusqlite::{params, Connection};

use super::{StoreError, StoreHandle};

/// The table.
const CREATE: &str = "CREATE TABLE IF NOT EXISTS changes (
    id      INTEGER PRIMARY KEY,
    at_ms   INTEGER NOT NULL,
    who     TEXT NOT NULL,   -- the token's name ([server] tokens), or anonymous / token
    action  TEXT NOT NULL,   -- e.g. put_targets
    detail  TEXT NOT NULL    -- the request, as JSON
);";

/// Creates the table when the file lacks it.
pub fn ensure(conn: &Connection) -> Result<(), StoreError> {
    conn.execute_batch(CREATE)
        .map_err(StoreError::sql("create the changes table"))
}

/// One recorded change.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Change {
    pub at_ms: i64,
    pub who: String,
    pub action: String,
    pub detail: String,
}

impl StoreHandle {
    /// Records a change made through the API (blocking: call it off the async workers).
    pub fn record_change(
        &self,
        at_ms: i64,
        who: &str,
        action: &str,
        detail: &str,
    ) -> Result<(), StoreError> {
        // Not `open_rw`: the writer owns migrations; this only needs the table.
        let conn = Connection::open(self.path()).map_err(|e| StoreError::Open {
            path: self.path().to_path_buf(),
            reason: e.to_string(),
        })?;
        conn.busy_timeout(std::time::Duration::from_secs(5))
            .map_err(StoreError::sql("set the busy timeout"))?;
        ensure(&conn)?;
        conn.execute(
            "INSERT INTO changes (at_ms, who, action, detail) VALUES (?1, ?2, ?3, ?4)",
            params![at_ms, who, action, detail],
        )
        .map_err(StoreError::sql("record a change"))?;
        Ok(())
    }

    /// The last `limit` changes, newest first (blocking).
    pub fn changes(&self, limit: usize) -> Result<Vec<Change>, StoreError> {
        self.read(|conn| read_changes(conn, limit))
    }
}

fn read_changes(conn: &Connection, limit: usize) -> Result<Vec<Change>, StoreError> {
    {
        let mut stmt = conn
            .prepare("SELECT at_ms, who, action, detail FROM changes ORDER BY id DESC LIMIT ?1")
            .map_err(StoreError::sql("read the changes"))?;
        let rows = stmt
            .query_map([i64::try_from(limit).unwrap_or(i64::MAX)], |r| {
                Ok(Change {
                    at_ms: r.get(0)?,
                    who: r.get(1)?,
                    action: r.get(2)?,
                    detail: r.get(3)?,
                })
            })
            .map_err(StoreError::sql("read the changes"))?;
        rows.collect::<Result<Vec<_>, _>>()
            .map_err(StoreError::sql("read the changes"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_is_created_once_and_keeps_rows() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("h.sqlite");
        let conn = super::super::schema::open_rw(&path).unwrap();
        ensure(&conn).unwrap();
        conn.execute(
            "INSERT INTO changes (at_ms, who, action, detail) VALUES (1, 'crew', 'put_targets', '{}')",
            [],
        )
        .unwrap();
        drop(conn);
        let again = super::super::schema::open_rw(&path).unwrap();
        let n: i64 = again
            .query_row("SELECT count(*) FROM changes", [], |r| r.get(0))
            .unwrap();
        assert_eq!(n, 1);
    }
}
