//! `dispwatch generate` and `dispwatch analyze` end to end, through the real binary.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dispwatch"))
}

fn generate(name: &str, dir: &Path) -> String {
    let out = bin()
        .args(["generate", name])
        .arg(dir)
        .args(["--scale", "small"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let info = std::fs::read_to_string(dir.join("sequence.txt")).unwrap();
    info.lines()
        .find_map(|l| l.strip_prefix("analyze options:"))
        .unwrap()
        .to_string()
}

fn truth(dir: &Path) -> Vec<(usize, usize, f64, f64)> {
    std::fs::read_to_string(dir.join("truth.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[0].parse().unwrap(),
                f[2].parse().unwrap(),
                f[3].parse().unwrap(),
                f[4].parse().unwrap(),
            )
        })
        .collect()
}

#[test]
fn generated_sequence_is_tracked_to_a_hundredth_of_a_pixel() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("seq");
    let opts = generate("mts-sine", &dir);
    let csv = tmp.path().join("out.csv");
    let plot = tmp.path().join("out.png");
    let out = bin()
        .arg("analyze")
        .arg(&dir)
        .args(opts.split_whitespace())
        .args(["--mm-per-px", "0.5", "--out"])
        .arg(&csv)
        .arg("--plot")
        .arg(&plot)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("frame,time_s,target,dx_px,dy_px,dx_mm,dy_mm,status"));
    let truth = truth(&dir);
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    assert_eq!(rows.len(), truth.len(), "one row per frame and target");
    let mut worst = 0.0f64;
    for (row, t) in rows.iter().zip(&truth) {
        assert_eq!(row[0].parse::<usize>().unwrap(), t.0);
        assert_eq!(row[2].parse::<usize>().unwrap(), t.1);
        assert_eq!(row[7], "ok", "frame {}", t.0);
        let (dx, dy): (f64, f64) = (row[3].parse().unwrap(), row[4].parse().unwrap());
        worst = worst.max((dx - t.2).hypot(dy - t.3));
        let dy_mm: f64 = row[6].parse().unwrap();
        assert!((dy_mm - 0.5 * dy).abs() < 1e-5);
    }
    assert!(worst < 0.01, "worst error {worst} px");
    let png = image::open(&plot).unwrap();
    assert!(png.width() >= 600 && png.height() >= 300);
}

#[test]
fn csv_goes_to_stdout_without_out() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("seq");
    let opts = generate("patch-0.5", &dir);
    let out = bin()
        .arg("analyze")
        .arg(&dir)
        .args(opts.split_whitespace())
        .arg("--quiet")
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.lines().count(), 3, "{text}");
}

fn analyze_err(args: &[&str]) -> (i32, String) {
    let out = bin().arg("analyze").args(args).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!err.contains("panicked"), "{err}");
    (out.status.code().unwrap_or(-1), err)
}

#[test]
fn bad_input_is_one_clear_line_and_a_nonzero_exit() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("nope");
    let (_, e) = analyze_err(&[missing.to_str().unwrap(), "--roi", "0,0,10,10"]);
    assert!(e.contains("nope") && e.contains("no such"), "{e}");

    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let (_, e) = analyze_err(&[empty.to_str().unwrap(), "--roi", "0,0,10,10"]);
    assert!(e.contains("holds no frame"), "{e}");

    let dir = tmp.path().join("seq");
    generate("patch-0.5", &dir);
    let (_, e) = analyze_err(&[dir.to_str().unwrap(), "--roi", "100,100,500,20"]);
    assert!(e.contains("--roi #0") && e.contains("does not fit"), "{e}");

    let (_, e) = analyze_err(&[dir.to_str().unwrap(), "--roi", "1,2,3"]);
    assert!(e.contains("X,Y,W,H"), "{e}");

    // A frame of another size in the folder.
    image::GrayImage::new(10, 10)
        .save(dir.join("frame_99999.png"))
        .unwrap();
    let (_, e) = analyze_err(&[dir.to_str().unwrap(), "--roi", "40,40,40,40"]);
    assert!(e.contains("frame_99999.png") && e.contains("10x10"), "{e}");
    std::fs::remove_file(dir.join("frame_99999.png")).unwrap();

    // An unreadable file.
    std::fs::write(dir.join("frame_99998.png"), b"not an image").unwrap();
    let (_, e) = analyze_err(&[dir.to_str().unwrap(), "--roi", "40,40,40,40"]);
    assert!(e.contains("frame_99998.png"), "{e}");
    std::fs::remove_file(dir.join("frame_99998.png")).unwrap();

    let (_, e) = analyze_err(&[
        dir.to_str().unwrap(),
        "--roi",
        "40,40,40,40",
        "--window",
        "2",
    ]);
    assert!(e.contains("window_px"), "{e}");
    let (_, e) = analyze_err(&[
        dir.to_str().unwrap(),
        "--roi",
        "40,40,40,40",
        "--ok-error-px",
        "0",
    ]);
    assert!(
        e.contains("ok_error_px") && e.contains("0.01 to 10 px"),
        "{e}"
    );

    // A flat region has nothing to track.
    let flat = tmp.path().join("flat");
    std::fs::create_dir(&flat).unwrap();
    for k in 0..2 {
        image::GrayImage::from_pixel(64, 64, image::Luma([100]))
            .save(flat.join(format!("{k}.png")))
            .unwrap();
    }
    let (_, e) = analyze_err(&[flat.to_str().unwrap(), "--roi", "10,10,40,40"]);
    assert!(e.contains("too little texture"), "{e}");
}

