//! The offline lab: in-process missions, the expert, datasets, training, evaluation, figures,
//! sharding and merging of partial results, and the inspection commands of `uuv-lab`.
pub mod dataset;
pub mod drl;
pub mod eval;
pub mod expert;
pub mod figures;
pub mod foresight;
pub mod infer_input;
pub mod mission;
pub mod ranking;
pub mod seeds;
pub mod shard;
pub mod suite;
pub mod sweep;
pub mod train;
