//! `uuv-lab eval --shard I/N`, `uuv-lab dataset --shard I/N` and `uuv-lab merge` as a user runs
//! them: N shards merged equal the single-process run bit for bit apart from wall-clock
//! fields (N = 1, 3, 7), and missing, duplicated or mismatched shards fail with one error line
//! naming the shard.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use uuv_lab::eval;

const BIN: &str = env!("CARGO_BIN_EXE_uuv-lab");

fn repo() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn run_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(BIN);
    c.args(args).env("RUST_LOG", "warn").current_dir(repo());
    for v in [
        "SLURM_ARRAY_TASK_ID",
        "SLURM_ARRAY_TASK_MIN",
        "SLURM_ARRAY_TASK_COUNT",
        "JOB_COMPLETION_INDEX",
        "UUV_SHARD_COUNT",
    ] {
        c.env_remove(v);
    }
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("spawn uuv-lab")
}

fn run(args: &[&str]) -> Output {
    run_env(args, &[])
}

fn ok(out: Output) -> String {
    assert!(
        out.status.success(),
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

/// Asserts a clean failure (non-zero exit, no panic) and returns stderr.
fn fails(out: Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "expected failure, stderr: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    err
}

fn dir(name: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("shard_merge_{name}"));
    let _ = std::fs::remove_dir_all(&p);
    p
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The evaluation of the eval tests: 3 obstacle counts x 3 maps, the cheap gap follower
/// (which fails on some maps, so `failures.png` is drawn from the shards' tracks).
const EVAL: [&str; 7] = ["eval", "--obstacles", "30,50,80", "--maps", "3", "--policy", "gap"];

fn eval_shards(base: &Path, extra: &[&str], n: usize) -> Vec<PathBuf> {
    (0..n)
        .map(|i| {
            let d = base.join(format!("shard{i}"));
            let spec = format!("{i}/{n}");
            let mut a: Vec<&str> = EVAL.to_vec();
            a.extend_from_slice(extra);
            a.extend_from_slice(&["--threads", "1", "--shard", &spec, "--out", s(&d)]);
            let stdout = ok(run(&a));
            assert!(stdout.contains(&format!("shard {i}/{n}")), "{stdout}");
            d
        })
        .collect()
}

fn merge(inputs: &[PathBuf], out: &Path, compare_to: Option<&Path>) -> Output {
    let mut a: Vec<&str> = vec!["merge", "--out", s(out), "--inputs"];
    a.extend(inputs.iter().map(|p| s(p)));
    if let Some(c) = compare_to {
        a.extend_from_slice(&["--compare-to", s(c)]);
    }
    run(&a)
}

/// `results.json` as JSON with the wall-clock fields blanked (independently of the library's
/// `without_wall_clock`).
fn eval_json_without_wall_clock(d: &Path) -> serde_json::Value {
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("results.json")).unwrap()).unwrap();
    v["wall_s"] = 0.into();
    v["threads"] = 0.into();
    for m in v["missions"].as_array_mut().unwrap() {
        m["mean_decision_ns"] = 0.into();
        m["max_decision_ns"] = 0.into();
        if let Some(o) = m.as_object_mut() {
            o.remove("decision_ns_p50_p99");
        }
    }
    for g in v["groups"].as_array_mut().unwrap() {
        g["mean_decision_ms"] = 0.into();
        g["max_decision_ms"] = 0.into();
    }
    v
}

#[test]
fn eval_shards_merge_into_the_single_run_for_1_3_and_7_shards() {
    let base = dir("eval");
    let single = base.join("single");
    ok(run(&[&EVAL[..], &["--threads", "2", "--out", s(&single)]].concat()));
    let single_json = eval_json_without_wall_clock(&single);
    assert_eq!(single_json["missions"].as_array().unwrap().len(), 9);
    assert!(single.join("failures.png").is_file(), "the gap follower should fail somewhere");
    for n in [1, 3, 7] {
        let shards = eval_shards(&base.join(format!("n{n}")), &[], n);
        let partial: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(shards[0].join("results.json")).unwrap())
                .unwrap();
        assert_eq!(partial["shard"]["shard"]["count"], n);
        assert_eq!(partial["missions"].as_array().unwrap().len(), 9_usize.div_ceil(n));
        let merged = base.join(format!("merged{n}"));
        let stdout = ok(merge(&shards, &merged, Some(&single)));
        assert!(stdout.contains("equals"), "{stdout}");
        // Independently of --compare-to: the same numbers, bit for bit (serde_json keeps the
        // shortest round-trip form of every f64), the same figures byte for byte.
        assert_eq!(eval_json_without_wall_clock(&merged), single_json, "N = {n}");
        let merged_json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(merged.join("results.json")).unwrap())
                .unwrap();
        assert!(merged_json.get("shard").is_none(), "a merged report is a whole run");
        for png in ["results.png", "failures.png"] {
            assert_eq!(
                std::fs::read(merged.join(png)).unwrap(),
                std::fs::read(single.join(png)).unwrap(),
                "{png}, N = {n}"
            );
        }
        assert!(!merged.join("tracks.png").exists());
        // results.md is the report of results.json, as for a single run.
        let report = eval::load_report(&merged).unwrap();
        assert_eq!(
            std::fs::read_to_string(merged.join("results.md")).unwrap(),
            eval::markdown_report(&report)
        );
        // Shards given in another order merge the same.
        let mut reversed = shards.clone();
        reversed.reverse();
        ok(merge(&reversed, &base.join(format!("merged{n}r")), Some(&single)));
    }
}

