//! `uuv-lab infer --raw` against the reference forward pass on every committed model: the
//! numpy script of `docs/model-format.md` itself (when Python has numpy and safetensors, from
//! `.peers/python` (`scripts/install-python-peers.sh`) or the system) and its Rust
//! transcription `uuv_inference::reference::RefModel` (always); and the worked example of
//! that page, run as documented.

mod infer_support;

use std::path::{Path, PathBuf};
use std::process::Command;

use infer_support::{committed_models, example_scene, f32s, infer_ok, policy_line, repo};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared_types::HISTORY_T;
use uuv_inference::Model;
use uuv_inference::policy_input::target_relative;
use uuv_inference::reference::RefModel;

/// Agreement asked of the raw form and the reference: |a - r| <= TOL * max(1, |r|).
const TOL: f64 = 1e-5;

fn close(a: f64, r: f64) -> bool {
    (a - r).abs() <= TOL * r.abs().max(1.0)
}

/// Seeded raw-form lines for `model`: grids of sonar-like ranges (a third no return) and
/// side values across (and a little beyond) the normalisation ranges.
fn raw_lines(model: &Model, seed: u64, n: usize) -> Vec<(Vec<f32>, Vec<f32>, String)> {
    let c = model.network().config();
    let norm = model.normalization();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let grid: Vec<f32> = (0..c.input_height * c.input_width)
                .map(|_| if rng.random_bool(0.35) { 120.0 } else { rng.random_range(0.0..120.0) })
                .collect();
            let side: Vec<f32> = (0..c.side_inputs)
                .map(|i| {
                    let (lo, hi) = (norm.side_min[i], norm.side_max[i]);
                    let pad = 0.1 * (hi - lo) + 0.01;
                    rng.random_range(lo - pad..hi + pad)
                })
                .collect();
            let rows: Vec<&[f32]> = grid.chunks_exact(c.input_width).collect();
            let line = serde_json::json!({"grid_m": rows, "side": side}).to_string();
            (grid, side, line)
        })
        .collect()
}

fn raw_outputs(path: &Path, input: &str) -> Vec<Vec<f32>> {
    infer_ok(path, &["--raw"], input).iter().map(|a| f32s(&a["outputs"])).collect()
}

#[test]
fn raw_form_matches_the_rust_reference_on_every_committed_model() {
    let mut worst = 0.0f64;
    for (m, path) in committed_models().iter().enumerate() {
        let model = Model::load(path).unwrap();
        let reference = RefModel::from_bytes(&std::fs::read(path).unwrap()).unwrap();
        let lines = raw_lines(&model, 100 + m as u64, 4);
        let input: String = lines.iter().map(|l| format!("{}\n", l.2)).collect();
        let got = raw_outputs(path, &input);
        assert_eq!(got.len(), lines.len());
        for ((grid, side, _), out) in lines.iter().zip(&got) {
            let want = reference.forward(grid, side);
            assert_eq!(out.len(), want.len(), "{}", path.display());
            for (&a, &r) in out.iter().zip(&want) {
                worst = worst.max((f64::from(a) - r).abs() / r.abs().max(1.0));
                assert!(close(f64::from(a), r), "{}: {a} vs reference {r}", path.display());
            }
        }
    }
    println!(
        "raw form vs RefModel, {} models: worst scaled difference {worst:.2e}",
        committed_models().len()
    );
}

/// The numpy script of `docs/model-format.md`, as printed there.
fn documented_script() -> String {
    let doc = std::fs::read_to_string(repo().join("docs/model-format.md")).unwrap();
    let section = &doc[doc.find("## Reference forward pass (numpy)").unwrap()..];
    let start = section.find("```python\n").unwrap() + "```python\n".len();
    let end = start + section[start..].find("\n```").unwrap();
    section[start..end].to_string()
}

/// `python3`, with `.peers/python` on its path when that folder exists.
fn python() -> Command {
    let mut c = Command::new("python3");
    let peers = repo().join(".peers/python");
    if peers.is_dir() {
        c.env("PYTHONPATH", peers);
    }
    c
}

/// Whether [`python`] can import numpy and safetensors, or why not.
fn numpy_available() -> Result<(), String> {
    match python().args(["-c", "import numpy, safetensors"]).output() {
        Ok(o) if o.status.success() => Ok(()),
        Ok(o) => Err(format!(
            "python3 cannot import numpy and safetensors (scripts/install-python-peers.sh installs \
             them): {}",
            String::from_utf8_lossy(&o.stderr).lines().last().unwrap_or("")
        )),
        Err(e) => Err(format!("no python3: {e}")),
    }
}

fn write_script(dir: &Path) -> PathBuf {
    let script = dir.join("reference.py");
    std::fs::write(&script, documented_script()).unwrap();
    script
}

