//! Loading a camera matrix and distortion coefficients from the files calibration tools write:
//! OpenCV FileStorage YAML (`%YAML:1.0`, `!!opencv-matrix` with `rows`, `cols`, `dt`, `data`),
//! the same layout without tags (ROS `camera_info` YAML), and JSON
//! (`{"camera_matrix": [[..],[..],[..]], "dist_coeffs": [..]}`, a flat 9-list, or OpenCV's
//! JSON FileStorage `{"rows": 3, "cols": 3, "data": [..]}` objects).
//!
//! The YAML reader understands only that subset: top-level `key: value` lines and, below a key,
//! an indented block of `key: value` lines whose `data: [ ... ]` list may span lines. Other
//! top-level keys (image size, reprojection error, per-view extrinsics) are skipped unread.

use std::path::Path;

use super::{CalibError, Distortion};

/// Names under which tools store the camera matrix.
const CAMERA_MATRIX_KEYS: &[&str] = &["camera_matrix", "cameraMatrix", "K"];
/// Names under which tools store the distortion coefficients.
const DISTORTION_KEYS: &[&str] = &[
    "distortion_coefficients",
    "dist_coeffs",
    "distCoeffs",
    "dist_coeff",
    "D",
];

/// Reads `path`: JSON when it ends in `.json` or its first non-blank character is `{`, YAML
/// otherwise.
pub fn load_camera_file(path: &Path) -> Result<Distortion, CalibError> {
    let text = std::fs::read_to_string(path).map_err(|e| CalibError::Read {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    let is_json = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.eq_ignore_ascii_case("json"))
        .unwrap_or(false)
        || text.trim_start().starts_with('{');
    if is_json {
        parse_camera_json(&text, path)
    } else {
        parse_camera_yaml(&text, path)
    }
}

/// One numeric matrix read from a file, with the line it started on.
struct MatrixValue {
    key: String,
    line: usize,
    rows: Option<usize>,
    cols: Option<usize>,
    data: Vec<f64>,
}

fn file_error(path: &Path, line: usize, key: &str, reason: impl Into<String>) -> CalibError {
    CalibError::CameraFile {
        path: path.to_path_buf(),
        line,
        key: key.to_string(),
        reason: reason.into(),
    }
}

fn missing(path: &Path, keys: &[&str]) -> CalibError {
    CalibError::CameraFileMissing {
        path: path.to_path_buf(),
        keys: keys.join("' / '"),
    }
}

/// A top-level YAML entry: `key: inline` on `line`, then its indented lines.
struct YamlEntry<'a> {
    key: &'a str,
    line: usize,
    inline: &'a str,
    children: Vec<(usize, usize, &'a str)>,
}

fn split_key(s: &str) -> Option<(&str, &str)> {
    let (k, v) = s.split_once(':')?;
    let k = k.trim().trim_matches('"').trim_matches('\'');
    if k.is_empty() || k.contains(' ') {
        return None;
    }
    Some((k, v.trim()))
}

fn yaml_entries<'a>(text: &'a str, path: &Path) -> Result<Vec<YamlEntry<'a>>, CalibError> {
    let mut entries: Vec<YamlEntry<'a>> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let body = raw.trim_end();
        let trimmed = body.trim_start();
        if trimmed.is_empty()
            || trimmed.starts_with('#')
            || trimmed.starts_with('%')
            || trimmed == "---"
            || trimmed == "..."
        {
            continue;
        }
        let indent = body.len() - trimmed.len();
        if indent == 0 {
            let (key, inline) = split_key(trimmed).ok_or_else(|| {
                file_error(
                    path,
                    line,
                    trimmed,
                    "expected a top-level 'key: value' line",
                )
            })?;
            entries.push(YamlEntry {
                key,
                line,
                inline,
                children: Vec::new(),
            });
        } else {
            match entries.last_mut() {
                Some(e) => e.children.push((line, indent, trimmed)),
                None => {
                    return Err(file_error(
                        path,
                        line,
                        trimmed,
                        "indented line before any top-level key",
                    ))
                }
            }
        }
    }
    Ok(entries)
}

