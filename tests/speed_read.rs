//! `analyze` bound by reading (issue #19): binary PGM frames are read straight into reused
//! buffers (no decoding), frames are read ahead on their own thread, and none of it changes a
//! single number of the output.

#![allow(clippy::unwrap_used)]

use std::path::Path;

use dispwatch::capture::FolderFrames;
use dispwatch::cmd::analyze::{analyze_frames, open_input, Row};
use dispwatch::track::{Frame, FramePixels, Roi, TrackParams};

/// A textured frame moved by `(sx, sy)` whole pixels.
fn frame(w: usize, h: usize, sx: usize, sy: usize) -> Vec<u8> {
    let mut v = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let (u, t) = ((x + sx) as f64, (y + sy) as f64);
            let g = 128.0
                + 50.0 * (u * 0.31).sin() * (t * 0.23).cos()
                + 30.0 * (u * 0.07 + t * 0.11).sin();
            v.push(g.clamp(0.0, 255.0) as u8);
        }
    }
    v
}

fn write_pgm(path: &Path, w: usize, h: usize, header: &str, pixels: &[u8]) {
    let mut bytes = header
        .replace("{w}", &w.to_string())
        .replace("{h}", &h.to_string())
        .into_bytes();
    bytes.extend_from_slice(pixels);
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn raw_pgm_reads_equal_decoded_ones_and_reuse_the_buffer() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (37, 21);
    let px = frame(w, h, 0, 0);
    // Headers as writers make them: plain, with comments, with odd whitespace.
    write_pgm(&dir.path().join("a.pgm"), w, h, "P5\n{w} {h}\n255\n", &px);
    write_pgm(
        &dir.path().join("b.pgm"),
        w,
        h,
        "P5\n# made by a camera\n{w}  {h}\n# max\n255\n",
        &px,
    );
    write_pgm(&dir.path().join("c.pgm"), w, h, "P5 {w}\t{h}\r255 ", &px);
    image::GrayImage::from_raw(w as u32, h as u32, px.clone())
        .unwrap()
        .save(dir.path().join("d.png"))
        .unwrap();
    let want = Frame::from_u8(w, h, px.clone()).unwrap();
    let mut it = FolderFrames::open(dir.path()).unwrap();
    let mut buf = Vec::with_capacity(w * h);
    for name in ["a", "b", "c"] {
        let ptr = buf.as_ptr();
        let f = it.next_into(buf).unwrap().unwrap();
        assert_eq!(f, want, "{name}.pgm");
        // Decoded by the image crate, the same bytes.
        let decoded =
            dispwatch::capture::files::load_frame(&dir.path().join(format!("{name}.pgm"))).unwrap();
        assert_eq!(f, decoded, "{name}.pgm");
        buf = match f.into_pixels() {
            FramePixels::U8(b) => b,
            FramePixels::U16(_) => unreachable!(),
        };
        assert_eq!(buf.as_ptr(), ptr, "{name}.pgm: the buffer was not reused");
    }
    // Not a raw PGM: decoded as before, into the same frame.
    assert_eq!(it.next_into(buf).unwrap().unwrap(), want);
}

#[test]
fn pgms_the_fast_path_does_not_take_decode_as_before_and_truncation_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (8, 6);
    // maxval 100: the image crate rescales the samples; the fast path must not read them raw.
    let px: Vec<u8> = (0..w * h).map(|i| (i * 2) as u8).collect();
    write_pgm(&dir.path().join("a.pgm"), w, h, "P5\n{w} {h}\n100\n", &px);
    let decoded = dispwatch::capture::files::load_frame(&dir.path().join("a.pgm")).unwrap();
    // A raw PGM cut short: the error names the file and what is missing.
    write_pgm(
        &dir.path().join("b.pgm"),
        w,
        h,
        "P5\n{w} {h}\n255\n",
        &px[..20],
    );
    let mut it = FolderFrames::open(dir.path()).unwrap();
    assert_eq!(it.next_into(Vec::new()).unwrap().unwrap(), decoded);
    let e = it.next_into(Vec::new()).unwrap().unwrap_err().to_string();
    assert!(
        e.contains("b.pgm") && e.contains("8x6") && e.contains("ends early"),
        "{e}"
    );
}

fn rows_of(input: &Path, roi: Roi) -> Vec<String> {
    let opened = open_input(input).unwrap();
    let recycler = opened.recycler;
    let mut rows = Vec::new();
    let n = analyze_frames(
        opened.frames,
        &[roi],
        &[],
        &TrackParams::default(),
        30.0,
        |r: &Row| {
            rows.push(dispwatch::cmd::analyze::csv_line(r, None));
            Ok(())
        },
        |f| recycler.give(f),
    )
    .unwrap();
    assert_eq!(rows.len(), n);
    rows
}

#[test]
fn analyze_gives_the_same_rows_from_raw_pgm_and_from_png() {
    let (w, h, n) = (160, 120, 12);
    let pgm = tempfile::tempdir().unwrap();
    let png = tempfile::tempdir().unwrap();
    for k in 0..n {
        let px = frame(w, h, k % 4, k / 4);
        write_pgm(
            &pgm.path().join(format!("{k:03}.pgm")),
            w,
            h,
            "P5\n{w} {h}\n255\n",
            &px,
        );
        image::GrayImage::from_raw(w as u32, h as u32, px)
            .unwrap()
            .save(png.path().join(format!("{k:03}.png")))
            .unwrap();
    }
    let roi = Roi {
        x: 40,
        y: 30,
        w: 64,
        h: 64,
    };
    let a = rows_of(pgm.path(), roi);
    assert_eq!(a.len(), n);
    assert_eq!(a, rows_of(png.path(), roi));
    // The motion came back (frames move by whole pixels, up to 3 px right and 2 down).
    let last: Vec<&str> = a[n - 1].split(',').collect();
    let dx: f64 = last[3].parse().unwrap();
    let dy: f64 = last[4].parse().unwrap();
    assert!(
        (dx + 3.0).abs() < 0.1 && (dy + 2.0).abs() < 0.1,
        "{}",
        a[n - 1]
    );
}
