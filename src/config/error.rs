//! Config errors that name the file, the key, the line and what was expected.

use std::ops::Range;
use std::path::PathBuf;

/// What can go wrong loading a config. `main` maps every variant to exit code 78 (EX_CONFIG).
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {reason}")]
    Unreadable { path: PathBuf, reason: String },
    #[error("{origin}{}: {}{message}", line.map(|l| format!(" line {l}")).unwrap_or_default(), if key.is_empty() { String::new() } else { format!("key `{key}`: ") })]
    Invalid {
        /// The file (or `<embedded demo config>`).
        origin: String,
        /// Dotted key path, e.g. `tracker.window_px` or `target[2].roi`; empty when unknown.
        key: String,
        /// 1-based line, when the key could be located.
        line: Option<usize>,
        /// What is wrong and what was expected.
        message: String,
    },
}

impl ConfigError {
    /// A section's problem, located in `text` (the problem's own span, else its key's line).
    pub fn from_problem(p: crate::section::Problem, text: &str, origin: &str) -> Self {
        let span = p.span.or_else(|| locate(text, &KeyPath::parse(&p.key)));
        ConfigError::Invalid {
            origin: origin.to_string(),
            line: span.map(|s| line_of(text, s.start)),
            key: p.key,
            message: p.message,
        }
    }

    /// The dotted key path of an `Invalid` error.
    pub fn key(&self) -> Option<&str> {
        match self {
            ConfigError::Invalid { key, .. } => Some(key),
            ConfigError::Unreadable { .. } => None,
        }
    }

    /// The 1-based line of an `Invalid` error, when known.
    pub fn line(&self) -> Option<usize> {
        match self {
            ConfigError::Invalid { line, .. } => *line,
            ConfigError::Unreadable { .. } => None,
        }
    }
}

/// One step of a key path: a table key or an index into an array (of tables).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Seg {
    Key(String),
    Index(usize),
}

/// A key path such as `target[1].roi`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct KeyPath(pub Vec<Seg>);

impl KeyPath {
    /// Builds a path from `a.b[2].c` notation.
    pub fn parse(s: &str) -> Self {
        let mut segs = Vec::new();
        for part in s.split('.').filter(|p| !p.is_empty()) {
            let (name, rest) = match part.find('[') {
                Some(i) => (&part[..i], &part[i..]),
                None => (part, ""),
            };
            if !name.is_empty() {
                segs.push(Seg::Key(name.to_string()));
            }
            for idx in rest.split(['[', ']']).filter(|x| !x.is_empty()) {
                if let Ok(i) = idx.parse() {
                    segs.push(Seg::Index(i));
                }
            }
        }
        KeyPath(segs)
    }
}

impl std::fmt::Display for KeyPath {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut first = true;
        for s in &self.0 {
            match s {
                Seg::Key(k) => {
                    if !first {
                        f.write_str(".")?;
                    }
                    f.write_str(k)?;
                }
                Seg::Index(i) => write!(f, "[{i}]")?,
            }
            first = false;
        }
        Ok(())
    }
}

