//! The one convolution interface of the engine: every 3x3 convolution (the inference
//! forward, the training forward, the input gradient as a forward-style convolution with
//! flipped weights, and the weight gradient) is a call of a [`FwdKernel`] or a [`DwKernel`]
//! on [`FwdArgs`] / [`DwArgs`], checked by [`check_fwd`] / [`check_dw`] and run by
//! [`run_fwd`] / [`run_dw`]. The implementations behind it: the direct SIMD kernels
//! ([`super::kernels`]) and the portable im2col + faer path ([`super::gemm`]); which one a
//! layer runs is chosen once, when its workspace is made ([`super::kernels::select_fwd`]).
//! This module depends on no other part of the engine.
//!
//!
//! # Layout
//! One image of a layer is stored *x-major* and zero-padded: `[x + 1][y + 1][channel]` with
//! `x` in `0..w` (scans), `y` in `0..h` (beams), so the padded image has `(w + 2) * (h + 2)`
//! pixels of `c` channels and the border pixels are always zero. In this layout the three
//! vertical taps of a pixel's three-pixel column window are `3 * c` *contiguous* floats, and
//! the pixels of one image column are `c` floats apart.
//!

//! that computes two image columns at once) and AVX2 + FMA (8 lanes, smaller tiles) builds,
//! chosen at run time. Other CPUs and other channel counts run the portable path behind the
//! same interface, im2col + faer GEMM ([`super::gemm`]).

/// Rows of slack every padded image buffer carries after its last image, in pixels: a SIMD
/// tile that reaches past the bottom of the image (a partial tile of an image whose height is
/// not a multiple of the tile) reads up to this many pixels beyond the padded image. The
/// values read there only feed outputs that are discarded.
pub(super) const SLACK_PIXELS: usize = 24;

/// Arguments of a [`FwdKernel`] call on one image.
#[derive(Debug)]
pub(super) struct FwdArgs<'a> {
    /// Padded input image `[(w + 2)][(h + 2)][ci]`, followed by at least
    /// `SLACK_PIXELS * ci` more readable floats.
    pub input: &'a [f32],
    /// Weights in the kernel's [`WeightLayout`] (`Standard`: `[kw][kh][ci][co]`).
    pub weights: &'a [f32],
    /// `Some(bias)` (`co` floats): the output is `max(0, conv + bias)`; `None`: the plain sum.
    pub bias: Option<&'a [f32]>,
    /// Output image height (= input height without padding).
    pub h: usize,
    /// Output image width.
    pub w: usize,
    /// Input channels.
    pub ci: usize,
    /// Output channels.
    pub co: usize,
    /// Output: pixel `(x, y)` is `out[offset + x * col_stride + y * co ..][..co]` (with
    /// `pool2x1`: pooled pixel `(x, yo)`, `yo < h / 2`).
    pub out: &'a mut [f32],
    /// See `out`.
    pub offset: usize,
    /// See `out`.
    pub col_stride: usize,
    /// `Some(codes)`: fused 2 x 1 max pooling after bias and ReLU (only for kernels with
    /// [`FwdSel::pools_2x1`], and with a bias): `out` receives the maximum of beams 2 yo and
    /// 2 yo + 1, and `codes[(x * (h / 2) + yo) * co + o]` which one it was (0 or 2, the
    /// first on ties), as the engine's max pooling does.
    pub pool2x1: Option<&'a mut [u8]>,
    /// `Some(codes)`: fused 2 x 2 max pooling after bias and ReLU (only for kernels with
    /// [`FwdSel::pools_2x2`], with a bias, not with `pool2x1`): `out` pixel `(xo, yo)`
    /// (`xo < w / 2`, `yo < h / 2`) receives the maximum of its window and
    /// `codes[(xo * (h / 2) + yo) * co + o]` which it was (0 beam 2 yo scan 2 xo, 1 scan
    /// 2 xo + 1, 2 beam 2 yo + 1 scan 2 xo, 3; the first on ties), as the engine's max pooling.
    pub pool2x2: Option<&'a mut [u8]>,
    /// Preallocated scratch of a kernel that needs it ([`FwdSel::scratch`] floats, the
    /// portable path); the direct kernels ignore it (may be empty).
    pub scratch: &'a mut [f32],
}

