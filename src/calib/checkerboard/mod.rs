//! Checkerboard inner-corner detection.
//!
//! 1. Smooth (Gaussian, `sigma_px`) and compute the saddle response `-det(Hessian)`, which is
//!    rotation invariant and blind to linear lighting gradients.
//! 2. Keep local maxima above a fraction of the strongest response that pass the X-junction
//!    test (four dark/bright sectors, point symmetric, enough contrast): this is what rejects
//!    noise, edges, blobs and the board's outer border.
//! 3. Grow a grid from the strongest candidates ([`grid`]), rescuing corners the response
//!    missed and accepting only links that look like board edges (alternating dark/light
//!    either side), until a complete grid of the requested size is found.
//! 4. Refine every corner to sub-pixel precision ([`subpix`]): a saddle-point fit, with the
//!    gradient-orthogonality iteration as the fallback (and for rescued corners).
//!
//! Several smoothing scales are tried in turn, so fine boards and noisy, blurred images are
//! both handled. Corners are returned row-major in the orientation documented on
//! [`Checkerboard::corners_px`].

mod grid;
mod response;
mod subpix;
mod window;

/// Least [`window::ring_score`] of a window of a larger grid for it to be taken as the board.
const RING_MIN_SCORE: f64 = 0.25;

use super::CalibError;
use crate::track::{Frame, ImageF32};

pub(crate) use response::gaussian_blur;

/// Inner-corner counts of a board: `cols` along a row, `rows` along a column (`COLSxROWS`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct BoardSize {
    /// Inner corners along a board row (squares per row minus one).
    pub cols: usize,
    /// Inner corners along a board column (squares per column minus one).
    pub rows: usize,
}

impl BoardSize {
    /// Smallest count accepted along either side.
    pub const MIN_CORNERS: usize = 3;

    /// A board of `cols` x `rows` inner corners, each at least [`BoardSize::MIN_CORNERS`].
    pub fn new(cols: usize, rows: usize) -> Result<Self, CalibError> {
        if cols < Self::MIN_CORNERS || rows < Self::MIN_CORNERS || cols > 1000 || rows > 1000 {
            return Err(CalibError::BadArgument {
                text: format!("{cols}x{rows}"),
                what: "checkerboard size",
                expected: "COLSxROWS inner corners, each 3..1000 (a 10x7-square board has 9x6)",
            });
        }
        Ok(Self { cols, rows })
    }
}

impl std::fmt::Display for BoardSize {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}x{}", self.cols, self.rows)
    }
}

impl std::str::FromStr for BoardSize {
    type Err = CalibError;
    /// Parses `COLSxROWS`, e.g. `9x6`.
    fn from_str(s: &str) -> Result<Self, CalibError> {
        let bad = || CalibError::BadArgument {
            text: s.to_string(),
            what: "checkerboard size",
            expected: "COLSxROWS inner corners, each 3..1000 (a 10x7-square board has 9x6)",
        };
        let (c, r) = s.trim().split_once(['x', 'X', '*']).ok_or_else(bad)?;
        let c = c.trim().parse().map_err(|_| bad())?;
        let r = r.trim().parse().map_err(|_| bad())?;
        Self::new(c, r).map_err(|_| bad())
    }
}

/// Detector parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckerboardParams {
    /// Smoothing scales tried in turn for the saddle response, px (first success wins).
    pub sigmas_px: Vec<f64>,
    /// Candidates weaker than this fraction of the strongest response are dropped, 0..1.
    pub response_fraction: f64,
    /// Least dark-to-bright difference around a corner, grey levels on the 8-bit scale.
    pub min_contrast: f64,
    /// Most candidates kept per scale (strongest first).
    pub max_candidates: usize,
    /// Most seeds tried per scale.
    pub max_seeds: usize,
    /// Smoothing of the image whose gradients drive the sub-pixel refinement, px.
    pub refine_sigma_px: f64,
    /// Largest radius of the gradient-orthogonality refinement window, px (it is also kept
    /// below half the local corner spacing).
    pub max_refine_radius_px: f64,
    /// Largest radius of the final saddle-point fit window, px (also kept below 0.3 times the
    /// local corner spacing).
    pub saddle_radius_px: f64,
}

impl Default for CheckerboardParams {
    fn default() -> Self {
        Self {
            sigmas_px: vec![1.5, 2.5, 1.0, 4.0],
            response_fraction: 0.01,
            min_contrast: 8.0,
            max_candidates: 4000,
            max_seeds: 40,
            refine_sigma_px: 1.0,
            max_refine_radius_px: 12.0,
            saddle_radius_px: 3.0,
        }
    }
}

