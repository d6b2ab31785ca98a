//! Time-history plots as PNG: one or more series of `(time_s, value)` on shared axes, for a
//! person to read (white background, ticks with numbers, axis labels with units, a legend).
//!
//! Drawn with `plotters` on its bitmap backend; text uses an embedded DejaVu Sans subset
//! (`assets/DejaVuSans-subset.ttf`, licence in `assets/LICENSES.md`), so no system fonts are
//! needed.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

/// Size of the written image, px (width, height).
pub const PLOT_SIZE_PX: (u32, u32) = (1000, 500);

/// Most tick labels on the x and y axes.
const X_TICKS: usize = 12;
const Y_TICKS: usize = 10;

/// Font family name the embedded font is registered under (plotters' default sans-serif).
const FONT_FAMILY: &str = "sans-serif";
static FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans-subset.ttf");

/// Black text of `size` px in the embedded font.
fn text(size: u32) -> TextStyle<'static> {
    (FONT_FAMILY, size).into_font().color(&BLACK)
}

/// The grid, labels and axes every plot of this file shares.
fn house_mesh<'a, 'b, X, Y, DB>(m: &mut plotters::chart::MeshStyle<'a, 'b, X, Y, DB>)
where
    X: plotters::coord::ranged1d::Ranged,
    Y: plotters::coord::ranged1d::Ranged,
    DB: DrawingBackend,
{
    m.axis_desc_style(text(18))
        .label_style(text(15))
        .x_labels(X_TICKS)
        .y_labels(Y_TICKS)
        .bold_line_style(RGBColor(205, 205, 205).stroke_width(1))
        .light_line_style(RGBColor(243, 243, 243).stroke_width(1))
        .axis_style(BLACK.stroke_width(1));
}

/// Distinct line colours (Tableau 10), used in order and then repeated.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// One line of a time-history plot.
#[derive(Clone, Debug, PartialEq)]
pub struct PlotSeries {
    /// Legend text.
    pub label: String,
    /// `(time_s, value)` samples in time order. A NaN value (a lost sample) breaks the line.
    pub points: Vec<(f64, f64)>,
}

/// What can go wrong writing a plot.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum PlotError {
    #[error("nothing to plot: the series list is empty")]
    NoSeries,
    #[error("nothing to plot: no series has a finite (time, value) sample")]
    NoFiniteSamples,
    #[error("cannot write plot {path}: folder {folder} does not exist")]
    MissingFolder { path: PathBuf, folder: PathBuf },
    #[error("embedded plot font cannot be loaded")]
    Font,
    #[error("cannot draw plot {path}: {reason}")]
    Draw { path: PathBuf, reason: String },
}

fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| register_font(FONT_FAMILY, FontStyle::Normal, FONT_BYTES).is_ok());
    if ok {
        Ok(())
    } else {
        Err(PlotError::Font)
    }
}

/// The y-axis label: `"displacement (<unit>)"` for a bare unit such as `"mm"` or `"px"`; a
/// `y_unit` containing a space or a parenthesis (e.g. `"velocity (mm/s)"`) is used as is.
fn y_label(y_unit: &str) -> String {
    if y_unit.contains([' ', '(']) {
        y_unit.to_string()
    } else {
        format!("displacement ({y_unit})")
    }
}

/// Maximal runs of consecutive finite samples.
fn finite_runs(points: &[(f64, f64)]) -> Vec<&[(f64, f64)]> {
    points
        .split(|(t, v)| !t.is_finite() || !v.is_finite())
        .filter(|r| !r.is_empty())
        .collect()
}

/// `[lo, hi]` of the finite values of `f` over all samples, widened so it is never empty.
fn padded_range(
    series: &[PlotSeries],
    f: impl Fn(&(f64, f64)) -> f64,
    pad_fraction: f64,
) -> Option<(f64, f64)> {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for p in series.iter().flat_map(|s| &s.points) {
        if p.0.is_finite() && p.1.is_finite() {
            lo = lo.min(f(p));
            hi = hi.max(f(p));
        }
    }
    if lo > hi {
        return None;
    }
    let span = hi - lo;
    if span <= f64::EPSILON * hi.abs().max(1.0) {
        let half = 0.5 * lo.abs().max(1.0);
        return Some((lo - half, hi + half));
    }
    Some((lo - pad_fraction * span, hi + pad_fraction * span))
}

