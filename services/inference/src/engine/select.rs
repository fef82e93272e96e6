//! The algorithm choice: which kernel family a process and each workspace run
//! ([`KernelFamily`], [`KERNELS_ENV`], [`KernelChoice`]).

use serde::{Deserialize, Serialize};

use super::conv::Isa;
use super::kernels;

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