/// A detected board.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkerboard {
    /// Inner-corner counts.
    pub size: BoardSize,
    /// Inner corners in image pixels, row-major: `corners_px[row * cols + col]`. Board rows run
    /// along `col`; the reading is right-handed in image coordinates (x right, y down) and the
    /// least rotated of the possible ones, so corner 0 is the top-left one for a board within
    /// ±45° of upright.
    pub corners_px: Vec<(f64, f64)>,
    /// The smoothing scale at which the board was found, px.
    pub sigma_px: f64,
}

impl Checkerboard {
    /// Corner at `(col, row)`.
    ///
    /// # Panics
    /// When `col >= cols` or `row >= rows`.
    pub fn corner(&self, col: usize, row: usize) -> (f64, f64) {
        self.corners_px[row * self.size.cols + col]
    }
}

/// [`detect_checkerboard`] on a frame.
pub fn detect_checkerboard_frame(
    frame: &Frame,
    size: BoardSize,
    params: &CheckerboardParams,
) -> Result<Checkerboard, CalibError> {
    detect_checkerboard(&frame.to_f32(), size, params)
}

/// Finds the `size.cols` x `size.rows` inner corners of a checkerboard in `img`.
///
/// Errors with [`CalibError::NoBoard`] when no complete grid of that size is found (naming the
/// largest grid that was found, if any).
pub fn detect_checkerboard(
    img: &ImageF32,
    size: BoardSize,
    params: &CheckerboardParams,
) -> Result<Checkerboard, CalibError> {
    let (cols, rows) = (size.cols, size.rows);
    let (w, h) = (img.width(), img.height());
    if w < 16 || h < 16 {
        return Err(CalibError::NoBoard {
            cols,
            rows,
            detail: format!(" (the image is only {w}x{h} px)"),
        });
    }
    let refine_base = gaussian_blur(img, params.refine_sigma_px);
    let (gx, gy) = response::gradients(&refine_base);
    let mut largest: (usize, usize, usize) = (0, 0, 0);
    let mut complete: (usize, usize) = (0, 0);
    let mut candidates_seen = 0usize;
    // Best ring score of a window that was turned down, and the dims of its grid.
    let mut rejected: (f64, (usize, usize), bool) = (f64::NEG_INFINITY, (0, 0), false);
    for &sigma in &params.sigmas_px {
        let smooth = gaussian_blur(img, sigma);
        let resp = response::saddle_response(&smooth);
        let test_radius = (2.5 * sigma).max(3.5);
        let border = (1.6 * test_radius).ceil() as usize + 1;
        let nms = (sigma.round() as usize).max(2);
        let peaks = response::response_peaks(
            &resp,
            params.response_fraction,
            nms,
            border,
            params.max_candidates,
        );
        let passes = |p: [f64; 2]| {
            response::is_x_junction(&smooth, p, test_radius, params.min_contrast)
                || response::is_x_junction(&smooth, p, 1.6 * test_radius, params.min_contrast)
        };
        let mut cands = grid::Candidates::new(16.0);
        for (p, _) in &peaks {
            if passes(*p) {
                cands.push(*p);
            }
        }
        candidates_seen = candidates_seen.max(cands.pts.len());
        let n_seeds = cands.pts.len().min(params.max_seeds);
        let mut tried = vec![false; cands.pts.len()];
        let margin = border as f64;
        let inside = |p: [f64; 2]| {
            p[0] >= margin
                && p[1] >= margin
                && p[0] < (w as f64 - margin)
                && p[1] < (h as f64 - margin)
        };
        for seed in 0..n_seeds {
            if tried[seed] {
                continue;
            }
            let mut rescue = |pred: [f64; 2], step: f64| -> Option<[f64; 2]> {
                if !inside(pred) {
                    return None;
                }
                let radius = (0.4 * step).clamp(2.0, params.max_refine_radius_px);
                let q = subpix::refine_corner(&gx, &gy, pred, radius)?;
                (inside(q) && passes(q)).then_some(q)
            };
            let max_nodes = 4 * cols * rows + 64;
            let edge = |a: [f64; 2], b: [f64; 2]| response::edge_contrast(&smooth, a, b);
            let Some((found, members)) = grid::grow(
                &mut cands,
                seed,
                &mut rescue,
                &edge,
                0.5 * params.min_contrast,
                max_nodes,
            ) else {
                continue;
            };
            // Seeding again inside a complete grid would grow the same grid; inside a partial
            // one a better seed may still get further, so those stay eligible.
            if found.is_complete() {
                for m in members {
                    if m < tried.len() {
                        tried[m] = true;
                    }
                }
            }
            let (gw, gh) = found.dims();
            if found.nodes.len() > largest.2 {
                largest = (gw, gh, found.nodes.len());
            }
            if found.is_complete() && gw * gh > complete.0 * complete.1 {
                complete = (gw, gh);
            }
            let exact = found.is_complete() && found.nodes.len() == cols * rows;
            let mut best: Option<(f64, grid::GrownGrid)> = None;
            for win in window::windows(&found, cols, rows) {
                let score = window::ring_score(&smooth, &win).unwrap_or(f64::NEG_INFINITY);
                if best.as_ref().is_none_or(|b| score > b.0) {
                    best = Some((score, win));
                }
            }
            let Some((score, win)) = best else {
                continue;
            };
            // A grid of exactly the asked size is the board even where its ring is not seen
            // (cut by the image edge, or a board printed without margin on a dark ground).
            if !(exact || score >= RING_MIN_SCORE) {
                if score > rejected.0 {
                    rejected = (score, found.dims(), found.is_complete());
                }
                continue;
            }
            let Some(ordered) = grid::order(&win, cols, rows) else {
                continue;
            };
            let corners = refine_all(&refine_base, &gx, &gy, &ordered, size, params);
            return Ok(Checkerboard {
                size,
                corners_px: corners.into_iter().map(|p| (p[0], p[1])).collect(),
                sigma_px: sigma,
            });
        }
    }
    // Grid sizes are named the way round the board was asked for (11x8 when asked for 9x6).
    let oriented = |(a, b): (usize, usize)| {
        if (a >= b) == (cols >= rows) || cols == rows {
            (a, b)
        } else {
            (b, a)
        }
    };
    let detail = if rejected.0 > f64::NEG_INFINITY {
        let (gw, gh) = oriented(rejected.1);
        let kind = if rejected.2 { "complete grid" } else { "grid" };
        format!(
            " (a {kind} of {gw}x{gh} inner corners was found, but none of its {cols}x{rows} \
             windows has the board's outermost squares around it (best ring score {:.2}, needs \
             {RING_MIN_SCORE}): check the size, counting inner corners, squares minus one)",
            rejected.0
        )
    } else if complete.0 * complete.1 >= 9 {
        let (gw, gh) = oriented(complete);
        format!(" (a complete grid of {gw}x{gh} inner corners was found instead)")
    } else if largest.2 >= 9 {
        let (gw, gh) = oriented((largest.0, largest.1));
        format!(
            " (the largest corner grid found spans {gw}x{gh} with {} corners)",
            largest.2
        )
    } else if candidates_seen == 0 {
        " (no checkerboard-like corner at all in the image)".to_string()
    } else {
        format!(" ({candidates_seen} corner-like points, but no grid among them)")
    };
    Err(CalibError::NoBoard { cols, rows, detail })
}

