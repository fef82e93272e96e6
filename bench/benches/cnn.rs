//! Placeholder: the cnn benchmark is being written.
fn main() {}
