//! The backward pass after a training forward: dense layers over the chunk, then the conv
//! layers one sample at a time (ReLU and pooling routing, the weight gradient and the input
//! gradient through the selected kernels), accumulated into a gradient vector.

use faer::linalg::matmul::matmul;
use faer::{Accum, Par};

use super::conv::{DwArgs, FwdArgs, run_dw, run_fwd};
use super::forward::{cm, cm_mut};
use super::network::{ConvShape, Network, OutputActivation, Pool};
use super::workspace::{Workspace, pack_dx_weights};

/// Backward pass after [`forward`] on the same `ws` and `n`: `d_out` is dLoss/d(normalised
/// output), `outputs` per sample. Adds the parameter gradients into `grad` (same layout as
/// the parameters). `dropout_active` must say whether the forward used dropout.
pub fn backward(
    net: &Network,
    params: &[f32],
    d_out: &[f32],
    n: usize,
    ws: &mut Workspace,
    dropout_active: bool,
    grad: &mut [f32],
) {
    assert!(n <= ws.capacity, "chunk of {n} samples exceeds workspace capacity {}", ws.capacity);
    let nd = net.dense.len();
    let no = net.outputs();
    // Output layer activation derivative.
    {
        let y = &ws.dense_out[nd - 1];
        let dz = &mut ws.dense_dz[nd - 1];
        for i in 0..n * no {
            dz[i] = match net.config.output_activation {
                OutputActivation::Tanh => d_out[i] * (1.0 - y[i] * y[i]),
                OutputActivation::Linear => d_out[i],
            };
        }
    }
    let hidden_scale = if dropout_active && net.config.dropout_keep < 1.0 {
        1.0 / net.config.dropout_keep
    } else {
        1.0
    };
    for j in (0..nd).rev() {
        let l = &net.dense[j];
        let x: &[f32] = if j == 0 { &ws.dense_in } else { &ws.dense_out[j - 1] };
        let dz = &ws.dense_dz[j];
        // bias
        let gb = &mut grad[l.b_off..l.b_off + l.dout];
        for col in dz[..n * l.dout].chunks_exact(l.dout) {
            for (g, &v) in gb.iter_mut().zip(col) {
                *g += v;
            }
        }
        // dW (dout x din) += dz (dout x n) * x^T (n x din)
        matmul(
            cm_mut(&mut grad[l.w_off..l.w_off + l.dout * l.din], l.din, l.dout).transpose_mut(),
            Accum::Add,
            cm(dz, l.dout, n),
            cm(x, l.din, n).transpose(),
            1.0f32,
            Par::Seq,
        );
        // dx (din x n) = W^T (din x dout) * dz
        let wt = &params[l.w_off..l.w_off + l.dout * l.din];
        if j == 0 {
            matmul(
                cm_mut(&mut ws.dense_dx, l.din, n),
                Accum::Replace,
                cm(wt, l.din, l.dout),
                cm(dz, l.dout, n),
                1.0f32,
                Par::Seq,
            );
        } else {
            let (lo, hi) = ws.dense_dz.split_at_mut(j);
            let dprev = &mut lo[j - 1];
            matmul(
                cm_mut(dprev, l.din, n),
                Accum::Replace,
                cm(wt, l.din, l.dout),
                cm(&hi[0], l.dout, n),
                1.0f32,
                Par::Seq,
            );
            // Through dropout + ReLU of the hidden layer j-1 (post-dropout output > 0 <=> kept and active).
            let post = &ws.dense_out[j - 1];
            for (d, &p) in dprev[..n * l.din].iter_mut().zip(post) {
                *d = if p > 0.0 { *d * hidden_scale } else { 0.0 };
            }
        }
    }
    // Convolutions, one sample at a time from the last layer to the first (each sample's
    // activations and gradients stay in L1/L2); weight gradients accumulate over the chunk.
    pack_dx_weights(net, params, ws);
    for dw in &mut ws.conv_dw {
        dw.fill(0.0);
    }
    let nc = net.conv.len();
    let last = &net.conv[nc - 1];
    let (ho, wo, fc) = (last.ho, last.wo, last.cout);
    let din0 = net.dense[0].din;
    for s in 0..n {
        // Unflatten into the last conv layer's output gradient.
        let src = &ws.dense_dx[s * din0..s * din0 + net.flatten_len];
        let dst = &mut ws.conv_da[nc - 1];
        for x in 0..wo {
            for y in 0..ho {
                let px = &mut dst[(x * ho + y) * fc..][..fc];
                for (d, &v) in px.iter_mut().zip(src[y * wo + x..].iter().step_by(ho * wo)) {
                    *d = v;
                }
            }
        }
        for li in (0..nc).rev() {
            let l = &net.conv[li];
            let (ci, co) = (l.cin, l.cout);
            let k = ws.kernels[li];
            let a = &ws.conv_a[li][s * l.out_image() * co..(s + 1) * l.out_image() * co];
            let arg: &[u8] = if l.pool == Pool::None {
                &[]
            } else {
                &ws.conv_argmax[li][s * l.out_pixels() * co..(s + 1) * l.out_pixels() * co]
            };
            let (da_lo, da_hi) = ws.conv_da.split_at_mut(li);
            let dz = &mut ws.conv_dz[li];
            pool_relu_backward(
                ws.family,
                arg,
                a,
                &da_hi[0],
                l,
                dz,
                &mut grad[l.b_off..l.b_off + co],
            );
            let input: &[f32] = if li == 0 { &ws.x0 } else { &ws.conv_a[li - 1] };
            run_dw(
                k.dw,
                DwArgs {
                    input: &input[s * l.in_image() * ci..],
                    dz,
                    h: l.h,
                    w: l.w,
                    ci,
                    co,
                    dw: &mut ws.conv_dw[li],
                    scratch: &mut ws.scratch,
                },
            );
            if li > 0 {
                run_fwd(
                    k.dx,
                    FwdArgs {
                        input: dz,
                        weights: &ws.w_dx[li],
                        bias: None,
                        h: l.h,
                        w: l.w,
                        ci: co,
                        co: ci,
                        out: &mut da_lo[li - 1],
                        offset: 0,
                        col_stride: l.h * ci,
                        pool2x1: None,
                        pool2x2: None,
                        scratch: &mut ws.scratch,
                    },
                );
            }
        }
    }
    // Weight gradients back into the parameter layout `[out][kh][kw][in]`.
    for (l, dw) in net.conv.iter().zip(&ws.conv_dw) {
        let (ci, co) = (l.cin, l.cout);
        let g = &mut grad[l.w_off..l.w_off + co * l.k()];
        for o in 0..co {
            for kh in 0..3 {
                for kw in 0..3 {
                    let d = &mut g[((o * 3 + kh) * 3 + kw) * ci..][..ci];
                    let s = &dw[(kw * 3 + kh) * ci * co + o..];
                    for c in 0..ci {
                        d[c] += s[c * co];
                    }
                }
            }
        }
    }
}

