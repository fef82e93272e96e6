//! The algorithm choice: which kernel family a process and each workspace run
//! ([`KernelFamily`], [`KERNELS_ENV`], [`KernelChoice`]) and which convolution algorithm
//! each conv layer's forward runs ([`ConvAlgo`], [`CONV_ENV`]).

use serde::{Deserialize, Serialize};

use super::conv::{FwdSel, Isa, Tile};
use super::{kernels, winograd};

/// A family of convolution kernels: the hand-written direct kernels of one instruction set,
/// or the portable path. Every family computes the same function (tested against the naive
/// oracles of [`crate::reference`] and against each other); they differ in speed and in the
/// CPUs that can run them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KernelFamily {
    /// im2col + one faer GEMM per image and layer (faer uses this CPU's own SIMD); runs on
    /// every CPU, e.g. an ARM vehicle computer.
    Portable,
    /// Direct kernels on AVX2 + FMA (8 lanes) where the channel counts have one (1, 8, 16,
    /// 32 or 64 in, 8, 16, 32 or 64 out), the portable path for the other layers.
    Avx2,
    /// Direct kernels on AVX-512 F + VL (16 lanes) where the channel counts have one, else
    /// AVX2, else the portable path.
    Avx512,
}

/// The environment variable that forces the kernel family of every CNN workspace of a
/// process (`avx512`, `avx2`, `portable` or `auto`); read once, at the first use.
pub const KERNELS_ENV: &str = "UUV_CNN_KERNELS";

impl KernelFamily {
    /// Every family, slowest first.
    pub const ALL: [KernelFamily; 3] =
        [KernelFamily::Portable, KernelFamily::Avx2, KernelFamily::Avx512];

    /// The name used in [`KERNELS_ENV`], logs and benchmark output.
    pub fn name(self) -> &'static str {
        match self {
            KernelFamily::Portable => "portable",
            KernelFamily::Avx2 => "avx2",
            KernelFamily::Avx512 => "avx512",
        }
    }

    /// The CPU features the family needs, for messages.
    pub fn needs(self) -> &'static str {
        match self {
            KernelFamily::Portable => "nothing",
            KernelFamily::Avx2 => "AVX2 + FMA",
            KernelFamily::Avx512 => "AVX-512 F + VL, AVX2 + FMA",
        }
    }

    /// Whether this CPU can run the family (detected at run time).
    pub fn supported(self) -> bool {
        match self {
            KernelFamily::Portable => true,
            KernelFamily::Avx2 => kernels::cpu_has_avx2(),
            KernelFamily::Avx512 => kernels::cpu_has_avx512(),
        }
    }

    /// The families this CPU can run, slowest first (always starts with `Portable`).
    pub fn supported_families() -> Vec<KernelFamily> {
        Self::ALL.into_iter().filter(|f| f.supported()).collect()
    }

    /// The fastest family this CPU can run.
    pub fn best() -> KernelFamily {
        *Self::supported_families().last().expect("portable is always supported")
    }

    pub(super) fn isa(self) -> Isa {
        match self {
            KernelFamily::Portable => Isa::Portable,
            KernelFamily::Avx2 => Isa::Avx2,
            KernelFamily::Avx512 => Isa::Avx512,
        }
    }
}

impl std::fmt::Display for KernelFamily {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A bad [`KERNELS_ENV`] value.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum KernelEnvError {
    /// Not one of the names.
    #[error("{KERNELS_ENV}={value:?}: expected avx512, avx2, portable or auto")]
    Unknown {
        /// The value found.
        value: String,
    },
    /// A family this CPU cannot run.
    #[error("{KERNELS_ENV}={family}: this CPU lacks {} (it supports: {})", family.needs(), supported_names())]
    Unsupported {
        /// The family asked for.
        family: KernelFamily,
    },
}

fn supported_names() -> String {
    KernelFamily::supported_families().iter().map(|f| f.name()).collect::<Vec<_>>().join(", ")
}

/// Why a process runs the kernel family it runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelSource {
    /// Forced by [`KERNELS_ENV`].
    Env,
    /// The fastest family this CPU supports ([`KERNELS_ENV`] unset, empty or `auto`).
    Detected,
}

