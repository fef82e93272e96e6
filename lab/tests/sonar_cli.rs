//! `uuv-lab sonar` and `uuv-lab scenario` as a user runs them: good cases print or write what
//! they promise; bad input gives one `error:` line naming the file and field, a non-zero
//! exit, and no panic.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_uuv-lab");

fn repo() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn run(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .current_dir(repo())
        .env("RUST_LOG", "warn")
        .output()
        .expect("spawn uuv-lab")
}

fn tmp(name: &str, text: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("sonar_cli_{name}"));
    std::fs::write(&p, text).unwrap();
    p
}

/// Asserts a clean failure and returns the error line.
fn fails(out: &Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "expected failure, stderr: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one error line expected: {err}");
    assert!(lines[0].starts_with("error: "), "{err}");
    lines[0].to_string()
}

fn ranges(out: &Output) -> Vec<f64> {
    assert!(out.status.success(), "stderr: {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    v["ranges_m"].as_array().expect("ranges_m").iter().map(|x| x.as_f64().unwrap()).collect()
}

const BASE: &str = r#"
name = "cli"
[start]
x_m = 100.0
y_m = 400.0
[target]
x_m = 1100.0
y_m = 400.0
"#;

#[test]
fn sonar_prints_80_ranges_with_the_expected_wall_distance() {
    // static-1's first block has its south face at x = 225: 25 m ahead of x = 200.
    let r =
        ranges(&run(&["sonar", "--scenario", "scenarios/static-1.toml", "--pose", "200,400,0"]));
    assert_eq!(r.len(), 80);
    assert!(r.iter().all(|x| (0.0..=120.0).contains(x)));
    let want = 25.0 / 0.75f64.to_radians().cos();
    assert!((r[39] - want).abs() < 1e-4 && (r[40] - want).abs() < 1e-4, "{} {}", r[39], r[40]);
    assert_eq!(r[0], 120.0);
}

#[test]
fn sonar_places_moving_obstacles_at_the_given_time() {
    let file = tmp(
        "moving.toml",
        &format!(
            "{BASE}[[obstacles]]\nshape = \"rectangle\"\ncenter = [610.0, 400.0]\n\
             size = [20.0, 100.0]\nvelocity = [-2.0, 0.0]\n"
        ),
    );
    let f = file.to_str().unwrap();
    let at0 = ranges(&run(&["sonar", "--scenario", f, "--pose", "500,400,0"]));
    let at10 = ranges(&run(&["sonar", "--scenario", f, "--pose", "500,400,0", "--time", "10"]));
    let c = 0.75f64.to_radians().cos();
    assert!((at0[40] - 100.0 / c).abs() < 1e-4, "{}", at0[40]);
    assert!((at10[40] - 80.0 / c).abs() < 1e-4, "{}", at10[40]);
    // Negative coordinates and headings parse.
    let r = ranges(&run(&["sonar", "--scenario", f, "--pose", "500,400,-90"]));
    assert!(r.iter().all(|&x| x == 120.0));
}

#[test]
fn scenario_writes_a_png() {
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("sonar_cli_dynamic.png");
    let _ = std::fs::remove_file(&out);
    let o = run(&[
        "scenario",
        "--scenario",
        "scenarios/dynamic.toml",
        "--png",
        out.to_str().unwrap(),
        "--time",
        "30",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&out).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert!(bytes.len() > 10_000);
    assert!(String::from_utf8_lossy(&o.stdout).contains("60 obstacles (30 moving)"));
}

#[test]
fn bad_input_gives_one_clear_line() {
    let pose = ["--pose", "200,400,0"];
    let sonar = |file: &str| {
        let mut a = vec!["sonar", "--scenario", file];
        a.extend(pose);
        run(&a)
    };
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        ("syntax.toml", format!("{BASE}[[obstacles]\n"), vec!["syntax.toml:"]),
        ("unknown.toml", format!("{BASE}colour = \"red\"\n"), vec!["unknown.toml:", "colour"]),
        (
            "nan.toml",
            BASE.replace("y_m = 400.0\n[target]", "y_m = nan\n[target]"),
            vec!["nan.toml", "start.y_m", "finite"],
        ),
        (
            "outside.toml",
            format!(
                "{BASE}[[obstacles]]\nshape = \"rectangle\"\ncenter = [5000.0, 400.0]\nsize = [10.0, 10.0]\n"
            ),
            vec!["outside.toml", "obstacles[0]", "wholly outside the map"],
        ),
        (
            "start_inside.toml",
            format!(
                "{BASE}[[obstacles]]\nshape = \"rectangle\"\ncenter = [100.0, 400.0]\nsize = [30.0, 30.0]\n"
            ),
            vec!["start_inside.toml", "start", "obstacles[0]"],
        ),
        (
            "bowtie.toml",
            format!(
                "{BASE}[[obstacles]]\nshape = \"polygon\"\nvertices = [[500.0, 300.0], [520.0, 320.0], [520.0, 300.0], [500.0, 320.0]]\n"
            ),
            vec!["bowtie.toml", "obstacles[0].vertices", "not simple"],
        ),
    ];
    for (name, text, needles) in cases {
        let f = tmp(name, &text);
        let line = fails(&sonar(f.to_str().unwrap()));
        for n in needles {
            assert!(line.contains(n), "{name}: {line:?} lacks {n:?}");
        }
        // The scenario command reports the same problem.
        let png = Path::new(env!("CARGO_TARGET_TMPDIR")).join("never.png");
        let line = fails(&run(&[
            "scenario",
            "--scenario",
            f.to_str().unwrap(),
            "--png",
            png.to_str().unwrap(),
        ]));
        assert!(line.contains(name), "{line}");
    }
    let line = fails(&sonar("scenarios/missing.toml"));
    assert!(line.contains("scenarios/missing.toml") && line.contains("cannot read"), "{line}");
    for bad in ["1,2", "1,2,x", "1,nan,2", "1,2,3,4", ""] {
        let line = fails(&run(&["sonar", "--scenario", "scenarios/static-1.toml", "--pose", bad]));
        assert!(line.contains("--pose"), "{line}");
    }
    let line = fails(&run(&[
        "sonar",
        "--scenario",
        "scenarios/static-1.toml",
        "--pose",
        "1,2,3",
        "--time",
        "NaN",
    ]));
    assert!(line.contains("--time"), "{line}");
    // Start clear for a point but not for a 6 m hull: only --hull-radius catches it.
    let f = tmp(
        "hull.toml",
        &format!(
            "{BASE}[[obstacles]]\nshape = \"rectangle\"\ncenter = [110.0, 400.0]\nsize = [10.0, 10.0]\n"
        ),
    );
    let png = Path::new(env!("CARGO_TARGET_TMPDIR")).join("hull.png");
    let (f, p) = (f.to_str().unwrap(), png.to_str().unwrap());
    assert!(run(&["scenario", "--scenario", f, "--png", p]).status.success());
    let line = fails(&run(&["scenario", "--scenario", f, "--png", p, "--hull-radius", "6"]));
    assert!(line.contains("hull.toml") && line.contains("start"), "{line}");
    let line = fails(&run(&[
        "scenario",
        "--scenario",
        "scenarios/static-1.toml",
        "--png",
        "/nonexistent-dir/x.png",
    ]));
    assert!(line.contains("/nonexistent-dir"), "{line}");
}
