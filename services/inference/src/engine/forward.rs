//! The forward pass: input normalisation, the conv layers one sample at a time (convolution,
//! bias, ReLU and pooling through the selected kernels), the dense layers over the chunk,
//! dropout in training mode; batch-1, chunked and multi-threaded entry points.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use super::conv::{FwdArgs, run_fwd};
use super::cpu::enable_flush_denormals;
use super::kernels;
use super::network::{ConvShape, Network, OutputActivation, Pool};
use super::normalization::InputScaling;
use super::select::{ConvAlgo, KernelChoice, process_conv};
use super::workspace::{Workspace, pack_forward_weights};

impl Workspace {
    /// Buffers for `net` and chunks of up to `capacity` samples (1 for the runtime path), with
    /// the fastest kernels of this CPU ([`KernelChoice::Auto`]). Runs one warm-up forward pass
    /// so faer's per-thread packing memory is reserved now.
    pub fn new(net: &Network, capacity: usize) -> Self {
        Self::with_kernels(net, capacity, KernelChoice::Auto)
    }

    /// [`Workspace::new`] with an explicit kernel choice (and the process's convolution
    /// algorithm: [`process_conv`]).
    pub fn with_kernels(net: &Network, capacity: usize, choice: KernelChoice) -> Self {
        Self::with_options(net, capacity, choice, process_conv().unwrap_or_default())
    }

    /// [`Workspace::new`] with an explicit kernel choice and convolution algorithm choice.
    pub fn with_options(
        net: &Network,
        capacity: usize,
        choice: KernelChoice,
        conv: ConvAlgo,
    ) -> Self {
        let mut ws = Self::allocate(net, capacity, choice, conv);
        // Warm-up on zeros (values irrelevant).
        let params = vec![0.0; net.param_count];
        let scaling = InputScaling::identity(net.side_len());
        let grid = vec![0.0; net.grid_len()];
        let side = vec![0.0; net.side_len()];
        enable_flush_denormals();
        forward(net, &params, &scaling, &grid, &side, 1, &mut ws, None);
        ws
    }
}

/// Dropout during a training forward pass: the mask of sample `s`, unit `u` of hidden layer
/// `j` is drawn from a hash of (seed, step, first_sample + s, j, u), so it does not depend on
/// how the batch is split across threads or chunks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DropoutCtx {
    /// Trainer seed.
    pub seed: u64,
    /// Optimiser step.
    pub step: u64,
    /// Global index (in the batch) of the chunk's first sample.
    pub first_sample: u64,
}

#[inline]
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Column-major view helper.
#[inline]
pub(super) fn cm(s: &[f32], rows: usize, cols: usize) -> MatRef<'_, f32> {
    MatRef::from_column_major_slice(&s[..rows * cols], rows, cols)
}
#[inline]
pub(super) fn cm_mut(s: &mut [f32], rows: usize, cols: usize) -> MatMut<'_, f32> {
    MatMut::from_column_major_slice_mut(&mut s[..rows * cols], rows, cols)
}

/// The convolution part of [`forward`]: normalises the `n <= ws.capacity()` grids (NCHW
/// `[n, 1, H, W]`, raw), runs every conv layer (bias, ReLU and pooling included) one sample
/// at a time through all layers, and writes the flattened features (PyTorch's C, H, W
/// order) into the workspace's dense input. Runs on the calling thread, allocates nothing.
pub fn conv_forward(
    net: &Network,
    params: &[f32],
    scaling: &InputScaling,
    grid: &[f32],
    n: usize,
    ws: &mut Workspace,
) {
    conv_forward_impl(net, params, scaling, grid, n, ws, true);
}