multiversion! {
    /// Backward of ReLU + pooling for one sample, see [`pool_relu_backward_impl`].
    fn pool_relu_backward = pool_relu_backward_by_channels(
        arg: &[u8],
        a: &[f32],
        da: &[f32],
        l: &ConvShape,
        dz: &mut [f32],
        gb: &mut [f32],
    )
}

#[inline(always)]
fn pool_relu_backward_by_channels(
    arg: &[u8],
    a: &[f32],
    da: &[f32],
    l: &ConvShape,
    dz: &mut [f32],
    gb: &mut [f32],
) {
    by_channels!(l.cout, pool_relu_backward_impl(arg, a, da, l, dz, gb))
}

/// Backward of ReLU + pooling for one sample, `C` channels (`C = 0`: `l.cout`): from `da`
/// (`[xo][yo][c]`, gradient w.r.t. the pooled output `a`, a padded image) and the argmax
/// codes of [`max_pool`] (pooled layers only) into the interior of the padded
/// pre-activation gradient `dz`, adding the bias gradient into `gb`. Pooling routes each
/// gradient to the window's (first) maximum; nothing where the output is 0 (the ReLU's
/// subgradient at 0 is 0); rows and columns a floor pooling leaves out get 0.
#[inline(always)]
fn pool_relu_backward_impl<const C: usize>(
    arg: &[u8],
    a: &[f32],
    da: &[f32],
    l: &ConvShape,
    dz: &mut [f32],
    gb: &mut [f32],
) {
    let c = if C == 0 { l.cout } else { C };
    debug_assert_eq!(c, l.cout);
    let (h, ho) = (l.h, l.ho);
    let (hp, ahp) = (h + 2, ho + 2);
    let gb = &mut gb[..c];
    // Branch-free (bit masks): whether a unit is active, and where a window's maximum is,
    // are data-dependent and unpredictable; a branch per element costs more than the layer's
    // convolution.
    #[inline(always)]
    fn active(m: f32, g: f32) -> u32 {
        g.to_bits() & 0u32.wrapping_sub((m > 0.0) as u32)
    }
    #[inline(always)]
    fn at(code: u8, pos: u8, g: u32) -> f32 {
        f32::from_bits(g & 0u32.wrapping_sub((code == pos) as u32))
    }
    if l.pool == Pool::None {
        for x in 0..l.w {
            let m = &a[((x + 1) * ahp + 1) * c..][..h * c];
            let g = &da[x * h * c..][..h * c];
            let d = &mut dz[((x + 1) * hp + 1) * c..][..h * c];
            for ((d, g), m) in d.chunks_exact_mut(c).zip(g.chunks_exact(c)).zip(m.chunks_exact(c)) {
                for k in 0..c {
                    let v = f32::from_bits(active(m[k], g[k]));
                    d[k] = v;
                    gb[k] += v;
                }
            }
        }
        return;
    }
    let (_, pw) = l.pool.window();
    // Floor pooling: the last beam row / scan column may be outside every window.
    if h > 2 * ho {
        for x in 0..l.w {
            dz[((x + 1) * hp + h) * c..][..c].fill(0.0);
        }
    }
    if l.w > pw * l.wo {
        dz[(l.w * hp + 1) * c..][..h * c].fill(0.0);
    }
    for xo in 0..l.wo {
        let m = &a[((xo + 1) * ahp + 1) * c..][..ho * c];
        let g = &da[xo * ho * c..][..ho * c];
        let code = &arg[xo * ho * c..][..ho * c];
        let x0 = xo * pw;
        let outs = m.chunks_exact(c).zip(g.chunks_exact(c)).zip(code.chunks_exact(c));
        if pw == 2 {
            let (left, right) = dz[((x0 + 1) * hp + 1) * c..].split_at_mut(hp * c);
            let (d0, d1) = (&mut left[..2 * ho * c], &mut right[..2 * ho * c]);
            let pixels = d0.chunks_exact_mut(2 * c).zip(d1.chunks_exact_mut(2 * c));
            for ((d0, d1), ((m, g), q)) in pixels.zip(outs) {
                for k in 0..c {
                    let gk = active(m[k], g[k]);
                    gb[k] += f32::from_bits(gk);
                    d0[k] = at(q[k], 0, gk);
                    d1[k] = at(q[k], 1, gk);
                    d0[c + k] = at(q[k], 2, gk);
                    d1[c + k] = at(q[k], 3, gk);
                }
            }
        } else {
            let d0 = &mut dz[((x0 + 1) * hp + 1) * c..][..2 * ho * c];
            for (d0, ((m, g), q)) in d0.chunks_exact_mut(2 * c).zip(outs) {
                for k in 0..c {
                    let gk = active(m[k], g[k]);
                    gb[k] += f32::from_bits(gk);
                    d0[k] = at(q[k], 0, gk);
                    d0[c + k] = at(q[k], 2, gk);
                }
            }
        }
    }
}