/// Arguments of a [`DwKernel`] call on one image.
#[derive(Debug)]
pub(super) struct DwArgs<'a> {
    /// Padded input image `[(w + 2)][(h + 2)][ci]`.
    pub input: &'a [f32],
    /// Padded output gradient `[(w + 2)][(h + 2)][co]` with a zero border.
    pub dz: &'a [f32],
    /// Image height.
    pub h: usize,
    /// Image width.
    pub w: usize,
    /// Input channels.
    pub ci: usize,
    /// Output channels.
    pub co: usize,
    /// Accumulated weight gradient `[kw][kh][ci][co]`.
    pub dw: &'a mut [f32],
    /// Preallocated scratch, as [`FwdArgs::scratch`] ([`DwSel::scratch`] floats).
    pub scratch: &'a mut [f32],
}

/// A forward-style convolution kernel. Unsafe to call: the caller must have checked the
/// argument sizes with [`check_fwd`] for the kernel's [`FwdSel`], and the kernel must come
/// from [`select_fwd`] (which checked the CPU features it needs) or be the portable one.
pub(super) type FwdKernel = unsafe fn(&mut FwdArgs<'_>);

/// How a forward-style kernel wants its weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum WeightLayout {
    /// `[kw][kh][ci][co]`.
    Standard,
    /// For 8 output channels computed two image columns at a time in 16 lanes:
    /// `[d][kh][ci][16]` for column offsets `d` in `0..4`, lane `l < 8` holding the weight of
    /// tap `kw = d`, output channel `l`, and lane `8 + l` that of tap `kw = d - 1` (zero
    /// where the tap does not exist).
    PairedColumns,
    /// The Winograd transform of the weights for tile `t` ([`super::winograd`]):
    /// `[xi][ci][co]`, `U_xi = (G_m g G_n^T)_xi` per channel pair, `t.xis()` positions.
    Winograd(Tile),
}

impl WeightLayout {
    /// Floats of a packed weight tensor.
    pub(super) fn len(self, ci: usize, co: usize) -> usize {
        match self {
            WeightLayout::Standard => 9 * ci * co,
            WeightLayout::PairedColumns => 4 * 3 * ci * 16,
            WeightLayout::Winograd(t) => t.xis() * ci * co,
        }
    }

    /// Packs a conv layer's weights, stored `[o][kh][kw][c]` in `src` (`co * 9 * ci` floats,
    /// the engine's parameter layout), into `dst` (`self.len(ci, co)` floats) for the
    /// forward kernel `ci -> co`.
    pub(super) fn pack_forward(self, src: &[f32], ci: usize, co: usize, dst: &mut [f32]) {
        let src = &src[..9 * ci * co];
        match self {
            WeightLayout::Standard => {
                let dst = &mut dst[..9 * ci * co];
                for (o, per_o) in src.chunks_exact(9 * ci).enumerate() {
                    for kh in 0..3 {
                        for kw in 0..3 {
                            let s = &per_o[(kh * 3 + kw) * ci..][..ci];
                            let d = dst[(kw * 3 + kh) * ci * co + o..].iter_mut().step_by(co);
                            for (d, &v) in d.zip(s) {
                                *d = v;
                            }
                        }
                    }
                }
            }
            WeightLayout::PairedColumns => {
                self.pack_paired(ci, |kw, kh, c, o| src[((o * 3 + kh) * 3 + kw) * ci + c], dst)
            }
            WeightLayout::Winograd(t) => {
                pack_winograd(t, ci, co, |kh, kw, c, o| src[((o * 3 + kh) * 3 + kw) * ci + c], dst)
            }
        }
    }

