//! Config files for tests, built as TOML text (not through the crate's config types, so a test's
//! config reads the same as a user's file and does not change when those types move):
//!
//! ```ignore
//! let text = ConfigToml::synthetic(320, 240)
//!     .source("fps", 30.0)
//!     .mm_per_px(0.5)
//!     .target("span-1", [100, 80, 64, 64])
//!     .listen("127.0.0.1:0")
//!     .raw(&child::fast_alarm_toml("span-1", &url))
//!     .text();
//! ```
//!
//! Top-level keys come first, then `[source]`, `[scale]`, the `[[target]]`s, the other tables in
//! the order first set, then raw text; keys in the order set (setting a key again replaces its
//! value).

#![allow(dead_code)]

use std::path::Path;

/// A TOML value as it is written in the file.
pub trait TomlValue {
    fn toml(&self) -> String;
}

impl TomlValue for &str {
    fn toml(&self) -> String {
        let mut s = String::with_capacity(self.len() + 2);
        s.push('"');
        for c in self.chars() {
            match c {
                '"' => s.push_str("\\\""),
                '\\' => s.push_str("\\\\"),
                '\n' => s.push_str("\\n"),
                c => s.push(c),
            }
        }
        s.push('"');
        s
    }
}

impl TomlValue for String {
    fn toml(&self) -> String {
        self.as_str().toml()
    }
}

impl TomlValue for &Path {
    fn toml(&self) -> String {
        self.display().to_string().toml()
    }
}

impl TomlValue for std::path::PathBuf {
    fn toml(&self) -> String {
        self.as_path().toml()
    }
}

impl TomlValue for std::net::SocketAddr {
    fn toml(&self) -> String {
        self.to_string().toml()
    }
}

impl TomlValue for f64 {
    fn toml(&self) -> String {
        // `{:?}` keeps the `.0` of whole numbers, so a float key stays a float.
        format!("{self:?}")
    }
}

impl TomlValue for bool {
    fn toml(&self) -> String {
        self.to_string()
    }
}

macro_rules! integer_values {
    ($($t:ty),*) => {$(
        impl TomlValue for $t {
            fn toml(&self) -> String {
                self.to_string()
            }
        }
    )*};
}
integer_values!(i32, i64, u16, u32, u64, usize);

impl<T: TomlValue, const N: usize> TomlValue for [T; N] {
    fn toml(&self) -> String {
        let items: Vec<String> = self.iter().map(|v| v.toml()).collect();
        format!("[{}]", items.join(", "))
    }
}

/// A region `[x, y, w, h]` in px.
pub type Roi = [u32; 4];

fn roi_toml(r: Roi) -> String {
    format!("[{}, {}, {}, {}]", r[0], r[1], r[2], r[3])
}

/// A config file under construction.
#[derive(Clone, Debug, Default)]
pub struct ConfigToml {
    /// Top-level keys (`unit = ...`), written before any table.
    top: Vec<(String, String)>,
    /// `(table, keys)`, `[source]` first.
    tables: Vec<(String, Vec<(String, String)>)>,
    targets: Vec<(String, Roi)>,
    raw: Vec<String>,
}

impl ConfigToml {
    /// `[source] kind = kind` and nothing else yet.
    pub fn with_source(kind: &str) -> Self {
        Self::default().source("kind", kind)
    }

    /// The synthetic scene at `width_px` x `height_px`.
    pub fn synthetic(width_px: u32, height_px: u32) -> Self {
        Self::with_source("synthetic")
            .source("width_px", width_px)
            .source("height_px", height_px)
    }

    /// A replay of the frames folder or video at `path`.
    pub fn replay(path: &Path) -> Self {
        Self::with_source("replay").source("path", path)
    }

    /// A V4L2 camera at `device`.
    pub fn v4l2(device: &str) -> Self {
        Self::with_source("v4l2").source("device", device)
    }

    /// A top-level key (`unit`).
    pub fn top(mut self, key: &str, value: impl TomlValue) -> Self {
        put(&mut self.top, key, value.toml());
        self
    }

