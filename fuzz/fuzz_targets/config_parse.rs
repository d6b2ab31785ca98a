//! Bytes -> UTF-8 -> `Config::parse`: must return `Ok` or an error, never panic or hang.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = dispwatch::config::Config::parse(text, "fuzz");
    }
});