/// [`conv_forward`]; `keep`: every sample's activations stay in the workspace for
/// [`backward`], otherwise they all go through the first sample's slot (inference: the
/// activations stay in L1/L2).
fn conv_forward_impl(
    net: &Network,
    params: &[f32],
    scaling: &InputScaling,
    grid: &[f32],
    n: usize,
    ws: &mut Workspace,
    keep: bool,
) {
    assert!(n <= ws.capacity, "chunk of {n} samples exceeds workspace capacity {}", ws.capacity);
    assert!(params.len() >= net.param_count, "parameter vector too short");
    let (h, w) = (net.config.input_height, net.config.input_width);
    assert!(grid.len() >= n * h * w, "grid too short");
    let first = &net.conv[0];
    let last = net.conv.last().expect("validated: >= 1 conv layer");
    let (ho, wo, c) = (last.ho, last.wo, last.cout);
    let din0 = net.dense[0].din;
    pack_forward_weights(net, params, ws);
    for s in 0..n {
        let slot = if keep { s } else { 0 };
        // Normalised grid into a padded x-major image: x0[(x + 1) * (h + 2) + y + 1] = grid[y][x].
        let src = &grid[s * h * w..(s + 1) * h * w];
        let img = &mut ws.x0[slot * first.in_image()..(slot + 1) * first.in_image()];
        for x in 0..w {
            let col = &mut img[(x + 1) * (h + 2) + 1..][..h];
            for (d, &v) in col.iter_mut().zip(src[x..].iter().step_by(w)) {
                *d = (v - scaling.grid_offset) * scaling.grid_scale;
            }
        }
        for li in 0..net.conv.len() {
            conv_layer_forward(net, li, slot..slot + 1, ws);
        }
        // Flatten (C, H, W order).
        let dst = &mut ws.dense_in[s * din0..s * din0 + net.flatten_len];
        let a = &ws.conv_a[net.conv.len() - 1];
        let img = &a[slot * last.out_image() * c..(slot + 1) * last.out_image() * c];
        for x in 0..wo {
            for y in 0..ho {
                let px = &img[((x + 1) * (ho + 2) + y + 1) * c..][..c];
                for (d, &v) in dst[y * wo + x..].iter_mut().step_by(ho * wo).zip(px) {
                    *d = v;
                }
            }
        }
    }
}

/// Runs conv layer `li` (convolution, bias, ReLU, pooling) on the workspace's samples
/// `samples`, reading the layer's input from the workspace (the normalised grid or the
/// previous layer's output, as left by [`conv_forward`]) and using the weights packed by the
/// last [`conv_forward`] on this workspace. [`conv_forward`] calls it for every sample and
/// layer; on its own it times one layer. Allocates nothing.
pub fn conv_layer_forward(
    net: &Network,
    li: usize,
    samples: std::ops::Range<usize>,
    ws: &mut Workspace,
) {
    assert!(li < net.conv.len(), "no conv layer {li}");
    assert!(samples.end <= ws.capacity, "samples beyond the workspace capacity");
    let l = &net.conv[li];
    let (ci, co) = (l.cin, l.cout);
    let k = ws.kernels[li].fwd;
    let (prev, rest) = ws.conv_a.split_at_mut(li);
    let input: &[f32] = if li == 0 { &ws.x0 } else { &prev[li - 1] };
    let out_a = &mut rest[0];
    let wf = &ws.w_fwd[li];
    let (weights, bias) = wf.split_at(k.layout.len(ci, co));
    for s in samples {
        let inp = &input[s * l.in_image() * ci..];
        let img = &mut out_a[s * l.out_image() * co..];
        let args = |out, offset, col_stride, pool2x1, pool2x2, scratch| FwdArgs {
            input: inp,
            weights,
            bias: Some(bias),
            h: l.h,
            w: l.w,
            ci,
            co,
            out,
            offset,
            col_stride,
            pool2x1,
            pool2x2,
            scratch,
        };
        // Into the interior of the padded output image, `[x + 1][y + 1]`.
        let (interior, col) = ((l.ho + 3) * co, (l.ho + 2) * co);
        if l.pool == Pool::None {
            run_fwd(k, args(img, interior, col, None, None, &mut ws.scratch));
        } else {
            let arg = &mut ws.conv_argmax[li][s * l.out_pixels() * co..][..l.out_pixels() * co];
            if l.pool == Pool::P2x1 && k.pools_2x1 {
                run_fwd(k, args(img, interior, col, Some(arg), None, &mut ws.scratch));
            } else if l.pool == Pool::P2x2 && k.pools_2x2 {
                run_fwd(k, args(img, interior, col, None, Some(arg), &mut ws.scratch));
            } else {
                let r = &mut ws.conv_r[li];
                run_fwd(k, args(r, 0, l.h * co, None, None, &mut ws.scratch));
                max_pool(ws.family, r, l, img, arg);
            }
        }
    }
}