/// Parses a flow list of numbers, nested brackets flattened: `[1, 2., -3e+01]`.
fn parse_number_list(s: &str, path: &Path, line: usize, key: &str) -> Result<Vec<f64>, CalibError> {
    let s = s.trim();
    if !s.starts_with('[') || !s.ends_with(']') {
        return Err(file_error(
            path,
            line,
            key,
            format!("expected a list of numbers in [ ], found '{s}'"),
        ));
    }
    let flat: String = s
        .chars()
        .map(|c| if c == '[' || c == ']' { ' ' } else { c })
        .collect();
    let mut out = Vec::new();
    for item in flat.split(',') {
        let item = item.trim();
        if item.is_empty() {
            continue;
        }
        let v: f64 = item
            .parse()
            .map_err(|_| file_error(path, line, key, format!("'{item}' is not a number")))?;
        if !v.is_finite() {
            return Err(file_error(
                path,
                line,
                key,
                format!("'{item}' is not finite"),
            ));
        }
        out.push(v);
    }
    Ok(out)
}

fn yaml_matrix(e: &YamlEntry<'_>, path: &Path) -> Result<MatrixValue, CalibError> {
    let mut m = MatrixValue {
        key: e.key.to_string(),
        line: e.line,
        rows: None,
        cols: None,
        data: Vec::new(),
    };
    let inline = e.inline.trim_start_matches("!!opencv-matrix").trim();
    if inline.starts_with('[') {
        m.data = parse_number_list(inline, path, e.line, e.key)?;
        return Ok(m);
    }
    if !inline.is_empty() {
        return Err(file_error(
            path,
            e.line,
            e.key,
            format!("expected '!!opencv-matrix' or a list of numbers, found '{inline}'"),
        ));
    }
    // Group child lines into `subkey: value` items; a line that does not start a new item at
    // the block's indent continues the previous value (a `data` list over several lines).
    let base = e.children.first().map(|c| c.1).unwrap_or(0);
    let mut items: Vec<(usize, &str, String)> = Vec::new();
    for &(line, indent, text) in &e.children {
        match split_key(text) {
            Some((k, v)) if indent == base => items.push((line, k, v.to_string())),
            _ => match items.last_mut() {
                Some(last) => {
                    last.2.push(' ');
                    last.2.push_str(text);
                }
                None => {
                    return Err(file_error(
                        path,
                        line,
                        e.key,
                        format!("unexpected '{text}'"),
                    ))
                }
            },
        }
    }
    let mut have_data = false;
    for (line, k, v) in &items {
        let full = format!("{}.{}", e.key, k);
        let count = |v: &str| -> Result<usize, CalibError> {
            v.parse::<usize>()
                .map_err(|_| file_error(path, *line, &full, format!("'{v}' is not a whole number")))
        };
        match *k {
            "rows" => m.rows = Some(count(v)?),
            "cols" => m.cols = Some(count(v)?),
            "data" => {
                m.data = parse_number_list(v, path, *line, &full)?;
                have_data = true;
            }
            "dt" if !matches!(v.trim_matches('"'), "d" | "f") => {
                return Err(file_error(
                    path,
                    *line,
                    &full,
                    format!("element type '{v}' is not supported (expected d or f)"),
                ));
            }
            _ => {}
        }
    }
    if !have_data {
        return Err(file_error(
            path,
            e.line,
            e.key,
            "the matrix has no 'data: [...]' list",
        ));
    }
    Ok(m)
}

/// Parses OpenCV FileStorage YAML (or ROS `camera_info` YAML).
pub fn parse_camera_yaml(text: &str, path: &Path) -> Result<Distortion, CalibError> {
    let entries = yaml_entries(text, path)?;
    let find = |keys: &[&str]| -> Result<MatrixValue, CalibError> {
        let e = entries
            .iter()
            .find(|e| keys.contains(&e.key))
            .ok_or_else(|| missing(path, keys))?;
        yaml_matrix(e, path)
    };
    let k = find(CAMERA_MATRIX_KEYS)?;
    let d = find(DISTORTION_KEYS)?;
    build(k, d, path)
}

fn check_shape(m: &MatrixValue, path: &Path) -> Result<(), CalibError> {
    if let (Some(r), Some(c)) = (m.rows, m.cols) {
        if r * c != m.data.len() {
            return Err(file_error(
                path,
                m.line,
                &m.key,
                format!(
                    "rows x cols = {r} x {c} = {} but data holds {} values",
                    r * c,
                    m.data.len()
                ),
            ));
        }
    }
    Ok(())
}

