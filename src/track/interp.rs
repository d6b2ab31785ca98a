//! Sub-pixel interpolation: bilinear, Keys bicubic (a = -0.5) and the cubic B-spline.
//!
//! The B-spline interpolates exactly only after the image has been turned into spline
//! coefficients by [`bspline_prefilter`] (a recursive filter, pole sqrt(3) - 2, run along rows
//! and columns). In exchange its interpolation error on band-limited images is several times
//! smaller than Keys' cubic, which in turn is far smaller than bilinear: on a speckle pattern the
//! well-known "S-shaped" sub-pixel bias of bilinear LK is about 0.02 px, of the B-spline below
//! 0.001 px (see `dispwatch bench accuracy`).
//!
//! All three are 4x4-tap separable kernels here (bilinear uses two of the taps), so one code path
//! samples a whole window for a pure translation: the fractional offset is the same for every
//! pixel of the window, so the kernel weights are computed once per window, not per pixel.

use super::image::ImageF32;
use super::Interp;

/// The pole of the cubic B-spline prefilter.
const POLE: f32 = -0.267_949_2; // sqrt(3) - 2

/// Turns `img` into cubic B-spline coefficients in place (mirror boundary), so that
/// [`sample_window`] with [`Interp::BSpline`] reproduces `img` exactly at integer positions.
pub fn bspline_prefilter(img: &mut ImageF32, line: &mut Vec<f32>) {
    let scaled = prefilter_rows(None, img);
    prefilter_columns(img, line, scaled);
}

/// [`bspline_prefilter`] of `src` into `dst` (resized): the same values to the last bit as
/// `dst.clone_from(src)` followed by [`bspline_prefilter`], without the copy.
pub fn bspline_coefficients(src: &ImageF32, dst: &mut ImageF32, line: &mut Vec<f32>) {
    let scaled = prefilter_rows(Some(src), dst);
    prefilter_columns(dst, line, scaled);
}

/// The prefilter's gain `(1 - z) (1 - 1 / z)`, applied once per pass.
fn prefilter_gain() -> f32 {
    let z = POLE;
    (1.0 - z) * (1.0 - 1.0 / z)
}

/// Rows filtered at once by the row pass: one lane each, so the recursion along x runs on
/// whole vectors (the rows are independent), four SSE vectors of independent work in flight.
const STRIP: usize = 16;

/// The row pass of the prefilter, into `dst` from `src` (or in place when `src` is `None`).
/// The rows are taken 16 at a time, transposed into a strip buffer (x outer, row inner), so
/// the recursion along x, a chain of dependent steps within a row, runs across 16 rows per
/// step as vector operations; then they are written back. Every value goes through the same
/// operations in the same order as a row-by-row recursion, so the results are the same to
/// the last bit. Returns whether the column pass's gain was applied on the way back (it is
/// when there is a column pass to come, `h >= 2`), so that pass skips its own.
fn prefilter_rows(src: Option<&ImageF32>, dst: &mut ImageF32) -> bool {
    let (w, h) = match src {
        Some(s) => (s.width(), s.height()),
        None => (dst.width(), dst.height()),
    };
    if let Some(s) = src {
        if dst.heap_bytes() != w * h * std::mem::size_of::<f32>() {
            // Exactly the size of the source, as a copy would be: a region's coefficients
            // do not keep the largest size it ever had.
            *dst = ImageF32::new(w, h);
        } else {
            dst.resize(w, h);
        }
        if w < 2 {
            dst.data_mut().copy_from_slice(s.data());
        }
    }
    if w < 2 || h == 0 {
        return false;
    }
    let col_gain = h >= 2;
    STRIP_BUF.with_borrow_mut(|buf| {
        buf.clear();
        buf.resize(w * STRIP, 0.0);
        rows_on_strips(src, dst, buf, col_gain);
        if buf.capacity() > MAX_KEPT_STRIP_LEN {
            *buf = Vec::new();
        }
    });
    col_gain
}

