//! Motion-aware inputs: the scan as it would look some seconds ahead if every tracked
//! obstacle kept its velocity ("predicted scans", model format version 2).
//!
//! A model whose [`InputLayout`] names `predicted_horizons_s = [h_1, .., h_K]` reads a grid of
//! `80 x (T + K)`: the T past scans (oldest first), then one predicted scan per horizon, in
//! order. The prediction runs the obstacle tracker ([`uuv_tracker::Tracker`], the same
//! library and, by default, the same configuration as the `uuv-tracker` service) on the same
//! scans and poses the policy sees, so it is a function of the sensor history only. For
//! horizon `h`, starting from the newest (sanitised) scan:
//!
//! 1. every return of a cluster the tracker associated with a track of at least
//!    [`MIN_TRACK_HITS`] hits (i.e. one that has a velocity) is removed (set to 120 m);
//! 2. each such cluster's returns, as world points, move by the track's velocity times `h`;
//!    the moved points, joined beam to beam into a polyline, are ray-cast into the beams from
//!    the *current* pose (each beam keeps its nearest range);
//! 3. returns of clusters without such a track (and single stray returns) stay where they
//!    are: they are treated as static.
//!
//! Static obstacles are tracked too (their velocity is the tracker's noise, p99 0.3 m/s on
//! the static maps), so they stay nearly in place; a block crossing at 8 kn moves 33 m per
//! 8 s horizon. Tracks not seen in the current scan (coasting) are not drawn: the predicted
//! scans show what the current scan shows, displaced. The computation allocates nothing.

use serde::{Deserialize, Serialize};
use shared_types::{BEAM_COUNT, HISTORY_T, MAX_RANGE_M, Pose, beam_bearing_rad};
use uuv_tracker::{BeamKind, Tracker, TrackerConfig};

/// Largest number of predicted scans a model may read.
pub const MAX_PREDICTED: usize = 8;
/// Largest horizon of a predicted scan, seconds.
pub const MAX_HORIZON_S: f32 = 60.0;
/// A cluster moves with its track once the track has this many hits (the first hit has no
/// velocity; the tracked expert uses the same rule, `docs/expert.md`).
pub const MIN_TRACK_HITS: u32 = 2;

/// The inputs a model reads beyond the paper's (the `inputs` metadata of a version-2 model
/// file, `docs/model-format.md`). The default (no predicted scans) is the paper's input and
/// the only layout of version-1 files.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputLayout {
    /// Horizons of the predicted scans appended after the T past scans, seconds, strictly
    /// increasing, each in (0, [`MAX_HORIZON_S`]], at most [`MAX_PREDICTED`] of them.
    #[serde(default)]
    pub predicted_horizons_s: Vec<f32>,
    /// The tracker behind the predictions (`docs/tracker.md`); the default configuration
    /// when absent.
    #[serde(default)]
    pub tracker: TrackerConfig,
}

impl InputLayout {
    /// The paper's input: T past scans only.
    pub fn standard() -> Self {
        Self::default()
    }

    /// Predicted scans at `horizons_s` with the default tracker.
    pub fn predicted(horizons_s: &[f32]) -> Self {
        Self { predicted_horizons_s: horizons_s.to_vec(), tracker: TrackerConfig::default() }
    }

    /// Whether this is the paper's input (no predicted scans).
    pub fn is_standard(&self) -> bool {
        self.predicted_horizons_s.is_empty()
    }

    /// Grid columns: T + the number of predicted scans.
    pub fn grid_width(&self) -> usize {
        HISTORY_T + self.predicted_horizons_s.len()
    }

    /// Grid values per sample: 80 x [`InputLayout::grid_width`].
    pub fn grid_len(&self) -> usize {
        BEAM_COUNT * self.grid_width()
    }

    /// Checks the horizons and the tracker configuration; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        let h = &self.predicted_horizons_s;
        if h.len() > MAX_PREDICTED {
            return Err(format!(
                "predicted_horizons_s has {} values, at most {MAX_PREDICTED} are allowed",
                h.len()
            ));
        }
        for (i, &v) in h.iter().enumerate() {
            if !(v.is_finite() && v > 0.0 && v <= MAX_HORIZON_S) {
                return Err(format!(
                    "predicted_horizons_s[{i}] = {v}: must be in (0, {MAX_HORIZON_S}] s"
                ));
            }
            if i > 0 && v <= h[i - 1] {
                return Err(format!(
                    "predicted_horizons_s[{i}] = {v}: horizons must increase strictly"
                ));
            }
        }
        self.tracker.validate("input layout `tracker`").map_err(|e| e.to_string())
    }
}

