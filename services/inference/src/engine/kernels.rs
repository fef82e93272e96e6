//! Direct 3x3 convolution kernels (AVX-512, AVX2 + FMA) behind the interface of
//! [`super::conv`], and the choice of a layer's kernel ([`select_fwd`], [`select_dw`]).
//!
//! # The kernels
//! * [`FwdKernel`]: `out[x][y][o] = sum_{kw, kh, c} w[kw][kh][c][o] * in[x + kw][y + kh][c]`
//!   (padded input coordinates), optionally followed by bias and ReLU. The forward pass of a
//!   layer, and, with the kernel flipped and transposed, its input gradient (the transposed
//!   convolution is the same operation on the zero-padded output gradient).
//! * [`DwKernel`]: `dw[kw][kh][c][o] += sum_{x, y} in[x + kw][y + kh][c] * dz[x][y][o]`, the
//!   weight gradient.
//!
//! The SIMD kernels keep a tile of `P` output pixels of one image column times all output
//! channels in registers (output channels are the vector lanes). Each input value is
//! broadcast once and used for the three vertical taps it feeds, so a tile needs about one
//! load per three fused multiply-adds and runs at a large fraction of the FMA peak; no
//! im2col matrix is ever built. They exist for 1, 8, 16, 32 or 64 input channels and 8, 16,
//! 32 or 64 output channels, in AVX-512 (16 lanes; 8 output channels use a 16-lane kernel

use super::conv::{
    DwArgs, DwKernel, DwSel, FwdArgs, FwdKernel, FwdSel, Isa, WeightLayout, no_scratch,
};
use super::gemm;

/// Whether this CPU can run the direct AVX-512 kernels (AVX-512 F + VL, AVX2, FMA).
pub(super) fn cpu_has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        x86::has_avx512()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether this CPU can run the direct AVX2 kernels (AVX2 + FMA).
pub(super) fn cpu_has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        x86::has_avx2()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The fastest forward-style kernel `isa` allows on this CPU for `ci -> co` channels (the
/// portable one when nothing faster applies).
pub(super) fn select_fwd(ci: usize, co: usize, isa: Isa) -> FwdSel {
    #[cfg(target_arch = "x86_64")]
    {
        if isa == Isa::Avx512
            && x86::has_avx512()
            && let Some(k) = x86::fwd_avx512(ci, co)
        {
            return k;
        }
        if isa != Isa::Portable
            && x86::has_avx2()
            && let Some(k) = x86::fwd_avx2(ci, co)
        {
            return k;
        }
    }
    let _ = (ci, co, isa);
    gemm::FWD
}

/// The fastest weight-gradient kernel `isa` allows on this CPU for `ci -> co` channels (the
/// portable one when nothing faster applies).
pub(super) fn select_dw(ci: usize, co: usize, isa: Isa) -> DwSel {
    #[cfg(target_arch = "x86_64")]
    {
        if isa == Isa::Avx512
            && x86::has_avx512()
            && let Some(kernel) = x86::dw_avx512(ci, co)
        {
            return DwSel { kernel, name: "avx512", scratch_len: no_scratch };
        }
        if isa != Isa::Portable
            && x86::has_avx2()
            && let Some(kernel) = x86::dw_avx2(ci, co)
        {
            return DwSel { kernel, name: "avx2", scratch_len: no_scratch };
        }
    }
    let _ = (ci, co, isa);
    gemm::DW
}

/// The batch-1 dense product `y[o] = sum_i w[o * din + i] x[i]` (`w` row-major `[dout][din]`,
/// the file's `[out, in]`) with the hand-written kernel `isa` allows on this CPU; `false`
/// (nothing written) when there is none (the portable family, CPUs without AVX2 + FMA): the
/// caller uses faer. Four rows at a time, each accumulated in 16 lanes (`i mod 16`, FMA in
/// ascending `i`), lanes summed in a fixed order, then the remainder: the weights stream from
/// memory once, at its bandwidth (the paper-sized network's first dense layer is 3.3 MB).
pub(super) fn dense_gemv(
    isa: Isa,
    w: &[f32],
    din: usize,
    dout: usize,
    x: &[f32],
    y: &mut [f32],
) -> bool {
    assert!(w.len() >= din * dout && x.len() >= din && y.len() >= dout, "dense gemv sizes");
    #[cfg(target_arch = "x86_64")]
    {
        if isa != Isa::Portable && x86::has_avx2() {
            // SAFETY: AVX2 + FMA checked; the slices hold `din * dout`, `din` and `dout`
            // floats (asserted above).
            unsafe { x86::gemv_avx2(w.as_ptr(), din, dout, x.as_ptr(), y.as_mut_ptr()) };
            return true;
        }
    }
    let _ = (isa, w, din, dout, x, y);
    false
}

/// Whether [`dense_gemv_f16`] has a kernel under `isa` on this CPU (AVX2 + FMA + F16C, not
/// the portable family).
pub(super) fn has_dense_f16(isa: Isa) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        isa != Isa::Portable && x86::has_avx2() && std::arch::is_x86_feature_detected!("f16c")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = isa;
        false
    }
}

/// [`dense_gemv`] with the weights `w` in IEEE half precision (`u16` bit patterns, row-major
/// `[dout][din]`), converted to f32 in registers (F16C) and accumulated in f32 in the same
/// lanes and order: half the bytes streamed. `false` (nothing written) without AVX2 + FMA +
/// F16C or on the portable family: the caller runs the f32 weights.
pub(super) fn dense_gemv_f16(
    isa: Isa,
    w: &[u16],
    din: usize,
    dout: usize,
    x: &[f32],
    y: &mut [f32],
) -> bool {
    assert!(w.len() >= din * dout && x.len() >= din && y.len() >= dout, "dense gemv sizes");
    #[cfg(target_arch = "x86_64")]
    {
        if has_dense_f16(isa) {
            // SAFETY: AVX2 + FMA + F16C checked; the slices hold `din * dout`, `din` and
            // `dout` values (asserted above).
            unsafe { x86::gemv_f16_avx2(w.as_ptr(), din, dout, x.as_ptr(), y.as_mut_ptr()) };
            return true;
        }
    }
    let _ = (isa, w, din, dout, x, y);
    false
}