fn build(k: MatrixValue, d: MatrixValue, path: &Path) -> Result<Distortion, CalibError> {
    check_shape(&k, path)?;
    check_shape(&d, path)?;
    if k.data.len() != 9 {
        return Err(file_error(
            path,
            k.line,
            &k.key,
            format!(
                "expected a 3x3 matrix (9 values), found {} values",
                k.data.len()
            ),
        ));
    }
    let v = &k.data;
    let matrix = [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]];
    if !matches!(d.data.len(), 4 | 5 | 8) {
        return Err(file_error(
            path,
            d.line,
            &d.key,
            format!(
                "{} distortion coefficients given; expected 4, 5 or 8 (k1 k2 p1 p2 [k3 [k4 k5 k6]])",
                d.data.len()
            ),
        ));
    }
    Distortion::new(matrix, &d.data).map_err(|e| file_error(path, k.line, &k.key, e.to_string()))
}

/// Line (1-based) where `"key"` first appears in JSON text, 0 when it does not.
fn json_line(text: &str, key: &str) -> usize {
    text.find(&format!("\"{key}\""))
        .map(|at| text[..at].matches('\n').count() + 1)
        .unwrap_or(0)
}

fn json_matrix(
    value: &serde_json::Value,
    key: &str,
    text: &str,
    path: &Path,
) -> Result<MatrixValue, CalibError> {
    let line = json_line(text, key);
    let mut m = MatrixValue {
        key: key.to_string(),
        line,
        rows: None,
        cols: None,
        data: Vec::new(),
    };
    let list = match value {
        serde_json::Value::Object(o) => {
            let dim = |name: &str| o.get(name).and_then(|v| v.as_u64()).map(|v| v as usize);
            m.rows = dim("rows");
            m.cols = dim("cols");
            o.get("data").ok_or_else(|| {
                file_error(path, line, key, "the matrix object has no \"data\" list")
            })?
        }
        other => other,
    };
    fn flatten(v: &serde_json::Value, out: &mut Vec<f64>) -> bool {
        match v {
            serde_json::Value::Array(a) => a.iter().all(|x| flatten(x, out)),
            serde_json::Value::Number(n) => match n.as_f64() {
                Some(f) if f.is_finite() => {
                    out.push(f);
                    true
                }
                _ => false,
            },
            _ => false,
        }
    }
    if !list.is_array() || !flatten(list, &mut m.data) {
        return Err(file_error(
            path,
            line,
            key,
            format!("expected a (nested) list of finite numbers, found {list}"),
        ));
    }
    Ok(m)
}

/// Parses a JSON camera file.
pub fn parse_camera_json(text: &str, path: &Path) -> Result<Distortion, CalibError> {
    let root: serde_json::Value = serde_json::from_str(text)
        .map_err(|e| file_error(path, e.line(), "", format!("invalid JSON: {e}")))?;
    let obj = root
        .as_object()
        .ok_or_else(|| file_error(path, 1, "", "expected a JSON object at the top level"))?;
    let find = |keys: &[&str]| -> Result<MatrixValue, CalibError> {
        let (k, v) = keys
            .iter()
            .find_map(|k| obj.get(*k).map(|v| (*k, v)))
            .ok_or_else(|| missing(path, keys))?;
        json_matrix(v, k, text, path)
    };
    let k = find(CAMERA_MATRIX_KEYS)?;
    let d = find(DISTORTION_KEYS)?;
    build(k, d, path)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests may panic on failure
    use super::*;

    const OPENCV_YAML: &str = "%YAML:1.0
---
calibration_time: \"Sat Dec 12 10:00:00 2026\"
image_width: 1920
image_height: 1080
flags: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 9.0e+02, 0., 9.55e+02, 0., 9.05e+02,
       5.45e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -2.8e-01, 9.0e-02, 8.0e-04, -5.0e-04, -1.2e-02 ]
avg_reprojection_error: 2.1e-01
per_view_reprojection_errors: !!opencv-matrix
   rows: 2
   cols: 1
   dt: f
   data: [ 0.2, 0.22 ]