/// 1-based line of byte offset `at` in `text`.
pub fn line_of(text: &str, at: usize) -> usize {
    text.as_bytes()[..at.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// The span of the deepest part of `path` found in the document (the key itself when present,
/// else its closest existing parent), so errors point at the line to edit.
pub fn locate(text: &str, path: &KeyPath) -> Option<Range<usize>> {
    let doc = toml_edit::ImDocument::parse(text).ok()?;
    let mut item = doc.as_item();
    let mut best: Option<Range<usize>> = None;
    for seg in &path.0 {
        match seg {
            Seg::Key(k) => {
                let (span, next) = match item {
                    toml_edit::Item::Table(t) => {
                        let Some((key, next)) = t.get_key_value(k) else {
                            return best;
                        };
                        (key.span().or_else(|| next.span()), next)
                    }
                    toml_edit::Item::Value(toml_edit::Value::InlineTable(t)) => {
                        let Some((key, next)) = t.get_key_value(k) else {
                            return best;
                        };
                        (key.span().or_else(|| next.span()), next)
                    }
                    _ => return best,
                };
                if span.is_some() {
                    best = span;
                }
                item = next;
            }
            Seg::Index(i) => {
                let Some(next) = item.get(*i) else {
                    return best;
                };
                let span = match next {
                    toml_edit::Item::Table(t) => t.span(),
                    other => other.span(),
                };
                if span.is_some() {
                    best = span;
                }
                item = next;
            }
        }
    }
    best
}

/// The entry of the table at `table` whose value serde described as `unexpected` (the part
/// of an `invalid type: ...` / `invalid value: ...` message before `, expected`), with the
/// span of its key. Internally tagged tables (`[source]`) are buffered by serde, so its
/// errors carry only the table's span: this finds the key to name.
pub fn entry_with_value(
    text: &str,
    table: &KeyPath,
    unexpected: &str,
) -> Option<(String, Range<usize>)> {
    let doc = toml_edit::ImDocument::parse(text).ok()?;
    let mut item = doc.as_item();
    for seg in &table.0 {
        item = match seg {
            Seg::Key(k) => item.get(k.as_str())?,
            Seg::Index(i) => item.get(*i)?,
        };
    }
    let t = item.as_table_like()?;
    let matches = |v: &toml_edit::Item| -> bool {
        let Some(v) = v.as_value() else {
            return false;
        };
        match v {
            toml_edit::Value::String(s) => unexpected == format!("string {:?}", s.value()),
            toml_edit::Value::Integer(n) => unexpected == format!("integer `{}`", n.value()),
            toml_edit::Value::Float(f) => unexpected
                .strip_prefix("floating point `")
                .is_some_and(|r| r.trim_end_matches('`').parse::<f64>().ok() == Some(*f.value())),
            toml_edit::Value::Boolean(b) => unexpected == format!("boolean `{}`", b.value()),
            toml_edit::Value::Array(_) => unexpected == "sequence",
            toml_edit::Value::InlineTable(_) => unexpected == "map",
            toml_edit::Value::Datetime(_) => false,
        }
    };
    let (k, _) = t.iter().find(|(_, v)| matches(v))?;
    let span = t.key(k).and_then(|key| key.span())?;
    Some((k.to_string(), span))
}

/// Key path of the innermost table or key whose span contains `at` (used to name the key of a
/// serde error, which only carries a span).
pub fn key_at(text: &str, at: Range<usize>) -> KeyPath {
    let Ok(doc) = toml_edit::ImDocument::parse(text) else {
        return KeyPath::default();
    };
    let mut path = Vec::new();
    walk(doc.as_item(), &at, &mut path);
    KeyPath(path)
}

fn contains(outer: &Option<Range<usize>>, inner: &Range<usize>) -> bool {
    outer
        .as_ref()
        .is_some_and(|o| o.start <= inner.start && inner.end <= o.end.max(o.start + 1))
}

fn walk(item: &toml_edit::Item, at: &Range<usize>, path: &mut Vec<Seg>) {
    match item {
        toml_edit::Item::Table(t) => {
            for (k, v) in t.iter() {
                let key_span = t.key(k).and_then(|k| k.span());
                let hit_key = contains(&key_span, at);
                let hit_val = contains(&v.span(), at) || table_contains(v, at);
                if hit_key || hit_val {
                    path.push(Seg::Key(k.to_string()));
                    if hit_val {
                        walk(v, at, path);
                    }
                    return;
                }
            }
        }
        toml_edit::Item::ArrayOfTables(a) => {
            for (i, t) in a.iter().enumerate() {
                if table_span_contains(t, at) {
                    path.push(Seg::Index(i));
                    walk_table(t, at, path);
                    return;
                }
            }
        }
        toml_edit::Item::Value(toml_edit::Value::InlineTable(t)) => {
            for (k, v) in t.iter() {
                let key_span = t.key(k).and_then(|k| k.span());
                if contains(&key_span, at) || contains(&v.span(), at) {
                    path.push(Seg::Key(k.to_string()));
                    return;
                }
            }
        }
        _ => {}
    }
}

fn walk_table(t: &toml_edit::Table, at: &Range<usize>, path: &mut Vec<Seg>) {
    for (k, v) in t.iter() {
        let key_span = t.key(k).and_then(|k| k.span());
        if contains(&key_span, at) || contains(&v.span(), at) || table_contains(v, at) {
            path.push(Seg::Key(k.to_string()));
            walk(v, at, path);
            return;
        }
    }
}

/// A standard table's own span covers only its header; its body runs until the next header, so
/// a table "contains" an offset when one of its entries does or its header does.
fn table_contains(item: &toml_edit::Item, at: &Range<usize>) -> bool {
    match item {
        toml_edit::Item::Table(t) => table_span_contains(t, at),
        toml_edit::Item::ArrayOfTables(a) => a.iter().any(|t| table_span_contains(t, at)),
        _ => false,
    }
}

fn table_span_contains(t: &toml_edit::Table, at: &Range<usize>) -> bool {
    if contains(&t.span(), at) {
        return true;
    }
    t.iter().any(|(k, v)| {
        contains(&t.key(k).and_then(|k| k.span()), at)
            || contains(&v.span(), at)
            || table_contains(v, at)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const DOC: &str = "a = 1\n[t]\nx = 2\n\n[[target]]\nname = \"a\"\n[[target]]\nname = \"b\"\nroi = [1, 2, 3, 4]\n";

    #[test]
    fn paths_locate_lines() {
        let span = locate(DOC, &KeyPath::parse("t.x")).unwrap();
        assert_eq!(line_of(DOC, span.start), 3);
        let span = locate(DOC, &KeyPath::parse("target[1].roi")).unwrap();
        assert_eq!(line_of(DOC, span.start), 9);
        // A missing key falls back to its table.
        let span = locate(DOC, &KeyPath::parse("target[1].nope")).unwrap();
        assert_eq!(line_of(DOC, span.start), 7);
    }

    #[test]
    fn a_bad_value_names_its_entry() {
        let doc = "[s]\nkind = \"x\"\nfps = \"thirty\"\nn = -1\n";
        let (k, span) = entry_with_value(doc, &KeyPath::parse("s"), "string \"thirty\"").unwrap();
        assert_eq!(k, "fps");
        assert_eq!(line_of(doc, span.start), 3);
        let (k, _) = entry_with_value(doc, &KeyPath::parse("s"), "integer `-1`").unwrap();
        assert_eq!(k, "n");
        assert!(entry_with_value(doc, &KeyPath::parse("s"), "string \"none\"").is_none());
    }

    #[test]
    fn spans_name_keys() {
        let at = DOC.find("roi").unwrap();
        assert_eq!(key_at(DOC, at..at + 3).to_string(), "target[1].roi");
        let at = DOC.find("x = 2").unwrap() + 4;
        assert_eq!(key_at(DOC, at..at + 1).to_string(), "t.x");
    }
}
