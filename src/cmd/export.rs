//! `dispwatch export`: one target's samples from a history file, as the CSV `analyze`
//! writes (same columns, same formats) or as JSON, for offline analysis.

use std::io::{BufWriter, Write};
use std::path::PathBuf;

use crate::cmd::analyze::{csv_line, Row, CSV_HEADER};
use crate::store::export::{self, ExportRow};
use crate::store::query::RollupPoint;
use crate::store::{schema, StoreError};
use crate::track::{Measurement, Quality, Status, TrackerSample};

pub mod calendar;
pub mod modes;
pub use calendar::{parse_time, rfc3339};

/// Output format of `dispwatch export`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum ExportFormat {
    /// The columns of `dispwatch analyze`.
    #[default]
    Csv,
    /// One JSON array of objects (every column plus t_ms, run and name).
    Json,
}

/// Options of `dispwatch export`.
#[derive(Debug, Clone, clap::Args)]
pub struct ExportArgs {
    /// The history file (history.sqlite in the `[storage] path` folder). Opened read-only,
    /// so a running daemon may keep writing.
    #[arg(long, value_name = "FILE")]
    pub db: PathBuf,
    /// The target: its name, or its index in the config's [[target]] list.
    #[arg(long, value_name = "NAME_OR_INDEX")]
    pub target: String,
    /// Start, included: RFC 3339 (2024-05-01T12:00:00Z, 2024-05-01T14:00:00.5+02:00) or ms
    /// since the Unix epoch. Default: the first sample.
    #[arg(long, value_name = "TIME", allow_hyphen_values = true)]
    pub from: Option<String>,
    /// End, included, as --from. Default: the last sample.
    #[arg(long, value_name = "TIME", allow_hyphen_values = true)]
    pub to: Option<String>,
    /// csv (the columns of `dispwatch analyze`) or json.
    #[arg(long, value_enum, default_value_t = ExportFormat::Csv)]
    pub format: ExportFormat,
    /// Write here instead of standard output.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// One row per minute instead of per sample: sample count, ok count, and the mean, min
    /// and max of dx and dy in px and mm. Minutes come from the stored summaries, which are
    /// kept after the raw samples' retention (`rollup_retention_days`), and from the raw
    /// samples for the newest minutes not yet summarised.
    #[arg(long)]
    pub minutes: bool,
    /// The target's mode history instead of its samples ([vibration]: one row per mode and
    /// update, with frequency, damping, amplitude and their uncertainties).
    #[arg(long, conflicts_with = "minutes")]
    pub modes: bool,
}

/// What can go wrong in `export`.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("{flag} {value:?}: expected {expected}")]
    BadTime {
        flag: &'static str,
        value: String,
        expected: &'static str,
    },
    #[error("--from {from} is after --to {to}, expected from <= to")]
    Reversed { from: i64, to: i64 },
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("cannot write {path}: {reason}")]
    Output { path: String, reason: String },
}

impl ExportError {
    /// True when the user's input (file, target, times) is at fault rather than the system.
    pub fn is_input_error(&self) -> bool {
        !matches!(self, ExportError::Output { .. })
    }
}

const TIME_EXPECTED: &str =
    "RFC 3339 (e.g. 2024-05-01T12:00:00Z or 2024-05-01T14:00:00.250+02:00) or ms since the Unix epoch";

/// Header of `export --minutes` as CSV.
pub const MINUTES_HEADER: &str = "minute,t_ms,last_t_ms,target,count,ok_count,status,dx_px,dx_px_min,dx_px_max,dy_px,dy_px_min,dy_px_max,dx_mm,dx_mm_min,dx_mm_max,dy_mm,dy_mm_min,dy_mm_max";

