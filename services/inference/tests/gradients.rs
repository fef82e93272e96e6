//! Finite-difference gradient checks of the engine's backward pass.
//!
//! The analytic gradient (f32 engine) is compared with central differences of the f64 NCHW
//! reference forward (`uuv_inference::reference`, h = 1e-6) on PyTorch-layout tensors, one
//! layer type at a time and for the whole default network with the MSE loss. Dropout, which
//! the reference does not model, is checked with f32 central differences of the engine itself
//! (the mask is a deterministic function of the dropout context). Relative error per tensor:
//! `||g_analytic - g_numeric|| / (||g_analytic|| + ||g_numeric||)` over the checked entries.

use uuv_inference::engine::{
    self, ConvSpec, DropoutCtx, InputScaling, KernelChoice, Network, NetworkConfig,
    OutputActivation, Pool, Workspace,
};
use uuv_inference::model::{Model, Normalization};
use uuv_inference::reference::RefModel;

fn lcg(seed: &mut u64) -> f32 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    ((*seed >> 40) as f32) / (1u64 << 24) as f32
}

enum Loss {
    /// sum_s,i c[s,i] * y[s,i]
    Linear(Vec<f64>),
    /// MSE against targets (normalised space)
    Mse(Vec<f64>),
}

impl Loss {
    fn value(&self, y: &[f64]) -> f64 {
        match self {
            Loss::Linear(c) => y.iter().zip(c).map(|(a, b)| a * b).sum(),
            Loss::Mse(t) => {
                y.iter().zip(t).map(|(a, b)| (a - b) * (a - b)).sum::<f64>() / y.len() as f64
            }
        }
    }
    fn grad(&self, y: &[f32]) -> Vec<f32> {
        match self {
            Loss::Linear(c) => c.iter().map(|&v| v as f32).collect(),
            Loss::Mse(t) => {
                y.iter().zip(t).map(|(&a, &b)| 2.0 * (a - b as f32) / y.len() as f32).collect()
            }
        }
    }
}

/// Model with random biases and an identity output normalisation ([-1, 1]).
fn test_model(config: NetworkConfig, seed: u64) -> Model {
    let net = Network::new(config).unwrap();
    let mut p = net.init_params(seed);
    let mut s = seed ^ 0x5555;
    for t in net.tensors() {
        if t.name.ends_with(".bias") {
            for v in &mut p[t.offset..t.offset + t.len()] {
                *v = 0.3 * (lcg(&mut s) - 0.5);
            }
        }
    }
    let mut norm = Normalization::standard(net.config(), Default::default());
    norm.output_min = vec![-1.0; net.outputs()];
    norm.output_max = vec![1.0; net.outputs()];
    Model::new(net, p, norm, "gradcheck").unwrap()
}

fn inputs(net: &Network, n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut s = seed;
    let g = (0..n * net.grid_len()).map(|_| 120.0 * lcg(&mut s)).collect();
    let sd = (0..n * net.side_len()).map(|_| 2.0 * lcg(&mut s) - 1.0).collect();
    (g, sd)
}

/// Returns the worst per-tensor relative error.
fn check(
    name: &str,
    config: NetworkConfig,
    n: usize,
    loss_kind: fn(usize) -> Loss,
    per_tensor: usize,
) -> f64 {
    check_with(name, config, n, loss_kind, per_tensor, KernelChoice::Auto)
}