thread_local! {
    /// The row pass's strip buffer (16 rows of the widest image prefiltered): one per thread,
    /// not one per region (a region's own `line` buffer stays one row long).
    static STRIP_BUF: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// A strip buffer longer than this (images over 16384 px wide) is freed after use.
const MAX_KEPT_STRIP_LEN: usize = 16 * 16384;

/// The strips of [`prefilter_rows`], `buf` being `w * STRIP` long.
fn rows_on_strips(src: Option<&ImageF32>, dst: &mut ImageF32, buf: &mut [f32], col_gain: bool) {
    let (w, h) = (dst.width(), dst.height());
    let z = POLE;
    let lambda = prefilter_gain();
    let k_end = z / (z * z - 1.0);
    let horizon = w.min(30);
    for r0 in (0..h).step_by(STRIP) {
        let n = STRIP.min(h - r0);
        {
            let data = match src {
                Some(s) => s.data(),
                None => dst.data(),
            };
            gather_strip(&data[r0 * w..(r0 + n) * w], w, lambda, buf);
        }
        if n < STRIP {
            // Lanes past the last row: computed on zeros, never written back.
            for b in buf.chunks_exact_mut(STRIP) {
                b[n..].fill(0.0);
            }
        }
        // Causal initialisation (mirror boundary): sum of z^k v[k] over the horizon.
        let mut acc = [0.0f32; STRIP];
        let mut zk = 1.0f32;
        for b in buf.chunks_exact(STRIP).take(horizon) {
            for (a, v) in acc.iter_mut().zip(b) {
                *a += zk * v;
            }
            zk *= z;
        }
        // The recursions carry the previous step in registers (`prev`, `next`), not
        // through the buffer.
        buf[..STRIP].copy_from_slice(&acc);
        let mut prev = acc;
        for cur in buf.chunks_exact_mut(STRIP).skip(1) {
            for (c, p) in cur.iter_mut().zip(prev.iter_mut()) {
                *c += z * *p;
                *p = *c;
            }
        }
        let mut next = [0.0f32; STRIP];
        {
            let (prev, last) = buf[(w - 2) * STRIP..w * STRIP].split_at_mut(STRIP);
            for ((l, p), nx) in last.iter_mut().zip(prev.iter()).zip(next.iter_mut()) {
                *l = k_end * (z * *p + *l);
                *nx = *l;
            }
        }
        for cur in buf.chunks_exact_mut(STRIP).take(w - 1).rev() {
            for (c, nx) in cur.iter_mut().zip(next.iter_mut()) {
                *c = z * (*nx - *c);
                *nx = *c;
            }
        }
        // Times 1 is exact: without a column pass the values are written as they are.
        let gain = if col_gain { lambda } else { 1.0 };
        scatter_strip(buf, w, gain, &mut dst.data_mut()[r0 * w..(r0 + n) * w]);
    }
}

/// `buf[x * STRIP + l] = rows[l][x] * gain` for the `rows.len() / w` rows of `rows`, four
/// rows by four columns at a time (a 4x4 transpose the compiler does with shuffles).
fn gather_strip(rows: &[f32], w: usize, gain: f32, buf: &mut [f32]) {
    let n = rows.len() / w;
    let (n4, w4) = (n - n % 4, w - w % 4);
    for l in (0..n4).step_by(4) {
        let r = |k: usize| &rows[(l + k) * w..(l + k + 1) * w];
        let (a, b, c, d) = (r(0), r(1), r(2), r(3));
        for x in (0..w4).step_by(4) {
            let q = [&a[x..x + 4], &b[x..x + 4], &c[x..x + 4], &d[x..x + 4]];
            for j in 0..4 {
                let o = &mut buf[(x + j) * STRIP + l..(x + j) * STRIP + l + 4];
                for (ov, qv) in o.iter_mut().zip(q) {
                    *ov = qv[j] * gain;
                }
            }
        }
        for x in w4..w {
            for k in 0..4 {
                buf[x * STRIP + l + k] = r(k)[x] * gain;
            }
        }
    }
    for l in n4..n {
        let row = &rows[l * w..(l + 1) * w];
        for (b, v) in buf.chunks_exact_mut(STRIP).zip(row) {
            b[l] = v * gain;
        }
    }
}

/// The inverse of [`gather_strip`]: `rows[l][x] = buf[x * STRIP + l] * gain`.
fn scatter_strip(buf: &[f32], w: usize, gain: f32, rows: &mut [f32]) {
    let n = rows.len() / w;
    let (n4, w4) = (n - n % 4, w - w % 4);
    for (q, block) in rows[..n4 * w].chunks_exact_mut(4 * w).enumerate() {
        let l = 4 * q;
        let (a, rest) = block.split_at_mut(w);
        let (b, rest) = rest.split_at_mut(w);
        let (c, d) = rest.split_at_mut(w);
        let mut out = [a, b, c, d];
        for x in (0..w4).step_by(4) {
            let v = |j: usize| &buf[(x + j) * STRIP + l..(x + j) * STRIP + l + 4];
            let q = [v(0), v(1), v(2), v(3)];
            for (k, row) in out.iter_mut().enumerate() {
                for (o, qv) in row[x..x + 4].iter_mut().zip(q) {
                    *o = qv[k] * gain;
                }
            }
        }
        for x in w4..w {
            for (k, row) in out.iter_mut().enumerate() {
                row[x] = buf[x * STRIP + l + k] * gain;
            }
        }
    }
    for l in n4..n {
        let row = &mut rows[l * w..(l + 1) * w];
        for (b, v) in buf.chunks_exact(STRIP).zip(row.iter_mut()) {
            *v = b[l] * gain;
        }
    }
}

/// The column pass of the prefilter, run on whole rows at a time so that it vectorises across
/// x (the recursion runs along y).
/// `scaled`: the gain was already applied (by the row pass, on its way back).
fn prefilter_columns(img: &mut ImageF32, acc: &mut Vec<f32>, scaled: bool) {
    let (w, h) = (img.width(), img.height());
    if h < 2 {
        return;
    }
    let z = POLE;
    let lambda = prefilter_gain();
    let data = img.data_mut();
    if !scaled {
        data.iter_mut().for_each(|v| *v *= lambda);
    }
    // Causal initialisation of row 0 (mirror boundary).
    acc.clear();
    acc.extend_from_slice(&data[..w]);
    let mut zk = z;
    for y in 1..h.min(30) {
        let row = &data[y * w..(y + 1) * w];
        for (a, v) in acc.iter_mut().zip(row) {
            *a += zk * v;
        }
        zk *= z;
    }
    data[..w].copy_from_slice(acc);
    for y in 1..h {
        let (prev, cur) = data[(y - 1) * w..(y + 1) * w].split_at_mut(w);
        for (c, p) in cur.iter_mut().zip(prev.iter()) {
            *c += z * *p;
        }
    }
    let k = z / (z * z - 1.0);
    {
        let (prev, last) = data[(h - 2) * w..h * w].split_at_mut(w);
        for (l, p) in last.iter_mut().zip(prev.iter()) {
            *l = k * (z * *p + *l);
        }
    }
    for y in (0..h - 1).rev() {
        let (cur, next) = data[y * w..(y + 2) * w].split_at_mut(w);
        for (c, n) in cur.iter_mut().zip(next.iter()) {
            *c = z * (*n - *c);
        }
    }
}

/// The four weights for taps at `floor(x) - 1 ..= floor(x) + 2`, with `f = x - floor(x)`.
#[inline]
pub fn weights(kind: Interp, f: f32) -> [f32; 4] {
    match kind {
        Interp::Bilinear => [0.0, 1.0 - f, f, 0.0],
        Interp::Bicubic => {
            // Keys (1981), a = -0.5.
            let a = -0.5f32;
            let k = |t: f32| {
                let t = t.abs();
                if t <= 1.0 {
                    ((a + 2.0) * t - (a + 3.0)) * t * t + 1.0
                } else if t < 2.0 {
                    ((a * t - 5.0 * a) * t + 8.0 * a) * t - 4.0 * a
                } else {
                    0.0
                }
            };
            [k(1.0 + f), k(f), k(1.0 - f), k(2.0 - f)]
        }
        Interp::BSpline => {
            let g = 1.0 - f;
            [
                g * g * g / 6.0,
                (3.0 * f * f * f - 6.0 * f * f + 4.0) / 6.0,
                (-3.0 * f * f * f + 3.0 * f * f + 3.0 * f + 1.0) / 6.0,
                f * f * f / 6.0,
            ]
        }
    }
}

/// Samples an `nw` x `nh` window whose top-left sample sits at `(x0, y0)` in `src` (for
/// `BSpline`, `src` holds coefficients from [`bspline_prefilter`]). Returns `false`, leaving `out`
/// unspecified, when any tap would fall outside `src`. `tmp` is scratch.
pub fn sample_window(
    src: &ImageF32,
    kind: Interp,
    x0: f64,
    y0: f64,
    nw: usize,
    nh: usize,
    out: &mut [f32],
    tmp: &mut Vec<f32>,
) -> bool {
    let Some((bx, by, fx, fy)) = taps(src, x0, y0, nw, nh) else {
        return false;
    };
    let wx = weights(kind, fx);
    let wy = weights(kind, fy);
    convolve_window(src, bx, by, wx, wy, nw, nh, out, tmp);
    true
}

/// Samples the x or y derivative of the cubic B-spline interpolant over a window placed as in
/// [`sample_window`] (`src` holds spline coefficients). Exact for the interpolant, so its gain
/// error is that of the spline itself: 0.14 % at 0.7 rad/px, where a 3-tap difference loses 8 %.
pub fn sample_window_derivative(
    src: &ImageF32,
    axis_x: bool,
    x0: f64,
    y0: f64,
    nw: usize,
    nh: usize,
    out: &mut [f32],
    tmp: &mut Vec<f32>,
) -> bool {
    let Some((bx, by, fx, fy)) = taps(src, x0, y0, nw, nh) else {
        return false;
    };
    let (wx, wy) = if axis_x {
        (bspline_derivative_weights(fx), weights(Interp::BSpline, fy))
    } else {
        (weights(Interp::BSpline, fx), bspline_derivative_weights(fy))
    };
    convolve_window(src, bx, by, wx, wy, nw, nh, out, tmp);
    true
}

/// The top-left tap and the fractional offsets of a window whose first sample is at
/// `(x0, y0)`, or `None` when any of its 4x4 taps would fall outside `src`.
fn taps(
    src: &ImageF32,
    x0: f64,
    y0: f64,
    nw: usize,
    nh: usize,
) -> Option<(usize, usize, f32, f32)> {
    if !x0.is_finite() || !y0.is_finite() {
        return None;
    }
    let (fx0, fy0) = (x0.floor(), y0.floor());
    let (bx, by) = (fx0 as i64 - 1, fy0 as i64 - 1);
    if bx < 0
        || by < 0
        || bx + nw as i64 + 3 > src.width() as i64
        || by + nh as i64 + 3 > src.height() as i64
    {
        return None;
    }
    Some((
        bx as usize,
        by as usize,
        (x0 - fx0) as f32,
        (y0 - fy0) as f32,
    ))
}

/// Derivatives of the cubic B-spline weights of [`weights`] with respect to the position.
#[inline]
pub fn bspline_derivative_weights(f: f32) -> [f32; 4] {
    let g = 1.0 - f;
    [
        -0.5 * g * g,
        0.5 * (3.0 * f * f - 4.0 * f),
        0.5 * (-3.0 * f * f + 2.0 * f + 1.0),
        0.5 * f * f,
    ]
}

/// Separable 4x4 convolution of the window with top-left tap `(bx, by)`.
#[allow(clippy::too_many_arguments)]
fn convolve_window(
    src: &ImageF32,
    bx: usize,
    by: usize,
    wx: [f32; 4],
    wy: [f32; 4],
    nw: usize,
    nh: usize,
    out: &mut [f32],
    tmp: &mut Vec<f32>,
) {
    // Horizontal pass over the nh + 3 rows the vertical taps need.
    tmp.resize((nh + 3) * nw, 0.0);
    for r in 0..nh + 3 {
        let s = &src.row(by + r)[bx..bx + nw + 3];
        let t = &mut tmp[r * nw..(r + 1) * nw];
        for (c, tv) in t.iter_mut().enumerate() {
            *tv = wx[0] * s[c] + wx[1] * s[c + 1] + wx[2] * s[c + 2] + wx[3] * s[c + 3];
        }
    }
    for r in 0..nh {
        let o = &mut out[r * nw..(r + 1) * nw];
        let (t0, rest) = tmp[r * nw..].split_at(nw);
        let (t1, rest) = rest.split_at(nw);
        let (t2, rest) = rest.split_at(nw);
        let t3 = &rest[..nw];
        for c in 0..nw {
            o[c] = wy[0] * t0[c] + wy[1] * t1[c] + wy[2] * t2[c] + wy[3] * t3[c];
        }
    }
}

/// Samples one value at `(x, y)`; `None` outside the support.
pub fn sample_point(src: &ImageF32, kind: Interp, x: f64, y: f64) -> Option<f32> {
    let mut out = [0.0f32];
    let mut tmp = Vec::with_capacity(4);
    sample_window(src, kind, x, y, 1, 1, &mut out, &mut tmp).then_some(out[0])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wave(w: usize, h: usize, sx: f64, sy: f64) -> ImageF32 {
        let mut im = ImageF32::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (xf, yf) = (x as f64 + sx, y as f64 + sy);
                im.set(
                    x,
                    y,
                    (100.0 + 50.0 * (0.5 * xf).sin() * (0.37 * yf).cos()) as f32,
                );
            }
        }
        im
    }

    #[test]
    fn weights_sum_to_one() {
        for &k in Interp::ALL {
            for f in [0.0, 0.25, 0.5, 0.9] {
                let s: f32 = weights(k, f).iter().sum();
                assert!((s - 1.0).abs() < 1e-6, "{k} {f}");
            }
        }
    }

    #[test]
    fn integer_positions_reproduce_the_image() {
        let im = wave(24, 20, 0.0, 0.0);
        let mut c = im.clone();
        bspline_prefilter(&mut c, &mut Vec::new());
        for &k in Interp::ALL {
            let src = if k == Interp::BSpline { &c } else { &im };
            let v = sample_point(src, k, 7.0, 9.0).unwrap();
            assert!(
                (v - im.get(7, 9)).abs() < 1e-3,
                "{k}: {v} vs {}",
                im.get(7, 9)
            );
        }
    }

    #[test]
    fn bspline_beats_bicubic_beats_bilinear_off_grid() {
        let im = wave(40, 40, 0.0, 0.0);
        let truth = wave(40, 40, 0.3, 0.6);
        let mut c = im.clone();
        bspline_prefilter(&mut c, &mut Vec::new());
        let err = |k: Interp| {
            let src = if k == Interp::BSpline { &c } else { &im };
            let mut out = vec![0.0; 20 * 20];
            let mut tmp = Vec::new();
            assert!(sample_window(
                src, k, 10.3, 10.6, 20, 20, &mut out, &mut tmp
            ));
            let mut e = 0.0f32;
            for r in 0..20 {
                for q in 0..20 {
                    e = e.max((out[r * 20 + q] - truth.get(10 + q, 10 + r)).abs());
                }
            }
            e
        };
        let (b, c3, s) = (
            err(Interp::Bilinear),
            err(Interp::Bicubic),
            err(Interp::BSpline),
        );
        assert!(s < c3 && c3 < b, "bspline {s} bicubic {c3} bilinear {b}");
    }

    #[test]
    fn outside_is_refused() {
        let im = wave(10, 10, 0.0, 0.0);
        let mut out = vec![0.0; 4];
        let mut tmp = Vec::new();
        assert!(!sample_window(
            &im,
            Interp::Bicubic,
            0.5,
            2.0,
            2,
            2,
            &mut out,
            &mut tmp
        ));
        assert!(!sample_window(
            &im,
            Interp::Bicubic,
            7.5,
            2.0,
            2,
            2,
            &mut out,
            &mut tmp
        ));
        assert!(!sample_window(
            &im,
            Interp::Bicubic,
            f64::NAN,
            2.0,
            2,
            2,
            &mut out,
            &mut tmp
        ));
        assert!(sample_window(
            &im,
            Interp::Bicubic,
            1.5,
            2.0,
            2,
            2,
            &mut out,
            &mut tmp
        ));
    }

    /// The prefilter as it was before the row pass ran on strips of rows: the new one must
    /// give the same bits.
    fn reference_prefilter(img: &mut ImageF32, line: &mut Vec<f32>) {
        ref_rows(img, line);
        ref_columns(img, line);
    }

    /// The row pass, run column by column across all rows: the recursion along x is a chain of
    /// dependent operations within a row, so stepping through the rows in the inner loop keeps
    /// independent work in flight instead of waiting on each step.
    fn ref_rows(img: &mut ImageF32, init: &mut Vec<f32>) {
        let (w, h) = (img.width(), img.height());
        if w < 2 {
            return;
        }
        let z = POLE;
        let lambda = (1.0 - z) * (1.0 - 1.0 / z);
        let data = img.data_mut();
        data.iter_mut().for_each(|v| *v *= lambda);
        let horizon = w.min(30);
        init.clear();
        for r in 0..h {
            let row = &data[r * w..r * w + horizon];
            let mut zk = 1.0f32;
            let mut acc = 0.0f32;
            for v in row {
                acc += zk * v;
                zk *= z;
            }
            init.push(acc);
        }
        for (r, v) in init.iter().enumerate() {
            data[r * w] = *v;
        }
        for x in 1..w {
            for r in 0..h {
                let i = r * w + x;
                data[i] += z * data[i - 1];
            }
        }
        let k = z / (z * z - 1.0);
        for r in 0..h {
            let i = r * w + w - 1;
            data[i] = k * (z * data[i - 1] + data[i]);
        }
        for x in (0..w - 1).rev() {
            for r in 0..h {
                let i = r * w + x;
                data[i] = z * (data[i + 1] - data[i]);
            }
        }
    }

    /// The column pass of the prefilter, run on whole rows at a time so that it vectorises across
    /// x (the recursion runs along y).
    fn ref_columns(img: &mut ImageF32, acc: &mut Vec<f32>) {
        // The column pass is unchanged: the old code with its own gain.
        super::prefilter_columns(img, acc, false);
    }

    fn noisy(w: usize, h: usize, seed: u64) -> ImageF32 {
        let mut rng = crate::track::rng::SplitMix64::new(seed);
        let mut im = ImageF32::new(w, h);
        for v in im.data_mut() {
            *v = (255.0 * rng.next_f64()) as f32;
        }
        im
    }

    #[test]
    fn strip_prefilter_equals_the_row_by_row_one_bit_for_bit() {
        let mut line = Vec::new();
        for (w, h) in [
            (1, 1),
            (1, 7),
            (7, 1),
            (2, 2),
            (3, 17),
            (17, 3),
            (31, 16),
            (16, 33),
            (40, 40),
            (290, 290),
            (97, 161),
        ] {
            let im = noisy(w, h, (w * 1000 + h) as u64);
            let mut want = im.clone();
            reference_prefilter(&mut want, &mut Vec::new());
            let mut got = im.clone();
            bspline_prefilter(&mut got, &mut line);
            let mut from = noisy(3, 5, 1);
            bspline_coefficients(&im, &mut from, &mut line);
            let bits = |i: &ImageF32| i.data().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!((got.width(), got.height()), (w, h));
            assert_eq!(bits(&got), bits(&want), "{w}x{h} in place");
            assert_eq!((from.width(), from.height()), (w, h));
            assert_eq!(bits(&from), bits(&want), "{w}x{h} from a source");
        }
    }
}
