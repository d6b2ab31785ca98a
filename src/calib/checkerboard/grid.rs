//! Ordering corner candidates into a grid by growing from a seed: each new node is predicted
//! from its neighbours (linear extrapolation along a row or column, with the spacing ratio of
//! the two previous steps, so mild perspective is followed) and taken when a candidate lies
//! within 30 % of a step of the prediction. Where no candidate is found, a caller-supplied
//! rescue (sub-pixel refinement plus the X-junction test at the prediction) may supply one.
//!
//! Every link between neighbours must also look like a board edge: the grey levels either side
//! of the segment's midpoint differ by at least 30 % of the seed's edge contrast, with the sign
//! alternating as the squares do. That keeps the growth on the board: texture or noise next to
//! it rarely passes a chain of such tests.

use std::collections::{BTreeMap, BTreeSet, HashMap};

/// Smallest grid step accepted, px (smaller steps are noise clusters, not a board).
const MIN_STEP_PX: f64 = 5.0;
/// A candidate must lie within this fraction of a step of the predicted position.
const MATCH_FRACTION: f64 = 0.3;
/// The four grid directions.
const DIRS: [(i32, i32); 4] = [(1, 0), (-1, 0), (0, 1), (0, -1)];

/// Corner candidates with a bucket index for radius queries.
pub(crate) struct Candidates {
    /// Positions, px.
    pub pts: Vec<[f64; 2]>,
    cell_px: f64,
    buckets: HashMap<(i64, i64), Vec<usize>>,
}

impl Candidates {
    pub(crate) fn new(cell_px: f64) -> Self {
        Self {
            pts: Vec::new(),
            cell_px: cell_px.max(1.0),
            buckets: HashMap::new(),
        }
    }

    fn cell(&self, p: [f64; 2]) -> (i64, i64) {
        (
            (p[0] / self.cell_px).floor() as i64,
            (p[1] / self.cell_px).floor() as i64,
        )
    }

    pub(crate) fn push(&mut self, p: [f64; 2]) -> usize {
        let i = self.pts.len();
        self.pts.push(p);
        let c = self.cell(p);
        self.buckets.entry(c).or_default().push(i);
        i
    }

    /// The candidate nearest to `p` within `radius_px`.
    pub(crate) fn nearest(&self, p: [f64; 2], radius_px: f64) -> Option<usize> {
        let (c0, c1) = self.cell([p[0] - radius_px, p[1] - radius_px]);
        let (d0, d1) = self.cell([p[0] + radius_px, p[1] + radius_px]);
        let mut best: Option<(f64, usize)> = None;
        for cx in c0..=d0 {
            for cy in c1..=d1 {
                for &i in self
                    .buckets
                    .get(&(cx, cy))
                    .map(Vec::as_slice)
                    .unwrap_or(&[])
                {
                    let q = self.pts[i];
                    let d = (q[0] - p[0]).hypot(q[1] - p[1]);
                    if d <= radius_px && best.is_none_or(|b| d < b.0) {
                        best = Some((d, i));
                    }
                }
            }
        }
        best.map(|b| b.1)
    }

    /// Two neighbours of `seed` spanning a grid cell: the nearest candidate, then the nearest
    /// one at 50°..130° from it with a distance ratio within 0.6..1.67.
    fn seed_basis(&self, seed: usize) -> Option<(usize, usize)> {
        let p = self.pts[seed];
        let mut near: Vec<(f64, usize)> = self
            .pts
            .iter()
            .enumerate()
            .filter(|&(i, _)| i != seed)
            .map(|(i, q)| ((q[0] - p[0]).hypot(q[1] - p[1]), i))
            .filter(|&(d, _)| d >= MIN_STEP_PX)
            .collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0));
        near.truncate(12);
        let &(d1, n1) = near.first()?;
        let a = sub(self.pts[n1], p);
        for &(d2, n2) in &near[1..] {
            let b = sub(self.pts[n2], p);
            let cos = (a[0] * b[0] + a[1] * b[1]) / (d1 * d2);
            let ratio = d2 / d1;
            if cos.abs() < 50f64.to_radians().cos() && (0.6..=1.67).contains(&ratio) {
                return Some((n1, n2));
            }
        }
        None
    }
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn norm(a: [f64; 2]) -> f64 {
    a[0].hypot(a[1])
}

/// A grown grid: integer grid coordinates -> corner position, px.
#[derive(Debug, Clone, Default)]
pub(crate) struct GrownGrid {
    pub nodes: BTreeMap<(i32, i32), [f64; 2]>,
}