#[test]
fn raw_form_matches_the_documented_numpy_script_on_every_committed_model() {
    if let Err(why) = numpy_available() {
        println!("skipped: {why}; the Rust reference check runs instead");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let script = write_script(dir.path());
    let mut worst = 0.0f64;
    for (m, path) in committed_models().iter().enumerate() {
        let model = Model::load(path).unwrap();
        let lines = raw_lines(&model, 200 + m as u64, 3);
        let input: String = lines.iter().map(|l| format!("{}\n", l.2)).collect();
        let input_file = dir.path().join(format!("raw-{m}.jsonl"));
        std::fs::write(&input_file, &input).unwrap();
        let got = raw_outputs(path, &input);
        let out = python()
            .arg(&script)
            .arg(path)
            .stdin(std::fs::File::open(&input_file).unwrap())
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let want: Vec<Vec<f64>> = String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(|l| {
                let v: serde_json::Value = serde_json::from_str(l).unwrap();
                v["outputs"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
            })
            .collect();
        assert_eq!(want.len(), got.len(), "{}", path.display());
        for (a, r) in got.iter().zip(&want) {
            assert_eq!(a.len(), r.len());
            for (&a, &r) in a.iter().zip(r) {
                worst = worst.max((f64::from(a) - r).abs() / r.abs().max(1.0));
                assert!(close(f64::from(a), r), "{}: {a} vs numpy {r}", path.display());
            }
        }
    }
    println!(
        "raw form vs numpy, {} models: worst scaled difference {worst:.2e}",
        committed_models().len()
    );
}

/// The example files are what the page says they are: the policy line from the sonar, the
/// raw line the `inputs` of `--emit-inputs` on it.
#[test]
fn worked_example_files_are_rebuilt_from_the_sonar_and_the_command() {
    let scans = example_scene();
    let last = scans[HISTORY_T - 1].1;
    let (b, d) = target_relative(last, 1100.0, 400.0);
    let rebuilt = policy_line(&scans, b as f32, d as f32, &[[0.0, 4.0]; HISTORY_T], true);
    let text = std::fs::read_to_string(repo().join("docs/examples/infer-policy.jsonl")).unwrap();
    let file: serde_json::Value = serde_json::from_str(text.trim_end()).unwrap();
    assert_eq!(text.lines().count(), 1);
    assert_json_close(&file, &rebuilt, 1e-4, "docs/examples/infer-policy.jsonl");

    let motion = repo().join("models/motion-paper-scale.safetensors");
    let a = &infer_ok(&motion, &["--emit-inputs"], &text)[0];
    let text =
        std::fs::read_to_string(repo().join("docs/examples/infer-raw-motion.jsonl")).unwrap();
    let raw: serde_json::Value = serde_json::from_str(text.trim_end()).unwrap();
    assert_json_close(&raw, &a["inputs"], 1e-4, "docs/examples/infer-raw-motion.jsonl");
}

/// Structural equality with numbers within `tol` * max(1, |b|).
fn assert_json_close(a: &serde_json::Value, b: &serde_json::Value, tol: f64, at: &str) {
    use serde_json::Value;
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!((x - y).abs() <= tol * y.abs().max(1.0), "{at}: {x} vs {y}");
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{at}: lengths");
            for (i, (x, y)) in x.iter().zip(y).enumerate() {
                assert_json_close(x, y, tol, &format!("{at}[{i}]"));
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            let (kx, ky): (Vec<_>, Vec<_>) = (x.keys().collect(), y.keys().collect());
            assert_eq!(kx, ky, "{at}: keys");
            for (k, v) in x {
                assert_json_close(v, &y[k], tol, &format!("{at}.{k}"));
            }
        }
        _ => assert_eq!(a, b, "{at}"),
    }
}

/// Every `$` line of the worked example in `docs/model-format.md`, run from the repository
/// root with this build's `uuv-lab`, prints what the page prints (numbers to 1e-5).
#[test]
fn worked_example_of_the_model_format_page_runs_as_documented() {
    let doc = std::fs::read_to_string(repo().join("docs/model-format.md")).unwrap();
    let section = &doc[doc.find("### Worked example").unwrap()..];
    let start = section.find("```console\n").unwrap() + "```console\n".len();
    let end = start + section[start..].find("```").unwrap();
    let mut steps: Vec<(String, Vec<String>)> = Vec::new();
    for line in section[start..end].lines() {
        match line.strip_prefix("$ ") {
            Some(cmd) => steps.push((cmd.to_string(), Vec::new())),
            None => steps.last_mut().expect("output before a command").1.push(line.to_string()),
        }
    }
    assert!(steps.len() >= 3, "{steps:?}");
    let bin_dir = Path::new(env!("CARGO_BIN_EXE_uuv-lab")).parent().unwrap().to_path_buf();
    let path = format!("{}:{}", bin_dir.display(), std::env::var("PATH").unwrap_or_default());
    let dir = tempfile::tempdir().unwrap();
    let script = write_script(dir.path());
    let numpy = numpy_available();
    let mut ran = 0;
    for (cmd, want) in &steps {
        let mut cmd = cmd.clone();
        let mut shell = Command::new("bash");
        if cmd.starts_with("python3 reference.py") {
            if let Err(why) = &numpy {
                println!("skipped `{cmd}`: {why}");
                continue;
            }
            cmd = cmd.replacen("reference.py", script.to_str().unwrap(), 1);
            let peers = repo().join(".peers/python");
            if peers.is_dir() {
                shell.env("PYTHONPATH", peers);
            }
        } else {
            assert!(cmd.starts_with("uuv-lab "), "{cmd}");
        }
        let out = shell.args(["-c", &cmd]).current_dir(repo()).env("PATH", &path).output().unwrap();
        assert!(out.status.success(), "{cmd}: {}", String::from_utf8_lossy(&out.stderr));
        let got: Vec<String> =
            String::from_utf8(out.stdout).unwrap().lines().map(String::from).collect();
        assert_eq!(got.len(), want.len(), "{cmd}: {got:?}");
        for (g, w) in got.iter().zip(want) {
            let (g, w): (serde_json::Value, serde_json::Value) =
                (serde_json::from_str(g).unwrap(), serde_json::from_str(w).unwrap());
            assert_json_close(&g, &w, TOL, &cmd);
        }
        ran += 1;
    }
    assert!(ran >= 3, "ran {ran} of the {} example commands", steps.len());
}
