//! CNN engine benchmarks: batch-1 forward latency (default and paper-sized networks, and the
//! default network on the portable im2col + faer path; the direct-kernel ones also with the
//! first dense layer's weights in half precision, `*_dense_f16`), the convolution layers of that
//! forward alone (all of them, and each layer), batched forward throughput, and one training
//! step (forward + backward + Adam) at batch 256 and 5000 on 1 and 2 threads. After each
//! measurement a `SUMMARY` line on stderr prints the achieved GFLOP/s next to the FLOP count
//! and the peak, from a median of repeated timings taken after criterion's run.
//!
//! Run: `cargo bench -p uuv-bench --bench cnn` (about 3.5 minutes); a subset with e.g.
//! `cargo bench -p uuv-bench --bench cnn -- forward_b1` (groups: `forward_b1`, `conv_b1`,
//! `forward_batched`, `train_step`).

use std::hint::black_box;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use uuv_bench::peak::fma_peak_gflops;
use uuv_inference::engine::{
    self, DenseStorage, KernelChoice, KernelFamily, Network, NetworkConfig, Workspace,
};
use uuv_inference::model::{CommandLimits, Model, Normalization};
use uuv_inference::train::{TrainOptions, Trainer};

/// Peak f32 FMA throughput of `threads` cores for the vectors of `family`, GFLOP/s, measured
/// once on this machine at the first use (`uuv_bench::peak`): the reference of the "% of peak"
/// figures.
fn peak(family: KernelFamily, threads: usize) -> f64 {
    static PEAKS: OnceLock<Vec<(KernelFamily, f64, f64)>> = OnceLock::new();
    let peaks = PEAKS.get_or_init(|| {
        let peaks: Vec<_> = KernelFamily::supported_families()
            .into_iter()
            .map(|f| (f, fma_peak_gflops(f, 1).unwrap(), fma_peak_gflops(f, 2).unwrap()))
            .collect();
        for (f, p1, p2) in &peaks {
            eprintln!("measured FMA peak {f}: {p1:.1} GFLOP/s on 1 thread, {p2:.1} on 2");
        }
        peaks
    });
    let &(_, p1, p2) = peaks.iter().find(|p| p.0 == family).expect("a supported family");
    if threads == 1 { p1 } else { p2 }
}

fn data(net: &Network, n: usize, seed: u64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut s = seed;
    let mut next = move || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((s >> 40) as f32) / (1u64 << 24) as f32
    };
    let grid = (0..n * net.grid_len()).map(|_| 120.0 * next()).collect();
    let side = (0..n * net.side_len()).map(|_| next()).collect();
    let y = (0..n * net.outputs()).map(|_| next() - 0.5).collect();
    (grid, side, y)
}

/// Median wall time of `reps` calls of `f`, each after a sweep through `evict` (64 MiB: more
/// than the last-level cache; empty: no sweep), so the weights come from memory as in the runtime's 1 Hz
/// decision, not from a cache a tight loop keeps warm.
fn median_time_cold(reps: usize, evict: &mut [u64], mut f: impl FnMut()) -> Duration {
    let mut t: Vec<Duration> = (0..reps)
        .map(|r| {
            for v in evict.iter_mut().step_by(8) {
                *v = v.wrapping_add(r as u64);
            }
            black_box(evict.first());
            let s = Instant::now();
            f();
            s.elapsed()
        })
        .collect();
    t.sort();
    t[reps / 2]
}

/// Median wall time of `reps` calls of `f` (for the summary lines).
fn median_time(reps: usize, f: impl FnMut()) -> Duration {
    median_time_cold(reps, &mut [], f)
}

/// Whether a criterion name filter given on the command line selects `group` (the summary
/// measurements run only for selected groups).
fn selected(group: &str) -> bool {
    let filters: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with('-')).collect();
    filters.is_empty() || filters.iter().any(|f| group.contains(f.as_str()) || f.contains(group))
}

fn summary(what: &str, flops_per_iter: f64, time: Duration, peak: f64) {
    let gf = flops_per_iter / time.as_secs_f64() / 1e9;
    eprintln!(
        "SUMMARY {what}: {:.1} MFLOP/iter, median {:.1} us/iter, {gf:.1} GFLOP/s = {:.0}% of {peak:.0} GFLOP/s peak",
        flops_per_iter / 1e6,
        time.as_secs_f64() * 1e6,
        100.0 * gf / peak
    );
}

