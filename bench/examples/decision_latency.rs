//! End-to-end decision latency of the process set in real-time mode: from the sonar
//! publishing frame k to dynamics applying the actuation (k, 0) (frame -> inference ->
//! guidance -> control -> actuation: the decision's whole path through iceoryx2), idle and
//! under a CPU hog, as a histogram PNG with p50 / p99 / max.
//!
//! The services log a probe at each end (`shared_types::ipc::LATENCY_TARGET`, enabled here
//! with `RUST_LOG=uuv_latency=debug`: wall-clock ns, comparable across the processes); this
//! program runs `uuv-supervisor` twice on an open-water mission with the CNN of `--model`
//! (default `models/default.safetensors`, the runtime's default: the motion-aware model, whose
//! decision includes the tracker and the predicted scans; the figures measured before issue 26
//! were of the static-trained model, now `models/static.safetensors`), pairs the probes by
//! cycle and draws both histograms.
//!
//! ```sh
//! cargo build --workspace --bins
//! cargo run -p uuv-bench --example decision_latency -- \
//!     [--cycles 120] [--time-scale 4] [--hog N] [--model models/default.safetensors] \
//!     [--out docs/figures/decision-latency.png]
//! ```
//! `--hog N`: busy threads of the loaded run (default: one per core).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use plotters::prelude::*;

fn arg<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> T {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(|v| v.parse().unwrap_or_else(|_| panic!("{name}: bad value {v:?}")))
        .unwrap_or(default)
}

/// The `(cycle, wall_ns)` probes of `point` in a service log.
fn probes(log: &Path, point: &str) -> Vec<(u64, u64)> {
    let text = std::fs::read_to_string(log).unwrap_or_else(|e| panic!("{}: {e}", log.display()));
    let field = |l: &str, key: &str| -> Option<u64> {
        l.split_whitespace()
            .find_map(|w| w.strip_prefix(key))
            .and_then(|v| v.trim_matches(|c: char| !c.is_ascii_digit()).parse().ok())
    };
    text.lines()
        .filter(|l| l.contains(&format!("latency_point=\"{point}\"")))
        .filter_map(|l| Some((field(l, "cycle=")?, field(l, "wall_ns=")?)))
        .collect()
}

/// One real-time run; returns the decision latencies (us) of its cycles and the run's
/// deadline misses (`summary.json`).
fn run(
    root: &Path,
    work: &Path,
    tag: &str,
    cycles: u64,
    scale: f64,
    model: &Path,
) -> (Vec<f64>, u64) {
    let bin = std::env::current_exe().expect("exe");
    // target/<profile>/examples/decision_latency -> target/<profile>
    let bins = bin.parent().and_then(Path::parent).expect("profile dir");
    let scenario = work.join("scenario.toml");
    let text = std::fs::read_to_string(root.join("tests/fixtures/long.toml")).expect("long.toml");
    let text = text.replace("time_limit_s = 600.0", &format!("time_limit_s = {cycles}.0"));
    std::fs::write(&scenario, text).expect("scenario");
    let run_dir = work.join(tag);
    let status = Command::new(bins.join("uuv-supervisor"))
        .current_dir(root)
        .env_remove("CARGO")
        .env("RUST_LOG", "info,uuv_latency=debug")
        .args(["run", "--no-build", "--no-figures", "--scenario"])
        .arg(&scenario)
        .arg("--model")
        .arg(model)
        .args(["--time-scale", &scale.to_string()])
        .arg("--run-dir")
        .arg(&run_dir)
        .stdout(std::process::Stdio::null())
        .status()
        .expect("uuv-supervisor");
    assert!(status.success(), "{tag}: uuv-supervisor {status}");
    let frames = probes(&run_dir.join("logs/sonar.log"), "frame");
    let acts = probes(&run_dir.join("logs/dynamics.log"), "actuation");
    let mut us: Vec<f64> = frames
        .iter()
        .filter_map(|(k, t0)| {
            let t1 = acts.iter().find(|(c, t)| c == k && t >= t0)?.1;
            Some((t1 - t0) as f64 / 1000.0)
        })
        .collect();
    us.sort_by(f64::total_cmp);
    let summary = std::fs::read_to_string(run_dir.join("summary.json")).expect("summary.json");
    let summary: serde_json::Value = serde_json::from_str(&summary).expect("summary.json");
    (us, summary["deadline_misses"].as_u64().expect("deadline_misses"))
}

