//! Template matching, the paper's cross-check (Section 2.7): SSD (Eq. 14) and zero-mean
//! normalised cross-correlation (ZNCC), exhaustive over a search rectangle, with sub-pixel
//! peak fitting by a parabola along each axis.
//!
//! SSD is what the paper uses; it breaks as soon as the brightness changes. ZNCC is invariant to
//! a gain and an offset of the brightness, so it is the one the tracker uses for re-acquisition.
//! The sub-pixel fit is good to roughly 0.05–0.1 px on smooth textures: enough to check the LK
//! result and to re-acquire a target, not to measure with (that is what LK is for).

use super::image::ImageF32;

/// Similarity measure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Score {
    /// Sum of squared differences (lower is better), Eq. 14.
    Ssd,
    /// Zero-mean normalised cross-correlation (higher is better, -1..1).
    Zncc,
}

/// A match: where the template's top-left pixel lands in the image (sub-pixel), and its score
/// at the integer peak (ZNCC in -1..1, or SSD per pixel).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Match {
    pub x: f64,
    pub y: f64,
    pub score: f32,
}

/// Scores of every integer placement in a search rectangle; reusable across frames.
#[derive(Clone, Debug, Default)]
pub struct ScoreMap {
    /// Leftmost and topmost placement searched.
    pub x0: i64,
    pub y0: i64,
    /// Placements per row and rows.
    pub nx: usize,
    pub ny: usize,
    /// Row-major scores (higher is better: SSD is stored negated).
    pub scores: Vec<f32>,
}

/// Scores the template `tmpl` at every top-left placement `(x, y)` with `x0 <= x <= x1`,
/// `y0 <= y <= y1` that keeps it inside `img` (placements outside are skipped). `step`
/// subsamples the template's pixels (1 = all) for a faster, coarser score.
#[allow(clippy::too_many_arguments)]
pub fn score_map(
    img: &ImageF32,
    tmpl: &ImageF32,
    score: Score,
    x0: i64,
    y0: i64,
    x1: i64,
    y1: i64,
    step: usize,
    map: &mut ScoreMap,
) {
    let (tw, th) = (tmpl.width() as i64, tmpl.height() as i64);
    let x0 = x0.max(0);
    let y0 = y0.max(0);
    let x1 = x1.min(img.width() as i64 - tw);
    let y1 = y1.min(img.height() as i64 - th);
    map.scores.clear();
    if tw == 0 || th == 0 || x1 < x0 || y1 < y0 {
        map.nx = 0;
        map.ny = 0;
        return;
    }
    let step = step.max(1);
    map.x0 = x0;
    map.y0 = y0;
    map.nx = (x1 - x0 + 1) as usize;
    map.ny = (y1 - y0 + 1) as usize;
    // Template statistics over the sampled pixels, kept as (offset into a placement, value).
    let iw = img.width();
    let mut offs: Vec<usize> = Vec::new();
    let mut tz: Vec<f32> = Vec::new();
    for r in (0..th as usize).step_by(step) {
        for c in (0..tw as usize).step_by(step) {
            offs.push(r * iw + c);
            tz.push(tmpl.get(c, r));
        }
    }
    let n = tz.len() as f64;
    let tmean = (tz.iter().map(|&v| v as f64).sum::<f64>() / n) as f32;
    tz.iter_mut().for_each(|v| *v -= tmean);
    let tnorm = tz.iter().map(|&v| (v as f64).powi(2)).sum::<f64>().sqrt();
    let data = img.data();
    for y in y0..=y1 {
        for x in x0..=x1 {
            let base = y as usize * iw + x as usize;
            let s = match score {
                Score::Zncc => {
                    // Values are grey levels: f32 sums over a few thousand samples are exact
                    // to far better than the score's use needs.
                    let (mut s1, mut s2, mut st) = (0.0f32, 0.0f32, 0.0f32);
                    for (&o, &t) in offs.iter().zip(&tz) {
                        let v = data[base + o];
                        s1 += v;
                        s2 += v * v;
                        st += t * v;
                    }
                    let (s1, s2, st) = (s1 as f64, s2 as f64, st as f64);
                    let var = (s2 - s1 * s1 / n).max(0.0);
                    let den = var.sqrt() * tnorm;
                    if den < 1e-9 {
                        -1.0
                    } else {
                        (st / den) as f32
                    }
                }
                Score::Ssd => {
                    let mut ssd = 0.0f32;
                    for (&o, &t) in offs.iter().zip(&tz) {
                        let d = t + tmean - data[base + o];
                        ssd += d * d;
                    }
                    -(ssd as f64 / n) as f32
                }
            };
            map.scores.push(s);
        }
    }
}

impl ScoreMap {
    /// Score at placement `(ix, iy)` of the map.
    fn at(&self, ix: usize, iy: usize) -> f32 {
        self.scores[iy * self.nx + ix]
    }