/// Writes a time-history plot of `series` to `path` (PNG, [`PLOT_SIZE_PX`]): x axis "time
/// (s)", y axis labelled from `y_unit` (`"mm"` gives "displacement (mm)"), one colour per
/// series, a legend, NaN samples leave gaps.
///
/// Errors when `series` is empty or holds no finite sample, when the folder of `path` does not
/// exist, or when drawing or encoding fails.
pub fn write_time_history_png(
    path: &Path,
    title: &str,
    y_unit: &str,
    series: &[PlotSeries],
) -> Result<(), PlotError> {
    if series.is_empty() {
        return Err(PlotError::NoSeries);
    }
    let x_range = padded_range(series, |p| p.0, 0.0).ok_or(PlotError::NoFiniteSamples)?;
    let y_range = padded_range(series, |p| p.1, 0.05).ok_or(PlotError::NoFiniteSamples)?;
    if let Some(folder) = path.parent().filter(|f| !f.as_os_str().is_empty()) {
        if !folder.is_dir() {
            return Err(PlotError::MissingFolder {
                path: path.to_path_buf(),
                folder: folder.to_path_buf(),
            });
        }
    }
    ensure_font()?;
    draw(path, title, &y_label(y_unit), series, x_range, y_range).map_err(|reason| {
        PlotError::Draw {
            path: path.to_path_buf(),
            reason,
        }
    })
}

/// Decimals that show every tick label distinctly when at most `max_ticks` ticks span `span`:
/// plotters puts ticks at steps of 1, 2 or 5 times a power of ten, the smallest one that
/// keeps their number within `max_ticks`, so the step is at least `span / max_ticks`.
fn tick_decimals(span: f64, max_ticks: usize) -> usize {
    let min_step = span / max_ticks.max(1) as f64;
    if !(min_step.is_finite() && min_step > 0.0) {
        return 0;
    }
    let mut exp = min_step.log10().floor() as i32;
    // The smallest step 1, 2 or 5 x 10^exp that is >= min_step.
    let mantissa = min_step / 10f64.powi(exp);
    if mantissa > 5.0 + 1e-9 {
        exp += 1;
    }
    (-exp).clamp(0, 9) as usize
}

fn draw(
    path: &Path,
    title: &str,
    y_label: &str,
    series: &[PlotSeries],
    x_range: (f64, f64),
    y_range: (f64, f64),
) -> Result<(), String> {
    let root = BitMapBackend::new(path, PLOT_SIZE_PX).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;

    // The legend gets its own panel on the right so it never hides data.
    let legend_font = text(15);
    let mut label_w = 0u32;
    for s in series {
        let (w, _) = root
            .estimate_text_size(&s.label, &legend_font)
            .map_err(|e| e.to_string())?;
        label_w = label_w.max(w);
    }
    let legend_w = (label_w + 56).min(PLOT_SIZE_PX.0 * 2 / 5);
    let (plot_area, legend_area) = root.split_horizontally(PLOT_SIZE_PX.0 - legend_w);

    let x_dec = tick_decimals(x_range.1 - x_range.0, X_TICKS);
    let y_dec = tick_decimals(y_range.1 - y_range.0, Y_TICKS);
    let x_fmt = move |v: &f64| format!("{v:.x_dec$}");
    let y_fmt = move |v: &f64| format!("{v:.y_dec$}");
    let mut chart = ChartBuilder::on(&plot_area)
        .caption(title, text(24))
        .margin(16)
        .margin_right(8)
        .x_label_area_size(52)
        .y_label_area_size(80)
        .build_cartesian_2d(x_range.0..x_range.1, y_range.0..y_range.1)
        .map_err(|e| e.to_string())?;
    let mut mesh = chart.configure_mesh();
    house_mesh(&mut mesh);
    mesh.x_desc("time (s)")
        .y_desc(y_label)
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .draw()
        .map_err(|e| e.to_string())?;

    for (i, s) in series.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let style = colour.stroke_width(2);
        let runs = finite_runs(&s.points);
        for run in &runs {
            chart
                .draw_series(LineSeries::new(run.iter().copied(), style))
                .map_err(|e| e.to_string())?;
        }
        // An isolated sample between gaps has no line; mark it so it is not lost.
        let singles = runs.iter().filter(|r| r.len() == 1).map(|r| r[0]);
        chart
            .draw_series(singles.map(|p| Circle::new(p, 3, colour.filled())))
            .map_err(|e| e.to_string())?;

        // Legend entry: a line sample and the label, top-aligned with the plotting area.
        let y = 64 + 26 * i as i32;
        legend_area
            .draw(&PathElement::new(vec![(6, y), (36, y)], style))
            .map_err(|e| e.to_string())?;
        legend_area
            .draw(&Text::new(
                s.label.as_str(),
                (44, y - 8),
                legend_font.clone(),
            ))
            .map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}

/// One line of a spectrum plot.
#[derive(Clone, Debug, PartialEq)]
pub struct SpectrumSeries {
    /// Legend text.
    pub label: String,
    /// `(frequency_hz, density)`; non-positive or non-finite densities are skipped.
    pub points: Vec<(f64, f64)>,
    /// Drawn thin and grey-dashed (a noise floor) instead of a solid colour.
    pub dashed: bool,
}

