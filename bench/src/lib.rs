//! Benchmarks live in `benches/`; this library holds what they share: the measured FMA peak
//! of the machine ([`peak`]).

pub mod peak;
