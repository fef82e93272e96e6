//! Winograd convolutions F(m x n, 3 x 3) behind the engine's convolution interface
//! ([`super::conv`]): the same [`FwdArgs`] (padded x-major images in, bias, ReLU and the
//! fused pooling on the way out) as the direct kernels, fewer multiplications.
//!
//! # The algorithm
//! An output tile of `m` beams x `n` scans (`m`, `n` in {2, 4}) needs an input window of
//! `(m + 2) x (n + 2)` padded pixels. With the 1-D transforms of F(2, 3) / F(4, 3) (Lavin and
//! Gray, 2016: `B^T`, `G`, `A^T` below, points 0, +-1 (and +-2, +-1/2 for F(4, 3))),
//! * the weights of every (input, output) channel pair become `U = G_m g G_n^T`
//!   (`(m + 2) x (n + 2)` values), once per parameter set ([`WeightLayout::Winograd`],
//!   packed by the workspace, like the direct kernels' layouts);
//! * every input tile becomes `V = B_m^T d B_n` per channel (the input transform, vectorised
//!   over the channels of a pixel: channels-last);
//! * for each of the `(m + 2)(n + 2)` positions `xi` one matrix product
//!   `M_xi (tiles x co) = V_xi (tiles x ci) U_xi (ci x co)` (the family's GEMM: a register-tiled
//!   AVX-512 or AVX2 kernel of [`super::kernels`], faer on the portable family);
//! * the output tile is `Y = A_m^T M A_n` per output channel, then bias + ReLU and the 2 x 1
//!   or 2 x 2 max pooling (tiles start at even coordinates, so a pooling window never spans
//!   two tiles), written exactly as the direct path writes them (values and argmax codes).
//!
//! Multiplications per output pixel and channel pair: 9 direct, 4 for F(2 x 2), 3 for
//! F(4 x 2), 2.25 for F(4 x 4), before the tiles that stick out of an image whose size is not
//! a multiple of the tile (those outputs are computed on zero input and dropped). Tiles that
//! reach past the padded image read zeros (the gather checks the bounds), so no slack is read.
//! The result equals the direct convolution up to rounding (the tests hold every family to the
//! naive f64 oracle at 1e-4).

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use super::conv::{FwdArgs, FwdSel, Isa, Tile, WeightLayout};
use super::kernels;

/// Row count of the tile matrices is padded to a multiple of this (the largest register
/// tile of the SIMD products), so the products never need a remainder loop.
const TILE_ROWS: usize = 24;

/// Scratch floats of one call on an `h x w` image, `ci -> co`: `V` and `M`.
fn scratch_len_of(t: Tile, h: usize, w: usize, ci: usize, co: usize) -> usize {
    t.xis() * padded_tiles(t, h, w) * (ci + co)
}

fn padded_tiles(t: Tile, h: usize, w: usize) -> usize {
    t.tiles(h, w).div_ceil(TILE_ROWS) * TILE_ROWS
}

fn scratch_len<const M: usize, const N: usize>(h: usize, w: usize, ci: usize, co: usize) -> usize {
    scratch_len_of(Tile { m: M, n: N }, h, w, ci, co)
}

// The 1-D transforms, padded to 6 x 6 (F(2, 3) uses the top-left 4 x 4 / 4 x 3 / 2 x 4).
const BT2: [[f32; 6]; 6] = [
    [1.0, 0.0, -1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 1.0, 0.0, 0.0, 0.0],
    [0.0, -1.0, 1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, -1.0, 0.0, 0.0],
    [0.0; 6],
    [0.0; 6],
];
const AT2: [[f32; 6]; 4] =
    [[1.0, 1.0, 1.0, 0.0, 0.0, 0.0], [0.0, 1.0, -1.0, -1.0, 0.0, 0.0], [0.0; 6], [0.0; 6]];
