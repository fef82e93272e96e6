//! `uuv-lab rank-suites` on the committed suite reports: the default models are the suite's
//! choice. Fails when a model, a suite report or `results/suite/ranking.md` changes without
//! the others (docs/evaluation.md, "Which model is the default").

use std::path::PathBuf;
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_uuv-lab");

fn repo() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn run(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .env("RUST_LOG", "warn")
        .current_dir(repo())
        .output()
        .expect("spawn uuv-lab")
}

#[test]
fn the_committed_defaults_are_the_best_suites_models() {
    let out = run(&["rank-suites", "--check"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("ok: models/default.safetensors has the bytes of"), "{stdout}");
    assert!(stdout.contains("ok: models/drl.safetensors has the bytes of"), "{stdout}");
    assert!(stdout.contains("ok: results/suite/ranking.md is current"), "{stdout}");

    // The same ranking through the library: every committed suite is ranked on 15 groups,
    // and the default is a link (not a copy) to the best CNN's file.
    let r = uuv_lab::ranking::rank_dir(&repo().join("results/suite")).unwrap();
    assert!(r.scores.len() >= 6, "{r:?}");
    assert!(r.scores.iter().all(|s| s.groups == 15 && s.maps == 300), "{r:?}");
    let best = r.best("cnn").unwrap();
    let link = std::fs::read_link(repo().join(uuv_inference::DEFAULT_MODEL_PATH)).unwrap();
    assert_eq!(Some(link.as_os_str()), best.model.as_ref().and_then(|m| m.file_name()));
    // The static-trained model is kept under its own name with its own suite.
    let static_suite = r.scores.iter().find(|s| s.name == "static").unwrap();
    assert_eq!(
        static_suite.model.as_deref(),
        Some(std::path::Path::new("models/static.safetensors"))
    );
    assert!(static_suite.rank > 1);
}

#[test]
fn a_stale_table_or_a_bad_folder_fails_the_check() {
    let tmp = tempfile::tempdir().unwrap();
    let stale = tmp.path().join("ranking.md");
    std::fs::write(&stale, "# an old table\n").unwrap();
    let out = run(&["rank-suites", "--check", "--out", stale.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("is out of date"), "{stderr}");
    assert_eq!(
        std::fs::read_to_string(&stale).unwrap(),
        "# an old table\n",
        "--check writes nothing"
    );

    // Without --check the table is written, and is then current.
    let out = run(&["rank-suites", "--out", stale.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let committed = std::fs::read_to_string(repo().join("results/suite/ranking.md")).unwrap();
    assert_eq!(std::fs::read_to_string(&stale).unwrap(), committed);

    let out = run(&["rank-suites", "--dir", tmp.path().to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("no */suite.json found"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}
