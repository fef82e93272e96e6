//! Runs training steps of the default network in a loop, for profilers:
//! `cargo build --release -p uuv-bench --example train_profile` then
//! `perf record -g target/release/examples/train_profile [threads] [batch] [steps] [chunk]
//! [auto|avx2|portable]` (the last: the convolution kernels, default `auto`).
//!
//! Prints the median wall time per sample and, on Linux, the process CPU time per sample
//! (user + system over all threads, from `/proc/self/stat`): on a machine shared with other
//! jobs the CPU time is the steadier figure for comparing two versions of the engine.

use std::time::Instant;

use uuv_inference::engine::{KernelChoice, Network, NetworkConfig};
use uuv_inference::model::{CommandLimits, Normalization};
use uuv_inference::train::{TrainOptions, Trainer};

/// CPU time of this process in seconds (user + system, all threads), if readable.
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0) // USER_HZ is 100 on Linux
}

fn main() {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let kernels = match args.get(4).map(String::as_str) {
        None | Some("auto") => KernelChoice::Auto,
        Some("avx2") => KernelChoice::Avx2,
        Some("portable") => KernelChoice::Portable,
        Some(other) => panic!("kernels must be auto, avx2 or portable, not {other:?}"),
    };
    args.truncate(4);
    let args: Vec<usize> = args.iter().map(|a| a.parse().expect("integer argument")).collect();
    let threads = args.first().copied().unwrap_or(1);
    let batch = args.get(1).copied().unwrap_or(5000);
    let steps = args.get(2).copied().unwrap_or(10);
    let chunk = args.get(3).copied().unwrap_or(TrainOptions::default().chunk);
    let config = NetworkConfig::default();
    let net = Network::new(config.clone()).expect("default config");
    let mut s = 4u64;
    let mut next = move || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((s >> 40) as f32) / (1u64 << 24) as f32
    };
    let grid: Vec<f32> = (0..batch * net.grid_len()).map(|_| 120.0 * next()).collect();
    let side: Vec<f32> = (0..batch * net.side_len()).map(|_| next()).collect();
    let y: Vec<f32> = (0..batch * net.outputs()).map(|_| next() - 0.5).collect();
    let norm = Normalization::standard(&config, CommandLimits::default());
    let options =
        TrainOptions { threads, chunk, learning_rate: 1e-4, kernels, ..TrainOptions::default() };
    let mut tr = Trainer::new(config, norm, options, 1).expect("trainer");
    tr.train_step(&grid, &side, &y, batch).expect("warm-up step");
    let cpu0 = process_cpu_seconds();
    let mut times = Vec::new();
    for _ in 0..steps {
        let t = Instant::now();
        tr.train_step(&grid, &side, &y, batch).expect("step");
        times.push(t.elapsed().as_secs_f64());
    }
    let cpu = cpu0.zip(process_cpu_seconds()).map(|(a, b)| b - a);
    times.sort_by(f64::total_cmp);
    let med = times[times.len() / 2];
    let gf = (net.train_flops() * batch as u64) as f64 / med / 1e9;
    let cpu = cpu.map_or(String::new(), |c| {
        format!(", cpu {:.1} us/sample", c / (steps * batch) as f64 * 1e6)
    });
    println!(
        "{threads} threads, batch {batch}, chunk {chunk}: median {:.1} us/sample, {gf:.1} GFLOP/s{cpu}",
        med / batch as f64 * 1e6
    );
}
