//! One module per subcommand: argument parsing and wiring to the library, nothing else.

pub mod common;
pub mod compare;
pub mod dataset;
pub mod drl;
pub mod dynamics;
pub mod eval;
pub mod infer;
pub mod kernels;
pub mod merge;
pub mod mission;
pub mod plot;
pub mod plot_soak;
pub mod scenario;
pub mod sonar;
pub mod suite;
pub mod sweep;
pub mod train;