    /// Packs the input-gradient weights of a conv layer `cin -> cout` (stored `[o][kh][kw][c]`
    /// in `src`) for the forward-style kernel `cout -> cin` on the output gradient: flipped
    /// taps, `(kw, kh, o, c) = src[o][2 - kh][2 - kw][c]`.
    pub(super) fn pack_input_grad(self, src: &[f32], cin: usize, cout: usize, dst: &mut [f32]) {
        let src = &src[..9 * cin * cout];
        match self {
            WeightLayout::Standard => {
                let dst = &mut dst[..9 * cin * cout];
                for (o, per_o) in src.chunks_exact(9 * cin).enumerate() {
                    for kh in 0..3 {
                        for kw in 0..3 {
                            let s = &per_o[(kh * 3 + kw) * cin..][..cin];
                            dst[(((2 - kw) * 3 + (2 - kh)) * cout + o) * cin..][..cin]
                                .copy_from_slice(s);
                        }
                    }
                }
            }
            WeightLayout::PairedColumns => self.pack_paired(
                cout,
                |kw, kh, o, c| src[((o * 3 + (2 - kh)) * 3 + (2 - kw)) * cin + c],
                dst,
            ),
            WeightLayout::Winograd(t) => pack_winograd(
                t,
                cout,
                cin,
                |kh, kw, o, c| src[((o * 3 + (2 - kh)) * 3 + (2 - kw)) * cin + c],
                dst,
            ),
        }
    }

    /// [`WeightLayout::PairedColumns`] from `get(kw, kh, input channel, output channel)`.
    #[inline]
    fn pack_paired(
        self,
        ci: usize,
        get: impl Fn(usize, usize, usize, usize) -> f32,
        dst: &mut [f32],
    ) {
        for d in 0..4 {
            for kh in 0..3 {
                for c in 0..ci {
                    let v = &mut dst[((d * 3 + kh) * ci + c) * 16..][..16];
                    for (lane, x) in v.iter_mut().enumerate() {
                        let kw = if lane < 8 { d } else { d.wrapping_sub(1) };
                        *x = if kw < 3 { get(kw, kh, c, lane % 8) } else { 0.0 };
                    }
                }
            }
        }
    }
}

/// A selected forward-style kernel and the weight layout it reads.
#[derive(Clone, Copy, Debug)]
pub(super) struct FwdSel {
    /// The kernel.
    pub kernel: FwdKernel,
    /// Its weight layout.
    pub layout: WeightLayout,
    /// Its name: instruction set (and variant).
    pub name: &'static str,
    /// Whether it can fuse 2 x 1 max pooling ([`FwdArgs::pool2x1`]).
    pub pools_2x1: bool,
    /// Whether it can fuse 2 x 2 max pooling ([`FwdArgs::pool2x2`]).
    pub pools_2x2: bool,
    /// Floats of [`FwdArgs::scratch`] a call on an `h x w` image needs, `(h, w, ci, co)`
    /// ([`no_scratch`] for the direct kernels).
    pub scratch_len: fn(usize, usize, usize, usize) -> usize,
}

impl FwdSel {
    /// Scratch floats a call on an `h x w` image needs (`ci -> co` channels).
    pub(super) fn scratch(&self, h: usize, w: usize, ci: usize, co: usize) -> usize {
        (self.scratch_len)(h, w, ci, co)
    }
}

/// The scratch length of a kernel that needs none.
pub(super) fn no_scratch(_h: usize, _w: usize, _ci: usize, _co: usize) -> usize {
    0
}

/// A selected weight-gradient kernel.
#[derive(Clone, Copy, Debug)]
pub(super) struct DwSel {
    /// The kernel.
    pub kernel: DwKernel,
    /// Its name: instruction set.
    pub name: &'static str,
    /// Floats of [`DwArgs::scratch`] a call needs, as [`FwdSel::scratch_len`].
    pub scratch_len: fn(usize, usize, usize, usize) -> usize,
}

