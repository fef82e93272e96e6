//! Placeholder: the sonar benchmark is being written.
fn main() {}