/// The kernel family of this process and why ([`process_kernels`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KernelSelection {
    /// The family every [`KernelChoice::Auto`] workspace runs.
    pub family: KernelFamily,
    /// Why.
    pub source: KernelSource,
}

impl std::fmt::Display for KernelSelection {
    /// E.g. `avx2 (the fastest this CPU supports: AVX2 + FMA; no AVX-512)` or
    /// `portable (forced by UUV_CNN_KERNELS=portable; this CPU supports portable, avx2)`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let supported = supported_names();
        match self.source {
            KernelSource::Env => write!(
                f,
                "{} (forced by {KERNELS_ENV}={}; this CPU supports {supported})",
                self.family, self.family
            ),
            KernelSource::Detected => {
                let missing = match self.family {
                    KernelFamily::Avx512 => "",
                    KernelFamily::Avx2 => "; no AVX-512 F + VL",
                    KernelFamily::Portable => "; no AVX2 + FMA",
                };
                write!(
                    f,
                    "{} (the fastest this CPU supports: {}{missing}; set {KERNELS_ENV} to force one of: {supported})",
                    self.family,
                    self.family.needs()
                )
            }
        }
    }
}

/// Parses a [`KERNELS_ENV`] value (`None`: unset) against this CPU.
pub fn parse_kernel_env(value: Option<&str>) -> Result<KernelSelection, KernelEnvError> {
    let v = value.map(str::trim).unwrap_or("");
    if v.is_empty() || v.eq_ignore_ascii_case("auto") {
        return Ok(KernelSelection {
            family: KernelFamily::best(),
            source: KernelSource::Detected,
        });
    }
    let family = KernelFamily::ALL
        .into_iter()
        .find(|f| v.eq_ignore_ascii_case(f.name()))
        .ok_or_else(|| KernelEnvError::Unknown { value: v.to_string() })?;
    if !family.supported() {
        return Err(KernelEnvError::Unsupported { family });
    }
    Ok(KernelSelection { family, source: KernelSource::Env })
}

/// The kernel family of this process: [`KERNELS_ENV`] if set (read once, at the first call),
/// else the fastest this CPU supports. Binaries call it at start-up and refuse to start on an
/// error; a [`KernelChoice::Auto`] workspace made despite an error runs the fastest family.
pub fn process_kernels() -> Result<KernelSelection, KernelEnvError> {
    static SELECTION: std::sync::OnceLock<Result<KernelSelection, KernelEnvError>> =
        std::sync::OnceLock::new();
    SELECTION
        .get_or_init(|| {
            let value = std::env::var_os(KERNELS_ENV).map(|v| v.to_string_lossy().into_owned());
            parse_kernel_env(value.as_deref())
        })
        .clone()
}

/// Which convolution kernels a [`Workspace`] runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KernelChoice {
    /// The process's family ([`process_kernels`]: [`KERNELS_ENV`], else the fastest this
    /// CPU supports).
    #[default]
    Auto,
    /// AVX-512 at most, whatever [`KERNELS_ENV`] says (on a CPU without AVX-512: AVX2, else
    /// the portable path); for tests and comparisons.
    Avx512,
    /// AVX2 + FMA at most, whatever [`KERNELS_ENV`] says (on a CPU without AVX2: the portable
    /// path); for tests and comparisons.
    Avx2,
    /// The portable path only, whatever the CPU and [`KERNELS_ENV`]; for tests and
    /// comparisons.
    Portable,
}