const BT4: [[f32; 6]; 6] = [
    [4.0, 0.0, -5.0, 0.0, 1.0, 0.0],
    [0.0, -4.0, -4.0, 1.0, 1.0, 0.0],
    [0.0, 4.0, -4.0, -1.0, 1.0, 0.0],
    [0.0, -2.0, -1.0, 2.0, 1.0, 0.0],
    [0.0, 2.0, -1.0, -2.0, 1.0, 0.0],
    [0.0, 4.0, 0.0, -5.0, 0.0, 1.0],
];
const AT4: [[f32; 6]; 4] = [
    [1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
    [0.0, 1.0, -1.0, 2.0, -2.0, 0.0],
    [0.0, 1.0, 1.0, 4.0, 4.0, 0.0],
    [0.0, 1.0, -1.0, 8.0, -8.0, 1.0],
];
#[inline(always)]
const fn bt(m: usize) -> &'static [[f32; 6]; 6] {
    if m == 2 { &BT2 } else { &BT4 }
}
#[inline(always)]
const fn at(m: usize) -> &'static [[f32; 6]; 4] {
    if m == 2 { &AT2 } else { &AT4 }
}
/// Channels per step of the transforms (one AVX2 vector; two SSE vectors).
const CB: usize = 8;

/// The input transform of every tile of the padded image `input` (`[(w + 2)][(h + 2)][ci]`)
/// into `v` (`[xi][tile][ci]`, `tp` tile rows per `xi`), tile `tx * th + ty` for tile column
/// `tx`, tile row `ty`.
#[inline(always)]
fn input_transform<const M: usize, const N: usize>(
    input: &[f32],
    h: usize,
    w: usize,
    ci: usize,
    v: &mut [f32],
    tp: usize,
) {
    let (am, an) = (M + 2, N + 2);
    let (bm, bn) = (bt(M), bt(N));
    let (th, tw) = (h.div_ceil(M), w.div_ceil(N));
    let (hp, wp) = (h + 2, w + 2);
    for tx in 0..tw {
        for ty in 0..th {
            let tile = tx * th + ty;
            let (x0, y0) = (tx * N, ty * M);
            let full = x0 + an <= wp && y0 + am <= hp;
            for c0 in (0..ci).step_by(CB) {
                let cn = CB.min(ci - c0);
                // d[j][l]: padded row y0 + j, column x0 + l; zero outside the image.
                let mut d = [[[0.0f32; CB]; 6]; 6];
                for l in 0..an {
                    for j in 0..am {
                        let (x, y) = (x0 + l, y0 + j);
                        if full || (x < wp && y < hp) {
                            let s = &input[(x * hp + y) * ci + c0..][..cn];
                            d[j][l][..cn].copy_from_slice(s);
                        }
                    }
                }
                // t[i][l] = sum_j BT_m[i][j] d[j][l]
                let mut t = [[[0.0f32; CB]; 6]; 6];
                for i in 0..am {
                    for l in 0..an {
                        let mut acc = [0.0f32; CB];
                        for j in 0..am {
                            let b = bm[i][j];
                            if b != 0.0 {
                                for e in 0..CB {
                                    acc[e] += b * d[j][l][e];
                                }
                            }
                        }
                        t[i][l] = acc;
                    }
                }
                // V[i][k] = sum_l t[i][l] BT_n[k][l]
                for i in 0..am {
                    for k in 0..an {
                        let mut acc = [0.0f32; CB];
                        for l in 0..an {
                            let b = bn[k][l];
                            if b != 0.0 {
                                for e in 0..CB {
                                    acc[e] += b * t[i][l][e];
                                }
                            }
                        }
                        let xi = i * an + k;
                        v[(xi * tp + tile) * ci + c0..][..cn].copy_from_slice(&acc[..cn]);
                    }
                }
            }
        }
    }
}

