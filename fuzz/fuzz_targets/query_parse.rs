//! Bytes -> UTF-8 -> the API's query parsers (history and stream): `Ok` or a 400 message
//! naming the parameter, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(q) = std::str::from_utf8(data) {
        if let Err(e) = dispwatch::api::query::history_params(Some(q)) {
            assert!(e.message.contains(&e.parameter));
        }
        if let Err(e) = dispwatch::api::query::stream_params(Some(q)) {
            assert!(e.message.contains(&e.parameter));
        }
    }
});