/// [`check`] on the given convolution kernels.
fn check_with(
    name: &str,
    config: NetworkConfig,
    n: usize,
    loss_kind: fn(usize) -> Loss,
    per_tensor: usize,
    kernels: KernelChoice,
) -> f64 {
    let model = test_model(config, 42);
    let net = model.network().clone();
    let (grid, side) = inputs(&net, n, 7);
    let mut ws = Workspace::with_kernels(&net, n, kernels);
    println!("{name}: kernels {}", ws.kernel_summary());
    let y = engine::forward(&net, model.params(), model.scaling(), &grid, &side, n, &mut ws, None)
        .to_vec();
    let loss = loss_kind(y.len());
    let d_out = loss.grad(&y);
    let mut grad = vec![0.0f32; net.param_count()];
    engine::backward(&net, model.params(), &d_out, n, &mut ws, false, &mut grad);
    // Gradient in PyTorch layout through the model file writer.
    let gmodel = Model::new(net.clone(), grad, model.normalization().clone(), "").unwrap();
    let g_torch = RefModel::from_bytes(&gmodel.to_bytes(&[], &[])).unwrap();
    let mut reference = RefModel::from_bytes(&model.to_bytes(&[], &[])).unwrap();
    let eval = |r: &RefModel| {
        let mut ys = Vec::new();
        for s in 0..n {
            ys.extend(r.forward(
                &grid[s * net.grid_len()..(s + 1) * net.grid_len()],
                &side[s * net.side_len()..(s + 1) * net.side_len()],
            ));
        }
        loss.value(&ys)
    };
    let h = 1e-6;
    let mut worst: f64 = 0.0;
    for spec in net.tensors() {
        let len = spec.len();
        let idx: Vec<usize> = if len <= per_tensor {
            (0..len).collect()
        } else {
            (0..per_tensor)
                .map(|k| k * len / per_tensor + (k % 3))
                .map(|i| i.min(len - 1))
                .collect()
        };
        let (mut num, mut den, mut max_abs) = (0.0f64, 0.0f64, 0.0f64);
        for i in idx {
            let orig = reference.tensors[&spec.name].data[i];
            reference.tensors.get_mut(&spec.name).unwrap().data[i] = orig + h;
            let lp = eval(&reference);
            reference.tensors.get_mut(&spec.name).unwrap().data[i] = orig - h;
            let lm = eval(&reference);
            reference.tensors.get_mut(&spec.name).unwrap().data[i] = orig;
            let numeric = (lp - lm) / (2.0 * h);
            let analytic = g_torch.tensors[&spec.name].data[i];
            num += (analytic - numeric).powi(2);
            den += analytic.powi(2).max(numeric.powi(2));
            max_abs = max_abs.max((analytic - numeric).abs());
        }
        let rel = if den > 0.0 { num.sqrt() / (2.0 * den.sqrt()) } else { 0.0 };
        println!("{name}: {:<12} relative error {rel:.2e}  (max abs {max_abs:.2e})", spec.name);
        worst = worst.max(rel);
    }
    println!("{name}: worst relative error {worst:.2e}");
    worst
}

fn small(conv: Vec<ConvSpec>, hidden: Vec<usize>, act: OutputActivation) -> NetworkConfig {
    NetworkConfig {
        input_height: 12,
        input_width: 6,
        side_inputs: 3,
        conv,
        dense_hidden: hidden,
        outputs: 2,
        dropout_keep: 0.6,
        output_activation: act,
    }
}

fn lin(len: usize) -> Loss {
    let mut s = 99;
    Loss::Linear((0..len).map(|_| (2.0 * lcg(&mut s) - 1.0) as f64).collect())
}
fn mse(len: usize) -> Loss {
    let mut s = 17;
    Loss::Mse((0..len).map(|_| (1.6 * lcg(&mut s) - 0.8) as f64).collect())
}

#[test]
fn gradcheck_conv_relu_no_pool() {
    let c = small(
        vec![
            ConvSpec { out_channels: 3, pool: Pool::None },
            ConvSpec { out_channels: 4, pool: Pool::None },
        ],
        vec![],
        OutputActivation::Linear,
    );
    assert!(check("conv+relu", c, 2, lin, 400) < 1e-4);
}

#[test]
fn gradcheck_conv_maxpool_2x2() {
    let c = small(
        vec![
            ConvSpec { out_channels: 3, pool: Pool::P2x2 },
            ConvSpec { out_channels: 2, pool: Pool::P2x2 },
        ],
        vec![],
        OutputActivation::Linear,
    );
    assert!(check("pool2x2", c, 2, lin, 400) < 1e-4);
}

