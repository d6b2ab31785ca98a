//! The centroid of a segmented object (the paper's free-falling aggregate): Otsu's threshold,
//! then the largest 8-connected component, preferring one that does not touch the region edge.

use super::image::ImageF32;

/// A segmented object.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Blob {
    /// Centroid, px, in the input image's coordinates.
    pub x: f64,
    pub y: f64,
    /// Pixel count.
    pub area: usize,
    /// Bounding box: min x, min y, max x, max y (inclusive), px.
    pub bbox: (usize, usize, usize, usize),
    /// True when the object is brighter than its surroundings.
    pub bright: bool,
}

/// Otsu's threshold over a 256-bin histogram of `values` (8-bit scale, clamped).
pub fn otsu_threshold(values: &[f32]) -> f32 {
    let mut hist = [0u64; 256];
    for &v in values {
        hist[v.clamp(0.0, 255.0) as usize] += 1;
    }
    let total: u64 = hist.iter().sum();
    if total == 0 {
        return 128.0;
    }
    let sum_all: f64 = hist
        .iter()
        .enumerate()
        .map(|(i, &c)| i as f64 * c as f64)
        .sum();
    let (mut w0, mut sum0) = (0u64, 0.0f64);
    let (mut best, mut best_t) = (-1.0f64, 128usize);
    for (t, &c) in hist.iter().enumerate() {
        w0 += c;
        if w0 == 0 {
            continue;
        }
        let w1 = total - w0;
        if w1 == 0 {
            break;
        }
        sum0 += t as f64 * c as f64;
        let m0 = sum0 / w0 as f64;
        let m1 = (sum_all - sum0) / w1 as f64;
        let between = w0 as f64 * w1 as f64 * (m0 - m1) * (m0 - m1);
        if between > best {
            best = between;
            best_t = t;
        }
    }
    best_t as f32 + 0.5
}

/// Segments `img` and returns the object: of both polarities (brighter or darker than the
/// threshold), the largest component not touching the edge; if every component touches it,
/// the largest one. `None` when the image is flat.
pub fn segment(img: &ImageF32) -> Option<Blob> {
    let (w, h) = (img.width(), img.height());
    if w == 0 || h == 0 {
        return None;
    }
    let (lo, hi) = img
        .data()
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    if hi - lo < 1.0 {
        return None;
    }
    let t = otsu_threshold(img.data());
    let mut best: Option<(bool, Blob)> = None; // (touches edge, blob)
    for bright in [true, false] {
        let mask: Vec<bool> = img
            .data()
            .iter()
            .map(|&v| if bright { v > t } else { v <= t })
            .collect();
        for (touches, blob) in components(&mask, w, h, bright) {
            let better = match &best {
                None => true,
                Some((bt, bb)) => (!touches && *bt) || (touches == *bt && blob.area > bb.area),
            };
            if better {
                best = Some((touches, blob));
            }
        }
    }
    best.map(|(_, b)| b)
}

fn components(mask: &[bool], w: usize, h: usize, bright: bool) -> Vec<(bool, Blob)> {
    let mut label = vec![false; w * h];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !mask[start] || label[start] {
            continue;
        }
        label[start] = true;
        stack.push(start);
        let (mut sx, mut sy, mut n) = (0.0f64, 0.0f64, 0usize);
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        let mut touches = false;
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            sx += x as f64;
            sy += y as f64;
            n += 1;
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
            touches |= x == 0 || y == 0 || x == w - 1 || y == h - 1;
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if mask[j] && !label[j] {
                        label[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        out.push((
            touches,
            Blob {
                x: sx / n as f64,
                y: sy / n as f64,
                area: n,
                bbox: (x0, y0, x1, y1),
                bright,
            },
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn otsu_splits_two_levels() {
        let mut v = vec![50.0; 100];
        v.extend(vec![200.0; 50]);
        let t = otsu_threshold(&v);
        assert!(t > 50.0 && t < 200.0, "{t}");
    }

    #[test]
    fn finds_a_dark_disc_on_a_bright_background() {
        let mut im = ImageF32::new(50, 40);
        im.data_mut().fill(220.0);
        for y in 0..40 {
            for x in 0..50 {
                if (x as f64 - 30.0).powi(2) + (y as f64 - 17.0).powi(2) <= 36.0 {
                    im.set(x, y, 30.0);
                }
            }
        }
        let b = segment(&im).unwrap();
        assert!(!b.bright);
        assert!(
            (b.x - 30.0).abs() < 1e-9 && (b.y - 17.0).abs() < 1e-9,
            "{b:?}"
        );
        assert_eq!(b.bbox, (24, 11, 36, 23));
    }

    #[test]
    fn flat_image_has_no_object() {
        let im = ImageF32::new(10, 10);
        assert!(segment(&im).is_none());
    }
}