/// The output transform of every tile of `mm` (`[xi][tile][co]`) with bias, ReLU and the
/// pooling of `a`, into `a.out` (and the argmax codes), as the direct kernels write them.
#[inline(always)]
fn output_transform<const M: usize, const N: usize>(a: &mut FwdArgs<'_>, mm: &[f32], tp: usize) {
    let (h, w, co) = (a.h, a.w, a.co);
    let (am, an) = (M + 2, N + 2);
    let (atm, atn) = (at(M), at(N));
    let (th, tw) = (h.div_ceil(M), w.div_ceil(N));
    let ho = h / 2;
    let wo2 = w / 2;
    let bias = a.bias;
    for tx in 0..tw {
        for ty in 0..th {
            let tile = tx * th + ty;
            let (x0, y0) = (tx * N, ty * M);
            for o0 in (0..co).step_by(CB) {
                let on = CB.min(co - o0);
                let mut m = [[[0.0f32; CB]; 6]; 6];
                for i in 0..am {
                    for k in 0..an {
                        let xi = i * an + k;
                        m[i][k][..on].copy_from_slice(&mm[(xi * tp + tile) * co + o0..][..on]);
                    }
                }
                // s[p][k] = sum_i AT_m[p][i] m[i][k]
                let mut s = [[[0.0f32; CB]; 6]; 4];
                for p in 0..M {
                    for k in 0..an {
                        let mut acc = [0.0f32; CB];
                        for i in 0..am {
                            let c = atm[p][i];
                            if c != 0.0 {
                                for e in 0..CB {
                                    acc[e] += c * m[i][k][e];
                                }
                            }
                        }
                        s[p][k] = acc;
                    }
                }
                // y[p][q] = sum_k s[p][k] AT_n[q][k], then bias + ReLU.
                let mut y = [[[0.0f32; CB]; 4]; 4];
                let mut b = [0.0f32; CB];
                if let Some(bias) = bias {
                    b[..on].copy_from_slice(&bias[o0..o0 + on]);
                }
                for p in 0..M {
                    for q in 0..N {
                        let mut acc = [0.0f32; CB];
                        for k in 0..an {
                            let c = atn[q][k];
                            if c != 0.0 {
                                for e in 0..CB {
                                    acc[e] += c * s[p][k][e];
                                }
                            }
                        }
                        if bias.is_some() {
                            for e in 0..CB {
                                acc[e] = (acc[e] + b[e]).max(0.0);
                            }
                        }
                        y[p][q] = acc;
                    }
                }
                if let Some(codes) = a.pool2x2.as_deref_mut() {
                    for pp in 0..M / 2 {
                        for qq in 0..N / 2 {
                            let (yo, xo) = (y0 / 2 + pp, x0 / 2 + qq);
                            if yo >= ho || xo >= wo2 {
                                continue;
                            }
                            let dst = &mut a.out[a.offset + xo * a.col_stride + yo * co + o0..];
                            let q = &mut codes[(xo * ho + yo) * co + o0..];
                            for e in 0..on {
                                let (v00, v01) = (y[2 * pp][2 * qq][e], y[2 * pp][2 * qq + 1][e]);
                                let (v10, v11) =
                                    (y[2 * pp + 1][2 * qq][e], y[2 * pp + 1][2 * qq + 1][e]);
                                let mx = v00.max(v01).max(v10.max(v11));
                                dst[e] = mx;
                                let i = if v10 == mx { 2 } else { 3 };
                                let i = if v01 == mx { 1 } else { i };
                                q[e] = if v00 == mx { 0 } else { i };
                            }
                        }
                    }
                } else if let Some(codes) = a.pool2x1.as_deref_mut() {
                    for pp in 0..M / 2 {
                        for qq in 0..N {
                            let (yo, x) = (y0 / 2 + pp, x0 + qq);
                            if yo >= ho || x >= w {
                                continue;
                            }
                            let dst = &mut a.out[a.offset + x * a.col_stride + yo * co + o0..];
                            let q = &mut codes[(x * ho + yo) * co + o0..];
                            for e in 0..on {
                                let (first, second) = (y[2 * pp][qq][e], y[2 * pp + 1][qq][e]);
                                let mx = first.max(second);
                                dst[e] = mx;
                                q[e] = if first == mx { 0 } else { 2 };
                            }
                        }
                    }
                } else {
                    for q in 0..N {
                        let x = x0 + q;
                        if x >= w {
                            break;
                        }
                        for p in 0..M {
                            let yy = y0 + p;
                            if yy >= h {
                                break;
                            }
                            a.out[a.offset + x * a.col_stride + yy * co + o0..][..on]
                                .copy_from_slice(&y[p][q][..on]);
                        }
                    }
                }
            }
        }
    }
}

