//! Editing the config file from the API: the target list and the reference region are
//! changed with `toml_edit` (every comment, blank line and other key stays where it was),
//! the new text is checked exactly as `check-config` checks a file ([`Config::parse`] and
//! the files it names), and written atomically: a temporary file in the same folder,
//! fsync, the old file kept as `<name>.bak`, rename over the file, fsync of the folder. A
//! crash at any point leaves either the old or the new file, never a torn one.
//!
//! Targets are matched by name: a kept name keeps its `[[target]]` table (with its comments)
//! and gets the new region; new names get new tables after the last one. A name that
//! disappears while an `[[alarm]]` rule names it is refused (the rule would watch nothing):
//! see `api::setup` for the rename rule.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use toml_edit::{value, Array, ArrayOfTables, DocumentMut, Item, Table, Value};

use super::{Config, ConfigError};
use crate::api::setup::{ConfigWriter, ReferenceEdit, SetupError, TargetsEdit, Written};

/// The request field a config key is about (`target[2].roi` -> `targets[2].roi`,
/// `reference[1].roi` -> `references[1].roi`).
fn field_of(key: &str) -> String {
    if let Some(rest) = key.strip_prefix("target[") {
        format!("targets[{rest}")
    } else if let Some(rest) = key.strip_prefix("reference[") {
        format!("references[{rest}")
    } else if key == "target" {
        "targets".into()
    } else if key == "reference" {
        "references".into()
    } else {
        key.to_string()
    }
}

fn invalid(field: impl Into<String>, message: impl Into<String>) -> SetupError {
    SetupError::Invalid {
        field: field.into(),
        message: message.into(),
    }
}

fn roi_value(r: [u32; 4]) -> Value {
    let mut a = Array::new();
    for v in r {
        a.push(i64::from(v));
    }
    Value::Array(a)
}

/// `item` := `new`, keeping the old value's decoration (an inline comment after it).
/// The key itself (and the comment lines above it) is not touched.
fn set_keeping_decor(table: &mut Table, key: &str, mut new: Value) {
    match table.get_mut(key) {
        Some(item) => {
            if let Some(old) = item.as_value() {
                *new.decor_mut() = old.decor().clone();
            }
            *item = Item::Value(new);
        }
        None => {
            table.insert(key, Item::Value(new));
        }
    }
}

fn set_reference_roi(doc: &mut DocumentMut, roi: Option<[u32; 4]>) {
    match roi {
        Some(r) => set_keeping_decor(doc.as_table_mut(), "reference_roi", roi_value(r)),
        None => {
            doc.as_table_mut().remove("reference_roi");
        }
    }
}

/// The reference regions := `list`. A file without `[[reference]]` tables keeps its style
/// for one unnamed region (`reference_roi`); otherwise the list becomes `[[reference]]`
/// tables, the i-th keeping the i-th old table (its comments and other keys), and
/// `reference_roi` goes.
fn set_references(doc: &mut DocumentMut, list: &[ReferenceEdit]) -> Result<(), SetupError> {
    let old: Vec<Table> = match doc.get("reference") {
        None => Vec::new(),
        Some(Item::ArrayOfTables(a)) => a.iter().cloned().collect(),
        Some(_) => return Err(invalid(
            "references",
            "the config file's `reference` is not written as [[reference]] tables: edit it by hand",
        )),
    };
    if old.is_empty() && list.len() <= 1 && list.iter().all(|r| r.name.is_none()) {
        set_reference_roi(doc, list.first().map(|r| r.roi));
        return Ok(());
    }
    doc.as_table_mut().remove("reference_roi");
    if list.is_empty() {
        doc.as_table_mut().remove("reference");
        return Ok(());
    }
    let mut next = ArrayOfTables::new();
    for (i, r) in list.iter().enumerate() {
        let mut table = old.get(i).cloned().unwrap_or_default();
        match &r.name {
            Some(n) => set_keeping_decor(&mut table, "name", n.as_str().into()),
            None => {
                table.remove("name");
            }
        }
        set_keeping_decor(&mut table, "roi", roi_value(r.roi));
        next.push(table);
    }
    doc.insert("reference", Item::ArrayOfTables(next));
    Ok(())
}

