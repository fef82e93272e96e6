//! The obstacle tracker's output message: a fixed-size [`ObstacleTracks`] of
//! [`TrackEstimate`]s (computed by `uuv_tracker`, published by `uuv-tracker`).
//!
//! Both are `#[repr(C)]` structs of plain numeric fields (`u32`, `u64`, `f64`, arrays of
//! them, and [`Pose`]), with no enum carrying data, no `bool` and no pointer. The status is a
//! `u32` code read through [`TrackEstimate::status_kind`], so a corrupt peer cannot produce an
//! invalid enum, and a corrupt `count` is clamped by [`ObstacleTracks::tracks`]. Sizes are
//! checked at compile time below.

use iceoryx2::prelude::ZeroCopySend;

use crate::Pose;

/// Largest number of tracks held (and reported) at once.
pub const MAX_TRACKS: usize = 32;

/// Life-cycle state of a track, carried as its `u32` code in [`TrackEstimate::status`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
#[non_exhaustive]
pub enum TrackStatus {
    /// Started from an unexplained cluster, not yet seen `confirm_hits` times.
    Tentative = 1,
    /// Confirmed and updated this scan, or missed while observable (fewer than
    /// `delete_misses` times in a row).
    Confirmed = 2,
    /// Confirmed, not updated this scan because it is outside the swath, beyond the range
    /// limit, occluded, or seen only as a truncated cluster: predicted only, for at most
    /// `max_coast_s` since its last update.
    Coasting = 3,
}

impl TrackStatus {
    /// Decodes the wire value; `None` for an unknown code.
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::Tentative),
            2 => Some(Self::Confirmed),
            3 => Some(Self::Coasting),
            _ => None,
        }
    }
}

/// One track's estimate at the scan time. World frame: x north, y east, metres, m/s.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("uuv::TrackEstimate")]
#[repr(C)]
pub struct TrackEstimate {
    /// Track id, unique over the tracker's run (1, 2, ...; 0 never names a track).
    pub id: u32,
    /// [`TrackStatus`] as its `u32` code.
    pub status: u32,
    /// North position of the track's point on the body, metres: the visible-surface centroid
    /// of its last whole view, or the visible end it follows while the body is cut by the
    /// swath edge, an occluder or the range limit (`docs/tracker.md`, section 4).
    pub x_m: f64,
    /// East position, metres.
    pub y_m: f64,
    /// North velocity, m/s.
    pub vx_mps: f64,
    /// East velocity, m/s.
    pub vy_mps: f64,
    /// Covariance of `[x, y, vx, vy]`, row-major, SI units squared.
    pub covariance: [[f64; 4]; 4],
    /// Time since the track started, seconds.
    pub age_s: f64,
    /// Time since its last measurement update, seconds (0 when updated this scan).
    pub time_since_update_s: f64,
    /// Scans in which a cluster was associated with it.
    pub hits: u32,
    /// Consecutive scans in which it was observable but missed.
    pub misses: u32,
    /// Extent of its last associated cluster (chord between the end returns), metres.
    pub extent_m: f64,
    /// Largest distance from the centroid to a point of its last cluster, metres.
    pub radius_m: f64,
}

impl TrackEstimate {
    /// The decoded status, if the code is known.
    pub fn status_kind(&self) -> Option<TrackStatus> {
        TrackStatus::from_code(self.status)
    }

    /// Whether the track is confirmed (updated, missed or coasting).
    pub fn is_confirmed(&self) -> bool {
        matches!(self.status_kind(), Some(TrackStatus::Confirmed | TrackStatus::Coasting))
    }

    /// Position `[x, y]`, metres.
    pub fn position(&self) -> [f64; 2] {
        [self.x_m, self.y_m]
    }

    /// Velocity `[vx, vy]`, m/s.
    pub fn velocity(&self) -> [f64; 2] {
        [self.vx_mps, self.vy_mps]
    }

