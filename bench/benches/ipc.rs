//! Placeholder: the ipc benchmark is being written.
fn main() {}
