//! `[[reference]]` in the daemon config: several reference regions, checked like targets,
//! refused beside `reference_roi`, and what the pipeline tracks with.

#![allow(clippy::unwrap_used)]

use dispwatch::config::Config;

const HEAD: &str = r#"
[source]
kind = "synthetic"
width_px = 640
height_px = 480
fps = 10.0

[[target]]
name = "a"
roi = [200, 200, 64, 64]
"#;

#[test]
fn several_references_reach_the_pipeline_in_order() {
    let text = format!(
        "{HEAD}\n[[reference]]\nname = \"left\"\nroi = [10, 10, 48, 48]\n\n[[reference]]\nroi = [560, 400, 64, 64]\n"
    );
    let cfg = Config::parse(&text, "t.toml").unwrap();
    assert_eq!(cfg.references.len(), 2);
    assert_eq!(cfg.references[0].name.as_deref(), Some("left"));
    assert_eq!(cfg.references[1].name, None);
    let s = cfg.pipeline_settings();
    let rois: Vec<[u32; 4]> = s
        .reference_rois()
        .iter()
        .map(|r| [r.x, r.y, r.w, r.h])
        .collect();
    assert_eq!(rois, vec![[10, 10, 48, 48], [560, 400, 64, 64]]);
    assert_eq!(cfg.reference().map(|r| r.x), Some(10));
    // A reference_motion alarm is accepted with [[reference]] as with reference_roi.
    let with_alarm = format!(
        "{text}\n[[alarm]]\nid = \"shake\"\nkind = \"reference_motion\"\nalarm = {{ trigger_px = 3.0, clear_px = 1.0 }}\n"
    );
    Config::parse(&with_alarm, "t.toml").unwrap_or_else(|e| panic!("{e}"));
}

#[test]
fn the_single_reference_roi_still_works() {
    let text = format!("reference_roi = [10, 10, 48, 48]\n{HEAD}");
    let s = Config::parse(&text, "t.toml").unwrap().pipeline_settings();
    assert_eq!(s.reference_rois().len(), 1);
    assert!(s.references.is_empty());
}

#[test]
fn both_forms_at_once_is_an_error_naming_the_keys() {
    let text = format!(
        "reference_roi = [10, 10, 48, 48]\n{HEAD}\n[[reference]]\nroi = [560, 400, 64, 64]\n"
    );
    let e = Config::parse(&text, "t.toml").unwrap_err();
    let msg = e.to_string();
    assert_eq!(e.key(), Some("reference"), "{msg}");
    assert!(
        msg.contains("reference_roi") && msg.contains("[[reference]]"),
        "{msg}"
    );
    assert!(e.line().is_some(), "{msg}");
}

#[test]
fn a_reference_outside_the_frame_names_its_key_and_line() {
    let text = format!(
        "{HEAD}\n[[reference]]\nroi = [10, 10, 48, 48]\n\n[[reference]]\nname = \"far\"\nroi = [600, 400, 64, 64]\n"
    );
    let e = Config::parse(&text, "t.toml").unwrap_err();
    let msg = e.to_string();
    assert_eq!(e.key(), Some("reference[1].roi"), "{msg}");
    let want = text
        .lines()
        .position(|l| l.starts_with("roi = [600"))
        .unwrap()
        + 1;
    assert_eq!(e.line(), Some(want), "{msg}");
    assert!(msg.contains("640x480"), "{msg}");
}

#[test]
fn a_small_reference_or_an_unknown_key_is_refused() {
    let small = format!("{HEAD}\n[[reference]]\nroi = [10, 10, 4, 48]\n");
    let e = Config::parse(&small, "t.toml").unwrap_err();
    assert_eq!(e.key(), Some("reference[0].roi"), "{e}");
    assert!(e.to_string().contains("at least 8 px"), "{e}");
    let unknown = format!("{HEAD}\n[[reference]]\nroi = [10, 10, 48, 48]\nsize = 3\n");
    let e = Config::parse(&unknown, "t.toml").unwrap_err();
    assert!(e.to_string().contains("size"), "{e}");
}

#[test]
fn the_commented_example_in_v4l2_camera_toml_parses() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/v4l2-camera.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    // Uncomment the [[reference]] example and drop reference_roi (one or the other).
    let mut out = String::new();
    let mut in_example = false;
    for line in text.lines() {
        if line.starts_with("reference_roi") {
            continue;
        }
        if line.starts_with("# [[reference]]") {
            in_example = true;
        } else if !line.starts_with("# ") {
            in_example = false;
        }
        if in_example {
            out.push_str(line.trim_start_matches("# "));
        } else {
            out.push_str(line);
        }
        out.push('\n');
    }
    let cfg = Config::parse(&out, "v4l2-camera.toml, example uncommented")
        .unwrap_or_else(|e| panic!("{e}\n{out}"));
    assert_eq!(cfg.references.len(), 2);
    assert_eq!(cfg.references[0].name.as_deref(), Some("pier-left"));
}
