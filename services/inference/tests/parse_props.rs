//! Bad input for the model file parser (`Model::from_bytes`): arbitrary bytes, every kind of
//! truncation, mutated headers, hostile architecture sizes, non-finite normalisation bounds
//! and tensors of the wrong dims give an error naming the file (and the key or tensor), never
//! a panic, an overflow or an allocation of the address space.

use proptest::prelude::*;
use uuv_inference::{Model, ModelError};

/// The static-trained model (format version 1, the paper's 80 x 10 input): the shapes and
/// metadata edited below are its.
const SHIPPED: &[u8] = include_bytes!("../../../models/static.safetensors");
/// The default model, through its link (`models/default.safetensors`).
const DEFAULT: &[u8] = include_bytes!("../../../models/default.safetensors");

fn check(bytes: &[u8]) -> Option<String> {
    match Model::from_bytes(bytes, "m.safetensors") {
        Ok(_) => None,
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.starts_with("m.safetensors: "), "{msg}");
            assert!(msg.len() > "m.safetensors: xx".len(), "{msg}");
            Some(msg)
        }
    }
}

/// The header (`8`-byte length + JSON) of a safetensors file and the data after it.
fn split(bytes: &[u8]) -> (serde_json::Value, &[u8]) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    (serde_json::from_slice(&bytes[8..8 + n]).unwrap(), &bytes[8 + n..])
}

fn join(header: &serde_json::Value, data: &[u8]) -> Vec<u8> {
    let h = serde_json::to_vec(header).unwrap();
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&h);
    out.extend_from_slice(data);
    out
}

/// The shipped file with metadata `key` replaced.
fn with_meta(key: &str, value: &str) -> Vec<u8> {
    let (mut h, data) = split(SHIPPED);
    h["__metadata__"][key] = serde_json::Value::String(value.to_string());
    join(&h, data)
}

/// Byte ranges of the numbers in a JSON text (outside strings).
fn json_numbers(text: &str) -> Vec<std::ops::Range<usize>> {
    let b = text.as_bytes();
    let (mut out, mut i, mut in_str) = (Vec::new(), 0, false);
    while i < b.len() {
        match b[i] {
            b'"' => in_str = !in_str,
            c if !in_str && (c.is_ascii_digit() || c == b'-') => {
                let mut j = i + 1;
                while j < b.len() && (b[j].is_ascii_digit() || b".eE+-".contains(&b[j])) {
                    j += 1;
                }
                out.push(i..j);
                i = j;
                continue;
            }
            _ => {}
        }
        i += 1;
    }
    out
}