impl GrownGrid {
    /// `(min i, min j, max i, max j)` of the nodes; `None` when empty.
    pub(crate) fn bounds(&self) -> Option<(i32, i32, i32, i32)> {
        (!self.nodes.is_empty()).then(|| self.bbox())
    }

    fn bbox(&self) -> (i32, i32, i32, i32) {
        let mut b = (i32::MAX, i32::MAX, i32::MIN, i32::MIN);
        for &(i, j) in self.nodes.keys() {
            b = (b.0.min(i), b.1.min(j), b.2.max(i), b.3.max(j));
        }
        b
    }

    /// Width and height of the bounding box, in nodes.
    pub(crate) fn dims(&self) -> (usize, usize) {
        if self.nodes.is_empty() {
            return (0, 0);
        }
        let b = self.bbox();
        ((b.2 - b.0 + 1) as usize, (b.3 - b.1 + 1) as usize)
    }

    /// True when every node of the bounding box is present.
    pub(crate) fn is_complete(&self) -> bool {
        let (w, h) = self.dims();
        w * h == self.nodes.len()
    }

    /// Predicted position of `key + dir` and the local step length, px.
    fn predict(&self, key: (i32, i32), dir: (i32, i32)) -> Option<([f64; 2], f64)> {
        let at = |k: (i32, i32)| self.nodes.get(&k).copied();
        let p = at(key)?;
        let back1 = (key.0 - dir.0, key.1 - dir.1);
        if let Some(q) = at(back1) {
            let mut v = sub(p, q);
            let back2 = (back1.0 - dir.0, back1.1 - dir.1);
            if let Some(r) = at(back2) {
                let ratio = (norm(v) / norm(sub(q, r)).max(1e-9)).clamp(0.8, 1.25);
                v = [v[0] * ratio, v[1] * ratio];
            }
            return Some(([p[0] + v[0], p[1] + v[1]], norm(v)));
        }
        for perp in [(dir.1, dir.0), (-dir.1, -dir.0)] {
            let k = (key.0 + perp.0, key.1 + perp.1);
            let ahead = (k.0 + dir.0, k.1 + dir.1);
            let behind = (k.0 - dir.0, k.1 - dir.1);
            let v = match (at(k), at(ahead), at(behind)) {
                (Some(a), Some(b), _) => sub(b, a),
                (Some(a), None, Some(b)) => sub(a, b),
                _ => continue,
            };
            return Some(([p[0] + v[0], p[1] + v[1]], norm(v)));
        }
        None
    }
}

/// Fraction of the seed's edge contrast every link must reach.
const EDGE_FRACTION: f64 = 0.3;

/// The expected sign pattern and strength of board edges, learnt at the seed.
struct EdgeModel {
    sign_h: f64,
    sign_v: f64,
    threshold: f64,
}

impl EdgeModel {
    /// True when the link from node `lo` to node `lo + (1, 0)` (or `+ (0, 1)`) with corners
    /// `a` and `b` looks like a board edge.
    fn accepts(
        &self,
        edge: EdgeFn<'_>,
        lo: (i32, i32),
        horizontal: bool,
        a: [f64; 2],
        b: [f64; 2],
    ) -> bool {
        let parity = if (lo.0 + lo.1).rem_euclid(2) == 0 {
            1.0
        } else {
            -1.0
        };
        let sign = if horizontal { self.sign_h } else { self.sign_v };
        edge(a, b) * sign * parity >= self.threshold
    }

    /// True when every link between `target` (at `q`) and its present neighbours passes.
    fn links_ok(
        &self,
        edge: EdgeFn<'_>,
        grid: &GrownGrid,
        target: (i32, i32),
        q: [f64; 2],
    ) -> bool {
        DIRS.iter().all(|&(di, dj)| {
            let nb = (target.0 + di, target.1 + dj);
            let Some(&p) = grid.nodes.get(&nb) else {
                return true;
            };
            let horizontal = dj == 0;
            if di + dj > 0 {
                self.accepts(edge, target, horizontal, q, p)
            } else {
                self.accepts(edge, nb, horizontal, p, q)
            }
        })
    }
}

/// Signed grey-level difference across the segment `a -> b` at its midpoint: the level a
/// quarter of the segment length to its right (image coordinates) minus the level to its left.
pub(crate) type EdgeFn<'a> = &'a dyn Fn([f64; 2], [f64; 2]) -> f64;

