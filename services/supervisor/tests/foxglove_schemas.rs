//! The vendored Foxglove schemas (`deploy/foxglove/schemas/`) are those of the installed
//! `@foxglove/schemas` package (`scripts/install-peers.sh`; skipped with a message without it).

use std::path::PathBuf;
use std::process::Command;

use uuv_supervisor::channels::CHANNELS;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

#[test]
fn install_peers_schemas_match_the_vendored_files() {
    let modules = root().join(".peers/node/node_modules");
    if !modules.join("@foxglove/schemas/package.json").is_file() {
        let why = "@foxglove/schemas is not installed: run scripts/install-peers.sh";
        // CI (.ci/run) installs it and sets this: a missing peer there is a failure.
        assert!(std::env::var_os("UUV_REQUIRE_NODE_PEERS").is_none(), "{why}");
        eprintln!("SKIPPED: {why}");
        return;
    }
    let script = "const s = require('@foxglove/schemas/jsonschema'); \
                  const v = require('@foxglove/schemas/package.json').version; \
                  process.stdout.write(JSON.stringify({version: v, schemas: s}));";
    let out = Command::new("node")
        .args(["-e", script])
        .env("NODE_PATH", &modules)
        .output()
        .expect("node");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(v["version"], "2.1.0", "the vendored files are of 2.1.0");
    let mut checked = 0;
    for c in CHANNELS.iter().filter(|c| c.is_foxglove()) {
        let name = c.schema_name.trim_start_matches("foxglove.");
        let ours: serde_json::Value = serde_json::from_slice(&c.schema_bytes()).expect("ours");
        assert_eq!(
            ours, v["schemas"][name],
            "{}: vendored schema differs from the package",
            c.schema_name
        );
        checked += 1;
    }
    assert!(checked >= 5);
}
