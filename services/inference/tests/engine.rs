//! Fast path against the naive NCHW oracle, layout conversions, FLOP counts, FTZ.

use uuv_inference::engine::{
    self, ConvSpec, InputScaling, Network, NetworkConfig, Pool, Workspace,
};
use uuv_inference::model::{Model, Normalization};
use uuv_inference::reference::{self, RefModel};

fn lcg(seed: &mut u64) -> f32 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    ((*seed >> 40) as f32) / (1u64 << 24) as f32
}

fn random_inputs(net: &Network, n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut s = seed;
    let grid = (0..n * net.grid_len()).map(|_| 120.0 * lcg(&mut s)).collect();
    let side = (0..n * net.side_len()).map(|_| 2.0 * lcg(&mut s) - 1.0).collect();
    (grid, side)
}

/// A model with non-zero biases, so bias handling is exercised too.
fn model_with_biases(config: NetworkConfig, seed: u64) -> Model {
    let m = Model::random(config, seed).unwrap();
    let net = m.network().clone();
    let mut p = m.params().to_vec();
    let mut s = seed ^ 0xABCD;
    for t in net.tensors() {
        if t.name.ends_with(".bias") {
            for v in &mut p[t.offset..t.offset + t.len()] {
                *v = 0.2 * (lcg(&mut s) - 0.5);
            }
        }
    }
    Model::new(net, p, m.normalization().clone(), "test").unwrap()
}

#[test]
fn direct_conv_oracle_matches_fast_conv_layer() {
    // A single conv layer, no pool, linear readout through the flatten: compare the
    // flattened conv activations of the engine to conv2d_direct + relu.
    for (cin_layers, pool) in
        [(vec![5usize], Pool::None), (vec![3, 7], Pool::P2x2), (vec![4], Pool::P2x1)]
    {
        let mut conv: Vec<ConvSpec> =
            cin_layers.iter().map(|&c| ConvSpec { out_channels: c, pool: Pool::None }).collect();
        conv.last_mut().unwrap().pool = pool;
        let config = NetworkConfig {
            input_height: 13,
            input_width: 6,
            side_inputs: 3,
            conv,
            dense_hidden: vec![],
            outputs: 2,
            ..NetworkConfig::default()
        };
        let model = model_with_biases(config.clone(), 7);
        let net = model.network();
        let bytes = model.to_bytes(&[], &[]);
        let r = RefModel::from_bytes(&bytes).unwrap();
        let (grid, side) = random_inputs(net, 1, 3);
        // engine output vs reference forward (which uses conv2d_direct + max_pool)
        let mut ws = model.workspace();
        let mut out = [0.0f32; 2];
        model.forward(&mut ws, &grid, &side, &mut out);
        let want = r.forward(&grid, &side);
        let diff = (out[0] as f64 - want[0]).abs().max((out[1] as f64 - want[1]).abs());
        println!("conv {cin_layers:?} pool {pool:?}: max abs diff {diff:.3e}");
        assert!(diff < 1e-4, "diff {diff}");
    }
}

#[test]
fn conv2d_direct_is_a_correct_oracle() {
    // 1 input channel, identity-centre kernel + bias -> shifts nothing.
    let x: Vec<f64> = (0..12).map(|v| v as f64).collect();
    let mut w = vec![0.0; 9];
    w[4] = 1.0;
    let y = reference::conv2d_direct(&x, 1, 3, 4, &w, &[0.5], 1);
    assert_eq!(y, x.iter().map(|v| v + 0.5).collect::<Vec<_>>());
    // Top-left tap reads the (i-1, j-1) neighbour, zero-padded.
    let mut w = vec![0.0; 9];
    w[0] = 1.0;
    let y = reference::conv2d_direct(&x, 1, 3, 4, &w, &[0.0], 1);
    assert_eq!(y[0], 0.0);
    assert_eq!(y[5], x[0]);
    assert_eq!(y[11], x[6]);
}

