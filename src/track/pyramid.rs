//! Gaussian image pyramids (the paper's Section 2.6.2).
//!
//! Level `l + 1` is level `l` low-passed with the binomial kernel `[1 4 6 4 1] / 16` and
//! decimated by two, so pixel `i` of level `l + 1` sits at pixel `2 i` of level `l` and a
//! coordinate scales exactly by one half per level: `x_{l+1} = x_l / 2`. This is what makes
//! Eq. 12–13 (`g_{l-1} = 2 (g_l + v_l)`) hold without offsets.
//!
//! Pyramids here cover a region around a target, not a whole frame, and keep their buffers, so
//! rebuilding one each frame allocates nothing.

use super::image::ImageF32;

const BINOMIAL: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];

/// Halves `src` into `dst` (size `ceil(w / 2) x ceil(h / 2)`), edge pixels replicated.
pub fn pyr_down(src: &ImageF32, tmp: &mut ImageF32, dst: &mut ImageF32) {
    let (w, h) = (src.width(), src.height());
    let (w2, h2) = (w.div_ceil(2), h.div_ceil(2));
    tmp.resize(w2, h);
    // Outputs 1..=last_inner have all five taps inside the row: no clamping there.
    let last_inner = if w >= 3 { (w - 3) / 2 } else { 0 };
    let [k0, k1, k2, k3, k4] = BINOMIAL;
    for y in 0..h {
        let s = src.row(y);
        let t = tmp.row_mut(y);
        let edge = |i: usize| {
            let c = 2 * i as isize;
            let mut acc = 0.0;
            for (k, kv) in BINOMIAL.iter().enumerate() {
                let sx = (c + k as isize - 2).clamp(0, w as isize - 1) as usize;
                acc += kv * s[sx];
            }
            acc
        };
        if last_inner >= 1 {
            // The taps in the same order as the clamped loop (a sum from 0.0, left to
            // right), so the values are the same to the last bit.
            let inner = &mut t[1..=last_inner];
            let s = &s[..2 * last_inner + 3];
            let mut blocks = inner.chunks_exact_mut(8);
            for (b, out) in (&mut blocks).enumerate() {
                let v = &s[16 * b..16 * b + 19];
                let mut acc = [0.0f32; 8];
                for (k, kv) in BINOMIAL.iter().enumerate() {
                    for (j, a) in acc.iter_mut().enumerate() {
                        *a += kv * v[2 * j + k];
                    }
                }
                out.copy_from_slice(&acc);
            }
            let done = last_inner - last_inner % 8;
            for (i, tv) in blocks.into_remainder().iter_mut().enumerate() {
                let v = &s[2 * (done + i)..2 * (done + i) + 5];
                *tv = 0.0 + k0 * v[0] + k1 * v[1] + k2 * v[2] + k3 * v[3] + k4 * v[4];
            }
            t[0] = edge(0);
            for (i, tv) in t.iter_mut().enumerate().skip(last_inner + 1) {
                *tv = edge(i);
            }
        } else {
            for (i, tv) in t.iter_mut().enumerate() {
                *tv = edge(i);
            }
        }
    }
    dst.resize(w2, h2);
    let blocked = w2 - w2 % DOWN_LANES;
    for j in 0..h2 {
        let c = 2 * j as isize;
        let t = tmp.data();
        let rows: [&[f32]; 5] = std::array::from_fn(|k| {
            let sy = (c + k as isize - 2).clamp(0, h as isize - 1) as usize;
            &t[sy * w2..(sy + 1) * w2]
        });
        let d = &mut dst.data_mut()[j * w2..(j + 1) * w2];
        // DOWN_LANES columns at a time summed in registers over the five taps: the same
        // sum from 0.0 in tap order as a pass per tap, the same bits.
        for x0 in (0..blocked).step_by(DOWN_LANES) {
            let mut acc = [0.0f32; DOWN_LANES];
            for (kv, r) in BINOMIAL.iter().zip(&rows) {
                for (a, tv) in acc.iter_mut().zip(&r[x0..x0 + DOWN_LANES]) {
                    *a += kv * tv;
                }
            }
            d[x0..x0 + DOWN_LANES].copy_from_slice(&acc);
        }
        let d = &mut d[blocked..];
        d.fill(0.0);
        for (kv, r) in BINOMIAL.iter().zip(&rows) {
            for (dv, tv) in d.iter_mut().zip(&r[blocked..]) {
                *dv += kv * tv;
            }
        }
    }
}

/// Columns of the vertical pass of [`pyr_down`] summed at once (four SSE vectors).
const DOWN_LANES: usize = 16;

/// A pyramid whose level 0 is a region of a frame. `levels[0]` is full resolution.
#[derive(Clone, Debug, Default)]
pub struct Pyramid {
    levels: Vec<ImageF32>,
}

thread_local! {
    /// `pyr_down`'s scratch (half a level), needed only while a pyramid is built: one per
    /// thread for every pyramid, not one per target.
    static DOWN_TMP: std::cell::RefCell<ImageF32> = std::cell::RefCell::new(ImageF32::default());
}

/// A scratch image larger than this is freed after use (a one-off large region).
const MAX_KEPT_TMP_BYTES: usize = 2 << 20;