";

    fn expected() -> Distortion {
        Distortion::new(
            [[900.0, 0.0, 955.0], [0.0, 905.0, 545.0], [0.0, 0.0, 1.0]],
            &[-0.28, 0.09, 0.0008, -0.0005, -0.012],
        )
        .unwrap()
    }

    #[test]
    fn opencv_yaml_loads() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cam.yml");
        std::fs::write(&p, OPENCV_YAML).unwrap();
        assert_eq!(load_camera_file(&p).unwrap(), expected());
    }

    #[test]
    fn ros_yaml_and_four_or_eight_coefficients_load() {
        let ros = "image_width: 1920
camera_name: cam0
camera_matrix:
  rows: 3
  cols: 3
  data: [900, 0, 955, 0, 905, 545, 0, 0, 1]
distortion_model: plumb_bob
dist_coeffs:
  rows: 1
  cols: 4
  data: [-0.28, 0.09, 0.0008, -0.0005]
";
        let d = parse_camera_yaml(ros, Path::new("ros.yaml")).unwrap();
        assert_eq!((d.fx, d.k1, d.k3), (900.0, -0.28, 0.0));
        let eight = ros.replace(
            "cols: 4\n  data: [-0.28, 0.09, 0.0008, -0.0005]",
            "cols: 8\n  data: [0.1, 0.01, 0, 0, 0.001, 0.2, 0.02, 0.003]",
        );
        let d = parse_camera_yaml(&eight, Path::new("ros.yaml")).unwrap();
        assert_eq!((d.k3, d.k4, d.k5, d.k6), (0.001, 0.2, 0.02, 0.003));
    }

    #[test]
    fn yaml_errors_name_file_line_and_key() {
        let p = Path::new("cam.yml");
        let bad = OPENCV_YAML.replace("5.45e+02", "5.45e+0x");
        let e = parse_camera_yaml(&bad, p).unwrap_err().to_string();
        assert!(
            e.contains("cam.yml: line 11: key 'camera_matrix.data'") && e.contains("5.45e+0x"),
            "{e}"
        );
        let bad = OPENCV_YAML.replace("rows: 5", "rows: 4");
        let e = parse_camera_yaml(&bad, p).unwrap_err().to_string();
        assert!(
            e.contains("line 13: key 'distortion_coefficients'") && e.contains("4 x 1"),
            "{e}"
        );
        let bad = OPENCV_YAML.replace("distortion_coefficients", "other");
        let e = parse_camera_yaml(&bad, p).unwrap_err().to_string();
        assert!(
            e.contains("'distortion_coefficients' / 'dist_coeffs'"),
            "{e}"
        );
        assert!(e.starts_with("cam.yml: no key"), "{e}");
        let bad = OPENCV_YAML.replace(
            "rows: 5\n   cols: 1\n   dt: d\n   data: [ -2.8e-01, 9.0e-02, 8.0e-04, -5.0e-04, -1.2e-02 ]",
            "rows: 3\n   cols: 1\n   dt: d\n   data: [ -2.8e-01, 9.0e-02, 8.0e-04 ]",
        );
        let e = parse_camera_yaml(&bad, p).unwrap_err().to_string();
        assert!(
            e.contains("line 13") && e.contains("3 distortion coefficients"),
            "{e}"
        );
    }

    #[test]
    fn json_forms_load() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cam.json");
        std::fs::write(
            &p,
            r#"{"camera_matrix": [[900, 0, 955], [0, 905, 545], [0, 0, 1]],
                "dist_coeffs": [-0.28, 0.09, 0.0008, -0.0005, -0.012]}"#,
        )
        .unwrap();
        assert_eq!(load_camera_file(&p).unwrap(), expected());
        let opencv_json = r#"{
  "camera_matrix": {"type_id": "opencv-matrix", "rows": 3, "cols": 3, "dt": "d",
                    "data": [900, 0, 955, 0, 905, 545, 0, 0, 1]},
  "distortion_coefficients": {"type_id": "opencv-matrix", "rows": 1, "cols": 5, "dt": "d",
                    "data": [-0.28, 0.09, 0.0008, -0.0005, -0.012]}
}"#;
        let d = parse_camera_json(opencv_json, Path::new("x.json")).unwrap();
        assert_eq!(d, expected());
    }

    #[test]
    fn json_errors_name_file_line_and_key() {
        let p = Path::new("cam.json");
        let e = parse_camera_json("{\"camera_matrix\": [1, 2,\n", p)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("cam.json: line 2") && e.contains("invalid JSON"),
            "{e}"
        );
        let e = parse_camera_json(
            "{\n\"camera_matrix\": [[900, 0], [0, 905]],\n\"dist_coeffs\": [0, 0, 0, 0]}",
            p,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("line 2: key 'camera_matrix'") && e.contains("found 4 values"),
            "{e}"
        );
        let e = parse_camera_json(
            "{\"camera_matrix\": [900, 0, 955, 0, 905, 545, 0, 0, 1],\n \"dist_coeffs\": [\"a\"]}",
            p,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("line 2: key 'dist_coeffs'"), "{e}");
    }
}