#[test]
fn default_network_matches_reference_on_many_samples_and_batched_path() {
    let model = model_with_biases(NetworkConfig::default(), 11);
    let net = model.network().clone();
    let r = RefModel::from_bytes(&model.to_bytes(&[], &[])).unwrap();
    let n = 37;
    let (grid, side) = random_inputs(&net, n, 5);
    let mut batched = vec![0.0f32; n * 2];
    model.predict(&grid, &side, n, 2, &mut batched);
    let mut ws = model.workspace();
    let mut worst: f64 = 0.0;
    for s in 0..n {
        let g = &grid[s * net.grid_len()..(s + 1) * net.grid_len()];
        let sd = &side[s * net.side_len()..(s + 1) * net.side_len()];
        let mut out = [0.0f32; 2];
        model.forward(&mut ws, g, sd, &mut out);
        let want = r.forward(g, sd);
        for i in 0..2 {
            worst = worst.max((out[i] as f64 - want[i]).abs());
            // batched and batch-1 share kernels; group sizes differ so allow rounding only
            assert!(
                (out[i] - batched[s * 2 + i]).abs() < 1e-5,
                "sample {s}: {} vs {}",
                out[i],
                batched[s * 2 + i]
            );
        }
    }
    println!("default network: max abs diff vs f64 reference over {n} samples: {worst:.3e}");
    assert!(worst < 1e-4);
}

#[test]
fn paper_sized_network_matches_reference() {
    let model = model_with_biases(NetworkConfig::paper_sized(), 2);
    let net = model.network().clone();
    assert_eq!(net.flatten_len(), 6400);
    let r = RefModel::from_bytes(&model.to_bytes(&[], &[])).unwrap();
    let (grid, side) = random_inputs(&net, 1, 9);
    let mut ws = model.workspace();
    let mut out = [0.0f32; 2];
    model.forward(&mut ws, &grid, &side, &mut out);
    let want = r.forward(&grid, &side);
    let d = (out[0] as f64 - want[0]).abs().max((out[1] as f64 - want[1]).abs());
    println!("paper-sized: max abs diff {d:.3e}");
    assert!(d < 1e-4);
}

#[test]
fn default_architecture_shapes_and_flops() {
    let net = Network::new(NetworkConfig::default()).unwrap();
    let shapes: Vec<_> =
        net.conv_layers().iter().map(|l| (l.cin, l.cout, l.h, l.w, l.ho, l.wo)).collect();
    assert_eq!(
        shapes,
        vec![
            (1, 8, 80, 10, 40, 10),
            (8, 16, 40, 10, 20, 5),
            (16, 16, 20, 5, 20, 5),
            (16, 32, 20, 5, 10, 5)
        ]
    );
    assert_eq!(net.flatten_len(), 1600);
    assert_eq!(net.dense_layers()[0].din, 1622);
    // 2 * (800*9*8 + 400*72*16 + 100*144*16 + 100*144*32 + 1622*64 + 64*2)
    assert_eq!(net.forward_flops(), 2 * (57600 + 460800 + 230400 + 460800 + 103808 + 128));
    let paper = Network::new(NetworkConfig::paper_sized()).unwrap();
    println!(
        "default: {} params, {} FLOP fwd, {} FLOP train; paper-sized: {} params, {} FLOP fwd, {} train",
        net.param_count(),
        net.forward_flops(),
        net.train_flops(),
        paper.param_count(),
        paper.forward_flops(),
        paper.train_flops()
    );
}

#[test]
fn flush_denormals_sets_mxcsr_bits() {
    std::thread::spawn(|| {
        engine::enable_flush_denormals();
        assert!(engine::flush_denormals_enabled());
        // A subnormal times one flushes to zero.
        let tiny = std::hint::black_box(f32::MIN_POSITIVE / 4.0);
        let one = std::hint::black_box(1.0f32);
        if cfg!(target_arch = "x86_64") {
            assert_eq!(tiny * one, 0.0);
        }
    })
    .join()
    .unwrap();
}

#[test]
fn invalid_configs_are_rejected() {
    let c = NetworkConfig { conv: vec![], ..NetworkConfig::default() };
    assert_eq!(Network::new(c).unwrap_err(), engine::ConfigError::NoConv);
    let c = NetworkConfig { dropout_keep: 0.0, ..NetworkConfig::default() };
    assert!(matches!(Network::new(c), Err(engine::ConfigError::DropoutKeep(_))));
    let c = NetworkConfig { input_height: 1, ..NetworkConfig::default() };
    assert!(matches!(Network::new(c), Err(engine::ConfigError::PoolTooSmall { layer: 1, .. })));
}

