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
/// A texture with structure at several scales, a periodic part (so that self-matches have
/// several peaks) and a brightness ramp (so that local means and variances vary).
fn texture(w: usize, h: usize, period_px: f64, seed: u32) -> ImageF32 {
    let mut im = ImageF32::new(w, h);
    let mut state = seed.wrapping_mul(2_654_435_761).max(1);
    let mut noise = || {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        (state % 1000) as f32 / 1000.0
    };
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (x as f64, y as f64);
            let periodic = (fx * std::f64::consts::TAU / period_px).sin()
                * (fy * std::f64::consts::TAU / (period_px * 1.3)).cos();
            let v = 90.0 + 0.2 * fx + 50.0 * periodic + 25.0 * noise() as f64;
            im.set(x, y, v as f32);
        }
    }
    im
}

/// ZNCC summed in f64 at one placement: the exact value both algorithms approximate.
fn zncc_exact(img: &ImageF32, t: &ImageF32, x: usize, y: usize, step: usize) -> f64 {
    let mut pairs = Vec::new();
    for r in (0..t.height()).step_by(step) {
        for c in (0..t.width()).step_by(step) {
            pairs.push((t.get(c, r) as f64, img.get(x + c, y + r) as f64));
        }
    }
    let n = pairs.len() as f64;
    let mt = pairs.iter().map(|p| p.0).sum::<f64>() / n;
    let mv = pairs.iter().map(|p| p.1).sum::<f64>() / n;
    let (mut stv, mut stt, mut svv) = (0.0, 0.0, 0.0);
    for (a, b) in pairs {
        stv += (a - mt) * (b - mv);
        stt += (a - mt).powi(2);
        svv += (b - mv).powi(2);
    }
    stv / (stt * svv).sqrt()
}

