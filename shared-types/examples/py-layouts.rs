//! Writes `python/uuv_bus/layouts.py`, the `ctypes` twins of the bus messages, from the Rust
//! types (`shared_types::py_layouts`). Run after changing a message:
//!
//!     cargo run -p shared-types --example py-layouts
//!
//! `cargo test -p shared-types` fails while the committed file is out of date.

use std::path::Path;
use std::process::ExitCode;

use shared_types::py_layouts::{LAYOUTS_PY, python_module};

fn main() -> ExitCode {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(LAYOUTS_PY);
    let text = match python_module() {
        Ok(t) => t,
        Err(e) => {
            eprintln!("error: cannot express a message as a ctypes.Structure: {e}");
            return ExitCode::FAILURE;
        }
    };
    if let Err(e) = std::fs::write(&path, text) {
        eprintln!("error: cannot write {}: {e}", path.display());
        return ExitCode::FAILURE;
    }
    println!("wrote {}", path.display());
    ExitCode::SUCCESS
}