/// One `export --minutes` CSV line (means, then min and max; empty where there is none).
pub fn minute_csv(p: &RollupPoint, target: i64) -> String {
    let f = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x:.6}"));
    format!(
        "{},{},{},{target},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
        rfc3339(p.t_ms),
        p.t_ms,
        p.last_t_ms,
        p.count,
        p.ok_count,
        p.status,
        f(p.dx_px),
        f(p.dx_px_min),
        f(p.dx_px_max),
        f(p.dy_px),
        f(p.dy_px_min),
        f(p.dy_px_max),
        f(p.dx_mm),
        f(p.dx_mm_min),
        f(p.dx_mm_max),
        f(p.dy_mm),
        f(p.dy_mm_min),
        f(p.dy_mm_max),
    )
}

fn time_arg(flag: &'static str, v: &Option<String>, default: i64) -> Result<i64, ExportError> {
    match v {
        None => Ok(default),
        Some(s) => parse_time(s).ok_or_else(|| ExportError::BadTime {
            flag,
            value: s.clone(),
            expected: TIME_EXPECTED,
        }),
    }
}

fn status_of(name: &str) -> Status {
    match name {
        "ok" => Status::Ok,
        "suspect" => Status::Suspect,
        _ => Status::Lost,
    }
}

/// The analyze CSV line of a stored row (through `analyze`'s own formatter, so the two
/// files never differ in format).
pub fn csv_of(r: &ExportRow) -> String {
    let nan = |v: Option<f64>| v.unwrap_or(f64::NAN);
    let nanf = |v: Option<f64>| v.map_or(f32::NAN, |x| x as f32);
    let status = status_of(r.status);
    let quality = Quality {
        inliers: r.inliers,
        points: r.points,
        zncc: nanf(r.zncc),
        residual: nanf(r.residual),
        fb_error_px: nanf(r.fb_px),
        crosscheck_px: nanf(r.crosscheck_px),
        reacquired: r.reacquired,
        ..Default::default()
    };
    let sample = TrackerSample {
        target: r.target.max(0) as usize,
        dx_px: nan(r.dx_px),
        dy_px: nan(r.dy_px),
        status,
        // (Rows stored before schema 3 have none: empty in the CSV.)
        doubts: r.doubts.unwrap_or_default(),
        sigma_px: nan(r.sigma_px),
        rot_deg: f64::NAN,
        camera: None,
        raw: Measurement {
            dx_px: nan(r.dx_px),
            dy_px: nan(r.dy_px),
            status,
            quality,
        },
    };
    let row = Row {
        frame: r.frame as usize,
        time_s: r.time_s,
        target: r.target.max(0) as usize,
        sample,
    };
    let mm = match (r.dx_mm, r.dy_mm) {
        (Some(x), Some(y)) => Some((x, y)),
        _ => None,
    };
    csv_line(&row, mm)
}

fn json_of(r: &ExportRow, name: &str) -> serde_json::Value {
    serde_json::json!({
        "t_ms": r.t_ms, "run": r.run, "frame": r.frame, "time_s": r.time_s,
        "target": r.target, "name": name,
        "dx_px": r.dx_px, "dy_px": r.dy_px, "dx_mm": r.dx_mm, "dy_mm": r.dy_mm,
        "status": r.status, "zncc": r.zncc, "inliers": r.inliers, "points": r.points,
        "residual": r.residual, "crosscheck_px": r.crosscheck_px, "fb_px": r.fb_px,
        "reacquired": r.reacquired, "sigma_px": r.sigma_px, "doubts": r.doubts,
    })
}

