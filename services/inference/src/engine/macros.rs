//! Macros of the engine's elementwise passes (declared first, used by the other modules).

/// `fn $name(family, args)` that runs `$imp(args)` compiled for the instruction set of the
/// workspace's kernel family when the CPU has it (so its elementwise loops vectorise over 16
/// or 8 lanes), as baseline code otherwise (the portable family).
macro_rules! multiversion {
    ($(#[$doc:meta])* $vis:vis fn $name:ident = $imp:ident($($arg:ident: $ty:ty),* $(,)?)) => {
        $(#[$doc])*
        $vis fn $name(family: $crate::engine::KernelFamily, $($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
                fn avx512($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                if family == $crate::engine::KernelFamily::Avx512 && $crate::engine::kernels::cpu_has_avx512() {
                    // SAFETY: the CPU has every feature `avx512` is compiled with.
                    return unsafe { avx512($($arg),*) };
                }
                if family >= $crate::engine::KernelFamily::Avx2 && $crate::engine::kernels::cpu_has_avx2() {
                    // SAFETY: the CPU has every feature `avx2` is compiled with.
                    return unsafe { avx2($($arg),*) };
                }
            }
            let _ = family;
            $imp($($arg),*)
        }
    };
}

/// Calls `$f::<C>($args)` with the channel count `$c` as a constant for the usual counts
/// (so the per-pixel loops are straight-line vector code), `C = 0` (read `l.cout`) otherwise.
macro_rules! by_channels {
    ($c:expr, $f:ident($($arg:expr),*)) => {
        match $c {
            8 => $f::<8>($($arg),*),
            16 => $f::<16>($($arg),*),
            32 => $f::<32>($($arg),*),
            64 => $f::<64>($($arg),*),
            _ => $f::<0>($($arg),*),
        }
    };
}
