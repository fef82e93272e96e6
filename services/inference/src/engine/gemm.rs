//! The portable convolution path: im2col + faer GEMM, for CPUs and channel counts without a
//! direct SIMD kernel.
//!
//! It runs behind the engine's convolution interface ([`super::conv`]: [`FwdArgs`], [`DwArgs`], the same padded x-major images and `Standard` weight layout), so
//! the engine swaps one for the other per layer. Every product is one faer matrix product
//! per image (faer picks its own SIMD code at run time: SSE, AVX2, AVX-512 or NEON), on
//! buffers the caller preallocates ([`FwdArgs::scratch`], [`DwArgs::scratch`]); nothing is
//! allocated per call.
//!
//! # The matrices
//! For an `h x w` image with `ci` input channels the im2col matrix `cols` is column-major
//! `K x P`, `K = 9 ci`, `P = h w`: column `p = x h + y` (output pixel `(x, y)`, the order of
//! the engine's unpadded `[x][y][c]` images) holds the 3 x 3 window of that pixel in the
//! order `[kw][kh][c]`. In the padded x-major layout the `3 ci` values of one `kw` are
//! contiguous, so a column is three copies. The `Standard` weights `[kw][kh][ci][co]` are the
//! column-major `co x K` matrix `W`, so
//! * forward: `Z (co x P) = W cols`, then bias and ReLU (and the fused 2 x 1 pooling) on
//!   the way into the output image;
//! * weight gradient: `dW (co x K) += dZ (co x P) cols^T`, `dZ` being the interior of the
//!   padded output gradient copied into a contiguous `co x P` matrix.
//!
//! The input gradient is the forward-style product on the padded output gradient with the
//! flipped weights (see [`super::conv`]), so it needs no col2im.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use super::conv::{DwArgs, DwSel, FwdArgs, FwdSel, WeightLayout};

/// Name of the portable path in kernel summaries.
pub(super) const PORTABLE_NAME: &str = "im2col+faer";

/// The portable forward-style kernel: im2col + faer GEMM.
pub(super) const FWD: FwdSel = FwdSel {
    kernel: fwd,
    layout: WeightLayout::Standard,
    name: PORTABLE_NAME,
    pools_2x1: true,
    pools_2x2: false,
    scratch_len,
};

/// The portable weight-gradient kernel: im2col + faer GEMM.
pub(super) const DW: DwSel = DwSel { kernel: dw, name: PORTABLE_NAME, scratch_len };

/// Scratch floats of the forward-style product `ci -> co` on an `h x w` image, and of the
/// weight gradient of the layer `ci -> co`: the im2col matrix and one `co x P` product.
pub(super) fn scratch_len(h: usize, w: usize, ci: usize, co: usize) -> usize {
    9 * ci * h * w + co * h * w
}

/// Writes the im2col matrix of the padded image `input` (`[(w + 2)][(h + 2)][ci]`) into
/// `cols` (`9 ci x h w`, column-major, see the module docs).
fn im2col(input: &[f32], h: usize, w: usize, ci: usize, cols: &mut [f32]) {
    // With the channel count a constant the per-pixel copies (3 ci floats) are straight-line
    // code; for few channels they would otherwise be calls to memcpy.
    match ci {
        1 => im2col_impl::<1>(input, h, w, ci, cols),
        8 => im2col_impl::<8>(input, h, w, ci, cols),
        16 => im2col_impl::<16>(input, h, w, ci, cols),
        32 => im2col_impl::<32>(input, h, w, ci, cols),
        64 => im2col_impl::<64>(input, h, w, ci, cols),
        _ => im2col_impl::<0>(input, h, w, ci, cols),
    }
}

/// [`im2col`] with `C` input channels (`C = 0`: `ci`).
#[inline(always)]
fn im2col_impl<const C: usize>(input: &[f32], h: usize, w: usize, ci: usize, cols: &mut [f32]) {
    let ci = if C == 0 { ci } else { C };
    let (t, k) = (3 * ci, 9 * ci);
    let column = (h + 2) * ci;
    let input = &input[..(w + 2) * column];
    for (x, per_x) in cols[..k * h * w].chunks_exact_mut(k * h).enumerate() {
        for (y, dst) in per_x.chunks_exact_mut(k).enumerate() {
            for (kw, d) in dst.chunks_exact_mut(t).enumerate() {
                d.copy_from_slice(&input[(x + kw) * column + y * ci..][..t]);
            }
        }
    }
}