/// A labelled peak on a spectrum plot.
#[derive(Clone, Debug, PartialEq)]
pub struct PeakLabel {
    /// Where, Hz.
    pub frequency_hz: f64,
    /// Height of the marker (the density at the peak).
    pub density: f64,
    /// Label text (e.g. `"1.800 Hz, z 1.0 %"`).
    pub text: String,
}

/// Writes a power spectral density plot to `path` (PNG, [`PLOT_SIZE_PX`]): x axis
/// "frequency (Hz)", y axis log-scaled "PSD (<unit>^2/Hz)", peaks marked and labelled.
///
/// Errors as [`write_time_history_png`] does.
pub fn write_spectrum_png(
    path: &Path,
    title: &str,
    unit: &str,
    series: &[SpectrumSeries],
    peaks: &[PeakLabel],
) -> Result<(), PlotError> {
    if series.is_empty() {
        return Err(PlotError::NoSeries);
    }
    let good = |p: &(f64, f64)| p.0.is_finite() && p.1.is_finite() && p.1 > 0.0;
    let pts = || {
        series
            .iter()
            .flat_map(|s| s.points.iter().filter(|p| good(p)))
    };
    let (mut x0, mut x1, mut y0, mut y1) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, 0.0f64);
    for p in pts() {
        x0 = x0.min(p.0);
        x1 = x1.max(p.0);
        y0 = y0.min(p.1);
        y1 = y1.max(p.1);
    }
    if !(x0 < x1 && y0 > 0.0 && y1 >= y0) {
        return Err(PlotError::NoFiniteSamples);
    }
    // At most 8 decades below the highest value, so a zero-ish bin does not flatten the plot.
    let y0 = y0.max(y1 * 1e-8) / 2.0;
    let y1 = y1 * 4.0;
    if let Some(folder) = path.parent().filter(|f| !f.as_os_str().is_empty()) {
        if !folder.is_dir() {
            return Err(PlotError::MissingFolder {
                path: path.to_path_buf(),
                folder: folder.to_path_buf(),
            });
        }
    }
    ensure_font()?;
    draw_spectrum(path, title, unit, series, peaks, (x0, x1), (y0, y1)).map_err(|reason| {
        PlotError::Draw {
            path: path.to_path_buf(),
            reason,
        }
    })
}