/// One bare region among good ones does not fail the run: it is named on standard error and
/// its samples are lost, the other targets are tracked as alone.
#[test]
fn a_bare_region_among_good_ones_is_lost_and_named_and_the_others_are_tracked() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("half-bare");
    std::fs::create_dir(&dir).unwrap();
    let shift = |k: u32| 0.8 * (0.3 * k as f64).sin();
    for k in 0..40u32 {
        let s = shift(k);
        let img = image::GrayImage::from_fn(176, 96, |x, y| {
            let (x, y) = (x as f64 - s, y as f64);
            let v = if x < 88.0 - s {
                128.0
                    + 40.0 * (0.35 * x + 0.2 * y).sin()
                    + 30.0 * (0.23 * y - 0.41 * x + 1.0).sin()
                    + 20.0 * (0.6 * x + 0.5 * y).sin()
            } else {
                100.0
            };
            image::Luma([v.round().clamp(0.0, 255.0) as u8])
        });
        img.save(dir.join(format!("{k:03}.png"))).unwrap();
    }
    let run = |rois: &[&str]| {
        let mut c = bin();
        c.arg("analyze").arg(&dir).arg("--quiet");
        for r in rois {
            c.args(["--roi", r]);
        }
        c.output().unwrap()
    };
    let both = run(&["14,14,60,60", "100,14,60,60"]);
    let err = String::from_utf8_lossy(&both.stderr);
    assert!(both.status.success(), "{err}");
    assert!(
        err.contains("--roi #1 (100,14,60,60)")
            && err.contains("too little texture")
            && err.contains("lost"),
        "{err}"
    );
    let alone = run(&["14,14,60,60"]);
    assert!(alone.status.success());
    let rows = |out: &[u8], target: &str| -> Vec<Vec<String>> {
        String::from_utf8_lossy(out)
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(String::from).collect::<Vec<_>>())
            .filter(|f| f[2] == target)
            .collect()
    };
    let bare = rows(&both.stdout, "1");
    assert_eq!(bare.len(), 40);
    assert!(bare.iter().all(|f| f[7] == "lost"), "{bare:?}");
    // Target 0: the same rows as tracked alone, and on the truth.
    let (good, solo) = (rows(&both.stdout, "0"), rows(&alone.stdout, "0"));
    assert_eq!(good, solo);
    for f in &good {
        let k: u32 = f[0].parse().unwrap();
        let dx: f64 = f[3].parse().unwrap();
        assert!(
            (dx - shift(k)).abs() < 0.05,
            "frame {k}: {dx} vs {}",
            shift(k)
        );
    }
}

#[test]
fn generate_refuses_a_full_folder_and_an_unknown_name() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("x"), "x").unwrap();
    let out = bin()
        .args(["generate", "mts-sine"])
        .arg(tmp.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not empty"));
    let out = bin()
        .args(["generate", "no-such-seq"])
        .arg(tmp.path().join("y"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("mts-sine"));
}

#[test]
fn a_calibration_file_gives_the_mm_columns() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("seq");
    let opts = generate("patch-0.5", &dir);
    let cal = tmp.path().join("scale.toml");
    std::fs::write(&cal, "[scale]\nmm_per_px_x = 0.5\nmm_per_px_y = 0.25\n").unwrap();
    let out = bin()
        .arg("analyze")
        .arg(&dir)
        .args(opts.split_whitespace())
        .arg("--calibration")
        .arg(&cal)
        .arg("--quiet")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let row: Vec<&str> = text.lines().nth(2).unwrap().split(',').collect();
    let (dx, dy): (f64, f64) = (row[3].parse().unwrap(), row[4].parse().unwrap());
    let (mx, my): (f64, f64) = (row[5].parse().unwrap(), row[6].parse().unwrap());
    assert!(
        (mx - 0.5 * dx).abs() < 1e-5 && (my - 0.25 * dy).abs() < 1e-5,
        "{row:?}"
    );

    std::fs::write(&cal, "[scale]\nmm_per_px_x = 0.5\nmm_per_py = 1\n").unwrap();
    let (_, e) = analyze_err(&[
        dir.to_str().unwrap(),
        "--roi",
        "40,40,40,40",
        "--calibration",
        cal.to_str().unwrap(),
    ]);
    assert!(e.contains("scale.toml"), "{e}");
}
