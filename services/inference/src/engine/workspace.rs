//! The per-thread buffers of the engine ([`Workspace`]): activations, gradients, the conv
//! weights packed for the selected kernels (repacked only when the parameters change), and
//! the scratch of the portable path. Made here, filled by the forward and backward passes.

use super::conv::{DwSel, FwdSel, SLACK_PIXELS};
use super::kernels;
use super::network::{Network, Pool};
use super::select::{ConvAlgo, KernelChoice, KernelFamily, forward_kernel};

/// The kernels of one conv layer, chosen when the workspace is made.
#[derive(Clone, Copy, Debug)]
pub(super) struct LayerKernels {
    /// Forward, `cin -> cout`, with bias and ReLU.
    pub(super) fwd: FwdSel,
    /// Input gradient: the forward-style kernel `cout -> cin` on the padded output gradient.
    pub(super) dx: FwdSel,
    /// Weight gradient.
    pub(super) dw: DwSel,
}

/// Buffers of one thread for chunks of up to `capacity` samples. Every buffer is allocated
/// here; forward and backward allocate nothing.
///
/// Conv activations are padded, x-major images (see the module docs): sample `s` of a layer
/// whose output is `ho x wo x c` occupies `(wo + 2) * (ho + 2) * c` floats with a zero border
/// that is written once, here, and never again.
#[derive(Debug)]
pub struct Workspace {
    pub(super) capacity: usize,
    /// The kernel family (the cap of every layer's kernels and of the elementwise passes).
    pub(super) family: KernelFamily,
    /// The convolution algorithm choice the forward kernels were selected with.
    pub(super) conv: ConvAlgo,
    /// Kernels per conv layer.
    pub(super) kernels: Vec<LayerKernels>,
    /// Normalised grids as padded images (one channel), then slack.
    pub(super) x0: Vec<f32>,
    /// Per conv layer: one sample's ReLU output before pooling, `[x][y][c]` (pooled layers
    /// only; scratch).
    pub(super) conv_r: Vec<Vec<f32>>,
    /// Per conv layer: which element of its window each pooled output came from, `[s][xo][yo][c]`
    /// (pooled layers only): the backward routes the gradient there.
    pub(super) conv_argmax: Vec<Vec<u8>>,
    /// Per conv layer: output after ReLU and pooling, padded images, then slack.
    pub(super) conv_a: Vec<Vec<f32>>,
    /// Per conv layer: weights packed for the forward kernel, `[kw][kh][cin][cout]`, then
    /// the bias.
    pub(super) w_fwd: Vec<Vec<f32>>,
    /// Per conv layer: flipped weights of the input gradient, `[kw][kh][cout][cin]`.
    pub(super) w_dx: Vec<Vec<f32>>,
    /// The conv parameters (all layers) `w_fwd` was packed from, if packed: the pack is
    /// skipped while the parameters keep the same bits (the runtime's batch-1 calls, the
    /// chunks of one training step).
    pub(super) w_fwd_from: PackedFrom,
    /// The same for `w_dx`.
    pub(super) w_dx_from: PackedFrom,
    /// Backward: per conv layer, the chunk's weight gradient, `[kw][kh][cin][cout]`.
    pub(super) conv_dw: Vec<Vec<f32>>,
    /// Backward: per conv layer, one sample's pre-activation gradient as a padded image, then
    /// slack.
    pub(super) conv_dz: Vec<Vec<f32>>,
    /// Backward: per conv layer, one sample's gradient w.r.t. the (pooled) output, `[x][y][c]`.
    pub(super) conv_da: Vec<Vec<f32>>,
    /// Dense input: flattened features (C, H, W order) + normalised side, column per sample.
    pub(super) dense_in: Vec<f32>,
    /// Per dense layer: post-activation output (post-dropout for hidden layers).
    pub(super) dense_out: Vec<Vec<f32>>,
    /// Backward: per dense layer, gradient w.r.t. its pre-activation.
    pub(super) dense_dz: Vec<Vec<f32>>,
    /// Backward: gradient w.r.t. the dense input.
    pub(super) dense_dx: Vec<f32>,
    /// Scratch of the layers on the portable path (im2col matrix and GEMM product, the
    /// largest any of their calls needs); empty when every layer has a direct kernel.
    pub(super) scratch: Vec<f32>,
}