impl KernelChoice {
    /// The family a workspace made with this choice runs on this CPU.
    pub fn family(self) -> KernelFamily {
        let cap = match self {
            KernelChoice::Auto => {
                return process_kernels().map_or_else(|_| KernelFamily::best(), |s| s.family);
            }
            KernelChoice::Avx512 => KernelFamily::Avx512,
            KernelChoice::Avx2 => KernelFamily::Avx2,
            KernelChoice::Portable => KernelFamily::Portable,
        };
        cap.min(KernelFamily::best())
    }
}

impl From<KernelFamily> for KernelChoice {
    fn from(f: KernelFamily) -> Self {
        match f {
            KernelFamily::Portable => KernelChoice::Portable,
            KernelFamily::Avx2 => KernelChoice::Avx2,
            KernelFamily::Avx512 => KernelChoice::Avx512,
        }
    }
}

/// The environment variable that forces the convolution algorithm of every CNN workspace of
/// a process (`direct`, `winograd` or `auto`); read once, at the first use.
pub const CONV_ENV: &str = "UUV_CNN_CONV";

/// Which convolution algorithm the forward pass of a conv layer runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ConvAlgo {
    /// Per layer, the measured rule of [`ConvAlgo::tile_for`]: Winograd where it is faster
    /// than the direct kernels, the direct kernels elsewhere.
    #[default]
    Auto,
    /// The direct kernels (or im2col + faer on the portable family) on every layer.
    Direct,
    /// Winograd on every layer (the tile of the rule, F(2 x 2) where the rule says direct).
    Winograd,
}

/// A bad [`CONV_ENV`] value.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{CONV_ENV}={value:?}: expected direct, winograd or auto")]
pub struct ConvEnvError {
    /// The value found.
    pub value: String,
}

impl ConvAlgo {
    /// Every algorithm choice.
    pub const ALL: [ConvAlgo; 3] = [ConvAlgo::Auto, ConvAlgo::Direct, ConvAlgo::Winograd];

    /// The name used in [`CONV_ENV`], logs and benchmark output.
    pub fn name(self) -> &'static str {
        match self {
            ConvAlgo::Auto => "auto",
            ConvAlgo::Direct => "direct",
            ConvAlgo::Winograd => "winograd",
        }
    }

    /// The Winograd tile the forward of a layer with `ci` input channels on an `h x w` image
    /// runs under this choice, `None` for the direct path. Winograd's tile: the one of
    /// F(2 x 2), F(4 x 2) and F(4 x 4) with the fewest multiplications per output on this
    /// image once the partial tiles are counted (the first of them on a tie). The rule of
    /// [`ConvAlgo::Auto`], measured per layer by `bench/isa.sh` (ARCHITECTURE.md): today's
    /// Winograd transforms cost more than the multiplications they save on every layer of
    /// both shipped architectures (3-28x the direct kernel's time per layer, AVX2 and
    /// portable, AMD EPYC), so auto runs the direct path everywhere; Winograd is opt-in
    /// (`UUV_CNN_CONV=winograd`) until its transforms are vectorised.
    pub(super) fn tile_for(self, ci: usize, h: usize, w: usize) -> Option<Tile> {
        let best = || {
            let tiles = [Tile::F2X2, Tile::F4X2, Tile::F4X4];
            let cost = |t: &Tile| t.mults_per_output(h, w);
            tiles.into_iter().fold(Tile::F2X2, |b, t| if cost(&t) < cost(&b) { t } else { b })
        };
        match self {
            ConvAlgo::Direct => None,
            ConvAlgo::Winograd => Some(best()),
            ConvAlgo::Auto => {
                let _ = (ci, best);
                None
            }
        }
    }
}

impl std::fmt::Display for ConvAlgo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Parses a [`CONV_ENV`] value (`None`: unset, i.e. `auto`).
pub fn parse_conv_env(value: Option<&str>) -> Result<ConvAlgo, ConvEnvError> {
    let v = value.map(str::trim).unwrap_or("");
    if v.is_empty() {
        return Ok(ConvAlgo::Auto);
    }
    ConvAlgo::ALL
        .into_iter()
        .find(|a| v.eq_ignore_ascii_case(a.name()))
        .ok_or_else(|| ConvEnvError { value: v.to_string() })
}