/// The config text `text` with `edit`'s targets and reference region(s). Fails only when the
/// file's `target` (or `reference`) is not an array of tables (a hand-written inline array).
pub fn apply_targets(text: &str, edit: &TargetsEdit) -> Result<String, SetupError> {
    let mut doc: DocumentMut = text.parse().map_err(|e| SetupError::Write {
        detail: format!("the config file does not parse: {e}"),
    })?;
    // Top-level `reference_roi` must stay before the first table: toml_edit writes a root
    // key in the root table's body, which is printed first.
    match &edit.references {
        None => set_reference_roi(&mut doc, edit.reference_roi),
        Some(list) => set_references(&mut doc, list)?,
    }
    let old: Vec<Table> =
        match doc.get("target") {
            None => Vec::new(),
            Some(Item::ArrayOfTables(a)) => a.iter().cloned().collect(),
            Some(_) => return Err(invalid(
                "targets",
                "the config file's `target` is not written as [[target]] tables: edit it by hand",
            )),
        };
    let last_position = old.iter().filter_map(Table::position).max();
    let mut next = ArrayOfTables::new();
    for t in &edit.targets {
        let kept = old
            .iter()
            .find(|o| o.get("name").and_then(Item::as_str) == Some(t.name.as_str()))
            .cloned();
        let mut table = match kept {
            Some(table) => table,
            None => {
                let mut table = Table::new();
                // After the last [[target]]: the new tables follow it in the file.
                if let Some(p) = last_position {
                    table.set_position(p);
                }
                table.insert("name", value(t.name.clone()));
                table
            }
        };
        set_keeping_decor(&mut table, "roi", roi_value(t.roi));
        next.push(table);
    }
    doc.insert("target", Item::ArrayOfTables(next));
    Ok(doc.to_string())
}

/// Refuses to drop a target an alarm rule names (the rename rule, see the module doc).
fn check_alarm_names(running: &Config, edit: &TargetsEdit) -> Result<(), SetupError> {
    for rule in &running.alarms {
        let Some(target) = rule.target.as_deref() else {
            continue;
        };
        let kept = edit.targets.iter().any(|t| t.name == target);
        let was = running.targets.iter().any(|t| t.name == target);
        if was && !kept {
            return Err(invalid(
                "targets",
                format!(
                    "target '{target}' is watched by alarm rule '{}': removing or renaming it would leave the rule without a target; change the [[alarm]] in the config file first",
                    rule.id
                ),
            ));
        }
    }
    Ok(())
}

/// Checks `text` as `check-config` does (the files it names are not read again: an edit of
/// the targets cannot change them, and the daemon read them at start); a problem names the
/// request field.
fn check_text(text: &str, origin: &str) -> Result<Config, SetupError> {
    let to_setup = |e: ConfigError| match &e {
        ConfigError::Invalid { key, message, .. } => invalid(field_of(key), message.clone()),
        ConfigError::Unreadable { .. } => SetupError::Write {
            detail: e.to_string(),
        },
    };
    Config::parse(text, origin).map_err(to_setup)
}

/// Writes `text` to `path` atomically (see the module doc); the previous file is kept as
/// `<path>.bak`. The new file gets the old one's permissions (it may hold secrets).
pub fn write_atomically(path: &Path, text: &str) -> std::io::Result<Option<PathBuf>> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "config.toml".into());
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        if let Ok(m) = std::fs::metadata(path) {
            f.set_permissions(m.permissions())?;
        }
        f.sync_all()?;
        drop(f);
        let backup = if path.exists() {
            let bak = dir.join(format!("{name}.bak"));
            std::fs::copy(path, &bak)?;
            std::fs::File::open(&bak)?.sync_all()?;
            Some(bak)
        } else {
            None
        };
        std::fs::rename(&tmp, path)?;
        std::fs::File::open(&dir)?.sync_all()?;
        Ok(backup)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// The config the daemon runs: a file (`dispwatch run`) or the demo's text in memory.
pub struct ConfigFile {
    path: Option<PathBuf>,
    /// The demo's current text (unused with a file: it is read again on every edit, so a
    /// hand edit made since is kept).
    text: Mutex<String>,
}

impl ConfigFile {
    /// Edits the file at `path`.
    pub fn on_disk(path: PathBuf) -> Self {
        Self {
            path: Some(path),
            text: Mutex::new(String::new()),
        }
    }

    /// Edits `text` in memory (the demo: nothing is written).
    pub fn in_memory(text: String) -> Self {
        Self {
            path: None,
            text: Mutex::new(text),
        }
    }
}