/// Builds the predicted scans of an [`InputLayout`] from the scans a policy sees.
#[derive(Debug, Clone)]
pub struct Predictor {
    horizons_s: [f32; MAX_PREDICTED],
    count: usize,
    tracker: Tracker,
    /// Rejected scans (non-increasing time or non-finite pose): the tracker keeps its state.
    rejected_scans: u64,
}

impl Predictor {
    /// A predictor for a validated layout with at least one horizon.
    pub fn new(layout: &InputLayout) -> Result<Self, String> {
        layout.validate()?;
        let mut horizons_s = [0.0; MAX_PREDICTED];
        let count = layout.predicted_horizons_s.len();
        horizons_s[..count].copy_from_slice(&layout.predicted_horizons_s);
        let tracker = Tracker::new(layout.tracker.clone()).map_err(|e| e.to_string())?;
        Ok(Self { horizons_s, count, tracker, rejected_scans: 0 })
    }

    /// Number of predicted scans.
    pub fn count(&self) -> usize {
        self.count
    }

    /// The tracker.
    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    /// Scans the tracker refused (see [`Tracker::update`]).
    pub fn rejected_scans(&self) -> u64 {
        self.rejected_scans
    }

    /// Forgets the tracks (new mission).
    pub fn reset(&mut self) {
        self.tracker.reset();
    }

    /// Feeds one sanitised scan taken at `time_s` from `pose`.
    pub fn push_scan(&mut self, time_s: f64, pose: Pose, ranges: &[f32; BEAM_COUNT]) {
        if self.tracker.update(time_s, pose, ranges).is_err() {
            self.rejected_scans += 1;
        }
    }

    /// Writes predicted scan `k` (horizon `horizons_s[k]`) of the newest scan `ranges` (the
    /// one last pushed, from `pose`) into `out`.
    pub fn predict(&self, k: usize, pose: Pose, ranges: &[f32; BEAM_COUNT], out: &mut [f32]) {
        let h = f64::from(self.horizons_s[k]);
        let out = &mut out[..BEAM_COUNT];
        out.copy_from_slice(ranges);
        let seg = self.tracker.segmentation();
        let clusters = seg.clusters();
        let returns = |c: &uuv_tracker::Cluster| {
            (c.first_beam..=c.last_beam).filter(|&i| seg.beam_kind(i) == BeamKind::Return)
        };
        // 1. The returns of moving clusters leave their beams.
        for (ci, c) in clusters.iter().enumerate() {
            if self.tracker.cluster_velocity(ci, MIN_TRACK_HITS).is_some() {
                for i in returns(c) {
                    out[i] = MAX_RANGE_M;
                }
            }
        }
        // 2. They come back displaced by v * h, seen from the current pose.
        for (ci, c) in clusters.iter().enumerate() {
            let Some(v) = self.tracker.cluster_velocity(ci, MIN_TRACK_HITS) else { continue };
            let shift = [v[0] * h, v[1] * h];
            let mut previous: Option<[f64; 2]> = None;
            for i in returns(c) {
                let r = seg.return_range_m(i);
                let a = pose.psi_rad + beam_bearing_rad(i);
                // World offset from the vehicle of the moved point, rotated into the body
                // frame (x forward, y starboard).
                let (wx, wy) = (r * a.cos() + shift[0], r * a.sin() + shift[1]);
                let (s, co) = pose.psi_rad.sin_cos();
                let p = [co * wx + s * wy, -s * wx + co * wy];
                draw_point(p, out);
                if let Some(q) = previous {
                    draw_segment(q, p, out);
                }
                previous = Some(p);
            }
        }
    }
}

fn beam_step_rad() -> f64 {
    beam_bearing_rad(1) - beam_bearing_rad(0)
}