    /// A key of `[table]` (`"pipeline"`, `"server"`, `"mqtt"`, `"tracker"`, ...).
    pub fn set(mut self, table: &str, key: &str, value: impl TomlValue) -> Self {
        let v = value.toml();
        match self.tables.iter_mut().find(|(t, _)| t == table) {
            Some((_, keys)) => put(keys, key, v),
            None => self
                .tables
                .push((table.to_string(), vec![(key.to_string(), v)])),
        }
        self
    }

    /// A key of `[source]`.
    pub fn source(self, key: &str, value: impl TomlValue) -> Self {
        self.set("source", key, value)
    }

    /// `[source] fps` and `pace = "realtime"`: frames on the source's clock.
    pub fn realtime(self, fps: f64) -> Self {
        self.source("fps", fps).source("pace", "realtime")
    }

    /// `[source] pace = "fast"`: frames as fast as the tracker takes them.
    pub fn fast(self) -> Self {
        self.source("pace", "fast")
    }

    /// The synthetic scene's sine: `amplitude_px` at `frequency_hz`.
    pub fn sine(self, amplitude_px: f64, frequency_hz: f64) -> Self {
        self.source("amplitude_px", amplitude_px)
            .source("frequency_hz", frequency_hz)
    }

    /// `[scale] mm_per_px`.
    pub fn mm_per_px(self, mm_per_px: f64) -> Self {
        self.set("scale", "mm_per_px", mm_per_px)
    }

    /// One `[[target]]`.
    pub fn target(mut self, name: &str, roi: Roi) -> Self {
        self.targets.push((name.to_string(), roi));
        self
    }

    /// `reference_roi` (top level): a fixed part of the scene whose motion is subtracted.
    pub fn reference(self, roi: Roi) -> Self {
        self.top("reference_roi", roi)
    }

    /// `[server] listen`.
    pub fn listen(self, addr: impl TomlValue) -> Self {
        self.set("server", "listen", addr)
    }

    /// `[storage] path`.
    pub fn storage(self, path: &Path) -> Self {
        self.set("storage", "path", path)
    }

    /// TOML appended as is, after everything else (`[[alarm]]`, `[[webhook]]`).
    pub fn raw(mut self, text: &str) -> Self {
        self.raw.push(text.to_string());
        self
    }

    /// The file's text.
    pub fn text(&self) -> String {
        let mut out = String::new();
        let keys = |out: &mut String, keys: &[(String, String)]| {
            for (k, v) in keys {
                out.push_str(&format!("{k} = {v}\n"));
            }
        };
        keys(&mut out, &self.top);
        let table = |out: &mut String, name: &str| {
            if let Some((_, k)) = self.tables.iter().find(|(t, _)| t == name) {
                out.push_str(&format!("\n[{name}]\n"));
                keys(out, k);
            }
        };
        table(&mut out, "source");
        table(&mut out, "scale");
        for (name, roi) in &self.targets {
            out.push_str(&format!(
                "\n[[target]]\nname = {}\nroi = {}\n",
                name.as_str().toml(),
                roi_toml(*roi)
            ));
        }
        for (name, _) in &self.tables {
            if name != "source" && name != "scale" {
                table(&mut out, name);
            }
        }
        for r in &self.raw {
            out.push('\n');
            out.push_str(r.trim_start_matches('\n'));
            if !r.ends_with('\n') {
                out.push('\n');
            }
        }
        out
    }

    /// Writes the text to `dir/name` and returns the path.
    ///
    /// # Panics
    /// When the file cannot be written (a test's own temporary folder).
    pub fn write(&self, dir: &Path, name: &str) -> std::path::PathBuf {
        let p = dir.join(name);
        if let Err(e) = std::fs::write(&p, self.text()) {
            panic!("writing the test config {}: {e}", p.display());
        }
        p
    }
}

fn put(keys: &mut Vec<(String, String)>, key: &str, value: String) {
    match keys.iter_mut().find(|(k, _)| k == key) {
        Some((_, v)) => *v = value,
        None => keys.push((key.to_string(), value)),
    }
}