multiversion! {
    /// Max pooling of one ReLU output `r` (`[x][y][c]`) into the interior of the padded
    /// image `a`, with the window position of each maximum into `arg` (`[xo][yo][c]`).
    pub(super) fn max_pool = max_pool_by_channels(r: &[f32], l: &ConvShape, a: &mut [f32], arg: &mut [u8])
}

#[inline(always)]
fn max_pool_by_channels(r: &[f32], l: &ConvShape, a: &mut [f32], arg: &mut [u8]) {
    by_channels!(l.cout, max_pool_impl(r, l, a, arg))
}

/// [`max_pool`] with `C` channels (`C = 0`: `l.cout`). The window position of the first
/// maximum, in the order beam 0 scan 0, beam 0 scan 1, beam 1 scan 0, beam 1 scan 1, is
/// stored as 0, 1, 2, 3 (2 x 1 pooling: beam 0, beam 1 as 0, 2).
#[inline(always)]
fn max_pool_impl<const C: usize>(r: &[f32], l: &ConvShape, a: &mut [f32], arg: &mut [u8]) {
    let c = if C == 0 { l.cout } else { C };
    debug_assert_eq!(c, l.cout);
    let (ph, pw) = l.pool.window();
    debug_assert!(ph == 2 && (pw == 1 || pw == 2));
    let (h, ho) = (l.h, l.ho);
    for xo in 0..l.wo {
        let dst = &mut a[((xo + 1) * (ho + 2) + 1) * c..][..ho * c];
        let code = &mut arg[xo * ho * c..][..ho * c];
        let r0 = &r[xo * pw * h * c..][..2 * ho * c];
        if pw == 2 {
            let r1 = &r[(xo * 2 + 1) * h * c..][..2 * ho * c];
            let outs = dst.chunks_exact_mut(c).zip(code.chunks_exact_mut(c));
            for ((d, q), (p0, p1)) in outs.zip(r0.chunks_exact(2 * c).zip(r1.chunks_exact(2 * c))) {
                for k in 0..c {
                    let (v00, v01, v10, v11) = (p0[k], p1[k], p0[c + k], p1[c + k]);
                    let m = v00.max(v01).max(v10.max(v11));
                    d[k] = m;
                    let i = if v10 == m { 2 } else { 3 };
                    let i = if v01 == m { 1 } else { i };
                    q[k] = if v00 == m { 0 } else { i };
                }
            }
        } else {
            let outs = dst.chunks_exact_mut(c).zip(code.chunks_exact_mut(c));
            for ((d, q), p0) in outs.zip(r0.chunks_exact(2 * c)) {
                for k in 0..c {
                    let (v00, v10) = (p0[k], p0[c + k]);
                    let m = v00.max(v10);
                    d[k] = m;
                    q[k] = if v00 == m { 0 } else { 2 };
                }
            }
        }
    }
}

/// Forward pass of `n <= ws.capacity()` samples (raw, un-normalised inputs; `grid` is NCHW
/// `[n, 1, H, W]`, `side` is `[n, side_len]`). Returns the normalised network outputs,
/// `outputs` values per sample (column `s` = sample `s`). `dropout` enables training-mode
/// dropout. Runs on the calling thread, allocates nothing.
pub fn forward<'w>(
    net: &Network,
    params: &[f32],
    scaling: &InputScaling,
    grid: &[f32],
    side: &[f32],
    n: usize,
    ws: &'w mut Workspace,
    dropout: Option<DropoutCtx>,
) -> &'w [f32] {
    forward_impl(net, params, scaling, grid, side, n, ws, dropout, true, None)
}