    /// The best placement with its sub-pixel refinement; `None` for an empty map.
    pub fn best(&self) -> Option<Match> {
        let (i, _) = self
            .scores
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(&a.0)))?;
        Some(self.refine(i % self.nx, i / self.nx))
    }

    /// Up to `k` local maxima (3x3), best first, at least `min_sep` placements apart.
    pub fn peaks(&self, k: usize, min_sep: usize) -> Vec<Match> {
        let mut cands: Vec<(f32, usize, usize)> = Vec::new();
        for iy in 0..self.ny {
            for ix in 0..self.nx {
                let v = self.at(ix, iy);
                let mut is_max = true;
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (nx, ny) = (ix as i64 + dx, iy as i64 + dy);
                        if (dx, dy) == (0, 0)
                            || nx < 0
                            || ny < 0
                            || nx >= self.nx as i64
                            || ny >= self.ny as i64
                        {
                            continue;
                        }
                        let n = self.at(nx as usize, ny as usize);
                        if n > v || (n == v && (dy < 0 || (dy == 0 && dx < 0))) {
                            is_max = false;
                        }
                    }
                }
                if is_max {
                    cands.push((v, ix, iy));
                }
            }
        }
        cands.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut out: Vec<(usize, usize)> = Vec::new();
        for (_, ix, iy) in cands {
            if out.len() >= k {
                break;
            }
            let far = out
                .iter()
                .all(|&(ox, oy)| ox.abs_diff(ix).max(oy.abs_diff(iy)) >= min_sep);
            if far {
                out.push((ix, iy));
            }
        }
        out.into_iter()
            .map(|(ix, iy)| self.refine(ix, iy))
            .collect()
    }

    fn refine(&self, ix: usize, iy: usize) -> Match {
        let c = self.at(ix, iy) as f64;
        let fit = |m: Option<f32>, p: Option<f32>| match (m, p) {
            (Some(m), Some(p)) => {
                let (m, p) = (m as f64, p as f64);
                let den = m - 2.0 * c + p;
                if den < -1e-12 {
                    (0.5 * (m - p) / den).clamp(-0.5, 0.5)
                } else {
                    0.0
                }
            }
            _ => 0.0,
        };
        let get = |x: i64, y: i64| {
            (x >= 0 && y >= 0 && (x as usize) < self.nx && (y as usize) < self.ny)
                .then(|| self.at(x as usize, y as usize))
        };
        let (xi, yi) = (ix as i64, iy as i64);
        let dx = fit(get(xi - 1, yi), get(xi + 1, yi));
        let dy = fit(get(xi, yi - 1), get(xi, yi + 1));
        Match {
            x: (self.x0 + xi) as f64 + dx,
            y: (self.y0 + yi) as f64 + dy,
            score: c as f32,
        }
    }
}

/// Convenience: the best sub-pixel match of `tmpl` in `img` within the placement rectangle.
pub fn match_template(
    img: &ImageF32,
    tmpl: &ImageF32,
    score: Score,
    x0: i64,
    y0: i64,
    x1: i64,
    y1: i64,
) -> Option<Match> {
    let mut map = ScoreMap::default();
    score_map(img, tmpl, score, x0, y0, x1, y1, 1, &mut map);
    map.best().map(|mut m| {
        if score == Score::Ssd {
            m.score = -m.score;
        }
        m
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blobs(w: usize, h: usize, sx: f64, sy: f64) -> ImageF32 {
        let mut im = ImageF32::new(w, h);
        let centres = [(12.0, 14.0), (30.0, 22.0), (20.0, 35.0), (41.0, 40.0)];
        for y in 0..h {
            for x in 0..w {
                let mut v = 40.0;
                for (cx, cy) in centres {
                    let d2 = (x as f64 - cx - sx).powi(2) + (y as f64 - cy - sy).powi(2);
                    v += 150.0 * (-d2 / 18.0).exp();
                }
                im.set(x, y, v as f32);
            }
        }
        im
    }

    fn crop(im: &ImageF32, x: usize, y: usize, w: usize, h: usize) -> ImageF32 {
        let mut out = ImageF32::new(w, h);
        for r in 0..h {
            for c in 0..w {
                out.set(c, r, im.get(x + c, y + r));
            }
        }
        out
    }

    #[test]
    fn finds_an_integer_shift_exactly_with_both_scores() {
        let a = blobs(60, 60, 0.0, 0.0);
        let b = blobs(60, 60, 5.0, -3.0);
        let t = crop(&a, 8, 10, 36, 34);
        for s in [Score::Ssd, Score::Zncc] {
            let m = match_template(&b, &t, s, 0, 0, 30, 30).unwrap();
            assert!(
                (m.x - 13.0).abs() < 0.01 && (m.y - 7.0).abs() < 0.01,
                "{s:?} {m:?}"
            );
        }
    }

    #[test]
    fn sub_pixel_fit_is_close_and_zncc_ignores_gain() {
        let a = blobs(60, 60, 0.0, 0.0);
        let mut b = blobs(60, 60, 2.4, 1.7);
        b.data_mut().iter_mut().for_each(|v| *v = *v * 0.6 + 20.0);
        let t = crop(&a, 8, 10, 36, 34);
        let m = match_template(&b, &t, Score::Zncc, 0, 0, 20, 20).unwrap();
        assert!(
            (m.x - 10.4).abs() < 0.15 && (m.y - 11.7).abs() < 0.15,
            "{m:?}"
        );
        assert!(m.score > 0.99);
    }

    #[test]
    fn empty_or_outside_search_gives_none() {
        let a = blobs(20, 20, 0.0, 0.0);
        let t = crop(&a, 0, 0, 10, 10);
        assert!(match_template(&a, &t, Score::Zncc, 15, 15, 20, 20).is_none());
    }

    #[test]
    fn peaks_are_separated() {
        let a = blobs(60, 60, 0.0, 0.0);
        let t = crop(&a, 5, 7, 14, 14);
        let mut map = ScoreMap::default();
        score_map(&a, &t, Score::Zncc, 0, 0, 46, 46, 1, &mut map);
        let p = map.peaks(3, 4);
        assert!(!p.is_empty());
        assert!((p[0].x - 5.0).abs() < 0.01 && (p[0].y - 7.0).abs() < 0.01);
        for w in p.windows(2) {
            assert!(w[0].score >= w[1].score);
        }
    }
}