impl Pyramid {
    /// Rebuilds levels `1..=top` from `levels[0]`, which the caller has filled through
    /// [`Pyramid::base_mut`]. Buffers are reused.
    pub fn build_from_base(&mut self, top: usize) {
        if self.levels.is_empty() {
            self.levels.push(ImageF32::default());
        }
        while self.levels.len() < top + 1 {
            self.levels.push(ImageF32::default());
        }
        DOWN_TMP.with_borrow_mut(|tmp| {
            for l in 1..=top {
                let (lo, hi) = self.levels.split_at_mut(l);
                pyr_down(&lo[l - 1], tmp, &mut hi[0]);
            }
            if tmp.heap_bytes() > MAX_KEPT_TMP_BYTES {
                *tmp = ImageF32::default();
            }
        });
        self.levels.truncate(top + 1);
    }

    /// Level 0, to be filled before [`Pyramid::build_from_base`].
    pub fn base_mut(&mut self) -> &mut ImageF32 {
        if self.levels.is_empty() {
            self.levels.push(ImageF32::default());
        }
        &mut self.levels[0]
    }

    /// Bytes held on the heap by the levels.
    pub fn heap_bytes(&self) -> usize {
        self.levels.iter().map(ImageF32::heap_bytes).sum::<usize>()
    }

    /// Number of levels built.
    pub fn len(&self) -> usize {
        self.levels.len()
    }

    /// True before anything was built.
    pub fn is_empty(&self) -> bool {
        self.levels.is_empty()
    }

    /// Level `l`.
    ///
    /// # Panics
    /// When `l >= len()`.
    pub fn level(&self, l: usize) -> &ImageF32 {
        &self.levels[l]
    }

    /// Level `l`, mutable.
    ///
    /// # Panics
    /// When `l >= len()`.
    pub fn level_mut(&mut self, l: usize) -> &mut ImageF32 {
        &mut self.levels[l]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_halve_and_constant_stays_constant() {
        let mut p = Pyramid::default();
        let b = p.base_mut();
        b.resize(37, 20);
        b.data_mut().fill(7.0);
        p.build_from_base(3);
        assert_eq!(p.len(), 4);
        assert_eq!((p.level(1).width(), p.level(1).height()), (19, 10));
        assert_eq!((p.level(3).width(), p.level(3).height()), (5, 3));
        assert!(p.level(3).data().iter().all(|v| (v - 7.0).abs() < 1e-5));
    }

    #[test]
    fn coordinates_halve_exactly() {
        // A linear ramp stays a ramp of half the slope in level coordinates: x_{l+1} = x_l / 2.
        let mut p = Pyramid::default();
        let b = p.base_mut();
        b.resize(32, 8);
        for y in 0..8 {
            for x in 0..32 {
                b.set(x, y, x as f32);
            }
        }
        p.build_from_base(1);
        for i in 2..14 {
            assert!((p.level(1).get(i, 3) - 2.0 * i as f32).abs() < 1e-4);
        }
    }

    /// `pyr_down` as it was, every tap clamped: the interior fast path must give the same bits.
    fn reference_pyr_down(src: &ImageF32, dst: &mut ImageF32) {
        let (w, h) = (src.width(), src.height());
        let (w2, h2) = (w.div_ceil(2), h.div_ceil(2));
        let mut tmp = ImageF32::new(w2, h);
        for y in 0..h {
            for i in 0..w2 {
                let c = 2 * i as isize;
                let mut acc = 0.0;
                for (k, kv) in BINOMIAL.iter().enumerate() {
                    let sx = (c + k as isize - 2).clamp(0, w as isize - 1) as usize;
                    acc += kv * src.get(sx, y);
                }
                tmp.set(i, y, acc);
            }
        }
        dst.resize(w2, h2);
        for j in 0..h2 {
            let c = 2 * j as isize;
            let d = &mut dst.data_mut()[j * w2..(j + 1) * w2];
            d.fill(0.0);
            for (k, kv) in BINOMIAL.iter().enumerate() {
                let sy = (c + k as isize - 2).clamp(0, h as isize - 1) as usize;
                let t = &tmp.data()[sy * w2..(sy + 1) * w2];
                for (dv, tv) in d.iter_mut().zip(t) {
                    *dv += kv * tv;
                }
            }
        }
    }

    #[test]
    fn pyr_down_equals_the_clamped_reference_bit_for_bit() {
        let mut rng = crate::track::rng::SplitMix64::new(7);
        for (w, h) in [
            (1, 1),
            (2, 3),
            (3, 2),
            (4, 4),
            (5, 9),
            (6, 1),
            (33, 17),
            (324, 162),
        ] {
            let mut src = ImageF32::new(w, h);
            for v in src.data_mut() {
                *v = (255.0 * rng.next_f64()) as f32;
            }
            let (mut want, mut got, mut tmp) = Default::default();
            reference_pyr_down(&src, &mut want);
            pyr_down(&src, &mut tmp, &mut got);
            let bits = |i: &ImageF32| i.data().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!((got.width(), got.height()), (want.width(), want.height()));
            assert_eq!(bits(&got), bits(&want), "{w}x{h}");
        }
    }
}
