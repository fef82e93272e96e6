//! `uuv-lab kernels` and `UUV_CNN_KERNELS` as a user meets them: the supported families are
//! listed, a forced family is named with its reason, a bad value is one error line and a
//! non-zero exit for every command, and `uuv-lab infer --help` names the family.

use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_uuv-lab");

fn run(env: Option<&str>, args: &[&str]) -> Output {
    let mut c = Command::new(BIN);
    c.args(args).current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/..")).env("RUST_LOG", "warn");
    match env {
        Some(v) => c.env("UUV_CNN_KERNELS", v),
        None => c.env_remove("UUV_CNN_KERNELS"),
    };
    c.output().expect("spawn uuv-lab")
}

fn stdout(o: &Output) -> String {
    assert!(o.status.success(), "stderr: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn supported_families_start_with_portable_and_each_can_be_forced() {
    let list = stdout(&run(None, &["kernels", "--supported"]));
    let families: Vec<&str> = list.lines().collect();
    assert_eq!(families[0], "portable", "{list}");
    assert!(families.iter().all(|f| ["portable", "avx2", "avx512"].contains(f)), "{list}");
    for f in &families {
        let out = stdout(&run(Some(f), &["kernels"]));
        assert!(
            out.contains(&format!("this process runs: {f} (forced by UUV_CNN_KERNELS={f}")),
            "{out}"
        );
    }
    let auto = stdout(&run(None, &["kernels"]));
    let best = families.last().unwrap();
    assert!(auto.contains(&format!("this process runs: {best} (the fastest")), "{auto}");
    assert!(stdout(&run(Some("auto"), &["kernels"])).contains("(the fastest"));
}

#[test]
fn a_bad_kernel_family_is_one_error_line_for_every_command() {
    let png = concat!(env!("CARGO_TARGET_TMPDIR"), "/kernels_cli.png");
    let scenario = ["scenario", "--scenario", "scenarios/static-1.toml", "--png", png];
    for args in [&["kernels"][..], &["infer"], &scenario] {
        let o = run(Some("sse9"), args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        let lines: Vec<&str> = err.lines().collect();
        assert_eq!(lines.len(), 1, "{err}");
        assert!(
            lines[0].starts_with("error: CNN kernel family: UUV_CNN_KERNELS=\"sse9\""),
            "{err}"
        );
    }
    assert!(!std::path::Path::new(png).exists(), "the command ran despite the bad value");
}

#[test]
fn infer_help_names_the_family_and_why() {
    let help = stdout(&run(Some("portable"), &["infer", "--help"]));
    assert!(
        help.contains(
            "CNN convolution kernels on this machine: portable (forced by UUV_CNN_KERNELS"
        ),
        "{help}"
    );
}
