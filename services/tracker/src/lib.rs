//! Obstacle-state estimation from forward-looking-sonar scans: which obstacles are there,
//! where, and how fast they move, with uncertainty (`docs/tracker.md`).
//!
//! - [`segment`]: one scan's returns to world points, clusters of neighbouring beams, one
//!   measurement per cluster (length-weighted centroid of the visible surface) with its
//!   covariance and whether it is cut off (truncated).
//! - [`filter`]: the constant-velocity Kalman filter of one track (`[x, y, vx, vy]`, f64,
//!   nalgebra fixed-size matrices).
//! - [`tracker`]: gating, assignment, M-of-N confirmation, deletion, coasting.
//! - [`output`]: the fixed-size, `Copy`, `#[repr(C)]` [`ObstacleTracks`] (at most [`MAX_TRACKS`]).
//! - [`config`]: [`TrackerConfig`], TOML with unknown keys rejected, validated.
//!
//! The tracker is deterministic (no randomness, fixed iteration orders) and its per-scan
//! [`Tracker::update`] allocates nothing: every buffer is a fixed array sized at
//! construction. A library only: it knows no IPC.
//!
//! ```
//! use shared_types::{BEAM_COUNT, MAX_RANGE_M, Pose};
//! use uuv_tracker::{Tracker, TrackerConfig};
//! let mut tracker = Tracker::new(TrackerConfig::default()).unwrap();
//! let pose = Pose { x_m: 100.0, y_m: 400.0, psi_rad: 0.0 };
//! let mut ranges = [MAX_RANGE_M; BEAM_COUNT];
//! ranges[36..44].fill(50.0); // an object dead ahead at 50 m
//! for k in 0..4 {
//!     tracker.update(k as f64, pose, &ranges).unwrap();
//! }
//! let set = tracker.tracks();
//! assert_eq!(set.confirmed().count(), 1);
//! assert!(set.tracks()[0].speed_mps() < 0.1);
//! assert!(tracker.update(2.0, pose, &ranges).is_err(), "time must increase");
//! ```
#![warn(missing_docs)]

pub mod config;
pub mod filter;
pub mod output;
pub mod segment;
pub mod tracker;

pub use config::{ConfigError, TrackerConfig};
pub use output::{MAX_TRACKS, ObstacleTracks, TrackEstimate, TrackStatus};
pub use segment::{BeamKind, Cluster, Segmentation};
pub use tracker::{ScanReport, Tracker, UpdateError};