#[test]
fn scenario_folder_shards_keep_every_track() {
    let base = dir("scenarios");
    let args = ["eval", "--scenarios", "scenarios", "--policy", "straight", "--threads", "1"];
    let single = base.join("single");
    ok(run(&[&args[..], &["--out", s(&single)]].concat()));
    let shards: Vec<PathBuf> = (0..2)
        .map(|i| {
            let d = base.join(format!("s{i}"));
            ok(run(&[&args[..], &["--shard", &format!("{i}/2"), "--out", s(&d)]].concat()));
            d
        })
        .collect();
    let merged = base.join("merged");
    ok(merge(&shards, &merged, Some(&single)));
    assert_eq!(
        std::fs::read(merged.join("tracks.png")).unwrap(),
        std::fs::read(single.join("tracks.png")).unwrap()
    );
}

#[test]
fn shard_auto_reads_slurm_and_kubernetes_variables() {
    let base = dir("auto");
    let explicit = eval_shards(&base.join("explicit"), &[], 3);
    let k8s = base.join("k8s");
    ok(run_env(
        &[&EVAL[..], &["--threads", "1", "--shard", "auto", "--out", s(&k8s)]].concat(),
        &[("JOB_COMPLETION_INDEX", "1"), ("UUV_SHARD_COUNT", "3")],
    ));
    let slurm = base.join("slurm");
    ok(run_env(
        &[&EVAL[..], &["--threads", "1", "--shard", "auto", "--out", s(&slurm)]].concat(),
        &[
            ("SLURM_ARRAY_TASK_ID", "6"),
            ("SLURM_ARRAY_TASK_MIN", "5"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ],
    ));
    for d in [&k8s, &slurm] {
        assert_eq!(eval_json_without_wall_clock(d), eval_json_without_wall_clock(&explicit[1]));
    }
    let err = fails(run(&[&EVAL[..], &["--shard", "auto", "--out", s(&base.join("x"))]].concat()));
    assert!(err.contains("SLURM_ARRAY_TASK_ID") && err.contains("JOB_COMPLETION_INDEX"), "{err}");
    let err = fails(run_env(
        &[&EVAL[..], &["--shard", "auto", "--out", s(&base.join("x"))]].concat(),
        &[("JOB_COMPLETION_INDEX", "0")],
    ));
    assert!(err.contains("UUV_SHARD_COUNT"), "{err}");
    for (spec, needle) in [("3/3", "below the count 3"), ("1/0", "at least 1"), ("x", "I/N")] {
        let err =
            fails(run(&[&EVAL[..], &["--shard", spec, "--out", s(&base.join("x"))]].concat()));
        assert!(err.contains(&format!("--shard `{spec}`")) && err.contains(needle), "{err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
}

#[test]
fn missing_duplicated_and_mismatched_eval_shards_are_refused_by_name() {
    let base = dir("eval_errors");
    let shards = eval_shards(&base.join("run"), &[], 3);
    let out = base.join("merged");
    let err = fails(merge(&shards[..2], &out, None));
    assert!(err.contains("2/3") && err.contains("missing"), "{err}");
    let dup = [shards[0].clone(), shards[1].clone(), shards[1].clone(), shards[2].clone()];
    let err = fails(merge(&dup, &out, None));
    assert!(err.contains("1/3 is given twice") && err.contains(s(&shards[1])), "{err}");
    // Other seeds (--first-map 1) and another policy: named field, named shard folder.
    let other_seeds = eval_shards(&base.join("seeds"), &["--first-map", "1"], 3);
    let mixed = [shards[0].clone(), other_seeds[1].clone(), shards[2].clone()];
    let err = fails(merge(&mixed, &out, None));
    assert!(err.contains(s(&other_seeds[1])) && err.contains("`source`"), "{err}");
    let straight = base.join("straight");
    ok(run(&[
        "eval",
        "--obstacles",
        "30,50,80",
        "--maps",
        "3",
        "--policy",
        "straight",
        "--threads",
        "1",
        "--shard",
        "2/3",
        "--out",
        s(&straight),
    ]));
    let err = fails(merge(&[shards[0].clone(), shards[1].clone(), straight.clone()], &out, None));
    assert!(err.contains(s(&straight)) && err.contains("`policy`"), "{err}");
    // Another build: the code version differs.
    let rebuilt = base.join("rebuilt");
    std::fs::create_dir_all(&rebuilt).unwrap();
    let text = std::fs::read_to_string(shards[2].join("results.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["shard"]["fingerprint"]["code_version"] = "uuv-lab 0.0.0 (exe 0)".into();
    std::fs::write(rebuilt.join("results.json"), v.to_string()).unwrap();
    let err = fails(merge(&[shards[0].clone(), shards[1].clone(), rebuilt.clone()], &out, None));
    assert!(err.contains(s(&rebuilt)) && err.contains("`code_version`"), "{err}");
    // Shards of a different count, and a whole run given as a shard.
    let four = eval_shards(&base.join("four"), &[], 4);
    let err = fails(merge(&[shards[0].clone(), four[1].clone(), shards[2].clone()], &out, None));
    assert!(err.contains(s(&four[1])) && err.contains("in 4 shards"), "{err}");
    let single = base.join("single");
    ok(run(&[&EVAL[..], &["--out", s(&single)]].concat()));
    let err = fails(merge(std::slice::from_ref(&single), &out, None));
    assert!(err.contains(s(&single)) && err.contains("not a shard"), "{err}");
    // --compare-to names a difference.
    ok(merge(&shards, &out, None));
    let err = fails(merge(&shards, &base.join("m2"), Some(&base.join("nothing"))));
    assert!(err.contains("nothing"), "{err}");
    let err = fails(run(&["merge", "--out", s(&out), "--inputs", s(&base.join("nothing"))]));
    assert!(err.contains("holds neither"), "{err}");
}

const DATA_SAMPLES: usize = 500;

fn dataset_args<'a>(out: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec!["dataset", "--samples", "500", "--shard-samples", "200", "--quiet"];
    a.extend_from_slice(extra);
    a.extend_from_slice(&["--out", s(out)]);
    a
}

/// Shards of `n` with the slack that can never fall short (each shard runs to the round's
/// whole count), so the test does not rest on episode lengths.
fn dataset_shards(base: &Path, n: usize, extra: &[&str]) -> Vec<PathBuf> {
    let slack = (DATA_SAMPLES - DATA_SAMPLES.div_ceil(n)).to_string();
    (0..n)
        .map(|i| {
            let d = base.join(format!("shard{i}"));
            let spec = format!("{i}/{n}");
            let mut a: Vec<&str> = vec!["--shard", &spec, "--shard-slack", &slack];
            a.extend_from_slice(extra);
            ok(run(&dataset_args(&d, &a)));
            d
        })
        .collect()
}

#[test]
fn dataset_shards_merge_into_the_single_run_for_1_3_and_7_shards() {
    let base = dir("data");
    let single = base.join("single");
    ok(run(&dataset_args(&single, &[])));
    let m = uuv_lab::dataset::Manifest::load(&single).unwrap();
    assert_eq!(m.samples, DATA_SAMPLES);
    assert_eq!(m.shards.iter().map(|s| s.samples).collect::<Vec<_>>(), vec![200, 200, 100]);
    let want = uuv_lab::dataset::load_dataset(&single).unwrap();
    for n in [1, 3, 7] {
        let shards = dataset_shards(&base.join(format!("n{n}")), n, &[]);
        let merged = base.join(format!("merged{n}"));
        let stdout = ok(merge(&shards, &merged, Some(&single)));
        assert!(stdout.contains("equals"), "{stdout}");
        // Independently of --compare-to: every tensor bit for bit, the same manifest.
        let got = uuv_lab::dataset::load_dataset(&merged).unwrap();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&got.grid), bits(&want.grid), "N = {n}");
        assert_eq!(bits(&got.side), bits(&want.side));
        assert_eq!(bits(&got.label), bits(&want.label));
        assert_eq!(
            (&got.map_seed, &got.cycle, &got.round),
            (&want.map_seed, &want.cycle, &want.round)
        );
        let mut mm = uuv_lab::dataset::Manifest::load(&merged).unwrap();
        let mut ms = m.clone();
        mm.rounds[0].wall_s = 0.0;
        ms.rounds[0].wall_s = 0.0;
        assert_eq!(mm, ms, "N = {n}");
    }
}

#[test]
fn missing_duplicated_and_mismatched_dataset_shards_are_refused_by_name() {
    let base = dir("data_errors");
    let shards = dataset_shards(&base.join("run"), 3, &[]);
    let out = base.join("merged");
    let err = fails(merge(&shards[1..], &out, None));
    assert!(err.contains("0/3") && err.contains("missing"), "{err}");
    let dup = [shards[0].clone(), shards[0].clone(), shards[1].clone(), shards[2].clone()];
    let err = fails(merge(&dup, &out, None));
    assert!(err.contains("0/3 is given twice"), "{err}");
    let other = dataset_shards(&base.join("seed1"), 3, &["--seed", "1"]);
    let err = fails(merge(&[shards[0].clone(), shards[1].clone(), other[2].clone()], &out, None));
    assert!(err.contains(s(&other[2])) && err.contains("`config`"), "{err}");
    // A round-1 shard set needs the dataset of round 0 as --out.
    let r1 = base.join("r1");
    ok(run(&dataset_args(&r1, &["--shard", "0/1", "--round", "1"])));
    let err = fails(merge(std::slice::from_ref(&r1), &base.join("fresh"), None));
    assert!(err.contains("round 1") && err.contains("rounds 0..1"), "{err}");
    ok(merge(&shards, &out, None));
    let stdout = ok(merge(&[r1], &out, None));
    assert!(stdout.contains("round 1"), "{stdout}");
    assert_eq!(uuv_lab::dataset::Manifest::load(&out).unwrap().rounds.len(), 2);
    // A shard writes into a new folder only; one round per call.
    let err = fails(run(&dataset_args(&shards[0], &["--shard", "0/3"])));
    assert!(err.contains("new folder"), "{err}");
    let err = fails(run(&dataset_args(&base.join("y"), &["--shard", "0/3", "--rounds", "2"])));
    assert!(err.contains("--rounds 1"), "{err}");
}

#[test]
fn a_sweep_runs_its_points_as_tasks_and_gathers_one_table_and_figure() {
    let base = dir("sweep");
    let file = base.join("s.toml");
    std::fs::create_dir_all(&base).unwrap();
    std::fs::write(
        &file,
        format!(
            "name = \"t\"\nout = \"{}\"\n[eval]\nobstacles = [30, 80]\nmaps = 2\nthreads = 1\n\
             [grid]\npolicy = [\"gap\", \"straight\"]\nfirst_map = [0, 2]\n",
            base.join("out").display()
        ),
    )
    .unwrap();
    let list = ok(run(&["sweep", "--config", s(&file), "--list"]));
    assert!(list.contains("4 points") && list.contains("policy=straight first_map=2"), "{list}");
    // Task 3 through the Kubernetes variables, the rest by index, as array tasks would.
    ok(run_env(
        &["sweep", "--config", s(&file), "--task", "auto"],
        &[("JOB_COMPLETION_INDEX", "3"), ("UUV_SHARD_COUNT", "4")],
    ));
    let err = fails(run(&["sweep", "--config", s(&file), "--gather"]));
    assert!(err.contains("point 0") && err.contains("no result"), "{err}");
    for i in ["0", "1", "2"] {
        ok(run(&["sweep", "--config", s(&file), "--task", i]));
    }
    let stdout = ok(run(&["sweep", "--config", s(&file), "--gather"]));
    assert!(stdout.contains("| 3: policy=straight first_map=2 |"), "{stdout}");
    let md = std::fs::read_to_string(base.join("out/sweep.md")).unwrap();
    assert_eq!(md.matches("\n| ").count(), 5, "header + 4 points: {md}");
    assert!(base.join("out/sweep.png").is_file());
    // Point 3 is the evaluation `eval --policy straight --first-map 2` would write.
    let single = base.join("single");
    ok(run(&[
        "eval",
        "--obstacles",
        "30,80",
        "--maps",
        "2",
        "--first-map",
        "2",
        "--policy",
        "straight",
        "--out",
        s(&single),
    ]));
    assert_eq!(
        eval_json_without_wall_clock(&base.join("out/point-3")),
        eval_json_without_wall_clock(&single)
    );
    let err = fails(run(&["sweep", "--config", s(&file), "--task", "4"]));
    assert!(err.contains("outside the grid of 4 points"), "{err}");
    let err = fails(run_env(
        &["sweep", "--config", s(&file), "--task", "auto"],
        &[("SLURM_ARRAY_TASK_ID", "0"), ("SLURM_ARRAY_TASK_COUNT", "3")],
    ));
    assert!(err.contains("3 tasks") && err.contains("4 points"), "{err}");
}