/// The forward-style convolution of [`FwdArgs`] (weights `Standard`): im2col, one GEMM into
/// the scratch, then bias + ReLU (with a bias) and the fused 2 x 1 pooling (with
/// `pool2x1`) on the way into `out`. `a.scratch` must hold [`scratch_len`] floats.
pub(super) fn fwd(a: &mut FwdArgs<'_>) {
    let (h, w, ci, co) = (a.h, a.w, a.ci, a.co);
    let (k, p) = (9 * ci, h * w);
    let scratch = std::mem::take(&mut a.scratch);
    let (cols, z) = scratch[..scratch_len(h, w, ci, co)].split_at_mut(k * p);
    im2col(a.input, h, w, ci, cols);
    matmul(
        MatMut::from_column_major_slice_mut(z, co, p),
        Accum::Replace,
        MatRef::from_column_major_slice(&a.weights[..co * k], co, k),
        MatRef::from_column_major_slice(cols, k, p),
        1.0f32,
        Par::Seq,
    );
    match co {
        8 => epilogue::<8>(a, z),
        16 => epilogue::<16>(a, z),
        32 => epilogue::<32>(a, z),
        64 => epilogue::<64>(a, z),
        _ => epilogue::<0>(a, z),
    }
}

/// Bias + ReLU (with a bias) and the fused 2 x 1 pooling (with `pool2x1`) of the product
/// `z` (`co x h w`, column-major) on the way into `a.out`, for `C` output channels (`C = 0`:
/// `a.co`; a constant makes the per-pixel loops straight-line vector code).
#[inline(always)]
fn epilogue<const C: usize>(a: &mut FwdArgs<'_>, z: &[f32]) {
    let (h, w) = (a.h, a.w);
    let co = if C == 0 { a.co } else { C };
    match (a.bias, a.pool2x1.as_deref_mut()) {
        (None, _) => {
            for x in 0..w {
                a.out[a.offset + x * a.col_stride..][..h * co]
                    .copy_from_slice(&z[x * h * co..][..h * co]);
            }
        }
        (Some(b), None) => {
            let b = &b[..co];
            for x in 0..w {
                let dst = &mut a.out[a.offset + x * a.col_stride..][..h * co];
                for (d, s) in dst.chunks_exact_mut(co).zip(z[x * h * co..].chunks_exact(co)) {
                    for o in 0..co {
                        d[o] = (s[o] + b[o]).max(0.0);
                    }
                }
            }
        }
        (Some(b), Some(codes)) => {
            // As the engine's max pooling: the first of the two beams on ties (code 0),
            // else the second (code 2).
            let b = &b[..co];
            let ho = h / 2;
            for x in 0..w {
                let dst = &mut a.out[a.offset + x * a.col_stride..][..ho * co];
                let code = &mut codes[x * ho * co..][..ho * co];
                let pairs = z[x * h * co..][..2 * ho * co].chunks_exact(2 * co);
                for ((d, q), s) in
                    dst.chunks_exact_mut(co).zip(code.chunks_exact_mut(co)).zip(pairs)
                {
                    for o in 0..co {
                        let first = (s[o] + b[o]).max(0.0);
                        let m = first.max((s[co + o] + b[o]).max(0.0));
                        d[o] = m;
                        q[o] = if first == m { 0 } else { 2 };
                    }
                }
            }
        }
    }
}

/// The weight gradient of [`DwArgs`]: im2col of the input, the output gradient's interior
/// into the scratch, one accumulating GEMM into `dw` (`[kw][kh][ci][co]`). `a.scratch` must
/// hold [`scratch_len`] floats.
pub(super) fn dw(a: &mut DwArgs<'_>) {
    let (h, w, ci, co) = (a.h, a.w, a.ci, a.co);
    let (k, p) = (9 * ci, h * w);
    let (cols, dz) = a.scratch[..scratch_len(h, w, ci, co)].split_at_mut(k * p);
    im2col(a.input, h, w, ci, cols);
    for (x, d) in dz.chunks_exact_mut(h * co).enumerate() {
        d.copy_from_slice(&a.dz[((x + 1) * (h + 2) + 1) * co..][..h * co]);
    }
    matmul(
        MatMut::from_column_major_slice_mut(&mut a.dw[..co * k], co, k),
        Accum::Add,
        MatRef::from_column_major_slice(dz, co, p),
        MatRef::from_column_major_slice(cols, k, p).transpose(),
        1.0f32,
        Par::Seq,
    );
}
