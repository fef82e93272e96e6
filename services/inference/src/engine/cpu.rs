//! Per-thread CPU state the engine needs: flush-to-zero and denormals-are-zero.

/// Sets flush-to-zero (MXCSR bit 15) and denormals-are-zero (bit 6) on the calling thread.
///
/// A subnormal operand makes a GEMM hundreds of times slower on this machine; every thread
/// that runs the engine calls this (the engine's own entry points do). No-op off x86_64.
pub fn enable_flush_denormals() {
    #[cfg(target_arch = "x86_64")]
    {
        let mut csr: u32 = 0;
        // SAFETY: `stmxcsr` stores the 32-bit MXCSR register into the valid, aligned, writable
        // `u32` we point at; it has no other effect.
        unsafe {
            core::arch::asm!("stmxcsr [{p}]", p = in(reg) &mut csr as *mut u32, options(nostack, preserves_flags));
        }
        csr |= (1 << 15) | (1 << 6);
        // SAFETY: `ldmxcsr` loads the value we just read with only the FTZ and DAZ bits added;
        // both are defined control bits (no reserved bit is set), so no #GP can occur. It only
        // changes how this thread's SSE/AVX units treat subnormals.
        unsafe {
            core::arch::asm!("ldmxcsr [{p}]", p = in(reg) &csr as *const u32, options(nostack, preserves_flags, readonly));
        }
    }
}

/// Whether FTZ and DAZ are both set on the calling thread (always `true` off x86_64).
pub fn flush_denormals_enabled() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        let mut csr: u32 = 0;
        // SAFETY: see `enable_flush_denormals`: stores MXCSR into a valid local.
        unsafe {
            core::arch::asm!("stmxcsr [{p}]", p = in(reg) &mut csr as *mut u32, options(nostack, preserves_flags));
        }
        csr & ((1 << 15) | (1 << 6)) == (1 << 15) | (1 << 6)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        true
    }
}