/// The batch-1 networks and kernels: the default and paper-sized networks on the fastest
/// kernels of this CPU, and the default network on the portable path every CPU has
/// ([`KernelChoice::Portable`]).
fn variants() -> [(&'static str, NetworkConfig, KernelChoice); 3] {
    [
        ("default", NetworkConfig::default(), KernelChoice::Auto),
        ("default_portable", NetworkConfig::default(), KernelChoice::Portable),
        ("paper_sized", NetworkConfig::paper_sized(), KernelChoice::Auto),
    ]
}

fn forward_b1(c: &mut Criterion) {
    if !selected("forward_b1") {
        return;
    }
    let mut g = c.benchmark_group("forward_b1");
    g.measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_millis(500));
    // every variant with f32 dense weights, then the direct-kernel ones with the first dense
    // layer in half precision (UUV_CNN_DENSE=f16), side by side in this run
    let f16 = variants().into_iter().filter(|v| v.2 == KernelChoice::Auto).map(|v| (v, true));
    for ((name, config, kernels), half) in variants().into_iter().map(|v| (v, false)).chain(f16) {
        let storage = if half { DenseStorage::F16 } else { DenseStorage::F32 };
        let model = Model::random(config, 1).unwrap().with_dense_storage(storage);
        let name = if half { format!("{name}_dense_f16") } else { name.to_string() };
        let net = model.network().clone();
        let (grid, side, _) = data(&net, 1, 2);
        let mut ws = Workspace::with_kernels(&net, 1, kernels);
        let mut out = [0.0f32; 2];
        g.bench_function(&name, |b| {
            b.iter(|| {
                model.forward(&mut ws, black_box(&grid), black_box(&side), &mut out);
                black_box(out)
            })
        });
        let t = median_time(2001, || model.forward(&mut ws, &grid, &side, &mut out));
        summary(
            &format!("forward batch-1 {name} (1 thread)"),
            net.forward_flops() as f64,
            t,
            peak(kernels.family(), 1),
        );
        let mut evict = vec![0u64; 8 << 20];
        let t =
            median_time_cold(301, &mut evict, || model.forward(&mut ws, &grid, &side, &mut out));
        summary(
            &format!("forward batch-1 {name} (1 thread, cold caches)"),
            net.forward_flops() as f64,
            t,
            peak(kernels.family(), 1),
        );
    }
    g.finish();
}

/// FLOPs of conv layer `li` for one sample (2 per multiply-add).
fn conv_flops(net: &Network, li: usize) -> f64 {
    let l = &net.conv_layers()[li];
    (2 * l.pixels() * l.k() * l.cout) as f64
}

fn conv_b1(c: &mut Criterion) {
    if !selected("conv_b1") {
        return;
    }
    let mut g = c.benchmark_group("conv_b1");
    g.measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_millis(500));
    for (name, config, kernels) in variants() {
        let model = Model::random(config, 1).unwrap();
        let net = model.network().clone();
        let (grid, _, _) = data(&net, 1, 2);
        let mut ws = Workspace::with_kernels(&net, 1, kernels);
        let (p, sc) = (model.params(), model.scaling());
        eprintln!("kernels ({name}): {}", ws.kernel_summary());
        g.bench_function(BenchmarkId::new(name, "all"), |b| {
            b.iter(|| engine::conv_forward(&net, p, sc, black_box(&grid), 1, &mut ws))
        });
        let t = median_time(2001, || engine::conv_forward(&net, p, sc, &grid, 1, &mut ws));
        let total: f64 = (0..net.conv_layers().len()).map(|li| conv_flops(&net, li)).sum();
        summary(
            &format!("conv layers of the batch-1 forward, {name} (1 thread)"),
            total,
            t,
            peak(kernels.family(), 1),
        );
        for li in 0..net.conv_layers().len() {
            let l = net.conv_layers()[li];
            g.bench_function(BenchmarkId::new(name, format!("conv{}", li + 1)), |b| {
                b.iter(|| engine::conv_layer_forward(&net, li, 0..1, &mut ws))
            });
            let t = median_time(2001, || engine::conv_layer_forward(&net, li, 0..1, &mut ws));
            summary(
                &format!(
                    "conv{} {name} {}->{} on {}x{} pool {:?} (1 thread)",
                    li + 1,
                    l.cin,
                    l.cout,
                    l.h,
                    l.w,
                    l.pool
                ),
                conv_flops(&net, li),
                t,
                peak(kernels.family(), 1),
            );
        }
    }
    g.finish();
}