impl DwSel {
    /// Scratch floats a call on an `h x w` image needs (`ci -> co` channels).
    pub(super) fn scratch(&self, h: usize, w: usize, ci: usize, co: usize) -> usize {
        (self.scratch_len)(h, w, ci, co)
    }
}

/// A weight-gradient kernel; same contract as [`FwdKernel`] with [`check_dw`] and
/// [`select_dw`] (or the portable one).
pub(super) type DwKernel = unsafe fn(&mut DwArgs<'_>);

/// Panics unless every access the kernel `k` makes for `a` (its weight layout, pooling and
/// scratch included) is inside the slices of `a`.
#[inline]
pub(super) fn check_fwd(a: &FwdArgs<'_>, k: &FwdSel) {
    let layout = k.layout;
    assert!(a.pool2x1.is_none() || k.pools_2x1, "this kernel does not pool");
    let (h, w, ci, co) = (a.h, a.w, a.ci, a.co);
    assert!(h > 0 && w > 0 && ci > 0 && co > 0, "empty convolution");
    assert!(a.scratch.len() >= k.scratch(h, w, ci, co), "conv scratch too short");
    assert!(a.input.len() >= ((w + 2) * (h + 2) + SLACK_PIXELS) * ci, "conv input too short");
    assert!(a.weights.len() >= layout.len(ci, co), "conv weights too short");
    assert!(layout != WeightLayout::PairedColumns || co == 8, "paired columns need 8 channels");
    assert!(a.pool2x2.is_none() || k.pools_2x2, "this kernel does not pool 2 x 2");
    assert!(a.pool2x1.is_none() || a.pool2x2.is_none(), "one pooling at a time");
    assert!(a.bias.is_none_or(|b| b.len() >= co), "conv bias too short");
    let pooled = a.pool2x1.is_some() || a.pool2x2.is_some();
    let rows = if pooled { h / 2 } else { h };
    let cols = if a.pool2x2.is_some() { w / 2 } else { w };
    assert!(rows > 0 && cols > 0, "fused pooling needs 2 rows (and 2 columns for 2 x 2)");
    assert!(a.col_stride >= rows * co, "conv output columns overlap");
    assert!(
        a.out.len() >= a.offset + (cols - 1) * a.col_stride + rows * co,
        "conv output too short"
    );
    if let Some(codes) = a.pool2x1.as_ref().or(a.pool2x2.as_ref()) {
        assert!(a.bias.is_some(), "fused pooling needs a bias");
        assert!(codes.len() >= cols * rows * co, "pooling codes too short");
    }
}

/// Panics unless every access a kernel makes for `a` is inside its slices.
#[inline]
pub(super) fn check_dw(a: &DwArgs<'_>, k: &DwSel) {
    let (h, w, ci, co) = (a.h, a.w, a.ci, a.co);
    assert!(h > 0 && w > 0 && ci > 0 && co > 0, "empty convolution");
    assert!(a.scratch.len() >= k.scratch(h, w, ci, co), "conv scratch too short");
    assert!(a.input.len() >= (w + 2) * (h + 2) * ci, "conv input too short");
    assert!(a.dz.len() >= (w + 2) * (h + 2) * co, "conv output gradient too short");
    assert!(a.dw.len() >= 9 * ci * co, "conv weight gradient too short");
}

/// Which instruction set kernels may use (a cap: a layer runs the fastest kernel allowed by
/// the cap that this CPU can run and that exists for its channel counts).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Isa {
    /// AVX-512 at most: AVX-512, else AVX2 + FMA, else the portable path.
    Avx512,
    /// AVX2 + FMA at most (what a CPU without AVX-512 runs).
    Avx2,
    /// The portable path only (im2col + faer).
    Portable,
}