/// Runs the export; returns the number of rows written.
pub fn run(args: &ExportArgs) -> Result<u64, ExportError> {
    let from = time_arg("--from", &args.from, i64::MIN)?;
    let to = time_arg("--to", &args.to, i64::MAX)?;
    if from > to {
        return Err(ExportError::Reversed { from, to });
    }
    let conn = schema::open_ro(&args.db)?;
    let target = export::find_target(&conn, &args.target, &args.db)?;
    let out_name = args
        .out
        .as_ref()
        .map_or("standard output".to_string(), |p| p.display().to_string());
    let werr = |e: std::io::Error| ExportError::Output {
        path: out_name.clone(),
        reason: e.to_string(),
    };
    let sink: Box<dyn Write> = match &args.out {
        Some(p) => Box::new(std::fs::File::create(p).map_err(werr)?),
        None => Box::new(std::io::stdout().lock()),
    };
    let json = args.format == ExportFormat::Json;
    let mut out = Rows {
        w: BufWriter::with_capacity(1 << 16, sink),
        json,
        first: true,
    };
    let n = if args.modes {
        out.begin(modes::HEADER).map_err(werr)?;
        crate::store::modes::for_each(&conn, Some(&target.name), from, to, usize::MAX, |r| {
            if json {
                out.row(modes::json(r))
            } else {
                out.row(modes::csv(r))
            }
        })?
    } else if args.minutes {
        out.begin(MINUTES_HEADER).map_err(werr)?;
        export::for_each_minute(&conn, &target, from, to, |p| {
            if json {
                out.row(minute_json(p, &target))
            } else {
                out.row(minute_csv(p, target.index))
            }
        })?
    } else {
        out.begin(CSV_HEADER).map_err(werr)?;
        export::for_each(&conn, &target, from, to, |r| {
            if json {
                out.row(json_of(r, &target.name))
            } else {
                out.row(csv_of(r))
            }
        })?
    }
    .map_err(werr)?;
    out.end().map_err(werr)?;
    out.w.flush().map_err(werr)?;
    Ok(n)
}

/// Rows as CSV lines under a header, or as one JSON array with an element per line.
struct Rows<W: Write> {
    w: W,
    json: bool,
    first: bool,
}

impl<W: Write> Rows<W> {
    fn begin(&mut self, csv_header: &str) -> std::io::Result<()> {
        if self.json {
            write!(self.w, "[")
        } else {
            writeln!(self.w, "{csv_header}")
        }
    }

    fn row(&mut self, line: impl std::fmt::Display) -> std::io::Result<()> {
        if self.json {
            let sep = if std::mem::take(&mut self.first) {
                "\n"
            } else {
                ",\n"
            };
            write!(self.w, "{sep}{line}")
        } else {
            writeln!(self.w, "{line}")
        }
    }

    fn end(&mut self) -> std::io::Result<()> {
        if self.json {
            writeln!(self.w, "\n]")
        } else {
            Ok(())
        }
    }
}

/// One `export --minutes` JSON object: the summary's fields plus minute, target and name.
fn minute_json(p: &RollupPoint, target: &export::StoredTarget) -> serde_json::Value {
    let mut v = serde_json::to_value(p).unwrap_or_default();
    if let Some(o) = v.as_object_mut() {
        o.insert("minute".into(), rfc3339(p.t_ms).into());
        o.insert("target".into(), target.index.into());
        o.insert("name".into(), target.name.clone().into());
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_rows_use_analyze_columns_and_formats() {
        let r = ExportRow {
            t_ms: 5,
            run: 1,
            frame: 7,
            time_s: 0.25,
            target: 1,
            dx_px: Some(1.5),
            dy_px: Some(-0.25),
            dx_mm: Some(0.75),
            dy_mm: Some(-0.125),
            status: "suspect",
            zncc: Some(0.9876),
            inliers: 9,
            points: 12,
            residual: Some(1.234),
            crosscheck_px: None,
            fb_px: Some(0.0125),
            reacquired: true,
            sigma_px: Some(0.0312),
            doubts: Some(crate::track::Doubts::LOW_ZNCC | crate::track::Doubts::IMPRECISE),
        };
        let line = csv_of(&r);
        assert_eq!(
            line.split(',').count(),
            CSV_HEADER.split(',').count(),
            "{line}"
        );
        assert_eq!(
            line,
            "7,0.250000,1,1.500000,-0.250000,0.750000,-0.125000,suspect,0.9876,9,12,1.234,,0.0125,1,0.03120,,,,,,low_zncc+imprecise"
        );
    }
}