#[test]
fn normalization_roundtrip_and_identity_scaling() {
    let n = Normalization::standard(&NetworkConfig::default(), Default::default());
    for &y in &[-0.7f32, 0.0, 0.3] {
        assert!((n.denormalize_output(0, n.normalize_output(0, y)) - y).abs() < 1e-6);
    }
    assert_eq!(n.normalize_output(1, 5.0), 1.0);
    assert_eq!(n.normalize_output(1, 0.0), -1.0);
    // identity scaling leaves inputs alone: same output as pre-normalised input
    let net = Network::new(NetworkConfig::default()).unwrap();
    let p = net.init_params(1);
    let mut ws = Workspace::new(&net, 1);
    let (grid, side) = random_inputs(&net, 1, 1);
    let s = InputScaling::new(&n);
    let a = engine::forward(&net, &p, &s, &grid, &side, 1, &mut ws, None).to_vec();
    let gn: Vec<f32> = grid.iter().map(|v| v / 120.0).collect();
    let sn: Vec<f32> = side
        .iter()
        .enumerate()
        .map(|(i, v)| (v - n.side_min[i]) / (n.side_max[i] - n.side_min[i]))
        .collect();
    let b =
        engine::forward(&net, &p, &InputScaling::identity(22), &gn, &sn, 1, &mut ws, None).to_vec();
    assert!((a[0] - b[0]).abs() < 1e-5 && (a[1] - b[1]).abs() < 1e-5);
}

/// Half-precision storage of the first dense layer (`UUV_CNN_DENSE=f16`, issue 24): where
/// the F16C kernel runs, the forward equals, bit for bit, the f32 forward of the same model
/// with that layer's weights rounded to half precision (the conversion is exact and the
/// product keeps the f32 kernel's lanes and order); elsewhere it is the f32 forward. Against
/// the f64 reference of the unrounded model it stays within the stated bound on both
/// architectures, random and shipped weights.
#[test]
fn half_precision_dense_weights_keep_the_f32_product_and_the_stated_bound() {
    use uuv_inference::engine::DenseStorage;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let shipped = |f: &str| Model::load(&root.join("models").join(f)).expect("shipped model");
    let cases = [
        ("default architecture, random", model_with_biases(NetworkConfig::default(), 5)),
        ("paper-sized, random", model_with_biases(NetworkConfig::paper_sized(), 6)),
        ("models/static.safetensors", shipped("static.safetensors")),
        ("models/default.safetensors", shipped("default.safetensors")),
    ];
    for (name, m) in cases {
        let net = m.network().clone();
        let m32 = m.clone().with_dense_storage(DenseStorage::F32);
        let m16 = m.clone().with_dense_storage(DenseStorage::F16);
        assert_eq!(m16.dense_storage(), DenseStorage::F16);
        // the same model with the first dense layer's weights rounded through f16
        let l = &net.dense_layers()[0];
        let mut p = m.params().to_vec();
        for w in &mut p[l.w_off..l.w_off + l.dout * l.din] {
            *w = half::f16::from_f32(*w).to_f32();
        }
        let rounded = Model::new(net.clone(), p, m.normalization().clone(), "rounded")
            .unwrap()
            .with_dense_storage(DenseStorage::F32);
        let r = RefModel::from_bytes(&m.to_bytes(&[], &[])).unwrap();
        let no = net.outputs();
        let (grid, side) = random_inputs(&net, 16, 77);
        let (mut ws16, mut ws32, mut wsr) = (m16.workspace(), m32.workspace(), rounded.workspace());
        let runs = ws16.runs_dense_f16();
        let (mut worst16, mut worst32) = (0.0f64, 0.0f64);
        for s in 0..16 {
            let g = &grid[s * net.grid_len()..(s + 1) * net.grid_len()];
            let sd = &side[s * net.side_len()..(s + 1) * net.side_len()];
            let (mut o16, mut o32, mut or) = (vec![0.0f32; no], vec![0.0f32; no], vec![0.0f32; no]);
            m16.forward(&mut ws16, g, sd, &mut o16);
            m32.forward(&mut ws32, g, sd, &mut o32);
            rounded.forward(&mut wsr, g, sd, &mut or);
            let want = if runs { &or } else { &o32 };
            assert_eq!(
                o16.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "{name}, sample {s}: f16 {o16:?} vs {want:?} (F16C kernel runs: {runs})"
            );
            let reference = r.forward(g, sd);
            for i in 0..no {
                worst16 = worst16.max((o16[i] as f64 - reference[i]).abs());
                worst32 = worst32.max((o32[i] as f64 - reference[i]).abs());
            }
        }
        println!(
            "{name}: max abs difference to the f64 reference: f32 {worst32:.2e}, f16 dense {worst16:.2e} (F16C kernel runs: {runs})"
        );
        assert!(worst32 < 1e-4, "{name}: f32 {worst32}");
        assert!(worst16 < 2e-3, "{name}: f16 dense {worst16}");
    }
}
