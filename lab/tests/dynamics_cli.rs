//! `uuv-lab dynamics` end to end: the binary integrates a thrust table exactly as the library
//! does, and rejects bad input with one error line naming file, line and column.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use uuv_dynamics::{State, Thrust, VehicleParams, integrate};

fn root() -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/..")).to_path_buf()
}

fn lab(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_uuv-lab"))
        .args(args)
        .current_dir(root())
        .env("RUST_LOG", "warn")
        .output()
        .expect("run uuv-lab")
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path.display().to_string()
}

fn parse_trace(text: &str) -> Vec<[f64; 7]> {
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t,x,y,psi,u,v,r"));
    lines
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|f| f.parse().unwrap()).collect();
            v.try_into().unwrap()
        })
        .collect()
}

#[test]
fn integrates_a_thrust_table_like_the_library() {
    let dir = tempfile::tempdir().unwrap();
    let input = write(
        dir.path(),
        "in.csv",
        "t,tau_u,tau_r\n0,915.6345,0\n10,915.6345,5720\n12.5,1e6,0\n20,0,0\n",
    );
    let out = dir.path().join("out.csv").display().to_string();
    let o = lab(&["dynamics", "--thrust", &input, "--out", &out, "--initial", "0,0,0,4.115,0,0"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = parse_trace(&std::fs::read_to_string(&out).unwrap());
    assert_eq!(rows.len(), 4);
    assert_eq!(rows[0], [0.0, 0.0, 0.0, 0.0, 4.115, 0.0, 0.0]);
    // 10 s straight at the cruise thrust: 41.15 m north
    assert!((rows[1][1] - 41.15).abs() < 1e-3, "{:?}", rows[1]);
    assert_eq!(rows[1][2], 0.0);
    // the library gives the same numbers (the default preset, its 0.01 s step)
    let p = VehicleParams::load(&root().join("config/vehicles/npsauv.toml")).unwrap();
    let mut s = State { u: 4.115, ..State::default() };
    s = integrate(&p, &s, Thrust { tau_u: 915.6345, tau_r: 0.0 }, 10.0);
    s = integrate(&p, &s, Thrust { tau_u: 915.6345, tau_r: 5720.0 }, 2.5);
    assert_eq!(
        [rows[2][1], rows[2][2], rows[2][3], rows[2][4], rows[2][5], rows[2][6]],
        [s.x, s.y, s.psi, s.u, s.v, s.r]
    );
    assert!(rows[2][3] > 0.3, "turned to starboard: psi {}", rows[2][3]);
    // thrust beyond the limit is clamped to 1400 N
    s = integrate(&p, &s, Thrust { tau_u: 1400.0, tau_r: 0.0 }, 7.5);
    assert_eq!(rows[3][4], s.u);
}

#[test]
fn starts_at_rest_and_dt_overrides_the_step() {
    let dir = tempfile::tempdir().unwrap();
    let input = write(dir.path(), "in.csv", "t,tau_u,tau_r\n1,1000,3000\n31,0,0\n");
    let a = dir.path().join("a.csv").display().to_string();
    let b = dir.path().join("b.csv").display().to_string();
    assert!(lab(&["dynamics", "--thrust", &input, "--out", &a]).status.success());
    let o = lab(&["dynamics", "--thrust", &input, "--out", &b, "--dt", "0.05"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ra = parse_trace(&std::fs::read_to_string(&a).unwrap());
    let rb = parse_trace(&std::fs::read_to_string(&b).unwrap());
    assert_eq!(ra[0], [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert_ne!(ra[1], rb[1]);
    for k in 1..7 {
        assert!((ra[1][k] - rb[1][k]).abs() < 1e-4 * (1.0 + ra[1][k].abs()), "col {k}");
    }
}

fn expect_error(input_text: Option<&str>, extra: &[&str], needles: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let input = match input_text {
        Some(text) => write(dir.path(), "bad.csv", text),
        None => dir.path().join("missing.csv").display().to_string(),
    };
    let out = dir.path().join("out.csv").display().to_string();
    let mut args = vec!["dynamics", "--thrust", input.as_str(), "--out", out.as_str()];
    args.extend_from_slice(extra);
    let o = lab(&args);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "expected failure for {input_text:?}");
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error")).collect();
    assert_eq!(errors.len(), 1, "one error line: {stderr}");
    for needle in needles {
        assert!(errors[0].contains(needle), "{needle:?} not in {:?}", errors[0]);
    }
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!Path::new(&out).exists(), "no output on error");
}

#[test]
fn bad_input_gives_one_clear_error_line() {
    expect_error(None, &[], &["missing.csv"]);
    expect_error(Some("time,tau_u,tau_r\n0,1,2\n"), &[], &["bad.csv:1", "header"]);
    expect_error(Some("t,tau_u,tau_r\n0,1,2\n1,2,x3\n"), &[], &["bad.csv:3", "tau_r", "x3"]);
    expect_error(Some("t,tau_u,tau_r\n0,NaN,2\n"), &[], &["bad.csv:2", "tau_u", "finite"]);
    expect_error(Some("t,tau_u,tau_r\n0,1,2\n1,1,2\n1,1,2\n"), &[], &["bad.csv:4", "`t`"]);
    expect_error(Some("t,tau_u,tau_r\n0,1\n"), &[], &["bad.csv:2", "3 columns"]);
    expect_error(Some("t,tau_u,tau_r\n"), &[], &["bad.csv", "no data rows"]);
    let ok = "t,tau_u,tau_r\n0,1,2\n";
    expect_error(Some(ok), &["--initial", "0,0,0,1,nan,0"], &["--initial", "`v`"]);
    expect_error(Some(ok), &["--initial", "0,0,0"], &["--initial", "six"]);
    expect_error(Some(ok), &["--dt", "0"], &["--dt", "integration_step_s"]);
    expect_error(Some(ok), &["--vehicle", "config/vehicles/nope.toml"], &["nope.toml"]);
}

#[test]
fn help_documents_the_formats() {
    let o = lab(&["dynamics", "--help"]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    for needle in
        ["t,tau_u,tau_r", "t,x,y,psi,u,v,r", "--vehicle", "--dt", "--initial", "npsauv.toml"]
    {
        assert!(text.contains(needle), "{needle} missing from --help");
    }
}