/// Grows a grid from candidate `seed`. `rescue(predicted, step_px)` may return a corner where
/// no candidate was found; `edge` measures links; `min_edge_contrast` is the least edge
/// contrast at the seed, grey levels. Stops at `max_nodes`.
pub(crate) fn grow(
    cands: &mut Candidates,
    seed: usize,
    rescue: &mut dyn FnMut([f64; 2], f64) -> Option<[f64; 2]>,
    edge: EdgeFn<'_>,
    min_edge_contrast: f64,
    max_nodes: usize,
) -> Option<(GrownGrid, Vec<usize>)> {
    let (n1, n2) = cands.seed_basis(seed)?;
    let mut grid = GrownGrid::default();
    let mut owner: BTreeMap<usize, (i32, i32)> = BTreeMap::new();
    for (idx, key) in [(seed, (0, 0)), (n1, (1, 0)), (n2, (0, 1))] {
        grid.nodes.insert(key, cands.pts[idx]);
        owner.insert(idx, key);
    }
    let (p0, p1, p2) = (cands.pts[seed], cands.pts[n1], cands.pts[n2]);
    let (eh, ev) = (edge(p0, p1), edge(p0, p2));
    let strength = 0.5 * (eh.abs() + ev.abs());
    if !(strength.is_finite() && eh.abs().min(ev.abs()) >= min_edge_contrast) {
        return None;
    }
    let model = EdgeModel {
        sign_h: eh.signum(),
        sign_v: ev.signum(),
        threshold: (EDGE_FRACTION * strength).max(min_edge_contrast),
    };
    let mut rescued_at: BTreeSet<(i32, i32)> = BTreeSet::new();
    let mut changed = true;
    while changed && grid.nodes.len() < max_nodes {
        changed = false;
        let keys: Vec<(i32, i32)> = grid.nodes.keys().copied().collect();
        for key in keys {
            for dir in DIRS {
                let target = (key.0 + dir.0, key.1 + dir.1);
                if grid.nodes.contains_key(&target) {
                    continue;
                }
                let Some((pred, step)) = grid.predict(key, dir) else {
                    continue;
                };
                if step < MIN_STEP_PX {
                    continue;
                }
                let radius = MATCH_FRACTION * step;
                let idx = match cands.nearest(pred, radius) {
                    Some(i) if owner.contains_key(&i) => continue,
                    Some(i) => i,
                    None => {
                        if !rescued_at.insert(target) {
                            continue;
                        }
                        let Some(q) = rescue(pred, step) else {
                            continue;
                        };
                        if norm(sub(q, pred)) > radius {
                            continue;
                        }
                        if let Some(i) = cands.nearest(q, radius) {
                            if owner.contains_key(&i) {
                                continue;
                            }
                        }
                        if !model.links_ok(edge, &grid, target, q) {
                            continue;
                        }
                        cands.push(q)
                    }
                };
                if !model.links_ok(edge, &grid, target, cands.pts[idx]) {
                    continue;
                }
                grid.nodes.insert(target, cands.pts[idx]);
                owner.insert(idx, target);
                changed = true;
                if grid.nodes.len() >= max_nodes {
                    break;
                }
            }
        }
    }
    Some((grid, owner.keys().copied().collect()))
}

