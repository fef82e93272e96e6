//! Placeholder: the dynamics benchmark is being written.
fn main() {}
