//! Template matching, the paper's cross-check (Section 2.7): SSD (Eq. 14) and zero-mean
//! normalised cross-correlation (ZNCC), exhaustive over a search rectangle, with sub-pixel
//! peak fitting by a parabola along each axis.
//!
//! SSD is what the paper uses; it breaks as soon as the brightness changes. ZNCC is invariant to
//! a gain and an offset of the brightness, so it is the one the tracker uses for re-acquisition.
//! The sub-pixel fit is good to roughly 0.05–0.1 px on smooth textures: enough to check the LK
//! result and to re-acquire a target, not to measure with (that is what LK is for).

use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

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

/// Scores of every integer placement in a search rectangle; reusable across frames (it keeps
/// the FFT plans and buffers of the last size it computed).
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
    fft: FftScratch,
}

/// How [`score_map_with`] computes the scores. Both give the same scores to float rounding
/// (about 1e-5 in ZNCC); they differ only in cost.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Algorithm {
    /// The cheaper of the two for this template and search (what [`score_map`] does).
    Auto,
    /// Template sample by template sample at each placement: cost placements x samples.
    Direct,
    /// Cross-correlation by FFT of the searched area, local sums by strided prefix sums: cost
    /// about area x log(area), whatever the number of placements.
    Fft,
}

/// What [`Algorithm::Auto`] means process-wide: 0 = the cost model, 1 = always direct, 2 =
/// always FFT. Only benchmarks change it (to time target setup with the old direct search).
static AUTO_OVERRIDE: AtomicU8 = AtomicU8::new(0);

/// Makes every [`Algorithm::Auto`] search in this process use `algorithm` instead of the cost
/// model (`Algorithm::Auto` restores the cost model). For benchmarks that compare the old
/// direct alias search with the FFT one through the public setup path (`Tracker::new`); the
/// tracker never calls it.
pub fn force_auto_algorithm(algorithm: Algorithm) {
    let v = match algorithm {
        Algorithm::Auto => 0,
        Algorithm::Direct => 1,
        Algorithm::Fft => 2,
    };
    AUTO_OVERRIDE.store(v, Ordering::Relaxed);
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
    score_map_with(Algorithm::Auto, img, tmpl, score, x0, y0, x1, y1, step, map);
}

/// [`score_map`] with the algorithm chosen by the caller (tests and benchmarks compare them).
#[allow(clippy::too_many_arguments)]
pub fn score_map_with(
    algorithm: Algorithm,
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
    let use_fft = match algorithm {
        Algorithm::Direct => false,
        Algorithm::Fft => true,
        Algorithm::Auto => match AUTO_OVERRIDE.load(Ordering::Relaxed) {
            1 => false,
            2 => true,
            _ => fft_is_cheaper(map.nx, map.ny, tw as usize, th as usize, step),
        },
    };
    if use_fft {
        score_fft(img, tmpl, score, step, map);
    } else {
        score_direct(img, tmpl, score, step, map);
    }
}

/// Cost model of the two algorithms, in rough nanoseconds on one core: the direct sum does
/// three multiply-adds per template sample and placement; the FFT path does a forward and a
/// (partial) inverse 2-D transform of the padded area plus a few passes over it. Only the
/// ratio matters, and a factor of two either way costs little near the crossover.
fn fft_is_cheaper(nx: usize, ny: usize, tw: usize, th: usize, step: usize) -> bool {
    let samples = tw.div_ceil(step) * th.div_ceil(step);
    let direct = (nx * ny) as f64 * samples as f64;
    let (fw, fh) = (fft_len(nx + tw - 1, 1), fft_len(ny + th - 1, 1));
    let area = (fw * fh) as f64;
    let fft = area * (1.5 * area.log2() + 20.0);
    direct > fft
}