/// The corners of a complete grid as `cols` x `rows`, row-major (index `row * cols + col`).
/// Of the readings with those dimensions, the one that is right-handed in image coordinates
/// (columns to the right of rows when y points down) and least rotated from the image axes
/// is chosen: a checkerboard has no marked origin, so this is a convention.
pub(crate) fn order(grid: &GrownGrid, cols: usize, rows: usize) -> Option<Vec<[f64; 2]>> {
    if !grid.is_complete() {
        return None;
    }
    let (w, h) = grid.dims();
    let b = grid.bbox();
    let at = |i: usize, j: usize| grid.nodes.get(&(b.0 + i as i32, b.1 + j as i32)).copied();
    let mut best: Option<(f64, Vec<[f64; 2]>)> = None;
    for t in 0..8u8 {
        let (swap, flip_i, flip_j) = (t & 1 != 0, t & 2 != 0, t & 4 != 0);
        let (nw, nh) = if swap { (h, w) } else { (w, h) };
        if (nw, nh) != (cols, rows) {
            continue;
        }
        let mut pts = Vec::with_capacity(cols * rows);
        for r in 0..rows {
            for c in 0..cols {
                let (mut x, mut y) = if swap { (r, c) } else { (c, r) };
                if flip_i {
                    x = w - 1 - x;
                }
                if flip_j {
                    y = h - 1 - y;
                }
                pts.push(at(x, y)?);
            }
        }
        let mut ex = [0.0, 0.0];
        let mut ey = [0.0, 0.0];
        for r in 0..rows {
            let d = sub(pts[r * cols + cols - 1], pts[r * cols]);
            ex = [ex[0] + d[0], ex[1] + d[1]];
        }
        for c in 0..cols {
            let d = sub(pts[(rows - 1) * cols + c], pts[c]);
            ey = [ey[0] + d[0], ey[1] + d[1]];
        }
        let cross = ex[0] * ey[1] - ex[1] * ey[0];
        if cross <= 0.0 {
            continue;
        }
        let score = ex[0] / norm(ex) + ey[1] / norm(ey);
        if best.as_ref().is_none_or(|bst| score > bst.0 + 1e-12) {
            best = Some((score, pts));
        }
    }
    best.map(|b| b.1)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests may panic on failure
    use super::*;

    /// The grey level of the checkerboard behind `lattice(.., angle_deg)`.
    fn board_level(p: [f64; 2], angle_deg: f64) -> f64 {
        let a = angle_deg.to_radians();
        let (dx, dy) = (p[0] - 200.0, p[1] - 150.0);
        let u = (dx * a.cos() + dy * a.sin()) / 20.0;
        let v = (-dx * a.sin() + dy * a.cos()) / 20.0;
        if (u.floor() as i64 + v.floor() as i64).rem_euclid(2) == 0 {
            40.0
        } else {
            200.0
        }
    }

    fn edge_of(angle_deg: f64) -> impl Fn([f64; 2], [f64; 2]) -> f64 {
        move |a, b| {
            let d = sub(b, a);
            let m = [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])];
            let n = [-0.25 * d[1], 0.25 * d[0]];
            board_level([m[0] + n[0], m[1] + n[1]], angle_deg)
                - board_level([m[0] - n[0], m[1] - n[1]], angle_deg)
        }
    }

    fn lattice(cols: i32, rows: i32, angle_deg: f64) -> Vec<[f64; 2]> {
        let a = angle_deg.to_radians();
        let mut v = Vec::new();
        for j in 0..rows {
            for i in 0..cols {
                let (x, y) = (i as f64 * 20.0, j as f64 * 20.0);
                v.push([
                    200.0 + x * a.cos() - y * a.sin(),
                    150.0 + x * a.sin() + y * a.cos(),
                ]);
            }
        }
        v
    }

    #[test]
    fn grows_and_orders_a_rotated_lattice_with_clutter() {
        let mut c = Candidates::new(16.0);
        for p in lattice(9, 6, 40.0) {
            c.push(p);
        }
        c.push([20.0, 20.0]);
        c.push([211.0, 161.0]); // between two corners: never matched
        let seed = 20;
        let edge = edge_of(40.0);
        let (grid, _) = grow(&mut c, seed, &mut |_, _| None, &edge, 4.0, 500).unwrap();
        assert_eq!(grid.dims(), (9, 6));
        assert!(grid.is_complete());
        let pts = order(&grid, 9, 6).unwrap();
        let truth = lattice(9, 6, 40.0);
        for (p, t) in pts.iter().zip(&truth) {
            assert!(norm(sub(*p, *t)) < 1e-9, "{p:?} vs {t:?}");
        }
        assert!(order(&grid, 6, 9).is_some());
        assert!(order(&grid, 7, 5).is_none());
    }

    #[test]
    fn a_missing_corner_is_rescued() {
        let mut c = Candidates::new(16.0);
        let truth = lattice(7, 5, 17.0);
        for (k, p) in truth.iter().enumerate() {
            if k != 10 {
                c.push(*p);
            }
        }
        let hole = truth[10];
        let mut rescue = |p: [f64; 2], _| (norm(sub(p, hole)) < 3.0).then_some(hole);
        let edge = edge_of(17.0);
        let (grid, _) = grow(&mut c, 0, &mut rescue, &edge, 4.0, 500).unwrap();
        assert_eq!(grid.dims(), (7, 5));
        assert!(grid.is_complete());
    }

    #[test]
    fn links_that_are_not_board_edges_stop_the_growth() {
        let mut c = Candidates::new(16.0);
        for p in lattice(9, 6, 0.0) {
            c.push(p);
        }
        // A flat image: no link is an edge, so not even the seed cell is accepted.
        assert!(grow(&mut c, 20, &mut |_, _| None, &|_, _| 0.0, 4.0, 500).is_none());
        // A plain half-plane edge passes the seed's two links only when both cross it.
        let half = |a: [f64; 2], b: [f64; 2]| {
            let lvl = |p: [f64; 2]| if p[0] < 250.0 { 40.0 } else { 200.0 };
            let d = sub(b, a);
            let m = [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])];
            lvl([m[0] - 0.25 * d[1], m[1] + 0.25 * d[0]])
                - lvl([m[0] + 0.25 * d[1], m[1] - 0.25 * d[0]])
        };
        assert!(grow(&mut c, 20, &mut |_, _| None, &half, 4.0, 500).is_none());
    }
}