fn meta(key: &str) -> String {
    let (h, _) = split(SHIPPED);
    h["__metadata__"][key].as_str().unwrap().to_string()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        prop_assert!(check(&bytes).is_some());
    }

    #[test]
    fn arbitrary_header_never_panics(
        len in prop_oneof![Just(None), (0u64..u64::MAX).prop_map(Some)],
        json in "\\{(\"[a-z._]{0,8}\":(\\{\"dtype\":\"(F32|F16|I64)\",\"shape\":\\[[0-9,]{0,12}\\],\"data_offsets\":\\[[0-9,]{0,12}\\]\\}|[0-9]{1,3}|\"[a-z]*\"),?){0,3}\\}",
        tail in proptest::collection::vec(any::<u8>(), 0..64),
    ) {
        let mut b = len.unwrap_or(json.len() as u64).to_le_bytes().to_vec();
        b.extend_from_slice(json.as_bytes());
        b.extend_from_slice(&tail);
        check(&b);
    }

    /// Any prefix of the shipped file is a truncated file, never a model.
    #[test]
    fn truncated_file_is_an_error(n in 0usize..SHIPPED.len()) {
        let msg = check(&SHIPPED[..n]).expect("a prefix is never a whole model");
        prop_assert!(msg.contains("truncated") || msg.contains("not a valid safetensors"), "{}", msg);
    }

    /// Random bytes of the header (length prefix and JSON) overwritten: an error or, if the
    /// edit hit a digit of the data offsets' spare formatting or the provenance, a model.
    #[test]
    fn mutated_header_never_panics(
        edits in proptest::collection::vec((0usize..3032, any::<u8>()), 1..6),
    ) {
        let mut b = SHIPPED.to_vec();
        for (at, v) in edits {
            b[at] = v;
        }
        check(&b);
    }

    /// Random bytes anywhere (mostly tensor data): NaN/inf weights are an error naming the tensor.
    #[test]
    fn mutated_data_never_panics(edits in proptest::collection::vec((0usize..SHIPPED.len(), any::<u8>()), 1..16)) {
        let mut b = SHIPPED.to_vec();
        for (at, v) in edits {
            b[at] = v;
        }
        if let Some(msg) = check(&b) {
            prop_assert!(msg.contains("tensor `") || msg.contains("metadata") || msg.contains("safetensors"), "{}", msg);
        }
    }

    /// Any integer in any architecture field: an error (architecture or shape), never a
    /// panic or a giant allocation; the same number back is the shipped model.
    #[test]
    fn any_architecture_number_is_checked(site in 0usize..64, v in prop_oneof![0u64..4096, any::<u64>()]) {
        let arch = meta("architecture");
        let sites = json_numbers(&arch);
        let at = &sites[site % sites.len()];
        let t = format!("{}{v}{}", &arch[..at.start], &arch[at.end..]);
        if let Some(msg) = check(&with_meta("architecture", &t)) {
            prop_assert!(msg.contains("architecture") || msg.contains("tensor `") || msg.contains("normalization"), "{}", msg);
        }
    }

    /// Any f64 text in any normalisation bound: finite in f32 or an error naming `normalization`.
    #[test]
    fn any_normalization_number_is_checked(site in 0usize..256, v in any::<f64>()) {
        let norm = meta("normalization");
        let sites = json_numbers(&norm);
        let at = &sites[site % sites.len()];
        let t = format!("{}{v:e}{}", &norm[..at.start], &norm[at.end..]);
        match check(&with_meta("normalization", &t)) {
            None => prop_assert!((v as f32).is_finite()),
            Some(msg) => prop_assert!(msg.contains("metadata `normalization` invalid"), "{}", msg),
        }
    }
}

/// Hostile sizes in the architecture: errors naming the field, before any allocation (found:
/// `out_channels = 1e12` aborted the process allocating ~500 GB; `usize::MAX` overflowed).
#[test]
fn huge_architecture_sizes_are_errors_naming_the_field() {
    let arch = meta("architecture");
    for (from, field) in [
        ("\"out_channels\":8", "conv.out_channels"),
        ("\"input_height\":80", "input_height"),
        ("\"dense_hidden\":[64]", "dense_hidden"),
        ("\"side_inputs\":22", "side_inputs"),
    ] {
        for huge in ["1000000000000", "4294967296", "18446744073709551615", "9223372036854775807"] {
            let key = from.split(':').next().unwrap();
            let to = if from.ends_with(']') {
                format!("{key}:[{huge}]")
            } else {
                format!("{key}:{huge}")
            };
            let t = arch.replacen(from, &to, 1);
            assert_ne!(t, arch, "{from}");
            let msg = check(&with_meta("architecture", &t)).expect("huge accepted");
            assert!(
                msg.contains(&format!("`{field}`")) && msg.contains("too large"),
                "{from} -> {huge}: {msg}"
            );
        }
    }
    for bad in ["-1", "1.5", "1e3", "NaN", "null", "\"8\""] {
        let t = arch.replacen("\"out_channels\":8", &format!("\"out_channels\":{bad}"), 1);
        let msg = check(&with_meta("architecture", &t)).expect("bad accepted");
        assert!(msg.contains("metadata `architecture` invalid"), "{bad}: {msg}");
    }
}