fn q(v: &[f64], p: f64) -> f64 {
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let cycles: u64 = arg(&args, "--cycles", 120);
    let scale: f64 = arg(&args, "--time-scale", 4.0);
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let hog_threads: usize = arg(&args, "--hog", cores);
    let root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let out: PathBuf = arg(&args, "--out", root.join("docs/figures/decision-latency.png"));
    let model: PathBuf = arg(&args, "--model", PathBuf::from(uuv_inference::DEFAULT_MODEL_PATH));
    let work = std::env::temp_dir().join(format!("uuv-latency-{}", std::process::id()));
    std::fs::create_dir_all(&work).expect("work dir");

    let (idle, idle_misses) = run(&root, &work, "idle", cycles, scale, &model);
    let stop = Arc::new(AtomicBool::new(false));
    let hogs: Vec<_> = (0..hog_threads)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        })
        .collect();
    let (loaded, loaded_misses) = run(&root, &work, "hog", cycles, scale, &model);
    stop.store(true, Ordering::Relaxed);
    for h in hogs {
        let _ = h.join();
    }
    let _ = std::fs::remove_dir_all(&work);

    let mut series = Vec::new();
    let hog_name = format!("CPU hog ({hog_threads} threads)");
    for (name, v, misses) in [("idle", &idle, idle_misses), (&*hog_name, &loaded, loaded_misses)] {
        assert!(!v.is_empty(), "{name}: no paired probes");
        let line = format!(
            "{name}: {} decisions, p50 {:.0} us, p99 {:.0} us, max {:.0} us, {misses} deadline misses",
            v.len(),
            q(v, 0.5),
            q(v, 0.99),
            q(v, 1.0)
        );
        println!("{line}");
        series.push((line, v.clone()));
    }
    draw(&out, &series, scale).expect("figure");
    println!("wrote {}", out.display());
}

/// Both histograms (log-spaced bins) in one figure.
fn draw(
    out: &Path,
    series: &[(String, Vec<f64>)],
    scale: f64,
) -> Result<(), Box<dyn std::error::Error>> {
    uuv_lab::figures::register_font()?;
    let font = uuv_lab::figures::FONT;
    let lo = series.iter().flat_map(|s| s.1.first()).copied().fold(f64::MAX, f64::min).max(1.0);
    let hi = series.iter().flat_map(|s| s.1.last()).copied().fold(1.0, f64::max) * 1.05;
    let bins = 40;
    let edge = |i: usize| lo * (hi / lo).powf(i as f64 / bins as f64);
    let counts: Vec<Vec<u32>> = series
        .iter()
        .map(|(_, v)| {
            let mut c = vec![0u32; bins];
            for &x in v {
                let i = ((x / lo).ln() / (hi / lo).ln() * bins as f64) as usize;
                c[i.min(bins - 1)] += 1;
            }
            c
        })
        .collect();
    let top = counts.iter().flatten().copied().max().unwrap_or(1) as f64 * 1.15;
    let root = BitMapBackend::new(out, (1000, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "Decision latency, sonar frame published -> actuation applied (real time x{scale})"
            ),
            (font, 20),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d((lo..hi).log_scale(), 0.0..top)?;
    chart
        .configure_mesh()
        .x_labels(6)
        .x_label_formatter(&|v| format!("{v:.0}"))
        .x_desc("latency (us, log scale)")
        .y_desc("decisions")
        .label_style((font, 14))
        .draw()?;
    let colors = [RGBColor(31, 119, 180), RGBColor(214, 39, 40)];
    for (j, ((label, _), c)) in series.iter().zip(&counts).enumerate() {
        let color = colors[j % colors.len()];
        chart
            .draw_series(c.iter().enumerate().map(|(i, &n)| {
                Rectangle::new([(edge(i), 0.0), (edge(i + 1), n as f64)], color.mix(0.45).filled())
            }))?
            .label(label.clone())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], color.filled()));
    }
    chart
        .configure_series_labels()
        .label_font((font, 14))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    root.present()?;
    Ok(())
}
