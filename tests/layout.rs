//! The module order in the crate doc's "Layout" (src/lib.rs) is the contract: a top-level
//! module uses only the modules listed above it. This test reads every `crate::` path in
//! src/**/*.rs and fails on a use of a module listed below (an upward arrow, and so any
//! import circle), and on a top-level module the Layout does not list.
//!
//! Test code is exempt (a section's tests parse a whole config; track's tests use synth's
//! scenes): a trailing `#[cfg(test)] mod tests { .. }` and files declared `#[cfg(test)] mod
//! x;` (also with a `#[path = ".."]` between). Comments and doc comments are skipped (a doc
//! link is not a dependency).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The modules of the Layout list, in order: items `- [`name`]` or `- `name``.
fn layout_order(lib: &str) -> Vec<String> {
    let mut in_layout = false;
    let mut order = Vec::new();
    for line in lib.lines() {
        let Some(doc) = line.strip_prefix("//!") else {
            if in_layout && !order.is_empty() {
                break;
            }
            continue;
        };
        let doc = doc.trim();
        if doc.starts_with('#') {
            in_layout = doc == "# Layout";
            continue;
        }
        if !in_layout {
            continue;
        }
        let Some(item) = doc.strip_prefix("- ") else {
            continue;
        };
        let item = item.trim_start_matches('[');
        if let Some(rest) = item.strip_prefix('`') {
            if let Some(name) = rest.split('`').next() {
                order.push(name.to_string());
            }
        }
    }
    order
}

/// `pub mod x;` / `mod x;` at the top of lib.rs.
fn declared_modules(lib: &str) -> Vec<String> {
    lib.lines()
        .filter_map(|l| {
            let l = l.trim();
            let l = l.strip_prefix("pub ").unwrap_or(l);
            l.strip_prefix("mod ")?
                .strip_suffix(';')
                .map(str::to_string)
        })
        .collect()
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display()))
        .filter_map(Result::ok)
        .map(|e| e.path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The file's code without comments and without its test module.
fn code_of(text: &str) -> String {
    let cut = text.find("#[cfg(test)]\nmod tests").unwrap_or(text.len());
    text[..cut]
        .lines()
        .map(|l| match l.find("//") {
            // `//` inside a string (a URL) is rare in `crate::` lines; cutting there can only
            // drop a path, never invent one.
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Files declared as test-only modules: `#[cfg(test)]` followed by `mod x;`.
fn test_only_files(files: &[PathBuf]) -> BTreeSet<PathBuf> {
    let mut out = BTreeSet::new();
    for f in files {
        let text = std::fs::read_to_string(f).unwrap_or_default();
        let lines: Vec<&str> = text.lines().map(str::trim).collect();
        for w in lines.windows(3) {
            // `#[cfg(test)] #[path = "x_tests.rs"] mod tests;`: the file beside this one.
            if w[0] == "#[cfg(test)]" && w[2].starts_with("mod ") {
                if let Some(p) = w[1]
                    .strip_prefix("#[path = \"")
                    .and_then(|r| r.strip_suffix("\"]"))
                {
                    out.insert(f.parent().unwrap_or(Path::new(".")).join(p));
                }
            }
        }
        for w in lines.windows(2) {
            if w[0] == "#[cfg(test)]" {
                if let Some(name) = w[1].strip_prefix("mod ").and_then(|r| r.strip_suffix(';')) {
                    let dir = f.parent().unwrap_or(Path::new("."));
                    let dir = if f
                        .file_name()
                        .is_some_and(|n| n == "mod.rs" || n == "lib.rs")
                    {
                        dir.to_path_buf()
                    } else {
                        dir.join(f.file_stem().unwrap_or_default())
                    };
                    out.insert(dir.join(format!("{name}.rs")));
                    out.insert(dir.join(name).join("mod.rs"));
                }
            }
        }
    }
    out
}

/// Top-level modules a piece of code names through `crate::`, including `crate::{a, b::c}`.
fn used_modules(code: &str) -> BTreeSet<String> {
    let mut used = BTreeSet::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        let before = rest[..i].chars().last();
        rest = &rest[i + "crate::".len()..];
        // `dispwatch_crate::` or `mycrate::` is not this crate.
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
            continue;
        }
        if let Some(group) = rest.strip_prefix('{') {
            let end = group.find('}').unwrap_or(group.len());
            // Only the first segment of each comma-separated path at depth 0 matters;
            // nested braces belong to a path whose first segment came before them.
            let mut depth = 0;
            let mut start = true;
            let mut name = String::new();
            for c in group[..end].chars() {
                match c {
                    '{' => depth += 1,
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        start = true;
                        continue;
                    }
                    _ => {}
                }
                if start {
                    if c.is_alphanumeric() || c == '_' {
                        name.push(c);
                    } else if !name.is_empty() {
                        used.insert(std::mem::take(&mut name));
                        start = false;
                    }
                }
            }
            if !name.is_empty() {
                used.insert(name);
            }
            continue;
        }
        let name: String = rest
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect();
        if !name.is_empty() {
            used.insert(name);
        }
    }
    used
}

#[test]
fn every_module_uses_only_those_above_it_in_the_layout() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let lib = std::fs::read_to_string(root.join("src/lib.rs")).expect("src/lib.rs");
    let order = layout_order(&lib);
    assert!(
        order.len() >= 10,
        "the Layout section of src/lib.rs lists too few modules: {order:?}"
    );
    let rank = |m: &str| order.iter().position(|o| o == m);
    let mut problems = Vec::new();
    for m in declared_modules(&lib) {
        if rank(&m).is_none() {
            problems.push(format!(
                "module `{m}` is declared in src/lib.rs but not listed in its Layout; add it where its arrows point one way"
            ));
        }
    }
    let src = root.join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let tests_only = test_only_files(&files);
    for f in &files {
        let rel = f.strip_prefix(&src).unwrap_or(f);
        let Some(first) = rel.iter().next().and_then(|s| s.to_str()) else {
            continue;
        };
        let top = first.trim_end_matches(".rs");
        if matches!(top, "lib" | "main") || tests_only.contains(f) {
            continue;
        }
        let Some(own) = rank(top) else {
            continue; // reported above when declared
        };
        let text = std::fs::read_to_string(f).unwrap_or_default();
        for used in used_modules(&code_of(&text)) {
            if used == top {
                continue;
            }
            match rank(&used) {
                Some(r) if r < own => {}
                Some(_) => problems.push(format!(
                    "src/{}: `{top}` uses `crate::{used}`, which the Layout lists below it (an upward arrow)",
                    rel.display()
                )),
                None => {
                    if declared_modules(&lib).contains(&used) {
                        problems.push(format!(
                            "src/{}: `{top}` uses `crate::{used}`, which the Layout does not list",
                            rel.display()
                        ));
                    }
                }
            }
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn the_checker_sees_paths_and_groups() {
    let code = "use crate::{alarm::X, api};\nlet a = crate::store::f();\nuse mycrate::zzz;";
    let used = used_modules(code);
    assert_eq!(
        used.into_iter().collect::<Vec<_>>(),
        ["alarm", "api", "store"]
    );
    let lib =
        "//! # Layout\n//!\n//! - [`a`]: x\n//! - `b` (soon): y\n//!\n//! # Other\n//! - [`c`]\n";
    assert_eq!(layout_order(lib), ["a", "b"]);
    assert!(
        code_of("use crate::a;\n// crate::b\n#[cfg(test)]\nmod tests { crate::c }")
            .contains("crate::a")
    );
    assert!(!code_of("// crate::b\n#[cfg(test)]\nmod tests { crate::c }").contains("crate::"));
}