/// The products `M_xi = V_xi U_xi` with faer (the portable family, and channel counts
/// without a SIMD product).
fn products_faer(
    v: &[f32],
    u: &[f32],
    mm: &mut [f32],
    xis: usize,
    tp: usize,
    ci: usize,
    co: usize,
) {
    for xi in 0..xis {
        // Row-major M (tp x co) is the column-major co x tp matrix M^T = U^T V^T.
        matmul(
            MatMut::from_column_major_slice_mut(&mut mm[xi * tp * co..][..tp * co], co, tp),
            Accum::Replace,
            MatRef::from_column_major_slice(&u[xi * ci * co..][..ci * co], co, ci),
            MatRef::from_column_major_slice(&v[xi * tp * ci..][..tp * ci], ci, tp),
            1.0f32,
            Par::Seq,
        );
    }
}

/// The whole convolution of `a` with the tile `M x N` and the products of `isa`.
///
/// # Safety
/// `a` passed `check_fwd` for a Winograd layout of this tile; the CPU has the features of
/// `isa` (the caller is compiled with them, so the transforms use them too).
#[inline(always)]
unsafe fn fwd_impl<const M: usize, const N: usize>(a: &mut FwdArgs<'_>, isa: Isa) {
    let t = Tile { m: M, n: N };
    let (h, w, ci, co) = (a.h, a.w, a.ci, a.co);
    let (xis, tp) = (t.xis(), padded_tiles(t, h, w));
    let scratch = std::mem::take(&mut a.scratch);
    let (v, mm) = scratch[..scratch_len_of(t, h, w, ci, co)].split_at_mut(xis * tp * ci);
    input_transform::<M, N>(a.input, h, w, ci, v, tp);
    let u = &a.weights[..xis * ci * co];
    // SAFETY: the slices hold `xis * tp * ci`, `xis * ci * co` and `xis * tp * co` floats
    // (split above, checked by `check_fwd`), `tp` is a multiple of `TILE_ROWS`; the CPU has
    // `isa`'s features (caller).
    let done = unsafe { kernels::winograd_products(isa, v, u, mm, xis, tp, ci, co) };
    if !done {
        products_faer(v, u, mm, xis, tp, ci, co);
    }
    output_transform::<M, N>(a, mm, tp);
    a.scratch = scratch;
}

fn fwd_portable<const M: usize, const N: usize>(a: &mut FwdArgs<'_>) {
    // SAFETY: the portable products need no CPU feature; `check_fwd` is the kernel contract.
    unsafe { fwd_impl::<M, N>(a, Isa::Portable) }
}

/// # Safety
/// AVX2 + FMA are available; the kernel contract of [`super::conv::FwdKernel`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fwd_avx2<const M: usize, const N: usize>(a: &mut FwdArgs<'_>) {
    // SAFETY: forwarded contract.
    unsafe { fwd_impl::<M, N>(a, Isa::Avx2) }
}

/// # Safety
/// AVX-512 F + VL, AVX2 + FMA are available; the kernel contract of
/// [`super::conv::FwdKernel`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
unsafe fn fwd_avx512<const M: usize, const N: usize>(a: &mut FwdArgs<'_>) {
    // SAFETY: forwarded contract.
    unsafe { fwd_impl::<M, N>(a, Isa::Avx512) }
}

/// The Winograd kernel with tile `t` for the instruction set `isa` allows on this CPU.
pub(super) fn select(t: Tile, isa: Isa) -> FwdSel {
    macro_rules! pick {
        ($m:literal, $n:literal, $name:literal) => {{
            let sel = |kernel: super::conv::FwdKernel, name: &'static str| FwdSel {
                kernel,
                layout: WeightLayout::Winograd(t),
                name,
                pools_2x1: true,
                pools_2x2: true,
                scratch_len: scratch_len::<$m, $n>,
            };
            #[cfg(target_arch = "x86_64")]
            {
                if isa == Isa::Avx512 && kernels::cpu_has_avx512() {
                    return sel(fwd_avx512::<$m, $n>, concat!("avx512-wino", $name));
                }
                if isa != Isa::Portable && kernels::cpu_has_avx2() {
                    return sel(fwd_avx2::<$m, $n>, concat!("avx2-wino", $name));
                }
            }
            sel(fwd_portable::<$m, $n>, concat!("wino", $name, "+faer"))
        }};
    }
    match (t.m, t.n) {
        (2, 2) => pick!(2, 2, "2x2"),
        (4, 2) => pick!(4, 2, "4x2"),
        (4, 4) => pick!(4, 4, "4x4"),
        _ => unreachable!("no Winograd tile {t:?}"),
    }
}
