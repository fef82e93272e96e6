//! The tracker's output: the fixed-size [`ObstacleTracks`] of [`TrackEstimate`]s, defined in
//! `shared-types` (`shared_types::tracks`) because it is also the `uuv/obstacle_tracks` IPC
//! message of `uuv-tracker`.

pub use shared_types::tracks::{MAX_TRACKS, ObstacleTracks, TrackEstimate, TrackStatus};