/// Non-finite and f32-overflowing normalisation bounds.
#[test]
fn non_finite_normalization_names_the_key() {
    let norm = meta("normalization");
    for bad in ["1e39", "-1e39", "1e400", "NaN", "Infinity", "null"] {
        let t = norm.replacen("\"grid_max\":120.0", &format!("\"grid_max\":{bad}"), 1);
        assert_ne!(t, norm);
        let msg = check(&with_meta("normalization", &t)).expect("bad bound accepted");
        assert!(msg.contains("metadata `normalization` invalid"), "{bad}: {msg}");
    }
    // a huge but finite f32 bound is a (strange) legitimate normalisation
    let t = norm.replacen("\"grid_max\":120.0", "\"grid_max\":3e38", 1);
    assert!(check(&with_meta("normalization", &t)).is_none());
}

/// Tensors with the wrong dims (same byte count, or a count that does not match the bytes),
/// a wrong dtype, a missing or an extra tensor.
#[test]
fn wrong_shapes_are_errors_naming_the_tensor() {
    let (h0, data) = split(SHIPPED);
    let cases: [(&str, serde_json::Value, &str); 5] = [
        ("fc1.weight", serde_json::json!([1622, 64]), "tensor `fc1.weight` has shape [1622, 64]"),
        ("fc1.weight", serde_json::json!([103808]), "tensor `fc1.weight` has shape [103808]"),
        ("conv2.weight", serde_json::json!([16, 8, 9]), "tensor `conv2.weight` has shape"),
        ("conv1.weight", serde_json::json!([8, 1, 3, 4]), "not a valid safetensors"),
        ("fc2.bias", serde_json::json!([]), "not a valid safetensors"),
    ];
    for (name, shape, want) in cases {
        let mut h = h0.clone();
        h[name]["shape"] = shape.clone();
        let msg = check(&join(&h, data)).expect("wrong shape accepted");
        assert!(msg.contains(want), "{name} {shape}: {msg}");
    }
    let mut h = h0.clone();
    h["fc2.bias"]["dtype"] = "I32".into();
    let msg = check(&join(&h, data)).unwrap();
    assert!(msg.contains("tensor `fc2.bias` has dtype"), "{msg}");
    let mut h = h0.clone();
    let end = data.len();
    h["conv9.weight"] =
        serde_json::json!({"dtype": "F32", "shape": [2], "data_offsets": [end, end + 8]});
    let mut more = data.to_vec();
    more.extend_from_slice(&[0; 8]);
    let msg = check(&join(&h, &more)).unwrap();
    assert!(msg.contains("conv9.weight"), "{msg}");
    let mut h = h0.clone();
    h.as_object_mut().unwrap().remove("fc2.weight");
    let msg = check(&join(&h, data)).unwrap();
    // its bytes are still there: the container itself is incomplete
    assert!(msg.contains("fc2.weight") || msg.contains("not fully covered"), "{msg}");
    assert!(matches!(
        Model::from_bytes(&with_meta("format_version", "3"), "m"),
        Err(ModelError::UnsupportedVersion { .. })
    ));
    assert!(check(SHIPPED).is_none(), "the shipped model loads");
}

/// The default model (a link to the suite's best, a motion-aware version-2 file) loads, and
/// its truncations and header edits are errors as for the static file.
#[test]
fn the_default_model_loads_and_its_edits_are_errors() {
    let m = Model::from_bytes(DEFAULT, "default").expect("the default model loads");
    assert!(!m.inputs().is_standard(), "the default reads predicted scans (version 2)");
    let (h, data) = split(DEFAULT);
    assert_eq!(h["__metadata__"]["format_version"], "2");
    for n in [0, 7, 8, 100, DEFAULT.len() - data.len(), DEFAULT.len() - 1] {
        assert!(check(&DEFAULT[..n]).is_some(), "prefix of {n} bytes accepted");
    }
    let mut h2 = h.clone();
    h2["__metadata__"]["inputs"] = "{\"predicted_horizons_s\": [-4.0]}".into();
    assert!(check(&join(&h2, data)).is_some(), "a layout that does not fit the grid accepted");
}
