//! Picking the board out of a grid larger than asked for.
//!
//! Growth can run past the board: the corners where its outer squares meet the white margin and
//! the frame beyond also look like X-junctions at coarse smoothing, and a checkerboard pattern
//! in the background can join. Every fully populated `COLSxROWS` window of the grown grid is
//! then a candidate, and the board is the one whose ring of squares just outside it alternates
//! dark/light like its inside: a real board's outermost squares do, while a window that takes in
//! a spurious row has plain margin (all light, or all dark) beyond that row.

use super::grid::GrownGrid;
use super::response::sample;
use crate::track::ImageF32;

/// A window whose second ring out scores this on any side lies inside a larger board.
const OUTER_RING_MAX: f64 = 0.5;

/// Every fully populated window of `cols` x `rows` nodes (either way round) of `grid`.
pub(crate) fn windows(grid: &GrownGrid, cols: usize, rows: usize) -> Vec<GrownGrid> {
    let Some(b) = grid.bounds() else {
        return Vec::new();
    };
    let mut out = Vec::new();
    let shapes = if cols == rows {
        vec![(cols, rows)]
    } else {
        vec![(cols, rows), (rows, cols)]
    };
    for (w, h) in shapes {
        let (w, h) = (w as i32, h as i32);
        for i0 in b.0..=(b.2 - w + 1) {
            for j0 in b.1..=(b.3 - h + 1) {
                let mut sub = GrownGrid::default();
                let mut full = true;
                'fill: for j in j0..j0 + h {
                    for i in i0..i0 + w {
                        match grid.nodes.get(&(i, j)) {
                            Some(&p) => {
                                sub.nodes.insert((i, j), p);
                            }
                            None => {
                                full = false;
                                break 'fill;
                            }
                        }
                    }
                }
                if full {
                    out.push(sub);
                }
            }
        }
    }
    out
}

/// How well the squares just outside a complete window continue its checker pattern: each
/// ring square's grey level relative to the inside's mid level, signed by the colour the
/// pattern predicts and divided by the inside's half contrast, averaged along each side of the
/// window (squares outside the image left out), and the smallest of the four sides. About 1
/// for the board (its outermost squares), about 0 when a side borders plain margin. `None` when the window has no inner square or the
/// inside has no contrast.
pub(crate) fn ring_score(smooth: &ImageF32, win: &GrownGrid) -> Option<f64> {
    let b = win.bounds()?;
    let at = |i: i32, j: i32| win.nodes.get(&(i, j)).copied();
    // The centre of cell (i, j) (the square whose top-left node is (i, j)), extrapolating by one
    // step where the cell lies outside the window.
    let node = |i: i32, j: i32| -> Option<[f64; 2]> {
        let (ci, cj) = (i.clamp(b.0, b.2), j.clamp(b.1, b.3));
        let p = at(ci, cj)?;
        let (di, dj) = (i - ci, j - cj);
        let step_i = if di != 0 {
            let q = at(ci - di.signum(), cj)?;
            [
                (p[0] - q[0]) * di.abs() as f64,
                (p[1] - q[1]) * di.abs() as f64,
            ]
        } else {
            [0.0, 0.0]
        };
        let step_j = if dj != 0 {
            let q = at(ci, cj - dj.signum())?;
            [
                (p[0] - q[0]) * dj.abs() as f64,
                (p[1] - q[1]) * dj.abs() as f64,
            ]
        } else {
            [0.0, 0.0]
        };
        Some([p[0] + step_i[0] + step_j[0], p[1] + step_i[1] + step_j[1]])
    };
    let cell = |i: i32, j: i32| -> Option<[f64; 2]> {
        let (a, c, d, e) = (
            node(i, j)?,
            node(i + 1, j)?,
            node(i, j + 1)?,
            node(i + 1, j + 1)?,
        );
        Some([
            0.25 * (a[0] + c[0] + d[0] + e[0]),
            0.25 * (a[1] + c[1] + d[1] + e[1]),
        ])
    };
    let level = |p: [f64; 2]| sample(smooth, p[0], p[1]);
    let parity = |i: i32, j: i32| {
        if (i + j).rem_euclid(2) == 0 {
            1.0
        } else {
            -1.0
        }
    };
    let mut inside = Vec::new();
    for j in b.1..b.3 {
        for i in b.0..b.2 {
            inside.push((parity(i, j), level(cell(i, j)?)));
        }
    }
    if inside.is_empty() {
        return None;
    }
    let mid = inside.iter().map(|v| v.1).sum::<f64>() / inside.len() as f64;
    let sign_sum: f64 = inside.iter().map(|(s, v)| s * (v - mid)).sum();
    let half_contrast = sign_sum.abs() / inside.len() as f64;
    if half_contrast.partial_cmp(&1.0) != Some(std::cmp::Ordering::Greater) {
        return None;
    }
    let colour = sign_sum.signum();
    let (w, h) = (smooth.width() as f64, smooth.height() as f64);
    // One side at a time: its ring squares' mean score (a single square can be spoilt by a
    // reflection or by extrapolating through strong distortion; a side of plain margin scores
    // about 0, as half its squares are predicted dark and half light).
    let side_scores = |d: i32| -> Vec<f64> {
        let sides: [Vec<(i32, i32)>; 4] = [
            (b.0..b.2).map(|i| (i, b.1 - d)).collect(),
            (b.0..b.2).map(|i| (i, b.3 + d - 1)).collect(),
            (b.1..b.3).map(|j| (b.0 - d, j)).collect(),
            (b.1..b.3).map(|j| (b.2 + d - 1, j)).collect(),
        ];
        let mut out = Vec::new();
        for side in &sides {
            let scores: Vec<f64> = side
                .iter()
                .filter_map(|&(i, j)| cell(i, j).map(|p| (i, j, p)))
                .filter(|(_, _, p)| {
                    p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= w - 1.0 && p[1] <= h - 1.0
                })
                .map(|(i, j, p)| colour * parity(i, j) * (level(p) - mid) / half_contrast)
                .collect();
            if scores.len() >= 2 {
                out.push(scores.iter().sum::<f64>() / scores.len() as f64);
            }
        }
        out
    };
    let worst = side_scores(1).into_iter().fold(f64::INFINITY, f64::min);
    // The board's own outermost squares alternate, and so do those of a larger board around
    // the window: one more ring out tells them apart (margin for the board, squares for a
    // window inside a larger one). A window with any side continuing as squares is refused.
    let beyond = side_scores(2).into_iter().fold(f64::NEG_INFINITY, f64::max);
    if beyond >= OUTER_RING_MAX {
        return Some(-beyond);
    }
    worst.is_finite().then_some(worst)
}