/// The convolution algorithm of this process: [`CONV_ENV`] if set (read once, at the first
/// call), else [`ConvAlgo::Auto`]. Binaries call it at start-up and refuse to start on an
/// error; a workspace made despite an error runs [`ConvAlgo::Auto`].
pub fn process_conv() -> Result<ConvAlgo, ConvEnvError> {
    static ALGO: std::sync::OnceLock<Result<ConvAlgo, ConvEnvError>> = std::sync::OnceLock::new();
    ALGO.get_or_init(|| {
        let value = std::env::var_os(CONV_ENV).map(|v| v.to_string_lossy().into_owned());
        parse_conv_env(value.as_deref())
    })
    .clone()
}

/// The forward kernel of a conv layer `ci -> co` on an `h x w` image: Winograd when `algo`
/// gives it a tile, else the direct kernel of the family (or the portable path).
pub(super) fn forward_kernel(
    ci: usize,
    co: usize,
    h: usize,
    w: usize,
    family: KernelFamily,
    algo: ConvAlgo,
) -> FwdSel {
    match algo.tile_for(ci, h, w) {
        Some(t) => winograd::select(t, family.isa()),
        None => kernels::select_fwd(ci, co, family.isa()),
    }
}

/// The environment variable that chooses how [`crate::Model`] stores the first dense layer's
/// weights for its batch-1 forward (`f32`, the default, or `f16`); read once, at the first use.
pub const DENSE_ENV: &str = "UUV_CNN_DENSE";

/// The storage of the first dense layer's weights in the batch-1 forward.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DenseStorage {
    /// The model's f32 weights.
    #[default]
    F32,
    /// A half-precision copy made at load (IEEE binary16, round to nearest even), converted
    /// back to f32 in the product (F16C) with f32 accumulation: half the bytes streamed.
    /// Needs AVX2 + FMA + F16C and a direct-kernel family; elsewhere the f32 weights run.
    F16,
}

impl DenseStorage {
    /// Every choice.
    pub const ALL: [DenseStorage; 2] = [DenseStorage::F32, DenseStorage::F16];

    /// The name used in [`DENSE_ENV`] and logs.
    pub fn name(self) -> &'static str {
        match self {
            DenseStorage::F32 => "f32",
            DenseStorage::F16 => "f16",
        }
    }
}

/// A bad [`DENSE_ENV`] value.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{DENSE_ENV}={value:?}: expected f32 or f16")]
pub struct DenseEnvError {
    /// The value found.
    pub value: String,
}

/// Parses a [`DENSE_ENV`] value (`None` or empty: `f32`).
pub fn parse_dense_env(value: Option<&str>) -> Result<DenseStorage, DenseEnvError> {
    let v = value.map(str::trim).unwrap_or("");
    if v.is_empty() {
        return Ok(DenseStorage::F32);
    }
    DenseStorage::ALL
        .into_iter()
        .find(|d| v.eq_ignore_ascii_case(d.name()))
        .ok_or_else(|| DenseEnvError { value: v.to_string() })
}

/// The dense storage of this process: [`DENSE_ENV`] if set (read once), else f32. Binaries
/// call it at start-up and refuse to start on an error; a model loaded despite an error keeps
/// f32.
pub fn process_dense() -> Result<DenseStorage, DenseEnvError> {
    static DENSE: std::sync::OnceLock<Result<DenseStorage, DenseEnvError>> =
        std::sync::OnceLock::new();
    DENSE
        .get_or_init(|| {
            let value = std::env::var_os(DENSE_ENV).map(|v| v.to_string_lossy().into_owned());
            parse_dense_env(value.as_deref())
        })
        .clone()
}