impl ConfigWriter for ConfigFile {
    fn write_targets(&self, edit: &TargetsEdit) -> Result<Written, SetupError> {
        // One edit at a time: two saves must not interleave their read and write.
        let mut mem = self.text.lock().unwrap_or_else(|p| p.into_inner());
        let (current, origin) = match &self.path {
            Some(p) => (
                std::fs::read_to_string(p).map_err(|e| SetupError::Write {
                    detail: format!("cannot read {}: {e}", p.display()),
                })?,
                p.display().to_string(),
            ),
            None => (mem.clone(), "<demo config>".to_string()),
        };
        let running = Config::parse(&current, &origin).map_err(|e| SetupError::Write {
            detail: format!(
                "the config file on disk does not check now, fix it by hand first: {e}"
            ),
        })?;
        check_alarm_names(&running, edit)?;
        let text = apply_targets(&current, edit)?;
        let cfg = check_text(&text, &origin)?;
        let (file, backup) = match &self.path {
            Some(p) => {
                let backup = write_atomically(p, &text).map_err(|e| SetupError::Write {
                    detail: format!("cannot write {}: {e}", p.display()),
                })?;
                (Some(p.clone()), backup)
            }
            None => {
                *mem = text;
                (None, None)
            }
        };
        Ok(Written {
            settings: cfg.pipeline_settings(),
            file,
            backup,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::api::setup::TargetEdit;

    const TEXT: &str = r#"# top comment
reference_roi = [400, 20, 64, 64]   # fixed to the pier

[source]
kind = "synthetic"
width_px = 640
height_px = 480

# the first span
[[target]]
name = "a"
roi = [100, 100, 64, 64]   # midspan

[[target]]
name = "b"
roi = [300, 100, 64, 64]

[[alarm]]
id = "deflection"
kind = "abs"
target = "a"
warning = { trigger_px = 3.0, clear_px = 2.0 }

[server]
# listen here
listen = "127.0.0.1:0"
"#;

    fn edit(targets: &[(&str, [u32; 4])], reference: Option<[u32; 4]>) -> TargetsEdit {
        TargetsEdit {
            targets: targets
                .iter()
                .map(|(n, r)| TargetEdit {
                    name: n.to_string(),
                    roi: *r,
                })
                .collect(),
            reference_roi: reference,
            references: None,
        }
    }

    fn refs(list: &[(Option<&str>, [u32; 4])]) -> Option<Vec<ReferenceEdit>> {
        Some(
            list.iter()
                .map(|(n, r)| ReferenceEdit {
                    name: n.map(str::to_string),
                    roi: *r,
                })
                .collect(),
        )
    }

    #[test]
    fn several_references_become_reference_tables_and_one_stays_reference_roi() {
        let mut e = edit(&[("a", [100, 100, 64, 64])], None);
        // One unnamed region in a file that uses `reference_roi`: the file keeps its style.
        e.references = refs(&[(None, [400, 40, 64, 64])]);
        let out = apply_targets(TEXT, &e).unwrap();
        assert!(out.contains("reference_roi = [400, 40, 64, 64]"), "{out}");
        assert!(out.contains("# fixed to the pier"), "{out}");
        assert!(!out.contains("[[reference]]"), "{out}");
        // Two: `[[reference]]` tables, `reference_roi` gone, the result checks.
        e.references = refs(&[(Some("pier"), [400, 40, 64, 64]), (None, [10, 400, 48, 48])]);
        let two = apply_targets(TEXT, &e).unwrap();
        assert!(!two.contains("reference_roi"), "{two}");
        let cfg = Config::parse(&two, "t").unwrap();
        assert_eq!(cfg.reference_roi, None);
        assert_eq!(cfg.references.len(), 2);
        assert_eq!(cfg.references[0].name.as_deref(), Some("pier"));
        assert_eq!(cfg.references[1].roi, [10, 400, 48, 48]);
        assert!(cfg.references[1].name.is_none());
        // Editing that file again keeps a comment put in a reference table, drops a name.
        let commented = two.replacen("[[reference]]", "# on the abutment\n[[reference]]", 1);
        e.references = refs(&[(None, [402, 40, 64, 64]), (None, [10, 400, 48, 48])]);
        let again = apply_targets(&commented, &e).unwrap();
        assert!(again.contains("# on the abutment"), "{again}");
        let cfg = Config::parse(&again, "t").unwrap();
        assert_eq!(cfg.references[0].roi, [402, 40, 64, 64]);
        assert!(cfg.references[0].name.is_none(), "{again}");
        // An empty list removes every reference region.
        e.references = refs(&[]);
        let none = apply_targets(&again, &e).unwrap();
        let cfg = Config::parse(&none, "t").unwrap();
        assert!(
            cfg.references.is_empty() && cfg.reference_roi.is_none(),
            "{none}"
        );
        // Absent `references` leaves the tables alone.
        e.references = None;
        let kept = apply_targets(&again, &e).unwrap();
        assert_eq!(Config::parse(&kept, "t").unwrap().references.len(), 2);
    }

    #[test]
    fn a_reference_outside_the_frame_names_its_field() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dispwatch.toml");
        std::fs::write(&path, TEXT).unwrap();
        let w = ConfigFile::on_disk(path.clone());
        let mut e = edit(
            &[("a", [100, 100, 64, 64]), ("b", [300, 100, 64, 64])],
            None,
        );
        e.references = refs(&[(None, [400, 40, 64, 64]), (None, [600, 400, 64, 64])]);
        match w.write_targets(&e) {
            Err(SetupError::Invalid { field, message }) => {
                assert_eq!(field, "references[1].roi", "{message}");
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(std::fs::read_to_string(&path).unwrap(), TEXT);
    }

    #[test]
    fn an_edit_keeps_comments_and_other_sections() {
        let e = edit(
            &[("a", [110, 100, 64, 64]), ("c", [200, 300, 48, 48])],
            Some([400, 30, 64, 64]),
        );
        let out = apply_targets(TEXT, &e).unwrap();
        for kept in [
            "# top comment",
            "# fixed to the pier",
            "# the first span",
            "# midspan",
            "# listen here",
            "[[alarm]]",
        ] {
            assert!(out.contains(kept), "{kept} lost:\n{out}");
        }
        assert!(out.contains("roi = [110, 100, 64, 64]"), "{out}");
        assert!(out.contains("reference_roi = [400, 30, 64, 64]"), "{out}");
        assert!(!out.contains("\"b\""), "{out}");
        let cfg = Config::parse(&out, "t").unwrap();
        let names: Vec<_> = cfg.targets.iter().map(|t| t.name.as_str()).collect();
        assert_eq!(names, ["a", "c"]);
        assert_eq!(cfg.targets[1].roi, [200, 300, 48, 48]);
        assert_eq!(cfg.reference_roi, Some([400, 30, 64, 64]));
        // The new target follows the kept one, before the alarm rule.
        assert!(
            out.find("name = \"c\"").unwrap() < out.find("[[alarm]]").unwrap(),
            "{out}"
        );
    }

    #[test]
    fn bad_edits_name_the_field_and_write_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dispwatch.toml");
        std::fs::write(&path, TEXT).unwrap();
        let w = ConfigFile::on_disk(path.clone());
        let field = |e: &TargetsEdit| match w.write_targets(e) {
            Err(SetupError::Invalid { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        let twice = edit(
            &[("a", [100, 100, 64, 64]), ("a", [300, 100, 64, 64])],
            None,
        );
        assert_eq!(field(&twice), "targets[1].name");
        let outside = edit(&[("a", [600, 100, 64, 64])], None);
        assert_eq!(field(&outside), "targets[0].roi");
        let renamed = edit(
            &[("a2", [100, 100, 64, 64]), ("b", [300, 100, 64, 64])],
            None,
        );
        assert_eq!(field(&renamed), "targets");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), TEXT);
        assert!(!dir.path().join("dispwatch.toml.bak").exists());

        let good = edit(
            &[("a", [100, 100, 64, 64]), ("b2", [300, 100, 64, 64])],
            None,
        );
        let written = w.write_targets(&good).unwrap();
        assert_eq!(written.settings.targets[1].name, "b2");
        assert_eq!(
            written.backup.as_deref(),
            Some(dir.path().join("dispwatch.toml.bak").as_path())
        );
        assert_eq!(
            std::fs::read_to_string(dir.path().join("dispwatch.toml.bak")).unwrap(),
            TEXT
        );
        let now = std::fs::read_to_string(&path).unwrap();
        assert!(now.contains("b2") && now.contains("# midspan"), "{now}");
        assert!(!now.contains("reference_roi"), "{now}");
        let leftovers: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .filter_map(Result::ok)
            .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
            .collect();
        assert!(leftovers.is_empty());
    }
}
