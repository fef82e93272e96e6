//! The f32 FMA peak of this machine, measured: the reference of the benchmarks' "% of peak"
//! figures. A loop of independent vector FMAs (enough accumulators to cover the FMA latency
//! on every port) runs for a fixed number of iterations; the best of several runs is the
//! peak (the machine is shared: the best run is the one least disturbed).

use std::sync::Mutex;
use std::time::Instant;

use uuv_inference::engine::KernelFamily;

/// Iterations of one timed run (each iteration issues `ACC` vector FMAs; ~2 ms).
const ITERS: u64 = 1_000_000;
/// Timed runs; the fastest counts (short runs, many of them: on a shared machine some run
/// gets the core to itself).
const RUNS: usize = 25;

/// Measured peak f32 FMA throughput of `threads` cores (one loop per thread, run together),
/// GFLOP/s (2 FLOP per multiply-add), for the vectors of `family`: 16 lanes (AVX-512), 8
/// lanes (AVX2 + FMA). The portable family runs faer's GEMMs, which use this CPU's widest
/// SIMD, so its peak is that of the fastest family this CPU supports. `None` if this CPU
/// cannot run the family.
pub fn fma_peak_gflops(family: KernelFamily, threads: usize) -> Option<f64> {
    if !family.supported() {
        return None;
    }
    if family == KernelFamily::Portable && KernelFamily::best() != KernelFamily::Portable {
        return fma_peak_gflops(KernelFamily::best(), threads);
    }
    // Measured once per (family, threads) and process.
    static CACHE: Mutex<Vec<(KernelFamily, usize, f64)>> = Mutex::new(Vec::new());
    let mut cache = CACHE.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(&(_, _, p)) = cache.iter().find(|c| c.0 == family && c.1 == threads) {
        return Some(p);
    }
    let p = measure(family, threads);
    cache.push((family, threads, p));
    Some(p)
}

fn measure(family: KernelFamily, threads: usize) -> f64 {
    let one = |f: fn(u64) -> (u64, f32)| {
        let mut best = f64::INFINITY;
        let mut flops = 0;
        for _ in 0..RUNS {
            let start = Instant::now();
            let results: Vec<(u64, f32)> = std::thread::scope(|s| {
                let hs: Vec<_> = (0..threads.max(1)).map(|_| s.spawn(move || f(ITERS))).collect();
                hs.into_iter().map(|h| h.join().expect("FMA loop thread")).collect()
            });
            best = best.min(start.elapsed().as_secs_f64());
            flops = results.iter().map(|r| r.0).sum::<u64>();
            std::hint::black_box(results);
        }
        flops as f64 / best / 1e9
    };
    match family {
        #[cfg(target_arch = "x86_64")]
        KernelFamily::Avx512 => one(x86::avx512_loop),
        #[cfg(target_arch = "x86_64")]
        KernelFamily::Avx2 => one(x86::avx2_loop),
        _ => one(scalar_loop),
    }
}

/// The fallback on CPUs without a SIMD family of the engine (the compiler vectorises what it
/// can; this is not faer's peak there, only a floor).
fn scalar_loop(iters: u64) -> (u64, f32) {
    let mut acc = [1.0f32; 32];
    let (a, b) = (std::hint::black_box(0.999_999f32), std::hint::black_box(1e-7f32));
    for _ in 0..iters {
        for x in &mut acc {
            *x = x.mul_add(a, b);
        }
    }
    (iters * 32 * 2, acc.iter().sum())
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// Accumulators per loop: 2 FMA ports x 4-5 cycles of latency, with room.
    const ACC: usize = 12;

    pub(super) fn avx2_loop(iters: u64) -> (u64, f32) {
        // SAFETY: only called when `KernelFamily::Avx2` is supported (AVX2 + FMA).
        unsafe { avx2(iters) }
    }

    pub(super) fn avx512_loop(iters: u64) -> (u64, f32) {
        // SAFETY: only called when `KernelFamily::Avx512` is supported (AVX-512 F).
        unsafe { avx512(iters) }
    }

    #[target_feature(enable = "avx2,fma")]
    fn avx2(iters: u64) -> (u64, f32) {
        let a = _mm256_set1_ps(std::hint::black_box(0.999_999));
        let b = _mm256_set1_ps(std::hint::black_box(1e-7));
        let mut acc = [_mm256_set1_ps(1.0); ACC];
        for _ in 0..iters {
            for x in &mut acc {
                *x = _mm256_fmadd_ps(*x, a, b);
            }
        }
        let mut sum = _mm256_setzero_ps();
        for x in acc {
            sum = _mm256_add_ps(sum, x);
        }
        let mut out = [0.0f32; 8];
        // SAFETY: `out` holds 8 floats.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), sum) };
        (iters * (ACC * 8 * 2) as u64, out.iter().sum())
    }

    #[target_feature(enable = "avx512f")]
    fn avx512(iters: u64) -> (u64, f32) {
        let a = _mm512_set1_ps(std::hint::black_box(0.999_999));
        let b = _mm512_set1_ps(std::hint::black_box(1e-7));
        let mut acc = [_mm512_set1_ps(1.0); ACC];
        for _ in 0..iters {
            for x in &mut acc {
                *x = _mm512_fmadd_ps(*x, a, b);
            }
        }
        let mut sum = _mm512_setzero_ps();
        for x in acc {
            sum = _mm512_add_ps(sum, x);
        }
        (iters * (ACC * 16 * 2) as u64, _mm512_reduce_add_ps(sum))
    }
}