/// The products `M_xi = V_xi U_xi` of a Winograd convolution ([`super::winograd`]) for
/// `xi` in `0..xis`, with the SIMD kernel `isa` allows on this CPU: `v` is `[xi][tp][ci]`, `u`
/// `[xi][ci][co]`, `mm` `[xi][tp][co]` (row-major blocks). Returns `false` (nothing written)
/// when there is none (the portable family, a channel count that is not a multiple of 8): the
/// caller uses faer.
///
/// # Safety
/// `v`, `u` and `mm` hold `xis * tp * ci`, `xis * ci * co` and `xis * tp * co` floats, `tp`
/// is a multiple of 24; the CPU has the features of `isa` (checked again here only in debug
/// builds: the caller's kernel was selected for them).
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn winograd_products(
    isa: Isa,
    v: &[f32],
    u: &[f32],
    mm: &mut [f32],
    xis: usize,
    tp: usize,
    ci: usize,
    co: usize,
) -> bool {
    assert!(
        v.len() >= xis * tp * ci && u.len() >= xis * ci * co && mm.len() >= xis * tp * co,
        "winograd product sizes"
    );
    assert!(tp.is_multiple_of(24), "winograd tile rows");
    #[cfg(target_arch = "x86_64")]
    {
        let (v, u, m) = (v.as_ptr(), u.as_ptr(), mm.as_mut_ptr());
        if isa == Isa::Avx512 && x86::has_avx512() && co.is_multiple_of(8) {
            // SAFETY: features checked; sizes asserted above.
            unsafe { x86::products_avx512(v, u, m, xis, tp, ci, co) };
            return true;
        }
        if isa != Isa::Portable && x86::has_avx2() && co.is_multiple_of(8) {
            // SAFETY: features checked; sizes asserted above.
            unsafe { x86::products_avx2(v, u, m, xis, tp, ci, co) };
            return true;
        }
    }
    let _ = (isa, v, u, mm, xis, tp, ci, co);
    false
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::{
        __m128i, __m256, __m512, _CMP_EQ_OQ, _mm_packs_epi16, _mm_packs_epi32, _mm_storel_epi64,
        _mm_storeu_si128, _mm_unpackhi_epi64, _mm256_add_ps, _mm256_andnot_si256,
        _mm256_castps_si256, _mm256_castsi256_si128, _mm256_cmp_ps, _mm256_extracti128_si256,
        _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_max_ps, _mm256_set1_epi32, _mm256_set1_ps,
        _mm256_setzero_ps, _mm256_storeu_ps, _mm512_add_ps, _mm512_cmp_ps_mask,
        _mm512_cvtepi32_epi8, _mm512_fmadd_ps, _mm512_loadu_ps, _mm512_maskz_set1_epi32,
        _mm512_max_ps, _mm512_set1_ps, _mm512_setzero_ps, _mm512_storeu_ps,
    };

    use std::arch::x86_64::_mm512_mask_storeu_ps;
    use std::arch::x86_64::{_mm_loadu_si128, _mm256_cvtph_ps};

    use super::{DwArgs, DwKernel, FwdArgs, FwdKernel, FwdSel, WeightLayout, no_scratch};

    /// Whether the AVX-512 kernels may run (AVX-512 F + VL, and AVX2 + FMA for the 8-lane
    /// vectors).
    pub(super) fn has_avx512() -> bool {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512vl")
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
    }

    /// Whether the AVX2 kernels may run (AVX2 + FMA).
    pub(super) fn has_avx2() -> bool {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }

    /// See [`super::dense_gemv_f16`]: [`gemv_avx2`]'s loop with each 8 weights loaded as
    /// 16 bytes and widened by `vcvtph2ps`.
    ///
    /// # Safety
    /// AVX2 + FMA + F16C are available; `w` holds `din * dout` values, `x` `din`, `y` `dout`.
    #[target_feature(enable = "avx2,fma,f16c")]
    pub(super) unsafe fn gemv_f16_avx2(
        w: *const u16,
        din: usize,
        dout: usize,
        x: *const f32,
        y: *mut f32,
    ) {
        let main = din / 16 * 16;
        // SAFETY (every block below): rows o..o + 4 (or o) are inside `w`; the vector reads
        // stop at i + 16 <= main <= din; `l` holds 16 floats.
        let half = |p: *const u16| unsafe { _mm256_cvtph_ps(_mm_loadu_si128(p.cast())) };
        let finish = |acc: [__m256; 2], row: *const u16| unsafe {
            let mut l = [0.0f32; 16];
            _mm256_storeu_ps(l.as_mut_ptr(), acc[0]);
            _mm256_storeu_ps(l.as_mut_ptr().add(8), acc[1]);
            let mut s = l.iter().sum::<f32>();
            for i in main..din {
                s += half::f16::from_bits(*row.add(i)).to_f32() * *x.add(i);
            }
            s
        };
        unsafe {
            let mut o = 0;
            while o + 4 <= dout {
                let r = [0, 1, 2, 3].map(|k| w.add((o + k) * din));
                let mut acc = [[_mm256_setzero_ps(); 2]; 4];
                let mut i = 0;
                while i < main {
                    let x0 = _mm256_loadu_ps(x.add(i));
                    let x1 = _mm256_loadu_ps(x.add(i + 8));
                    for k in 0..4 {
                        acc[k][0] = _mm256_fmadd_ps(half(r[k].add(i)), x0, acc[k][0]);
                        acc[k][1] = _mm256_fmadd_ps(half(r[k].add(i + 8)), x1, acc[k][1]);
                    }
                    i += 16;
                }
                for k in 0..4 {
                    *y.add(o + k) = finish(acc[k], r[k]);
                }
                o += 4;
            }
            while o < dout {
                let r = w.add(o * din);
                let mut acc = [_mm256_setzero_ps(); 2];
                let mut i = 0;
                while i < main {
                    acc[0] = _mm256_fmadd_ps(half(r.add(i)), _mm256_loadu_ps(x.add(i)), acc[0]);
                    acc[1] =
                        _mm256_fmadd_ps(half(r.add(i + 8)), _mm256_loadu_ps(x.add(i + 8)), acc[1]);
                    i += 16;
                }
                *y.add(o) = finish(acc, r);
                o += 1;
            }
        }
    }

    /// See [`super::dense_gemv`].
    ///
    /// # Safety
    /// AVX2 + FMA are available; `w` holds `din * dout` floats, `x` `din`, `y` `dout`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gemv_avx2(
        w: *const f32,
        din: usize,
        dout: usize,
        x: *const f32,
        y: *mut f32,
    ) {
        let main = din / 16 * 16;
        // Lanes of `acc` (two vectors) summed in a fixed order, then the scalar remainder.
        let finish = |acc: [__m256; 2], row: *const f32| {
            let mut l = [0.0f32; 16];
            // SAFETY: `l` holds 16 floats; `row` holds `din` floats (caller).
            unsafe {
                _mm256_storeu_ps(l.as_mut_ptr(), acc[0]);
                _mm256_storeu_ps(l.as_mut_ptr().add(8), acc[1]);
                let mut s = l.iter().sum::<f32>();
                for i in main..din {
                    s += *row.add(i) * *x.add(i);
                }
                s
            }
        };
        // SAFETY: rows o..o + 4 (or o) are inside `w`, reads at i + 16 <= main <= din.
        unsafe {
            let mut o = 0;
            while o + 4 <= dout {
                let r = [0, 1, 2, 3].map(|k| w.add((o + k) * din));
                let mut acc = [[_mm256_setzero_ps(); 2]; 4];
                let mut i = 0;
                while i < main {
                    let x0 = _mm256_loadu_ps(x.add(i));
                    let x1 = _mm256_loadu_ps(x.add(i + 8));
                    for k in 0..4 {
                        acc[k][0] = _mm256_fmadd_ps(_mm256_loadu_ps(r[k].add(i)), x0, acc[k][0]);
                        acc[k][1] =
                            _mm256_fmadd_ps(_mm256_loadu_ps(r[k].add(i + 8)), x1, acc[k][1]);
                    }
                    i += 16;
                }
                for k in 0..4 {
                    *y.add(o + k) = finish(acc[k], r[k]);
                }
                o += 4;
            }
            while o < dout {
                let r = w.add(o * din);
                let mut acc = [_mm256_setzero_ps(); 2];
                let mut i = 0;
                while i < main {
                    acc[0] = _mm256_fmadd_ps(
                        _mm256_loadu_ps(r.add(i)),
                        _mm256_loadu_ps(x.add(i)),
                        acc[0],
                    );
                    acc[1] = _mm256_fmadd_ps(
                        _mm256_loadu_ps(r.add(i + 8)),
                        _mm256_loadu_ps(x.add(i + 8)),
                        acc[1],
                    );
                    i += 16;
                }
                *y.add(o) = finish(acc, r);
                o += 1;
            }
        }
    }

    /// A SIMD vector of `LANES` f32.
    ///
    /// # Safety
    /// The methods may only be called on a CPU with the features of the implementation
    /// (AVX-512 F for [`Zmm`], AVX2 + FMA for [`Ymm`]), from code compiled with them enabled
    /// (they are always inlined into the `#[target_feature]` entry points below), and with
    /// pointers valid for `LANES` floats.
    unsafe trait Vector: Copy {
        const LANES: usize;
        unsafe fn zero() -> Self;
        unsafe fn load(p: *const f32) -> Self;
        unsafe fn store(p: *mut f32, v: Self);
        /// All lanes = `*p`.
        unsafe fn splat(p: *const f32) -> Self;
        /// `a * b + c`, one rounding.
        unsafe fn fmadd(a: Self, b: Self, c: Self) -> Self;
        unsafe fn add(a: Self, b: Self) -> Self;
        unsafe fn max(a: Self, b: Self) -> Self;
        /// Stores `LANES` bytes at `p`: 0 where `first == max`, 2 elsewhere.
        unsafe fn store_codes_2x1(p: *mut u8, first: Self, max: Self);
    }

    /// 16 lanes (AVX-512).
    #[derive(Clone, Copy)]
    struct Zmm(__m512);
    /// 8 lanes (AVX2; with AVX-512 VL enabled the compiler may use all 32 registers).
    #[derive(Clone, Copy)]
    struct Ymm(__m256);

    // SAFETY: every method is a single AVX-512 F intrinsic; the trait's contract (CPU
    // feature, valid pointers) is the intrinsic's.
    unsafe impl Vector for Zmm {
        const LANES: usize = 16;
        #[inline(always)]
        unsafe fn zero() -> Self {
            // SAFETY: trait contract.
            Zmm(unsafe { _mm512_setzero_ps() })
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> Self {
            // SAFETY: trait contract (16 readable floats at p).
            Zmm(unsafe { _mm512_loadu_ps(p) })
        }
        #[inline(always)]
        unsafe fn store(p: *mut f32, v: Self) {
            // SAFETY: trait contract (16 writable floats at p).
            unsafe { _mm512_storeu_ps(p, v.0) }
        }
        #[inline(always)]
        unsafe fn splat(p: *const f32) -> Self {
            // SAFETY: trait contract (p readable).
            Zmm(unsafe { _mm512_set1_ps(*p) })
        }
        #[inline(always)]
        unsafe fn fmadd(a: Self, b: Self, c: Self) -> Self {
            // SAFETY: trait contract.
            Zmm(unsafe { _mm512_fmadd_ps(a.0, b.0, c.0) })
        }
        #[inline(always)]
        unsafe fn add(a: Self, b: Self) -> Self {
            // SAFETY: trait contract.
            Zmm(unsafe { _mm512_add_ps(a.0, b.0) })
        }
        #[inline(always)]
        unsafe fn max(a: Self, b: Self) -> Self {
            // SAFETY: trait contract.
            Zmm(unsafe { _mm512_max_ps(a.0, b.0) })
        }
        #[inline(always)]
        unsafe fn store_codes_2x1(p: *mut u8, first: Self, max: Self) {
            // SAFETY: trait contract (16 writable bytes at p).
            unsafe { _mm_storeu_si128(p.cast(), codes_2x1(first, max)) }
        }
    }

    /// The 16 codes of [`Vector::store_codes_2x1`] as bytes.
    #[inline(always)]
    unsafe fn codes_2x1(first: Zmm, max: Zmm) -> __m128i {
        // SAFETY: AVX-512 F is the caller's contract.
        unsafe {
            let not_first = !_mm512_cmp_ps_mask::<_CMP_EQ_OQ>(first.0, max.0);
            _mm512_cvtepi32_epi8(_mm512_maskz_set1_epi32(not_first, 2))
        }
    }

    // SAFETY: every method is a single AVX or FMA intrinsic; the trait's contract (CPU
    // feature, valid pointers) is the intrinsic's.
    unsafe impl Vector for Ymm {
        const LANES: usize = 8;
        #[inline(always)]
        unsafe fn zero() -> Self {
            // SAFETY: trait contract.
            Ymm(unsafe { _mm256_setzero_ps() })
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> Self {
            // SAFETY: trait contract (8 readable floats at p).
            Ymm(unsafe { _mm256_loadu_ps(p) })
        }
        #[inline(always)]
        unsafe fn store(p: *mut f32, v: Self) {
            // SAFETY: trait contract (8 writable floats at p).
            unsafe { _mm256_storeu_ps(p, v.0) }
        }
        #[inline(always)]
        unsafe fn splat(p: *const f32) -> Self {
            // SAFETY: trait contract (p readable).
            Ymm(unsafe { _mm256_set1_ps(*p) })
        }
        #[inline(always)]
        unsafe fn fmadd(a: Self, b: Self, c: Self) -> Self {
            // SAFETY: trait contract.
            Ymm(unsafe { _mm256_fmadd_ps(a.0, b.0, c.0) })
        }
        #[inline(always)]
        unsafe fn add(a: Self, b: Self) -> Self {
            // SAFETY: trait contract.
            Ymm(unsafe { _mm256_add_ps(a.0, b.0) })
        }
        #[inline(always)]
        unsafe fn max(a: Self, b: Self) -> Self {
            // SAFETY: trait contract.
            Ymm(unsafe { _mm256_max_ps(a.0, b.0) })
        }
        #[inline(always)]
        unsafe fn store_codes_2x1(p: *mut u8, first: Self, max: Self) {
            // SAFETY: trait contract (8 writable bytes at p; AVX2).
            unsafe {
                let eq = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_EQ_OQ>(first.0, max.0));
                let code = _mm256_andnot_si256(eq, _mm256_set1_epi32(2));
                let lo = _mm256_castsi256_si128(code);
                let hi = _mm256_extracti128_si256::<1>(code);
                let w16 = _mm_packs_epi32(lo, hi);
                _mm_storel_epi64(p.cast(), _mm_packs_epi16(w16, w16));
            }
        }
    }

    /// `unroll!(i < N; M, { body })`: `body` once for each literal `i` in `0..M` (M = 3, 4,
    /// 8 or 24) below the constant `N`. Guarantees that register tiles indexed by `i` are
    /// fully unrolled, so they live in registers (LLVM does not fully unroll loops this large
    /// by itself). `M` bounds the expansion: nested uses multiply.
    macro_rules! unroll {
        ($i:ident < $n:expr; 3, $body:block) => {
            unroll!(@ $i, $n, $body, 0 1 2)
        };
        ($i:ident < $n:expr; 4, $body:block) => {
            unroll!(@ $i, $n, $body, 0 1 2 3)
        };
        ($i:ident < $n:expr; 8, $body:block) => {
            unroll!(@ $i, $n, $body, 0 1 2 3 4 5 6 7)
        };
        ($i:ident < $n:expr; 24, $body:block) => {
            unroll!(@ $i, $n, $body, 0 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 19 20 21 22 23)
        };
        (@ $i:ident, $n:expr, $body:block, $($k:literal)*) => {
            $(
                if $k < $n {
                    let $i: usize = $k;
                    $body
                }
            )*
        };
    }

    /// Forward-style kernel body: `NB` blocks of `NV` vectors of output channels, tiles of
    /// `P <= 22` rows of one image column, `CI` input channels. A tile's accumulators
    /// (`P x NV` vectors) stay in registers over all taps and input channels; the blocks of
    /// one tile run one after the other on the same (L1-resident) input rows, so a CPU with
    /// 16 vector registers can run many output channels with a tile tall enough to hide the
    /// FMA latency.
    ///
    /// # Safety
    /// `V`'s features are available, `a` passed `check_fwd`, `a.ci == CI` and
    /// `a.co == NB * NV * V::LANES`.
    #[inline(always)]
    unsafe fn fwd_body<
        V: Vector,
        const CI: usize,
        const NB: usize,
        const NV: usize,
        const P: usize,
    >(
        a: &mut FwdArgs<'_>,
    ) {
        const { assert!(P + 2 <= 24 && NV <= 4 && NB >= 1) };
        let co = NB * NV * V::LANES;
        let bw = NV * V::LANES;
        debug_assert!(a.ci == CI && a.co == co);
        let (h, w) = (a.h, a.w);
        let cs = (h + 2) * CI;
        let inp = a.input.as_ptr();
        let wt = a.weights.as_ptr();
        let out = a.out.as_mut_ptr();
        let relu = a.bias.is_some();
        let ho = h / 2;
        let codes = a.pool2x1.as_mut().map(|c| c.as_mut_ptr());
        const { assert!(P.is_multiple_of(2)) };
        // SAFETY: `check_fwd` bounds every access below: the tile of rows y0..y0 + P of
        // column x reads padded rows y0..y0 + P + 2 of columns x..x + 3, at most
        // (P - 1) * CI floats past the padded image, inside the input's slack
        // (P <= SLACK_PIXELS); weights are read at < 9 * CI * co; outputs are written only
        // for the tile's rows below h (pooled: below h / 2, codes likewise), inside `out`
        // and the codes as checked; a block's channels ob * bw..(ob + 1) * bw are inside
        // each pixel's `co`; V's features are the caller's contract.
        unsafe {
            for x in 0..w {
                let mut y0 = 0;
                while y0 < h {
                    for ob in 0..NB {
                        let mut bias = [V::zero(); NV];
                        if let Some(b) = a.bias {
                            unroll!(v < NV; 4, {
                                bias[v] = V::load(b.as_ptr().add(ob * bw + v * V::LANES));
                            });
                        }
                        let mut acc = [[V::zero(); NV]; P];
                        for kw in 0..3 {
                            let col = inp.add((x + kw) * cs + y0 * CI);
                            let wk = wt.add(kw * 3 * CI * co + ob * bw);
                            for c in 0..CI {
                                let mut wv = [[V::zero(); NV]; 3];
                                unroll!(dy < 3; 3, {
                                    unroll!(v < NV; 4, {
                                        wv[dy][v] = V::load(wk.add((dy * CI + c) * co + v * V::LANES));
                                    });
                                });
                                // Input row j of the window feeds output row j - dy for dy = 0..3.
                                unroll!(j < P + 2; 24, {
                                    let b = V::splat(col.add(j * CI + c));
                                    unroll!(dy < 3; 3, {
                                        if j >= dy && j - dy < P {
                                            unroll!(v < NV; 4, {
                                                acc[j - dy][v] = V::fmadd(b, wv[dy][v], acc[j - dy][v]);
                                            });
                                        }
                                    });
                                });
                            }
                        }
                        if let Some(codes) = codes {
                            // Fused 2 x 1 pooling: rows 2j, 2j + 1 of the tile (y0 and P even).
                            let yo0 = y0 / 2;
                            let o = out.add(a.offset + x * a.col_stride + yo0 * co + ob * bw);
                            let q = codes.add((x * ho + yo0) * co + ob * bw);
                            let valid = ho.saturating_sub(yo0).min(P / 2);
                            unroll!(j < P / 2; 24, {
                                if j < valid {
                                    unroll!(v < NV; 4, {
                                        let t0 = V::max(V::add(acc[2 * j][v], bias[v]), V::zero());
                                        let t1 = V::max(V::add(acc[2 * j + 1][v], bias[v]), V::zero());
                                        let m = V::max(t0, t1);
                                        V::store(o.add(j * co + v * V::LANES), m);
                                        V::store_codes_2x1(q.add(j * co + v * V::LANES), t0, m);
                                    });
                                }
                            });
                        } else {
                            let o = out.add(a.offset + x * a.col_stride + y0 * co + ob * bw);
                            let valid = (h - y0).min(P);
                            unroll!(i < P; 24, {
                                if i < valid {
                                    unroll!(v < NV; 4, {
                                        let mut r = acc[i][v];
                                        if relu {
                                            r = V::max(V::add(r, bias[v]), V::zero());
                                        }
                                        V::store(o.add(i * co + v * V::LANES), r);
                                    });
                                }
                            });
                        }
                    }
                    y0 += P;
                }
            }
        }
    }

    /// Weight-gradient kernel body: `NV` vectors of output channels; each pass over the
    /// image accumulates `KWB` horizontal taps x `CB` input channels x the 3 vertical taps in
    /// registers, streaming down each image column with the last three output-gradient rows
    /// kept in registers (each input value is broadcast once for its three vertical taps).
    ///
    /// # Safety
    /// `V`'s features are available, `a` passed `check_dw`, `a.ci == CI`,
    /// `a.co == NV * V::LANES`, `KWB` divides 3 and `CB` divides `CI`.
    #[inline(always)]
    unsafe fn dw_body<
        V: Vector,
        const CI: usize,
        const NB: usize,
        const NV: usize,
        const KWB: usize,
        const CB: usize,
    >(
        a: &mut DwArgs<'_>,
    ) {
        const { assert!(NV <= 4 && CB <= 8 && KWB <= 3 && NB >= 1) };
        let co = NB * NV * V::LANES;
        let bw = NV * V::LANES;
        debug_assert!(
            a.ci == CI && a.co == co && 3_usize.is_multiple_of(KWB) && CI.is_multiple_of(CB)
        );
        let (h, w) = (a.h, a.w);
        let (csx, csz) = ((h + 2) * CI, (h + 2) * co);
        let inp = a.input.as_ptr();
        let dz = a.dz.as_ptr();
        let dw = a.dw.as_mut_ptr();
        // SAFETY: `check_dw` bounds every access: input pixels (x + kw, r) with x < w,
        // kw < 3, r <= h are inside the padded image, channel c0 + ci < CI; dz pixels
        // (x + 1, 0..=h + 1) are inside the padded gradient; dw indices are < 9 * CI * co.
        // V's features are the caller's contract.
        unsafe {
            let load_row = |p: *const f32| {
                let mut d = [V::zero(); NV];
                unroll!(v < NV; 4, {
                    d[v] = V::load(p.add(v * V::LANES));
                });
                d
            };
            for ob in 0..NB {
                for kw0 in (0..3).step_by(KWB) {
                    for c0 in (0..CI).step_by(CB) {
                        let mut acc = [[[[V::zero(); NV]; 3]; CB]; KWB];
                        // One input row r (padded) against output rows r, r - 1, r - 2 (dz rows
                        // d0, d1, d2) for kh = 0, 1, 2.
                        macro_rules! row {
                        ($x:expr, $r:expr, $d0:expr, $d1:expr, $d2:expr) => {
                            unroll!(kwi < KWB; 3, {
                                let xr = inp.add(($x + kw0 + kwi) * csx + $r * CI + c0);
                                unroll!(ci < CB; 8, {
                                    let b = V::splat(xr.add(ci));
                                    unroll!(v < NV; 4, {
                                        let t = &mut acc[kwi][ci];
                                        t[0][v] = V::fmadd(b, $d0[v], t[0][v]);
                                        t[1][v] = V::fmadd(b, $d1[v], t[1][v]);
                                        t[2][v] = V::fmadd(b, $d2[v], t[2][v]);
                                    });
                                });
                            });
                        };
                    }
                        for x in 0..w {
                            // dz padded row i + 1 is output row i; rows -1 and h are zero.
                            let dzc = dz.add((x + 1) * csz + ob * bw);
                            let mut ra = load_row(dzc); // output row r - 2
                            let mut rb = load_row(dzc.add(co)); // output row r - 1
                            let mut r = 1;
                            // Three rows per iteration: the three gradient rows rotate roles
                            // without register moves.
                            while r + 2 <= h {
                                let rc = load_row(dzc.add((r + 1) * co));
                                row!(x, r, rc, rb, ra);
                                let rd = load_row(dzc.add((r + 2) * co));
                                row!(x, r + 1, rd, rc, rb);
                                let re = load_row(dzc.add((r + 3) * co));
                                row!(x, r + 2, re, rd, rc);
                                (ra, rb) = (rd, re);
                                r += 3;
                            }
                            while r <= h {
                                let rc = load_row(dzc.add((r + 1) * co));
                                row!(x, r, rc, rb, ra);
                                (ra, rb) = (rb, rc);
                                r += 1;
                            }
                        }
                        unroll!(kwi < KWB; 3, {
                            unroll!(ci < CB; 8, {
                                unroll!(kh < 3; 3, {
                                    let p = dw.add((((kw0 + kwi) * 3 + kh) * CI + c0 + ci) * co + ob * bw);
                                    unroll!(v < NV; 4, {
                                        let q = p.add(v * V::LANES);
                                        V::store(q, V::add(V::load(q), acc[kwi][ci][kh][v]));
                                    });
                                });
                            });
                        });
                    }
                }
            }
        }
    }

    /// Forward-style kernel body for 8 output channels ([`WeightLayout::PairedColumns`]):
    /// lanes 0-7 hold output column x, lanes 8-15 column x + 1, so one broadcast of input
    /// column x + d feeds tap d of column x and tap d - 1 of column x + 1 (4 column offsets
    /// for 3 taps: 3/4 of the lanes do useful work, against 1/2 with 8-lane vectors).
    ///
    /// # Safety
    /// AVX-512 F is available, `a` passed `check_fwd` for `PairedColumns`, `a.ci == CI` and
    /// `a.co == 8`.
    #[inline(always)]
    unsafe fn fwd_pair_body<const CI: usize, const P: usize>(a: &mut FwdArgs<'_>) {
        const { assert!(P + 2 <= 24) };
        debug_assert!(a.ci == CI && a.co == 8);
        let (h, w) = (a.h, a.w);
        let cs = (h + 2) * CI;
        let inp = a.input.as_ptr();
        let wt = a.weights.as_ptr();
        let out = a.out.as_mut_ptr();
        let relu = a.bias.is_some();
        let ho = h / 2;
        let codes = a.pool2x1.as_mut().map(|c| c.as_mut_ptr());
        const { assert!(P.is_multiple_of(2)) };
        // SAFETY: as in `fwd_body`; in addition, column offset d = 3 (the padded column
        // x + 3) is read only when x + 1 < w, i.e. inside the padded image, the paired
        // weights hold 4 * 3 * CI * 16 floats (`check_fwd`), and the second half of a tile is
        // stored (masked, lanes 8-15 only) 8 floats before pixel (x + 1, y), i.e. exactly at
        // that pixel's 8 floats, only when x + 1 < w.
        unsafe {
            let mut bias = Zmm::zero();
            if let Some(b) = a.bias {
                let mut both = [0.0f32; 16];
                both[..8].copy_from_slice(&b[..8]);
                both[8..].copy_from_slice(&b[..8]);
                bias = Zmm::load(both.as_ptr());
            }
            let mut x = 0;
            while x < w {
                let pair = x + 1 < w;
                let offsets = if pair { 4 } else { 3 };
                let mut y0 = 0;
                while y0 < h {
                    let mut acc = [Zmm::zero(); P];
                    for d in 0..offsets {
                        let col = inp.add((x + d) * cs + y0 * CI);
                        let wk = wt.add(d * 3 * CI * 16);
                        for c in 0..CI {
                            let mut wv = [Zmm::zero(); 3];
                            unroll!(dy < 3; 3, {
                                wv[dy] = Zmm::load(wk.add((dy * CI + c) * 16));
                            });
                            unroll!(j < P + 2; 24, {
                                let b = Zmm::splat(col.add(j * CI + c));
                                unroll!(dy < 3; 3, {
                                    if j >= dy && j - dy < P {
                                        acc[j - dy] = Zmm::fmadd(b, wv[dy], acc[j - dy]);
                                    }
                                });
                            });
                        }
                    }
                    if let Some(codes) = codes {
                        // Fused 2 x 1 pooling: rows 2j, 2j + 1 of the tile (y0 and P even).
                        let yo0 = y0 / 2;
                        let o0 = out.add(a.offset + x * a.col_stride + yo0 * 8);
                        let q0 = codes.add((x * ho + yo0) * 8);
                        let valid = ho.saturating_sub(yo0).min(P / 2);
                        unroll!(j < P / 2; 24, {
                            if j < valid {
                                let t0 = Zmm::max(Zmm::add(acc[2 * j], bias), Zmm::zero());
                                let t1 = Zmm::max(Zmm::add(acc[2 * j + 1], bias), Zmm::zero());
                                let m = Zmm::max(t0, t1);
                                let code = codes_2x1(t0, m);
                                let p = o0.add(j * 8);
                                _mm512_mask_storeu_ps(p, 0x00ff, m.0);
                                _mm_storel_epi64(q0.add(j * 8).cast(), code);
                                if pair {
                                    _mm512_mask_storeu_ps(p.add(a.col_stride).sub(8), 0xff00, m.0);
                                    let q1 = q0.add(ho * 8 + j * 8);
                                    _mm_storel_epi64(q1.cast(), _mm_unpackhi_epi64(code, code));
                                }
                            }
                        });
                    } else {
                        let o0 = out.add(a.offset + x * a.col_stride + y0 * 8);
                        let valid = (h - y0).min(P);
                        unroll!(i < P; 24, {
                            if i < valid {
                                let mut r = acc[i];
                                if relu {
                                    r = Zmm::max(Zmm::add(r, bias), Zmm::zero());
                                }
                                let p = o0.add(i * 8);
                                _mm512_mask_storeu_ps(p, 0x00ff, r.0);
                                if pair {
                                    _mm512_mask_storeu_ps(p.add(a.col_stride).sub(8), 0xff00, r.0);
                                }
                            }
                        });
                    }
                    y0 += P;
                }
                x += 2;
            }
        }
    }

    /// # Safety
    /// AVX-512 F + VL, AVX2 and FMA are available; see `fwd_pair_body`.
    #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
    unsafe fn fwd_pair_entry<const CI: usize, const P: usize>(a: &mut FwdArgs<'_>) {
        // SAFETY: forwarded contract.
        unsafe { fwd_pair_body::<CI, P>(a) }
    }

    /// # Safety
    /// AVX-512 F + VL, AVX2 and FMA are available; see `fwd_body`.
    #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
    unsafe fn fwd_entry<V: Vector, const CI: usize, const NV: usize, const P: usize>(
        a: &mut FwdArgs<'_>,
    ) {
        // SAFETY: forwarded contract.
        unsafe { fwd_body::<V, CI, 1, NV, P>(a) }
    }

    /// # Safety
    /// AVX-512 F + VL, AVX2 and FMA are available; see `dw_body`.
    #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
    unsafe fn dw_entry<
        V: Vector,
        const CI: usize,
        const NV: usize,
        const KWB: usize,
        const CB: usize,
    >(
        a: &mut DwArgs<'_>,
    ) {
        // SAFETY: forwarded contract.
        unsafe { dw_body::<V, CI, 1, NV, KWB, CB>(a) }
    }

    /// The AVX-512 forward kernel for `ci -> co` (caller checked `has_avx512`).
    pub(super) fn fwd_avx512(ci: usize, co: usize) -> Option<FwdSel> {
        let std = |kernel: FwdKernel| FwdSel {
            kernel,
            layout: WeightLayout::Standard,
            name: "avx512",
            pools_2x1: true,
            pools_2x2: false,
            scratch_len: no_scratch,
        };
        let paired = |kernel: FwdKernel| FwdSel {
            kernel,
            layout: WeightLayout::PairedColumns,
            name: "avx512-paired",
            pools_2x1: true,
            pools_2x2: false,
            scratch_len: no_scratch,
        };
        macro_rules! by_co {
            ($ci:literal) => {
                match co {
                    8 => Some(paired(fwd_pair_entry::<$ci, 20>)),
                    16 => Some(std(fwd_entry::<Zmm, $ci, 1, 20>)),
                    32 => Some(std(fwd_entry::<Zmm, $ci, 2, 10>)),
                    64 => Some(std(fwd_entry::<Zmm, $ci, 4, 4>)),
                    _ => None,
                }
            };
        }
        match ci {
            1 => by_co!(1),
            8 => by_co!(8),
            16 => by_co!(16),
            32 => by_co!(32),
            64 => by_co!(64),
            _ => None,
        }
    }

    /// The AVX-512 weight-gradient kernel for `ci -> co` (caller checked `has_avx512`).
    pub(super) fn dw_avx512(ci: usize, co: usize) -> Option<DwKernel> {
        macro_rules! by_co {
            ($ci:literal, $kwb:literal, $cb1:literal, $cb2:literal) => {
                match co {
                    8 => Some(dw_entry::<Ymm, $ci, 1, $kwb, $cb1> as DwKernel),
                    16 => Some(dw_entry::<Zmm, $ci, 1, $kwb, $cb1> as DwKernel),
                    32 => Some(dw_entry::<Zmm, $ci, 2, $kwb, $cb2> as DwKernel),
                    64 => Some(dw_entry::<Zmm, $ci, 4, 1, 1> as DwKernel),
                    _ => None,
                }
            };
        }
        // Up to 24 accumulators per pass (3 vertical taps x horizontal taps x input channels
        // x vectors) next to the 4 live rows of output gradient (measured best; 64 output
        // channels keep 12 so that 16 gradient registers fit).
        match ci {
            // One input channel: all three horizontal taps per pass.
            1 => by_co!(1, 3, 1, 1),
            8 => by_co!(8, 1, 8, 4),
            16 => by_co!(16, 1, 8, 4),
            32 => by_co!(32, 1, 8, 4),
            64 => by_co!(64, 1, 8, 4),
            _ => None,
        }
    }

    /// # Safety
    /// AVX2 and FMA are available; see `fwd_body`.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn fwd_entry_avx2<const CI: usize, const NB: usize, const NV: usize, const P: usize>(
        a: &mut FwdArgs<'_>,
    ) {
        // SAFETY: forwarded contract.
        unsafe { fwd_body::<Ymm, CI, NB, NV, P>(a) }
    }

    /// # Safety
    /// AVX2 and FMA are available; see `dw_body`.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn dw_entry_avx2<const CI: usize, const NB: usize, const KWB: usize, const CB: usize>(
        a: &mut DwArgs<'_>,
    ) {
        // SAFETY: forwarded contract.
        unsafe { dw_body::<Ymm, CI, NB, 1, KWB, CB>(a) }
    }

    /// The AVX2 forward kernel for `ci -> co` (caller checked `has_avx2`): 8-lane vectors,
    /// tiles sized for 16 registers.
    pub(super) fn fwd_avx2(ci: usize, co: usize) -> Option<FwdSel> {
        let std = |kernel: FwdKernel| FwdSel {
            kernel,
            layout: WeightLayout::Standard,
            name: "avx2",
            pools_2x1: true,
            pools_2x2: false,
            scratch_len: no_scratch,
        };
        macro_rules! by_co {
            ($ci:literal) => {
                match co {
                    8 => Some(std(fwd_entry_avx2::<$ci, 1, 1, 10>)),
                    16 => Some(std(fwd_entry_avx2::<$ci, 2, 1, 10>)),
                    32 => Some(std(fwd_entry_avx2::<$ci, 4, 1, 10>)),
                    64 => Some(std(fwd_entry_avx2::<$ci, 8, 1, 10>)),
                    _ => None,
                }
            };
        }
        match ci {
            1 => by_co!(1),
            8 => by_co!(8),
            16 => by_co!(16),
            32 => by_co!(32),
            64 => by_co!(64),
            _ => None,
        }
    }

    /// The AVX2 weight-gradient kernel for `ci -> co` (caller checked `has_avx2`): blocks of
    /// 8 output channels, all three horizontal taps per pass (9 accumulators + 4 gradient
    /// rows + 1 broadcast of the 16 registers).
    pub(super) fn dw_avx2(ci: usize, co: usize) -> Option<DwKernel> {
        macro_rules! by_co {
            ($ci:literal) => {
                match co {
                    8 => Some(dw_entry_avx2::<$ci, 1, 3, 1> as DwKernel),
                    16 => Some(dw_entry_avx2::<$ci, 2, 3, 1> as DwKernel),
                    32 => Some(dw_entry_avx2::<$ci, 4, 3, 1> as DwKernel),
                    64 => Some(dw_entry_avx2::<$ci, 8, 3, 1> as DwKernel),
                    _ => None,
                }
            };
        }
        match ci {
            1 => by_co!(1),
            8 => by_co!(8),
            16 => by_co!(16),
            32 => by_co!(32),
            64 => by_co!(64),
            _ => None,
        }
    }

    /// The Winograd products for output channels `ob * NV * LANES..` of every position:
    /// register tiles of `R` tile rows x `NV` vectors, one broadcast of `V` per row and input
    /// channel, one load of `U` per vector and input channel.
    ///
    /// # Safety
    /// `V`'s features are available; the sizes of [`super::winograd_products`], `co` a
    /// multiple of `NV * V::LANES`, `tp` a multiple of `R`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn products_body<V: Vector, const NV: usize, const R: usize>(
        v: *const f32,
        u: *const f32,
        m: *mut f32,
        xis: usize,
        tp: usize,
        ci: usize,
        co: usize,
    ) {
        const { assert!(NV <= 4 && R <= 24) };
        let bw = NV * V::LANES;
        debug_assert!(co.is_multiple_of(bw) && tp.is_multiple_of(R));
        // SAFETY: rows t0..t0 + R < tp of V (ci floats each) and of M (co floats), columns
        // ob..ob + bw <= co of U and M, for xi < xis: inside the caller's sizes.
        unsafe {
            for xi in 0..xis {
                let (vx, ux, mx) = (v.add(xi * tp * ci), u.add(xi * ci * co), m.add(xi * tp * co));
                for ob in (0..co).step_by(bw) {
                    for t0 in (0..tp).step_by(R) {
                        let mut acc = [[V::zero(); NV]; R];
                        let rows = vx.add(t0 * ci);
                        for c in 0..ci {
                            let mut w = [V::zero(); NV];
                            unroll!(k < NV; 4, {
                                w[k] = V::load(ux.add(c * co + ob + k * V::LANES));
                            });
                            unroll!(r < R; 24, {
                                let b = V::splat(rows.add(r * ci + c));
                                unroll!(k < NV; 4, {
                                    acc[r][k] = V::fmadd(b, w[k], acc[r][k]);
                                });
                            });
                        }
                        unroll!(r < R; 24, {
                            unroll!(k < NV; 4, {
                                V::store(mx.add((t0 + r) * co + ob + k * V::LANES), acc[r][k]);
                            });
                        });
                    }
                }
            }
        }
    }

    /// # Safety
    /// AVX2 + FMA are available; see [`super::winograd_products`] (`co` a multiple of 8).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn products_avx2(
        v: *const f32,
        u: *const f32,
        m: *mut f32,
        xis: usize,
        tp: usize,
        ci: usize,
        co: usize,
    ) {
        // 16 registers: 12 accumulators, the vectors of U, one broadcast.
        // SAFETY: forwarded contract; 24 is a multiple of 6 and 12.
        unsafe {
            if co.is_multiple_of(16) {
                products_body::<Ymm, 2, 6>(v, u, m, xis, tp, ci, co)
            } else {
                products_body::<Ymm, 1, 12>(v, u, m, xis, tp, ci, co)
            }
        }
    }

    /// # Safety
    /// AVX-512 F + VL, AVX2 + FMA are available; see [`super::winograd_products`] (`co` a
    /// multiple of 8).
    #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
    pub(super) unsafe fn products_avx512(
        v: *const f32,
        u: *const f32,
        m: *mut f32,
        xis: usize,
        tp: usize,
        ci: usize,
        co: usize,
    ) {
        // 32 registers: 24 accumulators, the vectors of U, one broadcast.
        // SAFETY: forwarded contract; 24 is a multiple of 12 and 24.
        unsafe {
            if co.is_multiple_of(32) {
                products_body::<Zmm, 2, 12>(v, u, m, xis, tp, ci, co)
            } else if co.is_multiple_of(16) {
                products_body::<Zmm, 1, 24>(v, u, m, xis, tp, ci, co)
            } else {
                products_body::<Ymm, 1, 12>(v, u, m, xis, tp, ci, co)
            }
        }
    }
}
