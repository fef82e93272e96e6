//! `cargo +nightly fuzz run model`: any bytes into the model file parser
//! (`Model::from_bytes`: safetensors container, metadata, architecture, tensors).
//! It must return `Ok` or an error, never panic or allocate without bound.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Err(e) = uuv_inference::Model::from_bytes(data, "fuzz.safetensors") {
        assert!(e.to_string().starts_with("fuzz.safetensors: "));
    }
});