/// Runs a forward-style kernel after checking its arguments.
#[inline]
pub(super) fn run_fwd(k: FwdSel, mut a: FwdArgs<'_>) {
    check_fwd(&a, &k);
    // SAFETY: `k` comes from a selection (`select_fwd`, which checked the CPU features it
    // needs and matched its channel counts to this layer's) or is the portable path; `check_fwd` just checked every slice it touches for its weight layout.
    unsafe { (k.kernel)(&mut a) }
}

/// Runs a weight-gradient kernel after checking its arguments.
#[inline]
pub(super) fn run_dw(k: DwSel, mut a: DwArgs<'_>) {
    check_dw(&a, &k);
    // SAFETY: as in `run_fwd`, with `select_dw` and `check_dw`.
    unsafe { (k.kernel)(&mut a) }
}

/// A Winograd output tile: `m` beams (image rows) x `n` scans (image columns).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(super) struct Tile {
    /// Output rows (beams) per tile: 2 or 4.
    pub m: usize,
    /// Output columns (scans) per tile: 2 or 4.
    pub n: usize,
}

impl Tile {
    /// F(2 x 2, 3 x 3).
    pub(super) const F2X2: Tile = Tile { m: 2, n: 2 };
    /// F(4 x 2, 3 x 3): 4 beams x 2 scans.
    pub(super) const F4X2: Tile = Tile { m: 4, n: 2 };
    /// F(4 x 4, 3 x 3).
    pub(super) const F4X4: Tile = Tile { m: 4, n: 4 };

    /// Transformed values per channel pair (and per tile and channel): `(m + 2)(n + 2)`.
    pub(super) fn xis(self) -> usize {
        (self.m + 2) * (self.n + 2)
    }

    /// Tiles over an `h x w` image: `ceil(h / m) * ceil(w / n)`.
    pub(super) fn tiles(self, h: usize, w: usize) -> usize {
        h.div_ceil(self.m) * w.div_ceil(self.n)
    }

    /// Multiplications of the products per output pixel and channel pair on an `h x w`
    /// image, counting the outputs of partial tiles that are dropped (direct: 9).
    pub(super) fn mults_per_output(self, h: usize, w: usize) -> f64 {
        (self.tiles(h, w) * self.xis()) as f64 / (h * w) as f64
    }
}

// The weight transforms `G` of F(2, 3) and F(4, 3) (padded to 6 rows), in f64.
const G2: [[f64; 3]; 6] =
    [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0], [0.0; 3], [0.0; 3]];
const G4: [[f64; 3]; 6] = [
    [1.0 / 4.0, 0.0, 0.0],
    [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
    [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
    [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
    [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
    [0.0, 0.0, 1.0],
];

fn g(m: usize) -> &'static [[f64; 3]; 6] {
    if m == 2 { &G2 } else { &G4 }
}

/// Packs the weights `get(kh, kw, input channel, output channel)` of a `ci -> co` layer into
/// `dst` (`t.xis() * ci * co` floats, `[xi][ci][co]`): `U = G_m g G_n^T`, in f64.
pub(super) fn pack_winograd(
    t: Tile,
    ci: usize,
    co: usize,
    get: impl Fn(usize, usize, usize, usize) -> f32,
    dst: &mut [f32],
) {
    let (gm, gn) = (g(t.m), g(t.n));
    let (am, an) = (t.m + 2, t.n + 2);
    let dst = &mut dst[..t.xis() * ci * co];
    for c in 0..ci {
        for o in 0..co {
            let mut tmp = [[0.0f64; 3]; 6];
            for (i, row) in tmp.iter_mut().enumerate().take(am) {
                for (kw, v) in row.iter_mut().enumerate() {
                    *v = (0..3).map(|kh| gm[i][kh] * get(kh, kw, c, o) as f64).sum();
                }
            }
            for i in 0..am {
                for k in 0..an {
                    let u: f64 = (0..3).map(|kw| tmp[i][kw] * gn[k][kw]).sum();
                    dst[((i * an + k) * ci + c) * co + o] = u as f32;
                }
            }
        }
    }
}