/// Keeps `range` on the beam nearest to body point `p` if nearer than what it holds.
fn draw_point(p: [f64; 2], out: &mut [f32]) {
    let range = p[0].hypot(p[1]);
    let bearing = p[1].atan2(p[0]);
    let k = ((bearing - beam_bearing_rad(0)) / beam_step_rad()).round();
    if (0.0..BEAM_COUNT as f64).contains(&k) && range < f64::from(MAX_RANGE_M) {
        let k = k as usize;
        out[k] = out[k].min(range as f32);
    }
}

/// Ray-casts the segment `a`-`b` (body frame) into every beam whose bearing it spans.
fn draw_segment(a: [f64; 2], b: [f64; 2], out: &mut [f32]) {
    let (ba, bb) = (a[1].atan2(a[0]), b[1].atan2(b[0]));
    // Only segments in front of the vehicle's beam plane: both ends within +-90 deg.
    if ba.abs() > std::f64::consts::FRAC_PI_2 || bb.abs() > std::f64::consts::FRAC_PI_2 {
        return;
    }
    let (lo, hi) = if ba <= bb { (ba, bb) } else { (bb, ba) };
    let (first, step) = (beam_bearing_rad(0), beam_step_rad());
    let k_lo = ((lo - first) / step).ceil().max(0.0);
    let k_hi = ((hi - first) / step).floor().min((BEAM_COUNT - 1) as f64);
    if k_lo > k_hi {
        return;
    }
    let e = [b[0] - a[0], b[1] - a[1]];
    let cross = |u: [f64; 2], w: [f64; 2]| u[0] * w[1] - u[1] * w[0];
    let a_cross_e = cross(a, e);
    for k in k_lo as usize..=k_hi as usize {
        let beta = beam_bearing_rad(k);
        let d = [beta.cos(), beta.sin()];
        let den = cross(d, e);
        let t = if den.abs() < 1e-12 {
            a[0].hypot(a[1]).min(b[0].hypot(b[1]))
        } else {
            a_cross_e / den
        };
        if t > 0.0 && t < f64::from(MAX_RANGE_M) {
            out[k] = out[k].min(t as f32);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn beam_of(bearing_rad: f64) -> usize {
        ((bearing_rad - beam_bearing_rad(0)) / beam_step_rad()).round() as usize
    }

    #[test]
    fn layout_validation_names_the_bad_horizon() {
        assert!(InputLayout::standard().validate().is_ok());
        assert!(InputLayout::predicted(&[4.0, 8.0]).validate().is_ok());
        let e = InputLayout::predicted(&[4.0, 4.0]).validate().unwrap_err();
        assert!(e.contains("predicted_horizons_s[1]"), "{e}");
        let e = InputLayout::predicted(&[f32::NAN]).validate().unwrap_err();
        assert!(e.contains("predicted_horizons_s[0]"), "{e}");
        let e = InputLayout::predicted(&[1.0; 9]).validate().unwrap_err();
        assert!(e.contains("at most 8"), "{e}");
        assert_eq!(InputLayout::predicted(&[4.0, 8.0]).grid_width(), HISTORY_T + 2);
    }

    #[test]
    fn a_segment_across_the_bow_is_cast_into_the_beams_it_spans() {
        let mut out = [MAX_RANGE_M; BEAM_COUNT];
        // A wall 50 m ahead, from 10 m to port to 10 m to starboard.
        draw_segment([50.0, -10.0], [50.0, 10.0], &mut out);
        let half = (10.0f64 / 50.0).atan();
        for (k, &r) in out.iter().enumerate() {
            let beta = beam_bearing_rad(k);
            if beta.abs() < half - 1e-9 {
                let expect = 50.0 / beta.cos();
                assert!((f64::from(r) - expect).abs() < 1e-3, "beam {k}: {r} vs {expect}");
            } else if beta.abs() > half + 1e-9 {
                assert_eq!(r, MAX_RANGE_M, "beam {k} is outside the wall");
            }
        }
        // Behind the vehicle: nothing.
        let mut out = [MAX_RANGE_M; BEAM_COUNT];
        draw_segment([-50.0, -10.0], [-50.0, 10.0], &mut out);
        assert!(out.iter().all(|&r| r == MAX_RANGE_M));
        // A point keeps the nearer range.
        let mut out = [30.0; BEAM_COUNT];
        draw_point([40.0, 0.0], &mut out);
        draw_point([20.0, 0.0], &mut out);
        assert_eq!(out[beam_of(0.0)], 20.0);
    }
}