/// Final sub-pixel refinement of every corner: the saddle-point fit on a small window (precise
/// also where edges are blurred and squares small, where the gradient method is noisy); when
/// it fails, the gradient-orthogonality iteration with a window up to half the distance to the
/// nearest grid neighbour, then the saddle fit again from there. No result may move the
/// corner by a quarter of the spacing or more (it would be another feature).
fn refine_all(
    base: &ImageF32,
    gx: &ImageF32,
    gy: &ImageF32,
    pts: &[[f64; 2]],
    size: BoardSize,
    params: &CheckerboardParams,
) -> Vec<[f64; 2]> {
    let (cols, rows) = (size.cols, size.rows);
    let mut out = pts.to_vec();
    for r in 0..rows {
        for c in 0..cols {
            let p = pts[r * cols + c];
            let mut spacing = f64::INFINITY;
            let nbrs = [
                (c > 0).then(|| pts[r * cols + c - 1]),
                (c + 1 < cols).then(|| pts[r * cols + c + 1]),
                (r > 0).then(|| pts[(r - 1) * cols + c]),
                (r + 1 < rows).then(|| pts[(r + 1) * cols + c]),
            ];
            for q in nbrs.into_iter().flatten() {
                spacing = spacing.min((q[0] - p[0]).hypot(q[1] - p[1]));
            }
            let dist = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
            let saddle_radius = (0.3 * spacing).clamp(2.0, params.saddle_radius_px);
            let trusted = |q: [f64; 2]| dist(q, p) < 0.25 * spacing;
            let saddle = subpix::refine_saddle(base, p, saddle_radius).filter(|&q| trusted(q));
            let best = saddle.unwrap_or_else(|| {
                let radius = (0.5 * spacing).clamp(2.0, params.max_refine_radius_px);
                let g = subpix::refine_corner(gx, gy, p, radius)
                    .filter(|&q| trusted(q))
                    .unwrap_or(p);
                subpix::refine_saddle(base, g, saddle_radius)
                    .filter(|&q| trusted(q))
                    .unwrap_or(g)
            });
            out[r * cols + c] = best;
        }
    }
    out
}

#[cfg(test)]
mod tests;