fn forward_batched(c: &mut Criterion) {
    if !selected("forward_batched") {
        return;
    }
    let mut g = c.benchmark_group("forward_batched");
    g.measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(10);
    let n = 2048;
    for (name, config, kernels) in variants() {
        let net = Network::new(config.clone()).unwrap();
        let (grid, side, _) = data(&net, n, 3);
        // The batch-1 latency of the same network, for the per-sample comparison.
        let b1 = {
            let model = Model::random(config.clone(), 1).unwrap();
            let mut ws = Workspace::with_kernels(&net, 1, kernels);
            let mut out = [0.0f32; 2];
            let (g1, s1) = (&grid[..net.grid_len()], &side[..net.side_len()]);
            median_time(2001, || model.forward(&mut ws, g1, s1, &mut out))
        };
        for threads in [1usize, 2] {
            let norm = Normalization::standard(&config, CommandLimits::default());
            let options = TrainOptions { threads, kernels, ..TrainOptions::default() };
            let mut tr = Trainer::new(config.clone(), norm, options, 1).unwrap();
            let mut out = vec![0.0f32; n * 2];
            g.throughput(Throughput::Elements(n as u64));
            g.bench_with_input(BenchmarkId::new(name, format!("{threads}t")), &threads, |b, _| {
                b.iter(|| tr.predict(&grid, &side, n, &mut out).unwrap())
            });
            let t = median_time(5, || tr.predict(&grid, &side, n, &mut out).unwrap());
            let pk = peak(kernels.family(), threads);
            summary(
                &format!(
                    "forward batch {n} {name} ({threads} threads, {:.0} samples/s, {:.1} us/sample; batch-1 latency {:.1} us)",
                    n as f64 / t.as_secs_f64(),
                    t.as_secs_f64() * 1e6 / n as f64,
                    b1.as_secs_f64() * 1e6
                ),
                (net.forward_flops() * n as u64) as f64,
                t,
                pk,
            );
        }
    }
    g.finish();
}

fn train_step(c: &mut Criterion) {
    if !selected("train_step") {
        return;
    }
    let mut g = c.benchmark_group("train_step");
    g.measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_millis(500))
        .sample_size(10);
    for (name, config, kernels) in variants() {
        let net = Network::new(config.clone()).unwrap();
        for batch in [256usize, 5000] {
            if name == "paper_sized" && batch == 5000 {
                continue; // ~1 s per step: the batch-256 figure says enough
            }
            let (grid, side, y) = data(&net, batch, 4);
            for threads in [1usize, 2] {
                let norm = Normalization::standard(&config, CommandLimits::default());
                let options = TrainOptions {
                    threads,
                    learning_rate: 1e-4,
                    kernels,
                    ..TrainOptions::default()
                };
                let mut tr = Trainer::new(config.clone(), norm, options, 1).unwrap();
                g.throughput(Throughput::Elements(batch as u64));
                g.bench_with_input(
                    BenchmarkId::new(format!("{name}_b{batch}"), format!("{threads}t")),
                    &(),
                    |b, _| b.iter(|| tr.train_step(&grid, &side, &y, batch).unwrap()),
                );
                let t = median_time(5, || {
                    tr.train_step(&grid, &side, &y, batch).unwrap();
                });
                let pk = peak(kernels.family(), threads);
                let per_sample = t.as_secs_f64() / batch as f64;
                summary(
                    &format!(
                        "train step {name} batch {batch} ({threads} threads, {:.1} us/sample, 5e6 sample-steps = {:.1} min)",
                        per_sample * 1e6,
                        per_sample * 5e6 / 60.0
                    ),
                    (net.train_flops() * batch as u64) as f64,
                    t,
                    pk,
                );
            }
        }
    }
    g.finish();
}

criterion_group!(benches, forward_b1, conv_b1, forward_batched, train_step);
criterion_main!(benches);
