//! Bytes -> UTF-8 -> the camera-file parsers (OpenCV YAML and JSON intrinsics): `Ok` or an
//! error naming the file, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let p = std::path::Path::new("fuzz.yaml");
        let _ = dispwatch::calib::camera_file::parse_camera_yaml(text, p);
        let _ = dispwatch::calib::camera_file::parse_camera_json(text, p);
    }
});