fn draw_spectrum(
    path: &Path,
    title: &str,
    unit: &str,
    series: &[SpectrumSeries],
    peaks: &[PeakLabel],
    x_range: (f64, f64),
    y_range: (f64, f64),
) -> Result<(), String> {
    let root = BitMapBackend::new(path, PLOT_SIZE_PX).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let x_dec = tick_decimals(x_range.1 - x_range.0, X_TICKS);
    let x_fmt = move |v: &f64| format!("{v:.x_dec$}");
    let y_fmt = |v: &f64| format!("{v:.0e}");
    let mut chart = ChartBuilder::on(&root)
        .caption(title, text(24))
        .margin(16)
        .x_label_area_size(52)
        .y_label_area_size(90)
        .build_cartesian_2d(x_range.0..x_range.1, (y_range.0..y_range.1).log_scale())
        .map_err(|e| e.to_string())?;
    let mut mesh = chart.configure_mesh();
    house_mesh(&mut mesh);
    mesh.x_desc("frequency (Hz)")
        .y_desc(format!("PSD ({unit}^2/Hz)"))
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .draw()
        .map_err(|e| e.to_string())?;
    let mut colour_at = 0usize;
    for s in series {
        let colour = if s.dashed {
            RGBColor(150, 150, 150)
        } else {
            let c = PALETTE[colour_at % PALETTE.len()];
            colour_at += 1;
            c
        };
        let style = colour.stroke_width(if s.dashed { 1 } else { 2 });
        let run: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|p| p.0.is_finite() && p.1.is_finite() && p.1 > 0.0)
            .collect();
        if s.dashed {
            chart
                .draw_series(DashedLineSeries::new(run, 6, 4, style))
                .map_err(|e| e.to_string())?
                .label(s.label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        } else {
            chart
                .draw_series(LineSeries::new(run, style))
                .map_err(|e| e.to_string())?
                .label(s.label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        }
    }
    for p in peaks {
        if !(p.frequency_hz.is_finite() && p.density.is_finite() && p.density > 0.0) {
            continue;
        }
        let at = (p.frequency_hz, p.density);
        chart
            .draw_series(std::iter::once(TriangleMarker::new(at, 6, BLACK.filled())))
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(std::iter::once(Text::new(
                p.text.clone(),
                (p.frequency_hz, p.density * 1.6),
                text(14),
            )))
            .map_err(|e| e.to_string())?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .label_font(text(14))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may panic on failure.
mod tests {
    use super::*;

    fn sine(label: &str, amp: f64, lost: std::ops::Range<usize>) -> PlotSeries {
        PlotSeries {
            label: label.to_string(),
            points: (0..600)
                .map(|k| {
                    let t = k as f64 / 60.0;
                    let v = if lost.contains(&k) {
                        f64::NAN
                    } else {
                        amp * (std::f64::consts::TAU * 0.5 * t).sin()
                    };
                    (t, v)
                })
                .collect(),
        }
    }

    #[test]
    fn writes_a_readable_png() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("history.png");
        let series = [
            sine("truth", 39.37, 0..0),
            sine("tracked (target 0)", 38.9, 200..230),
        ];
        write_time_history_png(&path, "mts-sine: y displacement", "px", &series).unwrap();
        let img = image::open(&path).unwrap().into_rgb8();
        assert_eq!((img.width(), img.height()), PLOT_SIZE_PX);
        // Not blank: mostly white, with dark text/axes and both series colours present.
        let px: Vec<[u8; 3]> = img.pixels().map(|p| p.0).collect();
        let white = px.iter().filter(|p| **p == [255, 255, 255]).count();
        let dark = px.iter().filter(|p| p.iter().all(|&c| c < 80)).count();
        let has = |c: RGBColor| px.contains(&[c.0, c.1, c.2]);
        assert!(white > px.len() / 2, "background not white");
        assert!(dark > 500, "no text or axes ({dark} dark pixels)");
        assert!(has(PALETTE[0]) && has(PALETTE[1]), "series colours missing");
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.png");
        assert_eq!(
            write_time_history_png(&path, "t", "mm", &[]),
            Err(PlotError::NoSeries)
        );
        let all_nan = PlotSeries {
            label: "lost".into(),
            points: vec![(0.0, f64::NAN), (1.0, f64::NAN)],
        };
        assert_eq!(
            write_time_history_png(&path, "t", "mm", &[all_nan]),
            Err(PlotError::NoFiniteSamples)
        );
        let missing = dir.path().join("no-such-folder").join("p.png");
        let err = write_time_history_png(&missing, "t", "mm", &[sine("a", 1.0, 0..0)]);
        assert!(
            matches!(err, Err(PlotError::MissingFolder { .. })),
            "{err:?}"
        );
        assert!(err.unwrap_err().to_string().contains("no-such-folder"));
        assert!(!missing.exists());
    }

    #[test]
    fn flat_and_single_sample_series_still_plot() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("flat.png");
        let flat = PlotSeries {
            label: "still".into(),
            points: vec![(0.0, 2.0), (1.0, 2.0), (2.0, f64::NAN), (3.0, 2.0)],
        };
        let single = PlotSeries {
            label: "one".into(),
            points: vec![(1.5, 2.5)],
        };
        write_time_history_png(&path, "flat", "velocity (mm/s)", &[flat, single]).unwrap();
        assert!(path.exists());
    }

    #[test]
    fn tick_decimals_follow_the_step() {
        assert_eq!(tick_decimals(87.0, 10), 0); // step 10
        assert_eq!(tick_decimals(9.98, 12), 0); // step 1
        assert_eq!(tick_decimals(4.0, 10), 1); // step 0.5
        assert_eq!(tick_decimals(1.0, 10), 1); // step 0.1
        assert_eq!(tick_decimals(0.05, 10), 3); // step 0.005
        assert_eq!(tick_decimals(0.0, 10), 0);
    }

    #[test]
    fn y_label_from_unit() {
        assert_eq!(y_label("mm"), "displacement (mm)");
        assert_eq!(y_label("velocity (mm/s)"), "velocity (mm/s)");
    }

    #[test]
    fn runs_split_at_nan() {
        let p = [(0.0, 1.0), (1.0, f64::NAN), (2.0, 3.0), (3.0, 4.0)];
        let r = finite_runs(&p);
        assert_eq!(r.len(), 2);
        assert_eq!(r[1], &[(2.0, 3.0), (3.0, 4.0)]);
    }

    /// Writes `$TMPDIR/dispwatch-plot-preview.png` for a look by eye. Ignored by default.
    #[test]
    #[ignore]
    fn write_preview_plot() {
        let path = std::env::temp_dir().join("dispwatch-plot-preview.png");
        let series = [
            sine("truth", 39.37, 0..0),
            sine("tracked, target 0", 38.9, 200..230),
            sine("tracked, target 1", -20.0, 400..401),
        ];
        write_time_history_png(&path, "mts-sine: y displacement", "mm", &series).unwrap();
        println!("wrote {}", path.display());
    }
}
