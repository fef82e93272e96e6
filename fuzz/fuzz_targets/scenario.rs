//! `cargo +nightly fuzz run scenario`: any bytes into the scenario parser and validator
//! (`Scenario::from_toml_str`, which also generates a `[random]` section's rectangles).
//! It must return `Ok` or an error, never panic, hang or allocate without bound.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Err(e) = uuv_sonar::scenario::Scenario::from_toml_str(text, "fuzz.toml") {
            assert!(e.to_string().starts_with("fuzz.toml:"));
        }
    }
});