fn max_diff(a: &ScoreMap, b: &ScoreMap) -> f32 {
    assert_eq!((a.nx, a.ny, a.x0, a.y0), (b.nx, b.ny, b.x0, b.y0));
    a.scores
        .iter()
        .zip(&b.scores)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn fft_scores_equal_direct_scores() {
    let cases = [
        // (image w, h, template x, y, w, h, period, step, search rectangle)
        (90, 80, 20, 15, 31, 27, 11.0, 1, (0, 0, 90, 80)),
        (120, 110, 30, 30, 60, 50, 17.0, 2, (0, 0, 120, 110)),
        (100, 100, 10, 12, 45, 45, 9.0, 3, (5, 7, 40, 33)),
        (64, 64, 0, 0, 64, 64, 8.0, 1, (-4, -4, 4, 4)),
    ];
    for (k, &(w, h, tx, ty, tw, th, period, step, (x0, y0, x1, y1))) in cases.iter().enumerate() {
        let img = texture(w, h, period, k as u32 + 1);
        let t = crop(&img, tx, ty, tw, th);
        for s in [Score::Zncc, Score::Ssd] {
            let (mut d, mut f) = (ScoreMap::default(), ScoreMap::default());
            score_map_with(Algorithm::Direct, &img, &t, s, x0, y0, x1, y1, step, &mut d);
            score_map_with(Algorithm::Fft, &img, &t, s, x0, y0, x1, y1, step, &mut f);
            assert!(!d.scores.is_empty(), "case {k}");
            // The direct f32 sums round to about 1e-5 in ZNCC (-1..1) and 0.05 in SSD per
            // pixel (grey levels squared, up to ~1e4); the FFT's f64 is exact to far less.
            let tol = if s == Score::Zncc { 1e-4 } else { 0.05 };
            let e = max_diff(&d, &f);
            assert!(e < tol, "case {k} {s:?}: max difference {e}");
            if s == Score::Zncc {
                for (i, &v) in f.scores.iter().enumerate().step_by(7) {
                    let (x, y) = (f.x0 as usize + i % f.nx, f.y0 as usize + i / f.nx);
                    let exact = zncc_exact(&img, &t, x, y, step);
                    assert!((v as f64 - exact).abs() < 1e-6, "case {k} ({x}, {y})");
                }
            }
            // The template's own placement scores a perfect match.
            let (ix, iy) = (tx as i64 - d.x0, ty as i64 - d.y0);
            if ix >= 0 && iy >= 0 && (ix as usize) < f.nx && (iy as usize) < f.ny {
                let v = f.at(ix as usize, iy as usize);
                let perfect = if s == Score::Zncc { 1.0 } else { 0.0 };
                assert!((v - perfect).abs() < 1e-4, "case {k} {s:?}: {v}");
            }
        }
    }
}

#[test]
fn fft_peaks_equal_direct_peaks_on_periodic_textures() {
    // The self-match of a region over +-r lags, as the tracker's alias search does it.
    for (k, period) in [7.0, 12.0, 19.0, 33.0].into_iter().enumerate() {
        let (side, r) = (72usize, 24usize);
        let img = texture(side + 2 * r, side + 2 * r, period, 10 + k as u32);
        let t = crop(&img, r, r, side, side);
        let step = 2;
        let (mut d, mut f) = (ScoreMap::default(), ScoreMap::default());
        let rr = 2 * r as i64;
        score_map_with(
            Algorithm::Direct,
            &img,
            &t,
            Score::Zncc,
            0,
            0,
            rr,
            rr,
            step,
            &mut d,
        );
        score_map_with(
            Algorithm::Fft,
            &img,
            &t,
            Score::Zncc,
            0,
            0,
            rr,
            rr,
            step,
            &mut f,
        );
        let (pd, pf) = (d.peaks(9, 3), f.peaks(9, 3));
        assert!(pd.len() > 1, "period {period}: the texture should alias");
        assert_eq!(pd.len(), pf.len(), "period {period}");
        for (a, b) in pd.iter().zip(&pf) {
            assert!(
                (a.x - b.x).abs() < 1e-3 && (a.y - b.y).abs() < 1e-3,
                "period {period}: {a:?} vs {b:?}"
            );
            assert!((a.score - b.score).abs() < 1e-4, "{a:?} vs {b:?}");
        }
    }
}

#[test]
fn fft_and_direct_agree_on_every_accuracy_sequence() {
    // Frame 0 of every `bench accuracy` sequence, each region against itself over the alias
    // lags, smoothed and subsampled as the tracker does: the same peaks above min_zncc.
    use crate::track::filter::gaussian_blur;
    let p = crate::track::TrackParams::default();
    for name in crate::synth::names() {
        let seq = crate::synth::build(name, crate::synth::Scale::Full).unwrap();
        let frame0 = seq.frame(0);
        for roi in seq.rois().iter().chain(seq.reference_roi().iter()) {
            let r = (roi.w.min(roi.h) as i64).min(48);
            let (w, h) = (
                roi.w as usize + 2 * r as usize,
                roi.h as usize + 2 * r as usize,
            );
            let (mut raw, mut tmp, mut img) = (
                ImageF32::default(),
                ImageF32::default(),
                ImageF32::default(),
            );
            frame0.read_region(roi.x as i64 - r, roi.y as i64 - r, w, h, &mut raw);
            img.resize(w, h);
            gaussian_blur(&raw, p.smooth_sigma_px, &mut tmp, &mut img);
            let t = crop(&img, r as usize, r as usize, roi.w as usize, roi.h as usize);
            let step = if t.width() * t.height() > 2500 { 2 } else { 1 };
            let (mut d, mut f) = (ScoreMap::default(), ScoreMap::default());
            let rr = 2 * r;
            score_map_with(
                Algorithm::Direct,
                &img,
                &t,
                Score::Zncc,
                0,
                0,
                rr,
                rr,
                step,
                &mut d,
            );
            score_map_with(
                Algorithm::Fft,
                &img,
                &t,
                Score::Zncc,
                0,
                0,
                rr,
                rr,
                step,
                &mut f,
            );
            let keep =
                |m: &Match| (m.x - r as f64).hypot(m.y - r as f64) >= 3.0 && m.score >= p.min_zncc;
            let pd: Vec<Match> = d.peaks(9, 3).into_iter().filter(keep).collect();
            let pf: Vec<Match> = f.peaks(9, 3).into_iter().filter(keep).collect();
            assert_eq!(pd.len(), pf.len(), "{name} {roi}: {pd:?} vs {pf:?}");
            // The same lags to well within the sub-pixel fit's accuracy (0.05 px): on a
            // flat peak the fit moves by ~0.01 px with the direct sums' rounding.
            for (a, b) in pd.iter().zip(&pf) {
                assert!(
                    (a.x - b.x).abs() < 0.03 && (a.y - b.y).abs() < 0.03,
                    "{name} {roi}: {a:?} vs {b:?}"
                );
            }
        }
    }
}

#[test]
fn auto_picks_direct_for_small_searches_and_fft_for_large_ones() {
    // A 5x5 cross-check of a 128x128 region with ~1000 samples: direct.
    assert!(!fft_is_cheaper(5, 5, 128, 128, 4));
    // The alias search of a 128x128 region: 97x97 lags of 4096 samples.
    assert!(fft_is_cheaper(97, 97, 128, 128, 2));
    assert_eq!(fft_len(97, 1), 100);
    assert_eq!(fft_len(608, 1), 625);
    assert_eq!(fft_len(1, 1), 1);
}

#[test]
fn a_reused_map_gives_the_same_scores_at_a_new_size() {
    let img = texture(100, 90, 13.0, 5);
    let (ta, tb) = (crop(&img, 10, 10, 40, 30), crop(&img, 20, 5, 25, 50));
    let mut reused = ScoreMap::default();
    for t in [&ta, &tb, &ta] {
        let mut fresh = ScoreMap::default();
        score_map_with(
            Algorithm::Fft,
            &img,
            t,
            Score::Zncc,
            0,
            0,
            99,
            99,
            1,
            &mut reused,
        );
        score_map_with(
            Algorithm::Fft,
            &img,
            t,
            Score::Zncc,
            0,
            0,
            99,
            99,
            1,
            &mut fresh,
        );
        assert_eq!(reused.scores, fresh.scores);
    }
}