    /// Speed, m/s.
    pub fn speed_mps(&self) -> f64 {
        self.vx_mps.hypot(self.vy_mps)
    }

    /// Standard deviations of `[x, y]`, metres.
    pub fn position_sigma_m(&self) -> [f64; 2] {
        [self.covariance[0][0].sqrt(), self.covariance[1][1].sqrt()]
    }

    /// Standard deviations of `[vx, vy]`, m/s.
    pub fn velocity_sigma_mps(&self) -> [f64; 2] {
        [self.covariance[2][2].sqrt(), self.covariance[3][3].sqrt()]
    }
}

/// All tracks after one scan: `tracks[..count]` sorted by id, the rest zeroed. The
/// tracker's output and the `uuv/obstacle_tracks` message of `uuv-tracker`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("uuv::ObstacleTracks")]
#[repr(C)]
pub struct ObstacleTracks {
    /// Decision cycle of the scan (set by the service that publishes it; the tracker
    /// library leaves it 0).
    pub cycle: u64,
    /// Number of scans accepted so far, this one included.
    pub scan: u64,
    /// Time of the scan, seconds.
    pub time_s: f64,
    /// Pose the scan was taken from.
    pub pose: Pose,
    /// Beams rejected (NaN, infinite, negative, above 120 m) over the whole run.
    pub rejected_beams_total: u64,
    /// Number of valid entries in `tracks` (at most [`MAX_TRACKS`]).
    pub count: u32,
    /// Beams rejected in this scan.
    pub rejected_beams: u32,
    /// Clusters (measurements) in this scan.
    pub clusters: u32,
    /// Unexplained clean clusters that found no free track slot in this scan.
    pub dropped_clusters: u32,
    /// The tracks, sorted by id; entries from `count` on are zero.
    pub tracks: [TrackEstimate; MAX_TRACKS],
}

impl Default for ObstacleTracks {
    fn default() -> Self {
        Self {
            cycle: 0,
            scan: 0,
            time_s: 0.0,
            pose: Pose::default(),
            rejected_beams_total: 0,
            count: 0,
            rejected_beams: 0,
            clusters: 0,
            dropped_clusters: 0,
            tracks: [TrackEstimate::default(); MAX_TRACKS],
        }
    }
}

impl ObstacleTracks {
    /// The valid tracks (`count` clamped to [`MAX_TRACKS`], so a corrupt count is harmless).
    pub fn tracks(&self) -> &[TrackEstimate] {
        &self.tracks[..(self.count as usize).min(MAX_TRACKS)]
    }

    /// The track with this id, if present.
    pub fn get(&self, id: u32) -> Option<&TrackEstimate> {
        self.tracks().iter().find(|t| t.id == id)
    }

    /// The confirmed (or coasting) tracks.
    pub fn confirmed(&self) -> impl Iterator<Item = &TrackEstimate> {
        self.tracks().iter().filter(|t| t.is_confirmed())
    }
}

// Compile-time layout checks of the wire format.
const _: () = {
    use core::mem::{align_of, size_of};
    assert!(size_of::<TrackEstimate>() == 208 && align_of::<TrackEstimate>() == 8);
    assert!(
        size_of::<ObstacleTracks>() == 72 + 208 * MAX_TRACKS && align_of::<ObstacleTracks>() == 8
    );
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_codes_round_trip_and_a_corrupt_count_is_clamped() {
        for s in [TrackStatus::Tentative, TrackStatus::Confirmed, TrackStatus::Coasting] {
            assert_eq!(TrackStatus::from_code(s as u32), Some(s));
        }
        assert_eq!(TrackStatus::from_code(0), None);
        let set = ObstacleTracks { count: 1000, ..Default::default() };
        assert_eq!(set.tracks().len(), MAX_TRACKS);
        assert!(set.get(0).is_some() && set.confirmed().count() == 0);
    }
}