/// The batch-1 [`forward`] with the first dense layer's weights `dense0_f16` in half
/// precision (`u16` bit patterns of `params`' layer, `[dout][din]`, made by
/// [`dense_weights_f16`] from these `params`): half the bytes streamed, f32 accumulation.
/// Where the CPU or the workspace's family has no F16C kernel, `params`' f32 weights run.
/// Runs on the calling thread, allocates nothing.
#[allow(clippy::too_many_arguments)]
pub fn forward_dense_f16<'w>(
    net: &Network,
    params: &[f32],
    dense0_f16: &[u16],
    scaling: &InputScaling,
    grid: &[f32],
    side: &[f32],
    ws: &'w mut Workspace,
) -> &'w [f32] {
    forward_impl(net, params, scaling, grid, side, 1, ws, None, true, Some(dense0_f16))
}

/// The first dense layer's weights of `params` in IEEE half precision (round to nearest
/// even; out-of-range values become infinities, which no trained layer holds), for
/// [`forward_dense_f16`]. Allocates: once, at load.
pub fn dense_weights_f16(net: &Network, params: &[f32]) -> Vec<u16> {
    let l = &net.dense[0];
    params[l.w_off..l.w_off + l.dout * l.din]
        .iter()
        .map(|&w| half::f16::from_f32(w).to_bits())
        .collect()
}

/// [`forward`]; `keep`: keep every sample's conv activations for [`backward`].
fn forward_impl<'w>(
    net: &Network,
    params: &[f32],
    scaling: &InputScaling,
    grid: &[f32],
    side: &[f32],
    n: usize,
    ws: &'w mut Workspace,
    dropout: Option<DropoutCtx>,
    keep: bool,
    dense0_f16: Option<&[u16]>,
) -> &'w [f32] {
    conv_forward_impl(net, params, scaling, grid, n, ws, keep);
    // Side inputs after the flattened features.
    let sl = net.side_len();
    let din0 = net.dense[0].din;
    for s in 0..n {
        let dst = &mut ws.dense_in[s * din0 + net.flatten_len..(s + 1) * din0];
        let sd = &side[s * sl..(s + 1) * sl];
        for i in 0..sl {
            dst[i] = (sd[i] - scaling.side_offset[i]) * scaling.side_scale[i];
        }
    }
    // Dense layers.
    let nd = net.dense.len();
    for (j, l) in net.dense.iter().enumerate() {
        let (prev, rest) = ws.dense_out.split_at_mut(j);
        let x: &[f32] = if j == 0 { &ws.dense_in } else { &prev[j - 1] };
        let y = &mut rest[0];
        let wt = &params[l.w_off..l.w_off + l.dout * l.din];
        let b = &params[l.b_off..l.b_off + l.dout];
        // Batch 1 on a direct-kernel family: the hand-written product that streams the
        // weights at memory speed (the first layer's in half precision when given); faer's
        // GEMM otherwise (and for every batch).
        let isa = ws.family.isa();
        let f16 = match dense0_f16 {
            Some(h) if j == 0 && n == 1 => kernels::dense_gemv_f16(isa, h, l.din, l.dout, x, y),
            _ => false,
        };
        if !(f16 || n == 1 && kernels::dense_gemv(isa, wt, l.din, l.dout, x, y)) {
            matmul(
                cm_mut(y, l.dout, n),
                Accum::Replace,
                cm(wt, l.din, l.dout).transpose(),
                cm(x, l.din, n),
                1.0f32,
                Par::Seq,
            );
        }
        if j + 1 < nd {
            for col in y[..n * l.dout].chunks_exact_mut(l.dout) {
                for (v, &bb) in col.iter_mut().zip(b) {
                    *v = (*v + bb).max(0.0);
                }
            }
            if let Some(d) = dropout {
                let keep = net.config.dropout_keep;
                if keep < 1.0 {
                    let inv = 1.0 / keep;
                    let thr = (keep as f64 * (1u64 << 32) as f64) as u64;
                    for s in 0..n {
                        let key = splitmix64(
                            d.seed
                                ^ splitmix64(
                                    d.step
                                        ^ splitmix64(
                                            (d.first_sample + s as u64) ^ ((j as u64) << 48),
                                        ),
                                ),
                        );
                        let col = &mut y[s * l.dout..(s + 1) * l.dout];
                        for (u, v) in col.iter_mut().enumerate() {
                            let r = splitmix64(key.wrapping_add(u as u64)) >> 32;
                            *v = if r < thr { *v * inv } else { 0.0 };
                        }
                    }
                }
            }
        } else {
            for col in y[..n * l.dout].chunks_exact_mut(l.dout) {
                for (v, &bb) in col.iter_mut().zip(b) {
                    *v += bb;
                    if net.config.output_activation == OutputActivation::Tanh {
                        *v = v.tanh();
                    }
                }
            }
        }
    }
    &ws.dense_out[nd - 1][..n * net.outputs()]
}

