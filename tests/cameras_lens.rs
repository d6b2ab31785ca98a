//! Lens distortion in the daemon: `[scale]` takes what `dispwatch calibrate --out` writes, and
//! the daemon's millimetres equal `analyze --calibration`'s for the same frames.
#![allow(clippy::unwrap_used)]

mod frames;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use dispwatch::calib::Calibration;
use dispwatch::config::Config;
use dispwatch::pipeline::{self, StreamItem};

const FRAMES: u64 = 12;

/// A strong barrel lens (k1 = -0.35 on a 320x240 frame): at the corner target the local scale
/// differs from the centre's by tens of percent, so a daemon ignoring it would be far off.
const CALIBRATION: &str = "# written by dispwatch calibrate
[scale]
mm_per_px_x = 0.25
mm_per_px_y = 0.26

[distortion]
fx = 260.0
fy = 262.0
cx = 161.0
cy = 119.0
k1 = -0.35
k2 = 0.08
p1 = 0.001
p2 = -0.0005
k3 = 0.0
";

/// The synthetic scene whose frames both runs read (as a folder), with a corner target and a
/// central one.
fn scene_toml() -> &'static str {
    "[source]\nkind = \"synthetic\"\nwidth_px = 320\nheight_px = 240\nfps = 10.0\namplitude_px = 2.5\nfrequency_hz = 1.0\ndirection_deg = 30.0\nseed = 7\n\
     [[target]]\nname = \"corner\"\nroi = [8, 8, 56, 56]\n[[target]]\nname = \"centre\"\nroi = [132, 92, 56, 56]\n"
}

const TARGETS: &str = "[[target]]\nname = \"corner\"\nroi = [8, 8, 56, 56]\n[[target]]\nname = \"centre\"\nroi = [132, 92, 56, 56]\n[pipeline]\ndrop_policy = \"block\"\n";

/// `(frame, target) -> (dx_mm, dy_mm)` from `analyze`'s CSV.
fn analyze_mm(dir: &Path, calib: &Path) -> Vec<(usize, usize, f64, f64, f64, f64)> {
    let out = Command::new(env!("CARGO_BIN_EXE_dispwatch"))
        .arg("analyze")
        .arg(dir)
        .args(["--roi", "8,8,56,56", "--roi", "132,92,56,56", "--quiet"])
        .arg("--calibration")
        .arg(calib)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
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
                f[5].parse().unwrap(),
                f[6].parse().unwrap(),
            )
        })
        .collect()
}

/// The daemon's pipeline on the same folder with `scale` as its `[scale]` section.
fn daemon_mm(dir: &Path, scale: &str) -> Vec<(usize, usize, f64, f64, f64, f64)> {
    let text = format!(
        "[source]\nkind = \"replay\"\npath = \"{}\"\npace = \"fast\"\n{scale}\n{TARGETS}",
        dir.display()
    );
    let cfg = Config::parse(&text, "lens").unwrap();
    let p = pipeline::prepare(&cfg, pipeline::open_source(&cfg), Default::default()).unwrap();
    let mut sub = p.handle().subscribe();
    let h = p.start().unwrap();
    let mut rows = Vec::new();
    let mut frame = 0usize;
    while (frame as u64) < FRAMES {
        match sub.blocking_recv() {
            Some(StreamItem::Batch(b)) => {
                for s in &b.samples {
                    rows.push((
                        frame,
                        s.target,
                        s.dx_px,
                        s.dy_px,
                        s.dx_mm.unwrap(),
                        s.dy_mm.unwrap(),
                    ));
                }
                frame += 1;
            }
            other => panic!("{other:?}"),
        }
    }
    h.shutdown_blocking(Duration::from_secs(20));
    rows
}

/// Region centres of the two targets, where both convert.
const CENTRES: [(f64, f64); 2] = [(35.5, 35.5), (159.5, 119.5)];

fn assert_same_mm(
    analyze: &[(usize, usize, f64, f64, f64, f64)],
    daemon: &[(usize, usize, f64, f64, f64, f64)],
    calib: &Calibration,
) {
    assert_eq!(analyze.len(), daemon.len());
    let worst_px = analyze
        .iter()
        .zip(daemon)
        .map(|(a, d)| (a.2 - d.2).abs().max((a.3 - d.3).abs()))
        .fold(0.0, f64::max);
    println!("largest px difference analyze vs daemon: {worst_px:e}");
    for (a, d) in analyze.iter().zip(daemon) {
        assert_eq!((a.0, a.1), (d.0, d.1));
        // The daemon's conversion is analyze's, to the last bit, on the daemon's own pixels.
        let mm = calib.displacement_mm(CENTRES[d.1], (d.2, d.3)).unwrap();
        assert_eq!(mm, (d.4, d.5), "{d:?}");
        // The two trackers agree to their convergence tolerance (the daemon also tracks frame
        // 0 against itself, which seeds the next solve slightly differently), and so do the
        // millimetres, scaled by at most 0.3 mm/px here.
        assert!(
            (a.2 - d.2).abs() < 2e-3 && (a.3 - d.3).abs() < 2e-3,
            "px {a:?} vs {d:?}"
        );
        assert!(
            (a.4 - d.4).abs() < 6e-4 && (a.5 - d.5).abs() < 6e-4,
            "mm {a:?} vs {d:?}"
        );
    }
}