#[test]
fn gradcheck_conv_maxpool_2x1_odd_sizes() {
    // 12 x 6 -> pool 2x1 -> 6 x 6 -> conv -> pool 2x2 on 6 x 6 -> 3 x 3 -> pool 2x1 floor on 3 -> 1 x 3
    let c = small(
        vec![
            ConvSpec { out_channels: 2, pool: Pool::P2x1 },
            ConvSpec { out_channels: 3, pool: Pool::P2x2 },
            ConvSpec { out_channels: 2, pool: Pool::P2x1 },
        ],
        vec![],
        OutputActivation::Linear,
    );
    assert!(check("pool2x1", c, 2, lin, 400) < 1e-4);
}

#[test]
fn gradcheck_dense_hidden_layers_and_tanh_output() {
    let c = small(
        vec![ConvSpec { out_channels: 2, pool: Pool::P2x2 }],
        vec![7, 5],
        OutputActivation::Tanh,
    );
    assert!(check("dense+tanh", c, 3, lin, 400) < 1e-4);
}

#[test]
fn gradcheck_whole_default_network_mse() {
    // 3 samples: exercises the multi-sample conv groups and the dense chunk GEMMs.
    let worst = check("default+mse", NetworkConfig::default(), 3, mse, 24);
    assert!(worst < 1e-3, "{worst}");
}

#[test]
fn gradcheck_whole_default_network_on_the_portable_path() {
    // The same on im2col + faer (the small networks above, with channel counts no direct
    // kernel has, run it already; this covers 1, 8, 16 and 32 channels).
    let worst =
        check_with("default+mse", NetworkConfig::default(), 3, mse, 24, KernelChoice::Portable);
    assert!(worst < 1e-3, "{worst}");
}

#[test]
fn gradcheck_dropout_f32_central_differences() {
    let config = small(
        vec![ConvSpec { out_channels: 2, pool: Pool::P2x2 }],
        vec![16],
        OutputActivation::Linear,
    );
    let model = test_model(config, 3);
    let net = model.network().clone();
    let n = 2;
    let (grid, side) = inputs(&net, n, 1);
    let ctx = Some(DropoutCtx { seed: 5, step: 9, first_sample: 0 });
    let sc = InputScaling::new(model.normalization());
    let mut ws = Workspace::new(&net, n);
    let c: Vec<f32> = {
        let mut s = 4;
        (0..n * 2).map(|_| 2.0 * lcg(&mut s) - 1.0).collect()
    };
    let loss = |p: &[f32], ws: &mut Workspace| -> f64 {
        engine::forward(&net, p, &sc, &grid, &side, n, ws, ctx)
            .iter()
            .zip(&c)
            .map(|(a, b)| (*a as f64) * (*b as f64))
            .sum()
    };
    let mut p = model.params().to_vec();
    let y = engine::forward(&net, &p, &sc, &grid, &side, n, &mut ws, ctx).to_vec();
    assert_eq!(y.len(), 4);
    let mut grad = vec![0.0f32; net.param_count()];
    engine::backward(&net, &p, &c, n, &mut ws, true, &mut grad);
    // Some hidden units must be dropped, some kept (keep 0.6).
    let fc1 = &net.tensors()[2];
    assert_eq!(fc1.name, "fc1.weight");
    let h = 1e-3f32;
    let (mut num, mut den) = (0.0f64, 0.0f64);
    let mut zero_rows = 0;
    for spec in net.tensors() {
        for i in 0..spec.len() {
            let k = spec.offset + i;
            let o = p[k];
            p[k] = o + h;
            let lp = loss(&p, &mut ws);
            p[k] = o - h;
            let lm = loss(&p, &mut ws);
            p[k] = o;
            let numeric = (lp - lm) / (2.0 * h as f64);
            num += (grad[k] as f64 - numeric).powi(2);
            den += (grad[k] as f64).powi(2).max(numeric.powi(2));
        }
    }
    for u in 0..16 {
        let row = &grad[fc1.offset + u * fc1.shape[1]..fc1.offset + (u + 1) * fc1.shape[1]];
        if row.iter().all(|&g| g == 0.0) {
            zero_rows += 1;
        }
    }
    let rel = num.sqrt() / (2.0 * den.sqrt());
    println!(
        "dropout (keep 0.6): relative error {rel:.2e}, {zero_rows}/16 hidden units dropped in both samples"
    );
    assert!(rel < 5e-3, "{rel}");
    assert!(zero_rows < 16);
}