/// Splits `0..n` into `parts` contiguous ranges of nearly equal size (the first ones larger).
pub fn split_ranges(n: usize, parts: usize) -> impl Iterator<Item = std::ops::Range<usize>> {
    let parts = parts.max(1);
    (0..parts).map(move |i| (i * n / parts)..((i + 1) * n / parts))
}

/// Forward of `n` samples on the calling thread through `ws` in chunks of its capacity;
/// normalised outputs into `out` (`outputs` per sample). Inference only: the workspace does
/// not keep the activations a [`backward`] would need.
pub fn forward_chunks(
    net: &Network,
    params: &[f32],
    scaling: &InputScaling,
    grid: &[f32],
    side: &[f32],
    n: usize,
    ws: &mut Workspace,
    out: &mut [f32],
) {
    let (gl, sl, no) = (net.grid_len(), net.side_len(), net.outputs());
    let mut s0 = 0;
    while s0 < n {
        let c = ws.capacity().min(n - s0);
        let y = forward_impl(
            net,
            params,
            scaling,
            &grid[s0 * gl..(s0 + c) * gl],
            &side[s0 * sl..(s0 + c) * sl],
            c,
            ws,
            None,
            false,
            None,
        );
        out[s0 * no..(s0 + c) * no].copy_from_slice(y);
        s0 += c;
    }
}

/// Batched forward: the `n` samples are split into `workers.len()` contiguous parts, each run
/// on its own scoped thread (the first on the caller's) with its own workspace; FTZ/DAZ is
/// set on every thread. Normalised outputs into `out`.
pub fn forward_batch(
    net: &Network,
    params: &[f32],
    scaling: &InputScaling,
    grid: &[f32],
    side: &[f32],
    n: usize,
    workers: &mut [Workspace],
    out: &mut [f32],
) {
    let (gl, sl, no) = (net.grid_len(), net.side_len(), net.outputs());
    assert!(
        grid.len() >= n * gl && side.len() >= n * sl && out.len() >= n * no,
        "batch buffers too short"
    );
    let t = workers.len().max(1);
    std::thread::scope(|scope| {
        let mut rest = &mut out[..n * no];
        let mut first = None;
        for (ws, r) in workers.iter_mut().zip(split_ranges(n, t)) {
            let (mine, tail) = rest.split_at_mut(r.len() * no);
            rest = tail;
            let (g, s) = (&grid[r.start * gl..r.end * gl], &side[r.start * sl..r.end * sl]);
            let len = r.len();
            if first.is_none() {
                first = Some((ws, g, s, len, mine));
            } else {
                scope.spawn(move || {
                    enable_flush_denormals();
                    forward_chunks(net, params, scaling, g, s, len, ws, mine);
                });
            }
        }
        if let Some((ws, g, s, len, mine)) = first {
            enable_flush_denormals();
            forward_chunks(net, params, scaling, g, s, len, ws, mine);
        }
    });
}