#[test]
fn the_daemon_applies_the_lens_model_exactly_as_analyze() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("frames");
    let scene = Config::parse(scene_toml(), "scene").unwrap();
    frames::write_frames(&dir, &frames::scene_frames(&scene, FRAMES));
    let calib = tmp.path().join("camera.toml");
    std::fs::write(&calib, CALIBRATION).unwrap();

    let analyze = analyze_mm(&dir, &calib);
    assert_eq!(analyze.len(), 2 * FRAMES as usize);

    // The file itself, and the same tables inline under [scale].
    let from_file = daemon_mm(
        &dir,
        &format!("[scale]\ncalibration_file = \"{}\"\n", calib.display()),
    );
    let c = Calibration::load_toml(&calib).unwrap();
    assert_same_mm(&analyze, &from_file, &c);
    let inline = CALIBRATION.replace("[distortion]", "[scale.distortion]");
    assert_same_mm(&analyze, &daemon_mm(&dir, &inline), &c);

    // The lens matters at the corner: the plain scale would be off by more than 10 % there
    // on the frame of largest motion, while at the centre it is within 2 %.
    let far = from_file
        .iter()
        .filter(|r| r.1 == 0)
        .max_by(|a, b| a.2.hypot(a.3).total_cmp(&b.2.hypot(b.3)))
        .unwrap();
    let plain = far.2.hypot(far.3) * 0.25;
    let lens = far.4.hypot(far.5);
    assert!(
        (plain - lens).abs() > 0.1 * lens,
        "corner: {plain} mm plain vs {lens} mm"
    );
    let mid = from_file
        .iter()
        .filter(|r| r.1 == 1)
        .max_by(|a, b| a.2.hypot(a.3).total_cmp(&b.2.hypot(b.3)))
        .unwrap();
    assert!(mid.2.hypot(mid.3) > 1.0, "{mid:?}");
    assert!(
        (mid.2 * 0.25 - mid.4).abs() < 0.05 * mid.4.abs().max(0.1),
        "{mid:?}"
    );
}

#[test]
fn scale_section_errors_name_the_file_and_the_combination() {
    let tmp = tempfile::tempdir().unwrap();
    let base = "[source]\nkind = \"synthetic\"\nwidth_px = 320\nheight_px = 240\n";
    let t = "[[target]]\nname = \"t\"\nroi = [8, 8, 56, 56]\n";
    let missing = tmp.path().join("nope.toml");
    let e = Config::parse(
        &format!(
            "{base}[scale]\ncalibration_file = \"{}\"\n{t}",
            missing.display()
        ),
        "c.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("nope.toml") && e.contains("calibration_file"),
        "{e}"
    );
    let calib = tmp.path().join("camera.toml");
    std::fs::write(&calib, CALIBRATION).unwrap();
    let e = Config::parse(
        &format!(
            "{base}[scale]\nmm_per_px = 0.1\ncalibration_file = \"{}\"\n{t}",
            calib.display()
        ),
        "c.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("one or the other"), "{e}");
    let e = Config::parse(
        &format!("{base}[scale.distortion]\nfx = 260.0\nfy = 262.0\ncx = 161.0\ncy = 119.0\nk1 = -0.35\nk2 = 0.0\np1 = 0.0\np2 = 0.0\n{t}"),
        "c.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("needs the factors"), "{e}");
    let e = Config::parse(
        &format!("{base}[scale]\nmm_per_px = 0.1\n[scale.distortion]\nfx = -1.0\nfy = 262.0\ncx = 161.0\ncy = 119.0\nk1 = 0.0\nk2 = 0.0\np1 = 0.0\np2 = 0.0\n{t}"),
        "c.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("fx"), "{e}");
    // A good file gives the factors the alarms and the synthetic amplitude use.
    let c = Config::parse(
        &format!(
            "{base}[scale]\ncalibration_file = \"{}\"\n{t}",
            calib.display()
        ),
        "c.toml",
    )
    .unwrap();
    assert_eq!(c.scale.factors(), Some((0.25, 0.26)));
    assert!(c.scale.calibration().unwrap().distortion.is_some());
}
