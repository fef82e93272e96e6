//! Per-ISA batch-1 latency of the CNN, side by side with ONNX Runtime in the same run.
//!
//! On the machine it runs on: measures the f32 FMA peak of each kernel family this CPU
//! supports (`uuv_bench::peak`), then the batch-1 forward (and its conv layers alone) of the
//! default network (the weights of `models/default.safetensors`) and of the paper-sized
//! network (16/32/32/64, fc 6400 -> 128; seeded random weights written to
//! `target/bench-isa/paper-sized.safetensors`) with every supported family, then ONNX
//! Runtime (1 thread) on the same two files through `bench/onnx/compare.py --json`, in
//! rounds that alternate engine and ONNX Runtime, and prints one table with the ratios
//! (engine time / ONNX Runtime time, the median of the rounds' ratios) and the fraction of
//! the measured peak. Results also go to `target/bench-isa/results.json` and `results.md`.
//!
//! Run: `bench/isa.sh` (creates the Python venv for ONNX Runtime under `target/` if needed,
//! then runs `cargo bench -p uuv-bench --bench isa`; about 2 minutes). Without a Python that
//! has onnxruntime (`UUV_BENCH_PYTHON`, default `target/bench-venv/bin/python3`) the ONNX
//! Runtime column is left out, with the reason printed.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use uuv_bench::peak::fma_peak_gflops;
use uuv_inference::engine::{self, ConvAlgo, KernelFamily, NetworkConfig, Workspace};
use uuv_inference::model::Model;

/// Timed batch-1 calls per round, and rounds: each round times every family, then ONNX
/// Runtime (a fresh `compare.py --runs ORT_RUNS`), so load changes on the shared machine hit
/// all alike. Latencies are medians of all calls; ratios the median of the rounds' ratios.
const CALLS: usize = 1500;
const ROUNDS: usize = 5;
const ORT_RUNS: &str = "1500";

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("workspace root").to_path_buf()
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