impl Workspace {
    /// The buffers of [`Workspace::with_kernels`], before its warm-up pass.
    pub(super) fn allocate(
        net: &Network,
        capacity: usize,
        choice: KernelChoice,
        conv: ConvAlgo,
    ) -> Self {
        let family = choice.family();
        let isa = family.isa();
        let capacity = capacity.max(1);
        let n = capacity;
        let slack = SLACK_PIXELS;
        let mut ks = Vec::new();
        let (mut conv_r, mut conv_a, mut w_fwd, mut w_dx) = (vec![], vec![], vec![], vec![]);
        let mut conv_argmax = vec![];
        let (mut conv_dw, mut conv_dz, mut conv_da) = (vec![], vec![], vec![]);
        let mut scratch = 0;
        for (li, l) in net.conv.iter().enumerate() {
            let fwd = forward_kernel(l.cin, l.cout, l.h, l.w, family, conv);
            let dx = kernels::select_fwd(l.cout, l.cin, isa);
            let dw = kernels::select_dw(l.cin, l.cout, isa);
            ks.push(LayerKernels { fwd, dx, dw });
            let (h, w, ci, co) = (l.h, l.w, l.cin, l.cout);
            let dx_scratch = if li > 0 { dx.scratch(h, w, co, ci) } else { 0 };
            scratch = scratch.max(fwd.scratch(h, w, ci, co)).max(dx_scratch);
            scratch = scratch.max(dw.scratch(h, w, ci, co));
            let wlen = l.cout * l.k();
            let pooled = l.pool != Pool::None;
            conv_r.push(if pooled { vec![0.0; l.pixels() * l.cout] } else { Vec::new() });
            conv_argmax.push(if pooled {
                vec![0; n * l.out_pixels() * l.cout]
            } else {
                Vec::new()
            });
            conv_a.push(vec![0.0; (n * l.out_image() + slack) * l.cout]);
            w_fwd.push(vec![0.0; fwd.layout.len(l.cin, l.cout) + l.cout]);
            w_dx.push(vec![0.0; dx.layout.len(l.cout, l.cin)]);
            conv_dw.push(vec![0.0; wlen]);
            conv_dz.push(vec![0.0; (l.in_image() + slack) * l.cout]);
            conv_da.push(vec![0.0; l.out_pixels() * l.cout]);
        }
        let din0 = net.dense[0].din;
        let last = net.conv.last().expect("validated: >= 1 conv layer");
        let conv_len = last.b_off + last.cout;
        Self {
            capacity,
            family,
            conv,
            kernels: ks,
            x0: vec![0.0; n * net.conv[0].in_image() + slack],
            conv_r,
            conv_argmax,
            conv_a,
            w_fwd,
            w_dx,
            w_fwd_from: PackedFrom::new(conv_len),
            w_dx_from: PackedFrom::new(conv_len),
            conv_dw,
            conv_dz,
            conv_da,
            dense_in: vec![0.0; n * din0],
            dense_out: net.dense.iter().map(|l| vec![0.0; n * l.dout]).collect(),
            dense_dz: net.dense.iter().map(|l| vec![0.0; n * l.dout]).collect(),
            dense_dx: vec![0.0; n * din0],
            scratch: vec![0.0; scratch],
        }
    }

    /// Largest chunk this workspace holds.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Whether a batch-1 forward with half-precision dense weights runs them here
    /// ([`super::forward_dense_f16`]; else it runs the f32 weights): AVX2 + FMA + F16C on a
    /// direct-kernel family.
    pub fn runs_dense_f16(&self) -> bool {
        super::kernels::has_dense_f16(self.family.isa())
    }