/// Smallest `n >= min_len` (at least 1) that is a multiple of `multiple` and has no prime
/// factor above 5: a fast FFT size. Shared by every FFT in the crate (template scores, the
/// synthetic scenes' Fourier shifts).
pub fn fft_len(min_len: usize, multiple: usize) -> usize {
    let m = multiple.max(1);
    let mut n = min_len.div_ceil(m).max(1) * m;
    loop {
        let mut r = n;
        for p in [2, 3, 5] {
            while r % p == 0 {
                r /= p;
            }
        }
        if r == 1 {
            return n;
        }
        n += m;
    }
}

/// The reference algorithm: every sampled template pixel at every placement.
fn score_direct(img: &ImageF32, tmpl: &ImageF32, score: Score, step: usize, map: &mut ScoreMap) {
    let (tw, th) = (tmpl.width(), tmpl.height());
    // Template statistics over the sampled pixels, kept as (offset into a placement, value).
    let iw = img.width();
    let mut offs: Vec<usize> = Vec::new();
    let mut tz: Vec<f32> = Vec::new();
    for r in (0..th).step_by(step) {
        for c in (0..tw).step_by(step) {
            offs.push(r * iw + c);
            tz.push(tmpl.get(c, r));
        }
    }
    let n = tz.len() as f64;
    let tmean = (tz.iter().map(|&v| v as f64).sum::<f64>() / n) as f32;
    tz.iter_mut().for_each(|v| *v -= tmean);
    let tnorm = tz.iter().map(|&v| (v as f64).powi(2)).sum::<f64>().sqrt();
    let data = img.data();
    let (x0, y0) = (map.x0 as usize, map.y0 as usize);
    for y in y0..y0 + map.ny {
        for x in x0..x0 + map.nx {
            let base = y * iw + x;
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

/// FFT plans and buffers of [`score_fft`], kept in the [`ScoreMap`] so that a map reused at
/// the same size plans and allocates nothing.
#[derive(Default)]
struct FftScratch {
    /// (width, height) of the transform the plans are for.
    size: (usize, usize),
    plans: Option<FftPlans>,
    a: Vec<Complex<f64>>,
    b: Vec<Complex<f64>>,
    work: Vec<Complex<f64>>,
    /// Mean-free searched area, its square, and the local sums of both.
    area: Vec<f64>,
    area2: Vec<f64>,
    rows: Vec<f64>,
    sum1: Vec<f64>,
    sum2: Vec<f64>,
}

struct FftPlans {
    row_fwd: Arc<dyn Fft<f64>>,
    row_inv: Arc<dyn Fft<f64>>,
    col_fwd: Arc<dyn Fft<f64>>,
    col_inv: Arc<dyn Fft<f64>>,
}

impl Clone for FftScratch {
    /// Plans and buffers are a cache: a clone starts empty.
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl std::fmt::Debug for FftScratch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FftScratch")
            .field("size", &self.size)
            .finish_non_exhaustive()
    }
}

impl FftScratch {
    fn plan(&mut self, fw: usize, fh: usize) -> &FftPlans {
        if self.size != (fw, fh) {
            self.plans = None;
            self.size = (fw, fh);
        }
        self.plans.get_or_insert_with(|| {
            let mut planner = FftPlanner::<f64>::new();
            FftPlans {
                row_fwd: planner.plan_fft_forward(fw),
                row_inv: planner.plan_fft_inverse(fw),
                col_fwd: planner.plan_fft_forward(fh),
                col_inv: planner.plan_fft_inverse(fh),
            }
        })
    }
}

/// The FFT algorithm. With the searched area `J` (mean removed, which changes no score) and
/// the mean-free sampled template `T` (zero between samples):
/// `st(x, y) = sum T(c, r) J(x + c, y + r)` is one circular cross-correlation, exact for every
/// placement because the transform is at least as large as the area (nothing wraps). The
/// sums of `J` and `J^2` over the sampled lattice under each placement come from prefix sums
/// with the lattice's stride. Everything is f64: the scores agree with the direct f32 sums to
/// the latter's rounding.
fn score_fft(img: &ImageF32, tmpl: &ImageF32, score: Score, step: usize, map: &mut ScoreMap) {
    let (tw, th) = (tmpl.width(), tmpl.height());
    let (nx, ny) = (map.nx, map.ny);
    let (aw, ah) = (nx + tw - 1, ny + th - 1);
    let (fw, fh) = (fft_len(aw, 1), fft_len(ah, 1));
    let (x0, y0) = (map.x0 as usize, map.y0 as usize);
    let (kc, kr) = (tw.div_ceil(step), th.div_ceil(step));
    let n = (kc * kr) as f64;

    // Template statistics over the sampled pixels, in f64.
    let mut tsum = 0.0f64;
    for r in (0..th).step_by(step) {
        for c in (0..tw).step_by(step) {
            tsum += tmpl.get(c, r) as f64;
        }
    }
    let tmean = tsum / n;
    let mut tnorm2 = 0.0f64;
    for r in (0..th).step_by(step) {
        for c in (0..tw).step_by(step) {
            tnorm2 += (tmpl.get(c, r) as f64 - tmean).powi(2);
        }
    }
    let tnorm = tnorm2.sqrt();

    let fs = &mut map.fft;
    // The searched area, mean removed.
    let iw = img.width();
    let data = img.data();
    let mut asum = 0.0f64;
    for y in 0..ah {
        let row = &data[(y0 + y) * iw + x0..(y0 + y) * iw + x0 + aw];
        asum += row.iter().map(|&v| v as f64).sum::<f64>();
    }
    let amean = asum / (aw * ah) as f64;
    fs.area.clear();
    fs.area2.clear();
    for y in 0..ah {
        let row = &data[(y0 + y) * iw + x0..(y0 + y) * iw + x0 + aw];
        for &v in row {
            let j = v as f64 - amean;
            fs.area.push(j);
            fs.area2.push(j * j);
        }
    }
    strided_box_sums(
        &fs.area,
        aw,
        ah,
        step,
        (kc, kr),
        (nx, ny),
        &mut fs.rows,
        &mut fs.sum1,
    );
    strided_box_sums(
        &fs.area2,
        aw,
        ah,
        step,
        (kc, kr),
        (nx, ny),
        &mut fs.rows,
        &mut fs.sum2,
    );

    // One complex transform carries both real signals: area + i * template.
    let plans = fs.plan(fw, fh);
    let (row_fwd, row_inv, col_fwd, col_inv) = (
        plans.row_fwd.clone(),
        plans.row_inv.clone(),
        plans.col_fwd.clone(),
        plans.col_inv.clone(),
    );
    let len = fw * fh;
    fs.a.clear();
    fs.a.resize(len, Complex::new(0.0, 0.0));
    for y in 0..ah {
        for x in 0..aw {
            fs.a[y * fw + x].re = fs.area[y * aw + x];
        }
    }
    for r in (0..th).step_by(step) {
        for c in (0..tw).step_by(step) {
            fs.a[r * fw + c].im = tmpl.get(c, r) as f64 - tmean;
        }
    }
    let scratch_len = [&row_fwd, &row_inv, &col_fwd, &col_inv]
        .iter()
        .map(|p| p.get_inplace_scratch_len())
        .max()
        .unwrap_or(0);
    fs.work.resize(scratch_len, Complex::new(0.0, 0.0));
    // Rows (only the ones holding data: the rest stay zero), then columns.
    row_fwd.process_with_scratch(&mut fs.a[..ah * fw], &mut fs.work);
    transpose(&fs.a, fw, fh, &mut fs.b);
    col_fwd.process_with_scratch(&mut fs.b, &mut fs.work);
    // b[kx * fh + ky] = Z(kx, ky). Split Z into the two real signals' spectra and form the
    // correlation's spectrum A * conj(T), still column-major, into a.
    for kx in 0..fw {
        let mx = (fw - kx) % fw;
        for ky in 0..fh {
            let my = (fh - ky) % fh;
            let z = fs.b[kx * fh + ky];
            let zm = fs.b[mx * fh + my].conj();
            let a = (z + zm) * 0.5;
            // (z - zm) / 2i
            let d = (z - zm) * 0.5;
            let t = Complex::new(d.im, -d.re);
            fs.a[kx * fh + ky] = a * t.conj();
        }
    }
    // Inverse: columns in full, then only the rows of placements.
    col_inv.process_with_scratch(&mut fs.a, &mut fs.work);
    fs.b.clear();
    fs.b.resize(ny * fw, Complex::new(0.0, 0.0));
    for y in 0..ny {
        for kx in 0..fw {
            fs.b[y * fw + kx] = fs.a[kx * fh + y];
        }
    }
    row_inv.process_with_scratch(&mut fs.b, &mut fs.work);

    let norm = 1.0 / len as f64;
    // Sum of (t - amean)^2 over the samples, for SSD.
    let tt = tnorm2 + n * (tmean - amean).powi(2);
    for y in 0..ny {
        for x in 0..nx {
            let st = fs.b[y * fw + x].re * norm;
            let s1 = fs.sum1[y * nx + x];
            let s2 = fs.sum2[y * nx + x];
            let s = match score {
                Score::Zncc => {
                    let var = (s2 - s1 * s1 / n).max(0.0);
                    let den = var.sqrt() * tnorm;
                    if den < 1e-9 {
                        -1.0
                    } else {
                        (st / den) as f32
                    }
                }
                Score::Ssd => {
                    // sum (t - v)^2 with t and v both shifted by amean.
                    let cross = st + (tmean - amean) * s1;
                    -((tt - 2.0 * cross + s2).max(0.0) / n) as f32
                }
            };
            map.scores.push(s);
        }
    }
}

/// `out[y * nx + x]` = sum of `src` over the lattice `x + step * j, y + step * i`
/// (`j < kc`, `i < kr`), for `x < nx`, `y < ny`; `src` is `w` x `h`, row-major.
#[allow(clippy::too_many_arguments)]
fn strided_box_sums(
    src: &[f64],
    w: usize,
    h: usize,
    step: usize,
    (kc, kr): (usize, usize),
    (nx, ny): (usize, usize),
    rows: &mut Vec<f64>,
    out: &mut Vec<f64>,
) {
    // Along x: prefix sums with stride `step` in place of one, per row.
    let reach_x = step * (kc - 1);
    rows.clear();
    rows.resize(h * nx, 0.0);
    let mut prefix = vec![0.0f64; w];
    for y in 0..h {
        let line = &src[y * w..(y + 1) * w];
        for x in 0..w {
            prefix[x] = line[x] + if x >= step { prefix[x - step] } else { 0.0 };
        }
        for x in 0..nx {
            let hi = prefix[x + reach_x];
            let lo = if x >= step { prefix[x - step] } else { 0.0 };
            rows[y * nx + x] = hi - lo;
        }
    }
    // Along y, the same on the row sums.
    let reach_y = step * (kr - 1);
    out.clear();
    out.resize(ny * nx, 0.0);
    let mut col = vec![0.0f64; h];
    for x in 0..nx {
        for y in 0..h {
            col[y] = rows[y * nx + x] + if y >= step { col[y - step] } else { 0.0 };
        }
        for y in 0..ny {
            let hi = col[y + reach_y];
            let lo = if y >= step { col[y - step] } else { 0.0 };
            out[y * nx + x] = hi - lo;
        }
    }
}

/// `dst[x * h + y] = src[y * w + x]`: the transpose of the `w` x `h` row-major `src`.
fn transpose(src: &[Complex<f64>], w: usize, h: usize, dst: &mut Vec<Complex<f64>>) {
    dst.clear();
    dst.resize(w * h, Complex::new(0.0, 0.0));
    // Blocks keep both sides in cache.
    const B: usize = 32;
    for yb in (0..h).step_by(B) {
        for xb in (0..w).step_by(B) {
            for y in yb..(yb + B).min(h) {
                for x in xb..(xb + B).min(w) {
                    dst[x * h + y] = src[y * w + x];
                }
            }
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
#[path = "template_tests.rs"]
mod tests;
