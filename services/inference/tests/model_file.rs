//! The safetensors model file: round trip, the numpy-script transcription, and rejection of
//! broken files with typed errors that name the tensor or key.

use std::collections::HashMap;

use safetensors::tensor::{Dtype, TensorView};
use uuv_inference::engine::NetworkConfig;
use uuv_inference::model::{FORMAT_VERSION, Model, ModelError};
use uuv_inference::reference::RefModel;

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("uuv-inference-model-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// Re-serialises `bytes` after editing tensors and metadata.
fn rewrite(
    bytes: &[u8],
    edit_tensors: impl FnOnce(&mut Vec<(String, Vec<usize>, Vec<f32>)>),
    edit_meta: impl FnOnce(&mut HashMap<String, String>),
) -> Vec<u8> {
    let st = safetensors::SafeTensors::deserialize(bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes).unwrap();
    let mut meta = header.metadata().clone().unwrap();
    let mut tensors: Vec<(String, Vec<usize>, Vec<f32>)> = st
        .iter()
        .map(|(n, v)| {
            let d = v
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            (n.to_string(), v.shape().to_vec(), d)
        })
        .collect();
    edit_tensors(&mut tensors);
    edit_meta(&mut meta);
    let raw: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .into_iter()
        .map(|(n, s, d)| (n, s, d.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect();
    let views: Vec<(String, TensorView<'_>)> = raw
        .iter()
        .map(|(n, s, d)| (n.clone(), TensorView::new(Dtype::F32, s.clone(), d).unwrap()))
        .collect();
    safetensors::tensor::serialize(views, Some(meta)).unwrap()
}

fn model() -> Model {
    Model::random(NetworkConfig::default(), 77).unwrap()
}

#[test]
fn save_load_roundtrip_is_bit_identical_and_names_match_pytorch() {
    let m = model();
    let path = tmp("roundtrip.safetensors");
    m.save(&path).unwrap();
    let back = Model::load(&path).unwrap();
    assert_eq!(back.params(), m.params());
    assert_eq!(back.normalization(), m.normalization());
    assert_eq!(back.network(), m.network());
    assert_eq!(back.provenance(), "random initialisation, seed 77");
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut names = st.names();
    names.sort();
    assert_eq!(
        names,
        vec![
            "conv1.bias",
            "conv1.weight",
            "conv2.bias",
            "conv2.weight",
            "conv3.bias",
            "conv3.weight",
            "conv4.bias",
            "conv4.weight",
            "fc1.bias",
            "fc1.weight",
            "fc2.bias",
            "fc2.weight"
        ]
    );
    assert_eq!(st.tensor("conv2.weight").unwrap().shape(), &[16, 8, 3, 3]);
    assert_eq!(st.tensor("fc1.weight").unwrap().shape(), &[64, 1622]);
    assert_eq!(st.tensor("fc2.weight").unwrap().shape(), &[2, 64]);
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().clone().unwrap();
    assert_eq!(meta["format"], "uuv-cnn");
    // The paper's input is still written as version 1 (FORMAT_VERSION is the newest).
    assert_eq!(meta["format_version"], "1");
    assert_eq!(FORMAT_VERSION, 2);
    assert!(
        meta.contains_key("architecture")
            && meta.contains_key("normalization")
            && meta.contains_key("provenance")
    );
}

#[test]
fn numpy_transcription_on_a_saved_file_matches_the_engine() {
    // The reference reads the file with the safetensors crate only and runs the loops of the
    // numpy script in docs/model-format.md (NCHW, PyTorch weight layouts, f64).
    let m = model();
    let path = tmp("numpy.safetensors");
    m.save(&path).unwrap();
    let r = RefModel::from_bytes(&std::fs::read(&path).unwrap()).unwrap();
    let loaded = Model::load(&path).unwrap();
    let mut ws = loaded.workspace();
    let mut worst: f64 = 0.0;
    for k in 0..5u32 {
        let grid: Vec<f32> = (0..800).map(|i| ((i as u32 * 37 + k * 11) % 121) as f32).collect();
        let mut side = vec![0.4 - 0.2 * k as f32, 150.0 * k as f32];
        for t in 0..10 {
            side.extend_from_slice(&[0.02 * t as f32 - 0.1, 3.0 + 0.1 * k as f32]);
        }
        let mut out = [0.0f32; 2];
        loaded.forward(&mut ws, &grid, &side, &mut out);
        let want = r.forward(&grid, &side);
        worst = worst.max((out[0] as f64 - want[0]).abs()).max((out[1] as f64 - want[1]).abs());
    }
    println!("numpy transcription vs engine: max abs diff {worst:.2e}");
    assert!(worst < 1e-5);
}

fn load_err(bytes: &[u8]) -> ModelError {
    Model::from_bytes(bytes, "test.safetensors").unwrap_err()
}

#[test]
fn truncated_file_is_rejected() {
    let bytes = model().to_bytes(&[], &[]);
    for cut in [0, 5, 100, bytes.len() / 2, bytes.len() - 1] {
        let e = load_err(&bytes[..cut]);
        assert!(
            matches!(e, ModelError::Truncated { .. } | ModelError::Container { .. }),
            "cut {cut}: {e}"
        );
        assert!(e.to_string().contains("test.safetensors"));
    }
    assert!(matches!(load_err(&bytes[..bytes.len() - 1]), ModelError::Truncated { .. }));
}

#[test]
fn wrong_shape_is_rejected_naming_the_tensor() {
    let bytes = rewrite(
        &model().to_bytes(&[], &[]),
        |t| {
            let e = t.iter_mut().find(|e| e.0 == "fc1.weight").unwrap();
            e.1 = vec![1622, 64];
        },
        |_| {},
    );
    match load_err(&bytes) {
        ModelError::WrongShape { name, expected, found, .. } => {
            assert_eq!(name, "fc1.weight");
            assert_eq!(expected, vec![64, 1622]);
            assert_eq!(found, vec![1622, 64]);
        }
        e => panic!("{e}"),
    }
}

#[test]
fn missing_and_unexpected_tensors_are_rejected() {
    let base = model().to_bytes(&[], &[]);
    let bytes = rewrite(&base, |t| t.retain(|e| e.0 != "conv3.bias"), |_| {});
    let e = load_err(&bytes);
    assert!(matches!(&e, ModelError::MissingTensor { name, .. } if name == "conv3.bias"), "{e}");
    assert!(e.to_string().contains("conv3.bias"));
    let bytes = rewrite(&base, |t| t.push(("fc9.weight".into(), vec![1], vec![0.0])), |_| {});
    assert!(
        matches!(load_err(&bytes), ModelError::UnexpectedTensor { name, .. } if name == "fc9.weight")
    );
}

#[test]
fn nan_and_inf_weights_are_rejected() {
    let base = model().to_bytes(&[], &[]);
    for (bad, name) in [(f32::NAN, "conv2.weight"), (f32::INFINITY, "fc2.bias")] {
        let bytes = rewrite(
            &base,
            |t| {
                let e = t.iter_mut().find(|e| e.0 == name).unwrap();
                e.2[1] = bad;
            },
            |_| {},
        );
        match load_err(&bytes) {
            ModelError::NonFinite { name: n, index, .. } => {
                assert_eq!(n, name);
                assert_eq!(index, 1);
            }
            e => panic!("{e}"),
        }
    }
}

#[test]
fn unknown_version_and_bad_metadata_are_rejected() {
    let base = model().to_bytes(&[], &[]);
    let bytes = rewrite(
        &base,
        |_| {},
        |m| {
            m.insert("format_version".into(), "3".into());
        },
    );
    let e = load_err(&bytes);
    assert!(
        matches!(&e, ModelError::UnsupportedVersion { found, supported: 2, .. } if found == "3"),
        "{e}"
    );
    // Version 2 needs its `inputs`; version 1 must not have them.
    let bytes = rewrite(
        &base,
        |_| {},
        |m| {
            m.insert("format_version".into(), "2".into());
        },
    );
    assert!(
        matches!(load_err(&bytes), ModelError::MissingMetadata { key: "inputs", .. }),
        "version 2 without inputs"
    );
    let bytes = rewrite(
        &base,
        |_| {},
        |m| {
            m.insert("inputs".into(), "{}".into());
        },
    );
    assert!(
        matches!(load_err(&bytes), ModelError::BadMetadata { key: "inputs", .. }),
        "version 1 with inputs"
    );
    let bytes = rewrite(
        &base,
        |_| {},
        |m| {
            m.remove("normalization");
        },
    );
    assert!(matches!(load_err(&bytes), ModelError::MissingMetadata { key: "normalization", .. }));
    let bytes = rewrite(
        &base,
        |_| {},
        |m| {
            m.insert("architecture".into(), "{\"conv\": 3}".into());
        },
    );
    assert!(matches!(load_err(&bytes), ModelError::BadMetadata { key: "architecture", .. }));
    let bytes = rewrite(
        &base,
        |_| {},
        |m| {
            let n = m["normalization"].replace("\"side_min\":[", "\"side_min\":[0.0,");
            m.insert("normalization".into(), n);
        },
    );
    assert!(matches!(load_err(&bytes), ModelError::BadMetadata { key: "normalization", .. }));
}

#[test]
fn missing_file_error_names_the_path() {
    let e = Model::load(&tmp("does-not-exist.safetensors")).unwrap_err();
    assert!(matches!(e, ModelError::Read { .. }));
    assert!(e.to_string().contains("does-not-exist.safetensors"));
}

#[test]
fn every_committed_model_loads_and_matches_its_reference_forward() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .collect();
    files.sort();
    assert!(files.len() >= 2, "models/ holds default and paper-scale: {files:?}");
    for path in files {
        let model = Model::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        // The CNN's default architecture over the grid of the model's input layout (80 x 10,
        // or 80 x 14 for the motion-aware model's predicted scans), or the DQN's Q-network.
        let width = model.inputs().grid_width();
        let is_q = model.network().config().outputs == uuv_inference::policy::dqn::DQN_ACTIONS;
        let expected = if is_q {
            uuv_inference::policy::dqn::q_network_config()
        } else {
            NetworkConfig { input_width: width, ..NetworkConfig::default() }
        };
        assert_eq!(model.network().config(), &expected, "{}", path.display());
        let r = RefModel::from_bytes(&std::fs::read(&path).unwrap()).unwrap();
        let mut ws = model.workspace();
        let outputs = expected.outputs;
        // An open sea, then a wall ahead at 30 m; the target ahead.
        for range in [120.0f32, 30.0] {
            let grid = vec![range; 80 * width];
            let mut side = vec![0.0f32; 22];
            side[1] = 600.0; // target distance
            let mut out = vec![0.0f32; outputs];
            model.forward(&mut ws, &grid, &side, &mut out);
            let want = r.forward(&grid, &side);
            for i in 0..outputs {
                let (lo, hi) = model.output_range(i);
                if !is_q {
                    // A tanh head stays inside the command limits; Q-values are unbounded.
                    assert!(
                        (lo..=hi).contains(&out[i]),
                        "{}: output {i} = {}",
                        path.display(),
                        out[i]
                    );
                }
                let d = (out[i] as f64 - want[i]).abs() / (hi - lo) as f64;
                assert!(
                    d < 1e-5,
                    "{}: output {i} differs from the reference by {d}",
                    path.display()
                );
            }
        }
    }
}

#[test]
fn a_motion_aware_model_is_version_2_and_round_trips_its_input_layout() {
    use uuv_inference::prediction::InputLayout;
    let layout = InputLayout::predicted(&[4.0, 8.0, 12.0, 16.0]);
    let config = NetworkConfig { input_width: layout.grid_width(), ..NetworkConfig::default() };
    let m = Model::random(config.clone(), 78).unwrap().with_inputs(layout.clone()).unwrap();
    let bytes = m.to_bytes(&[], &[]);
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().clone().unwrap();
    assert_eq!(meta["format_version"], "2");
    let back = Model::from_bytes(&bytes, "v2").unwrap();
    assert_eq!(back.inputs(), &layout);
    assert_eq!(back.params(), m.params());
    // A paper-input model stays version 1, without `inputs`.
    let v1 = model().to_bytes(&[], &[]);
    let (_, header) = safetensors::SafeTensors::read_metadata(&v1).unwrap();
    let meta = header.metadata().clone().unwrap();
    assert_eq!(meta["format_version"], "1");
    assert!(!meta.contains_key("inputs"));
    // The layout must fit the architecture's grid, and its horizons must be valid.
    let e = Model::random(NetworkConfig::default(), 1).unwrap().with_inputs(layout).unwrap_err();
    assert!(e.to_string().contains("80x14"), "{e}");
    let bad = rewrite(
        &bytes,
        |_| {},
        |meta| {
            meta.insert("inputs".into(), r#"{"predicted_horizons_s":[4.0,8.0,8.0,16.0]}"#.into());
        },
    );
    let e = load_err(&bad);
    assert!(e.to_string().contains("predicted_horizons_s[2]"), "{e}");
}