    /// The kernel family this workspace runs (its layers run this family's kernels where
    /// their channel counts have one, the portable path otherwise: [`Self::kernel_summary`]).
    pub fn family(&self) -> KernelFamily {
        self.family
    }

    /// The convolution algorithm choice of this workspace (its layers' forward kernels:
    /// [`Self::kernel_summary`]).
    pub fn conv_algo(&self) -> ConvAlgo {
        self.conv
    }

    /// Which kernels each conv layer runs (forward, input gradient, weight gradient), e.g.
    /// `conv1 avx512-paired/-/avx512; conv2 avx512/avx512-paired/avx512; ...` (the first
    /// layer needs no input gradient). Allocates; for logs and benchmarks.
    pub fn kernel_summary(&self) -> String {
        self.kernels
            .iter()
            .enumerate()
            .map(|(i, k)| {
                let dx = if i == 0 { "-" } else { k.dx.name };
                format!("conv{} {}/{dx}/{}", i + 1, k.fwd.name, k.dw.name)
            })
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// The conv layers' parameters (weights and biases of every layer, contiguous at the start
/// of the parameter vector).
pub(super) fn conv_params<'p>(net: &Network, params: &'p [f32]) -> &'p [f32] {
    let last = net.conv.last().expect("validated: >= 1 conv layer");
    &params[..last.b_off + last.cout]
}

/// A copy of the parameters a packed weight buffer was made from.
#[derive(Debug)]
pub(super) struct PackedFrom {
    params: Vec<f32>,
    valid: bool,
}

impl PackedFrom {
    fn new(len: usize) -> Self {
        Self { params: vec![0.0; len], valid: false }
    }

    /// Whether the pack was made from exactly the bits of `now` (no early exit: vectorises).
    fn is(&self, now: &[f32]) -> bool {
        self.valid
            && self.params.len() == now.len()
            && self
                .params
                .iter()
                .zip(now)
                .fold(0u32, |acc, (a, b)| acc | (a.to_bits() ^ b.to_bits()))
                == 0
    }

    /// Records that the pack was made from `now`.
    fn set(&mut self, now: &[f32]) {
        self.params.copy_from_slice(now);
        self.valid = true;
    }
}

/// Packs every conv layer's weights `[out][kh][kw][in]` into its forward kernel's layout
/// (`[kw][kh][in][out]` for most), followed by the bias; nothing to do if `params` are
/// those of the last pack.
pub(super) fn pack_forward_weights(net: &Network, params: &[f32], ws: &mut Workspace) {
    let now = conv_params(net, params);
    if ws.w_fwd_from.is(now) {
        return;
    }
    for ((l, dst), k) in net.conv.iter().zip(&mut ws.w_fwd).zip(&ws.kernels) {
        let (ci, co) = (l.cin, l.cout);
        let src = &params[l.w_off..l.w_off + co * l.k()];
        let len = k.fwd.layout.len(ci, co);
        k.fwd.layout.pack_forward(src, ci, co, &mut dst[..len]);
        dst[len..len + co].copy_from_slice(&params[l.b_off..l.b_off + co]);
    }
    ws.w_fwd_from.set(now);
}

/// Packs every conv layer but the first for its input-gradient kernel: the forward-style
/// convolution `cout -> cin` with flipped taps, weight `(kw, kh, o, c) = w[o][2 - kh][2 - kw][c]`;
/// nothing to do if `params` are those of the last pack.
pub(super) fn pack_dx_weights(net: &Network, params: &[f32], ws: &mut Workspace) {
    let now = conv_params(net, params);
    if ws.w_dx_from.is(now) {
        return;
    }
    for ((l, dst), k) in net.conv.iter().zip(&mut ws.w_dx).zip(&ws.kernels).skip(1) {
        let (ci, co) = (l.cin, l.cout);
        let src = &params[l.w_off..l.w_off + co * l.k()];
        k.dx.layout.pack_input_grad(src, ci, co, dst);
    }
    ws.w_dx_from.set(now);
}
