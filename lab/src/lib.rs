//! The offline lab: in-process missions, the expert, datasets, training, evaluation, figures
//! and the inspection commands of `uuv-lab`.
pub mod eval;
pub mod figures;
pub mod train;