fn median_us(mut t: Vec<f64>) -> f64 {
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

/// One network's measurements.
struct Net {
    name: &'static str,
    file: PathBuf,
    model: Model,
}

/// ONNX Runtime's figures for one model file, or why there are none.
fn onnx(python: &Path, file: &Path) -> Result<(f64, f64, String), String> {
    let script = root().join("bench/onnx/compare.py");
    let out = Command::new(python)
        .arg(&script)
        .arg(file)
        .args(["--json", "--runs", ORT_RUNS])
        .output()
        .map_err(|e| format!("{}: {e}", python.display()))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        return Err(format!("compare.py failed: {}", err.lines().last().unwrap_or("")));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().rfind(|l| l.starts_with('{')).ok_or("no JSON line from compare.py")?;
    let v: serde_json::Value = serde_json::from_str(line).map_err(|e| e.to_string())?;
    let num = |k: &str| v[k].as_f64().ok_or(format!("compare.py JSON: no {k}"));
    Ok((num("median_us")?, num("call_overhead_us")?, v["version"].as_str().unwrap_or("?").into()))
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return; // `cargo bench` probes the harness with --list
    }
    let cpu = cpu_model();
    let families = KernelFamily::supported_families();
    eprintln!("CPU: {cpu}; kernel families: {families:?}");
    let mut peaks = Vec::new();
    for &f in &families {
        let (p1, p2) = (fma_peak_gflops(f, 1).unwrap(), fma_peak_gflops(f, 2).unwrap());
        eprintln!("measured FMA peak {f}: {p1:.1} GFLOP/s on 1 thread, {p2:.1} on 2");
        peaks.push((f, p1, p2));
    }
    let dir = root().join("target/bench-isa");
    std::fs::create_dir_all(&dir).expect("target/bench-isa");
    let default_file = root().join("models/default.safetensors");
    let paper_file = dir.join("paper-sized.safetensors");
    let paper = Model::random(NetworkConfig::paper_sized(), 1).expect("paper-sized network");
    paper.save(&paper_file).expect("writing the paper-sized model");
    let nets = [
        Net {
            name: "default 8/16/16/32",
            model: Model::load(&default_file).expect("models/default.safetensors"),
            file: default_file,
        },
        Net { name: "paper-sized 16/32/32/64", model: paper, file: paper_file },
    ];

    let python = std::env::var_os("UUV_BENCH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("target/bench-venv/bin/python3"));
    let mut rows = Vec::new();
    let mut json_nets = Vec::new();
    for net in &nets {
        let n = net.model.network().clone();
        let flops = n.forward_flops() as f64;
        let conv_flops: f64 =
            n.conv_layers().iter().map(|l| (2 * l.pixels() * l.k() * l.cout) as f64).sum();
        // The same deterministic input as compare.py.
        let (h, w) = (n.config().input_height, n.config().input_width);
        let grid: Vec<f32> = (0..h * w).map(|i| ((i * 37) % 121) as f32).collect();
        let side: Vec<f32> = (0..n.side_len()).map(|i| 0.1 * i as f32 - 0.5).collect();
        // Every family with the direct convolutions and with the rule of `ConvAlgo::Auto`
        // (Winograd where it wins), side by side.
        let runs: Vec<(KernelFamily, ConvAlgo)> =
            families.iter().flat_map(|&f| [(f, ConvAlgo::Direct), (f, ConvAlgo::Auto)]).collect();
        let mut wss: Vec<Workspace> =
            runs.iter().map(|&(f, a)| Workspace::with_options(&n, 1, f.into(), a)).collect();
        let mut times = vec![(Vec::new(), Vec::new()); runs.len()];
        // Per round: each family's median, then ONNX Runtime's, so that a ratio compares
        // figures taken within seconds of each other (the machine is shared).
        let mut round_medians = vec![Vec::new(); runs.len()];
        let mut ort_rounds: Vec<(f64, f64, String)> = Vec::new();
        let mut ort_err: Option<String> = None;
        let mut out = [0.0f32; 2];
        for _ in 0..ROUNDS {
            for (fi, ws) in wss.iter_mut().enumerate() {
                for _ in 0..CALLS / 5 {
                    net.model.forward(ws, &grid, &side, &mut out); // warm-up
                }
                let mut round = Vec::with_capacity(CALLS);
                for _ in 0..CALLS {
                    let s = Instant::now();
                    net.model.forward(ws, &grid, &side, &mut out);
                    round.push(s.elapsed().as_secs_f64() * 1e6);
                }
                times[fi].0.extend_from_slice(&round);
                round_medians[fi].push(median_us(round));
                let (p, sc) = (net.model.params(), net.model.scaling());
                for _ in 0..CALLS {
                    let s = Instant::now();
                    engine::conv_forward(&n, p, sc, &grid, 1, ws);
                    times[fi].1.push(s.elapsed().as_secs_f64() * 1e6);
                }
            }
            if ort_err.is_none() {
                match onnx(&python, &net.file) {
                    Ok(o) => ort_rounds.push(o),
                    Err(e) => {
                        eprintln!("ONNX Runtime left out for {}: {e}", net.name);
                        ort_err = Some(e);
                    }
                }
            }
        }
        let ort = match ort_err {
            Some(e) => Err(e),
            None => Ok((
                median_us(ort_rounds.iter().map(|o| o.0).collect()),
                median_us(ort_rounds.iter().map(|o| o.1).collect()),
                ort_rounds[0].2.clone(),
            )),
        };
        // Per conv layer, the direct kernels against Winograd forced (the measurement behind
        // the rule of `ConvAlgo::Auto`), each family, medians of interleaved calls.
        let mut layer_rows = Vec::new();
        for &f in &families {
            let mut pair: Vec<Workspace> = [ConvAlgo::Direct, ConvAlgo::Winograd]
                .iter()
                .map(|&a| Workspace::with_options(&n, 1, f.into(), a))
                .collect();
            let (p, sc) = (net.model.params(), net.model.scaling());
            for ws in &mut pair {
                engine::conv_forward(&n, p, sc, &grid, 1, ws);
            }
            for (li, l) in n.conv_layers().iter().enumerate() {
                let mut t = [Vec::new(), Vec::new()];
                for _ in 0..CALLS {
                    for (k, ws) in pair.iter_mut().enumerate() {
                        let s = Instant::now();
                        engine::conv_layer_forward(&n, li, 0..1, ws);
                        t[k].push(s.elapsed().as_secs_f64() * 1e6);
                    }
                }
                let [d, w] = t.map(median_us);
                let kernel = pair[1].kernel_summary();
                let wk = kernel.split("; ").nth(li).unwrap_or("").to_string();
                eprintln!(
                    "{} {f} conv{} {}->{} on {}x{}: direct {d:.2} us, winograd {w:.2} us ({wk})",
                    net.name,
                    li + 1,
                    l.cin,
                    l.cout,
                    l.h,
                    l.w
                );
                layer_rows.push(serde_json::json!({
                    "family": f.name(), "layer": li + 1, "cin": l.cin, "cout": l.cout,
                    "h": l.h, "w": l.w, "direct_us": d, "winograd_us": w, "winograd_kernel": wk}));
            }
        }
        let mut json_fams = Vec::new();
        for (fi, &(f, algo)) in runs.iter().enumerate() {
            let (fwd, conv) = (median_us(times[fi].0.clone()), median_us(times[fi].1.clone()));
            let p1 = peaks.iter().find(|p| p.0 == f).expect("peak of every family").1;
            let pct = |fl: f64, us: f64| 100.0 * fl / (us * 1e3) / p1;
            // The median over rounds of (this family's round median / ONNX Runtime's).
            let ratio = ort.as_ref().ok().map(|_| {
                median_us(round_medians[fi].iter().zip(&ort_rounds).map(|(e, o)| e / o.0).collect())
            });
            let (ort_us, ratio_s) = match (&ort, ratio) {
                (Ok((m, _, _)), Some(r)) => (format!("{m:.1}"), format!("{r:.2}")),
                _ => ("-".into(), "-".into()),
            };
            rows.push(format!(
                "| {} | {f} | {algo} | {fwd:.1} | {:.0} % | {conv:.1} | {:.0} % | {ort_us} | {ratio_s} |",
                net.name,
                pct(flops, fwd),
                pct(conv_flops, conv)
            ));
            json_fams.push(serde_json::json!({
                "family": f.name(), "conv_algo": algo.name(), "forward_us": fwd, "conv_us": conv,
                "forward_pct_of_peak": pct(flops, fwd), "conv_pct_of_peak": pct(conv_flops, conv),
                "round_medians_us": round_medians[fi],
                "kernels": wss[fi].kernel_summary(),
                "ratio_to_onnxruntime": ratio,
            }));
        }
        json_nets.push(serde_json::json!({
            "network": net.name, "mflop": flops / 1e6, "conv_mflop": conv_flops / 1e6,
            "families": json_fams,
            "conv_layers": layer_rows,
            "onnxruntime": ort.as_ref().ok().map(|o| serde_json::json!({
                "median_us": o.0, "python_call_overhead_us": o.1, "version": o.2,
                "round_medians_us": ort_rounds.iter().map(|r| r.0).collect::<Vec<_>>()})),
            "onnxruntime_error": ort.as_ref().err(),
        }));
    }
    let mut md = format!(
        "CPU: {cpu}. Measured FMA peak (1 thread / 2 threads): {}.\n\n",
        peaks
            .iter()
            .map(|(f, p1, p2)| format!("{f} {p1:.0} / {p2:.0} GFLOP/s"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    md += "| network | kernels | conv | batch-1 forward (us, median) | % of peak (direct FLOPs) | conv layers alone (us) | % of peak (direct FLOPs) | ONNX Runtime, 1 thread (us) | ratio |\n";
    md += "|---|---|---|---:|---:|---:|---:|---:|---:|\n";
    md += &rows.join("\n");
    md += "\n";
    println!("\n{md}");
    let json = serde_json::json!({
        "cpu": cpu,
        "peaks_gflops": peaks.iter().map(|(f, p1, p2)| serde_json::json!({
            "family": f.name(), "one_thread": p1, "two_threads": p2})).collect::<Vec<_>>(),
        "networks": json_nets,
    });
    std::fs::write(dir.join("results.md"), &md).expect("results.md");
    std::fs::write(dir.join("results.json"), serde_json::to_string_pretty(&json).unwrap())
        .expect("results.json");
    eprintln!("wrote {}", dir.join("results.{json,md}").display());
}
