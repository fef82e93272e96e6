//! Segmentation: one scan's returns grouped into clusters, one measurement per cluster.
//!
//! Beam `i` points along `psi + shared_types::beam_bearing_rad(i)` (beam 0 port-most, at
//! -59.25 deg; the same function the sonar model casts its rays with), so its return is the
//! world point `(x + r cos a, y + r sin a)`. Returns on neighbouring beams whose points are
//! within the gap (`max(cluster_gap_m, cluster_gap_beams * r * 1.5 deg)`) form one cluster.
//!
//! The measurement is the **length-weighted centroid of the visible surface**: the centroid
//! of the polyline through the cluster's points, not the mean of the points. Beams sample the
//! surface uniformly in angle, so the point mean drifts as the viewing angle changes; the
//! polyline centroid of a fully seen set of faces does not. The sonar sees only the near faces,
//! so this point lies between the near face and the true centroid (up to half the obstacle's
//! depth towards the sensor): a position bias, constant while the same faces stay visible,
//! which is why it barely affects the velocity. It changes (and the velocity with it) when the
//! set of visible faces changes, or when a cluster is cut by the swath edge, a nearer return or
//! the range limit; cut ("truncated") clusters get a large extra measurement error.

use nalgebra::{Matrix2, Vector2};
use shared_types::{BEAM_COUNT, BEAM_SPACING_DEG, MAX_RANGE_M, Pose, beam_bearing_rad};

use crate::config::TrackerConfig;

/// What one beam of the last scan held.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BeamKind {
    /// A usable return (finite, `min_range_m <= r < 120`).
    Return,
    /// No return (exactly 120 m, the sonar's "nothing within range").
    #[default]
    NoReturn,
    /// Rejected input: NaN, infinite, negative or above 120 m.
    Invalid,
    /// A return nearer than `min_range_m` (0 on every beam means the head is inside an obstacle).
    TooClose,
}

/// One cluster of neighbouring returns and its measurement.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Cluster {
    /// First (port-most) beam of the cluster.
    pub first_beam: usize,
    /// Last beam of the cluster (inclusive); the beams in between are all returns.
    pub last_beam: usize,
    /// The measurement: length-weighted centroid of the visible surface, world `[x, y]`, m.
    pub centroid: [f64; 2],
    /// Distance from the sonar head to the centroid, metres.
    pub range_m: f64,
    /// Bearing of the centroid relative to the heading, radians (positive to starboard).
    pub bearing_rad: f64,
    /// Smallest range among the cluster's returns, metres.
    pub nearest_range_m: f64,
    /// Length of the chord from the first to the last return point, metres.
    pub extent_m: f64,
    /// Largest distance from the centroid to a return point, metres.
    pub radius_m: f64,
    /// The port end may continue out of sight (swath edge, nearer return, range limit,
    /// rejected beam).
    pub truncated_start: bool,
    /// The starboard end may continue out of sight.
    pub truncated_end: bool,
    /// Measurement covariance of `centroid`, world frame, m^2 (see `docs/tracker.md`).
    pub covariance: [[f64; 2]; 2],
    /// The ends of the visible surface, port end first, world `[x, y]`, m: each end's return
    /// range on a bearing half a beam outwards (the silhouette lies between the last beam
    /// that hits and the first that misses). An uncut end is a point fixed on the body while
    /// the same faces stay visible.
    pub ends: [[f64; 2]; 2],
    /// Measurement covariance of each end, world frame, m^2.
    pub end_covariance: [[[f64; 2]; 2]; 2],
}

impl Cluster {
    /// Number of beams (all returns).
    pub fn beams(&self) -> usize {
        self.last_beam + 1 - self.first_beam
    }

    /// Whether either end may continue out of sight.
    pub fn is_truncated(&self) -> bool {
        self.truncated_start || self.truncated_end
    }

    /// The one uncut end (0 = port, 1 = starboard) of a cluster cut at the other end only.
    pub fn single_uncut_end(&self) -> Option<usize> {
        match (self.truncated_start, self.truncated_end) {
            (true, false) => Some(1),
            (false, true) => Some(0),
            _ => None,
        }
    }

    /// End `k` (0 = port, 1 = starboard) and its covariance.
    pub fn end(&self, k: usize) -> (Vector2<f64>, Matrix2<f64>) {
        let e = self.ends[k];
        let r = self.end_covariance[k];
        (Vector2::new(e[0], e[1]), Matrix2::new(r[0][0], r[0][1], r[1][0], r[1][1]))
    }
}

/// Counts of one scan's beams and clusters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BeamCounts {
    /// Usable returns.
    pub returns: u32,
    /// Beams reading exactly 120 m.
    pub no_returns: u32,
    /// Rejected beams (NaN, infinite, negative, above 120 m).
    pub rejected: u32,
    /// Returns nearer than `min_range_m`.
    pub too_close: u32,
    /// No-return beams filled in between two returns of one surface
    /// (`TrackerConfig::bridge_missed_beams`); counted in neither `returns` nor `no_returns`.
    pub bridged: u32,
    /// Clusters kept (at least `min_cluster_beams` beams).
    pub clusters: u32,
    /// Clusters dropped for having too few beams.
    pub small_clusters: u32,
}

/// The segmented scan: per-beam classification and the clusters, in fixed arrays (a scan
/// allocates nothing).
#[derive(Debug, Clone)]
pub struct Segmentation {
    kind: [BeamKind; BEAM_COUNT],
    range_m: [f64; BEAM_COUNT],
    point: [[f64; 2]; BEAM_COUNT],
    clusters: [Cluster; BEAM_COUNT],
    count: usize,
    /// Scratch: runs of returns `(first, last)` before merging.
    runs: [(usize, usize); BEAM_COUNT],
    counts: BeamCounts,
    /// `(cos, sin)` of each beam's relative bearing.
    beam_cs: [[f64; 2]; BEAM_COUNT],
}

impl Default for Segmentation {
    fn default() -> Self {
        Self::new()
    }
}

/// Beam spacing, radians.
pub(crate) fn beam_step_rad() -> f64 {
    BEAM_SPACING_DEG.to_radians()
}

impl Segmentation {
    /// An empty segmentation.
    pub fn new() -> Self {
        let mut beam_cs = [[0.0; 2]; BEAM_COUNT];
        for (i, cs) in beam_cs.iter_mut().enumerate() {
            let (s, c) = beam_bearing_rad(i).sin_cos();
            *cs = [c, s];
        }
        Segmentation {
            kind: [BeamKind::NoReturn; BEAM_COUNT],
            range_m: [f64::INFINITY; BEAM_COUNT],
            point: [[0.0; 2]; BEAM_COUNT],
            clusters: [Cluster::default(); BEAM_COUNT],
            count: 0,
            runs: [(0, 0); BEAM_COUNT],
            counts: BeamCounts::default(),
            beam_cs,
        }
    }

    /// The clusters of the last scan, port to starboard.
    pub fn clusters(&self) -> &[Cluster] {
        &self.clusters[..self.count]
    }

    /// The counts of the last scan.
    pub fn counts(&self) -> BeamCounts {
        self.counts
    }

    /// What beam `i` held in the last scan. Panics if `i >= BEAM_COUNT`.
    pub fn beam_kind(&self, i: usize) -> BeamKind {
        self.kind[i]
    }

    /// Range of beam `i`'s usable return, or `f64::INFINITY` when it has none.
    /// Panics if `i >= BEAM_COUNT`.
    pub fn return_range_m(&self, i: usize) -> f64 {
        self.range_m[i]
    }

    /// Segments `ranges` taken from `pose` (which must be finite). Allocates nothing.
    pub fn segment(&mut self, cfg: &TrackerConfig, pose: Pose, ranges: &[f32; BEAM_COUNT]) {
        let mut counts = BeamCounts::default();
        let (sp, cp) = pose.psi_rad.sin_cos();
        for i in 0..BEAM_COUNT {
            let r = ranges[i];
            self.range_m[i] = f64::INFINITY;
            self.kind[i] = if !(0.0..=MAX_RANGE_M).contains(&r) {
                counts.rejected += 1;
                BeamKind::Invalid
            } else if r == MAX_RANGE_M {
                counts.no_returns += 1;
                BeamKind::NoReturn
            } else if f64::from(r) < cfg.min_range_m {
                counts.too_close += 1;
                BeamKind::TooClose
            } else {
                counts.returns += 1;
                self.set_return(i, f64::from(r), pose, (sp, cp));
                BeamKind::Return
            };
        }

        let step = beam_step_rad();
        // Pass 0: a missed return inside a surface (at most `bridge_missed_beams` no-return
        // beams between two returns that are within one neighbouring pair's gap) is filled
        // in, its range interpolated between the two: a sonar that loses returns would
        // otherwise cut one obstacle into two clusters and move its measurement by half its
        // extent.
        let bridge = cfg.bridge_missed_beams as usize;
        if bridge > 0 {
            let mut last_return: Option<usize> = None;
            for i in 0..BEAM_COUNT {
                if self.kind[i] != BeamKind::Return {
                    continue;
                }
                if let Some(a) = last_return
                    && i > a + 1
                    && i - a - 1 <= bridge
                    && self.kind[a + 1..i].iter().all(|k| *k == BeamKind::NoReturn)
                    && self.within_gap(cfg, a, i, step)
                {
                    let (ra, rb) = (self.range_m[a], self.range_m[i]);
                    let arcs = (i - a) as f64;
                    for j in a + 1..i {
                        let w = (j - a) as f64 / arcs;
                        self.set_return(j, ra + w * (rb - ra), pose, (sp, cp));
                        self.kind[j] = BeamKind::Return;
                        counts.no_returns -= 1;
                        counts.bridged += 1;
                    }
                }
                last_return = Some(i);
            }
        }

        // Pass 1: runs of neighbouring returns whose points are within the gap.
        self.count = 0;
        let mut runs = 0usize;
        let mut start: Option<usize> = None;
        for i in 0..=BEAM_COUNT {
            let is_return = i < BEAM_COUNT && self.kind[i] == BeamKind::Return;
            if let Some(s) = start {
                let joins = is_return && self.within_gap(cfg, i - 1, i, step);
                if !joins {
                    self.runs[runs] = (s, i - 1);
                    runs += 1;
                    start = None;
                }
            }
            if is_return && start.is_none() {
                start = Some(i);
            }
        }
        // Pass 2: join neighbouring runs that continue one flat face seen at a grazing angle
        // (the next return lies on the line through the last two points of the face).
        // A stack: a merge can make the run below continue the new top (chains of single
        // returns along a grazing face).
        let mut merged = 0usize;
        for k in 0..runs {
            self.runs[merged] = self.runs[k];
            merged += 1;
            while merged >= 2 {
                let (ps, pe) = self.runs[merged - 2];
                let (s, e) = self.runs[merged - 1];
                if !(pe + 1 == s && self.continues_face(cfg, pose, ps, pe, s, e)) {
                    break;
                }
                self.runs[merged - 2].1 = e;
                merged -= 1;
            }
        }
        for k in 0..merged {
            let (s, e) = self.runs[k];
            self.close(cfg, pose, s, e, &mut counts);
        }
        counts.clusters = self.count as u32;
        self.counts = counts;
    }

    /// Beam `i` holds a return at range `r` from `pose` (`sin_cos` of its heading).
    fn set_return(&mut self, i: usize, r: f64, pose: Pose, (sp, cp): (f64, f64)) {
        let [cb, sb] = self.beam_cs[i];
        let (c, s) = (cp * cb - sp * sb, sp * cb + cp * sb);
        self.range_m[i] = r;
        self.point[i] = [pose.x_m + r * c, pose.y_m + r * s];
    }

    /// Whether the returns of beams `a` and `b` are within one neighbouring pair's join gap,
    /// `max(cluster_gap_m, cluster_gap_beams * r_mean * 1.5 deg)`.
    fn within_gap(&self, cfg: &TrackerConfig, a: usize, b: usize, step: f64) -> bool {
        let (p, q) = (self.point[a], self.point[b]);
        let r_mean = 0.5 * (self.range_m[a] + self.range_m[b]);
        (q[0] - p[0]).hypot(q[1] - p[1])
            <= cfg.cluster_gap_m.max(cfg.cluster_gap_beams * r_mean * step)
    }

    /// Whether the run `a0..=a1` and the run `b0..=b1` (with `b0 == a1 + 1`) are one flat face:
    /// beam `b0`'s return lies on the line through `a`'s last two points, or beam `a1`'s on the
    /// line through `b`'s first two, within `face_tolerance_m`, and the step between them is
    /// at most `max_face_step_m`.
    fn continues_face(
        &self,
        cfg: &TrackerConfig,
        pose: Pose,
        a0: usize,
        a1: usize,
        b0: usize,
        b1: usize,
    ) -> bool {
        let (p, q) = (self.point[a1], self.point[b0]);
        if (q[0] - p[0]).hypot(q[1] - p[1]) > cfg.max_face_step_m {
            return false;
        }
        // Range along the beam through `target` at which it meets the line `l0`-`l1`.
        let predicted = |l0: [f64; 2], l1: [f64; 2], target: usize| -> Option<f64> {
            let (r, t) = (self.range_m[target], self.point[target]);
            ray_line(pose, [(t[0] - pose.x_m) / r, (t[1] - pose.y_m) / r], l0, l1)
        };
        let near = |pred: Option<f64>, target: usize| {
            pred.is_some_and(|r| (r - self.range_m[target]).abs() <= cfg.face_tolerance_m)
        };
        (a1 > a0 && near(predicted(self.point[a1 - 1], p, b0), b0))
            || (b1 > b0 && near(predicted(q, self.point[b0 + 1], a1), a1))
    }

    /// Whether the cluster end at beam `end` (with neighbour `next`, if inside the swath, and
    /// `inner`, the cluster's next beam inwards, if any) may continue out of sight: at the
    /// swath edge, next to a nearer or rejected beam, or next to a no-return beam when the
    /// end is near the range limit or the face through `inner` and `end` would meet the
    /// neighbour beam beyond it (a grazing face running out of range).
    fn end_truncated(
        &self,
        cfg: &TrackerConfig,
        pose: Pose,
        end: usize,
        next: Option<usize>,
        inner: Option<usize>,
    ) -> bool {
        let Some(n) = next else { return true };
        let r = self.range_m[end];
        let far = f64::from(MAX_RANGE_M) - cfg.far_truncation_margin_m;
        match self.kind[n] {
            BeamKind::Invalid | BeamKind::TooClose => true,
            BeamKind::Return => self.range_m[n] < r,
            BeamKind::NoReturn => {
                r > far
                    || inner.is_some_and(|k| {
                        let (a, b) = (self.point[k], self.point[end]);
                        let [cb, sb] = self.beam_cs[n];
                        let (sp, cp) = pose.psi_rad.sin_cos();
                        let d = [cp * cb - sp * sb, sp * cb + cp * sb];
                        ray_line(pose, d, a, b).is_none_or(|t| t > far)
                    })
            }
        }
    }

    fn close(
        &mut self,
        cfg: &TrackerConfig,
        pose: Pose,
        first: usize,
        last: usize,
        counts: &mut BeamCounts,
    ) {
        let n = last + 1 - first;
        let on_edge = first == 0 || last == BEAM_COUNT - 1;
        let min_beams = if on_edge {
            cfg.edge_min_cluster_beams.min(cfg.min_cluster_beams)
        } else {
            cfg.min_cluster_beams
        };
        if n < min_beams as usize {
            counts.small_clusters += 1;
            return;
        }
        let pts = &self.point[first..=last];
        // Length-weighted centroid of the polyline; the point mean if it has no length.
        let (mut wsum, mut cx, mut cy) = (0.0, 0.0, 0.0);
        for k in 1..n {
            let (a, b) = (pts[k - 1], pts[k]);
            let w = (b[0] - a[0]).hypot(b[1] - a[1]);
            wsum += w;
            cx += w * 0.5 * (a[0] + b[0]);
            cy += w * 0.5 * (a[1] + b[1]);
        }
        let centroid = if wsum > 1e-9 {
            [cx / wsum, cy / wsum]
        } else {
            let (sx, sy) = pts.iter().fold((0.0, 0.0), |(sx, sy), p| (sx + p[0], sy + p[1]));
            [sx / n as f64, sy / n as f64]
        };
        let (a, b) = (pts[0], pts[n - 1]);
        let extent_m = (b[0] - a[0]).hypot(b[1] - a[1]);
        let radius_m =
            pts.iter().map(|p| (p[0] - centroid[0]).hypot(p[1] - centroid[1])).fold(0.0, f64::max);
        let nearest_range_m =
            self.range_m[first..=last].iter().copied().fold(f64::INFINITY, f64::min);
        let truncated_start = self.end_truncated(
            cfg,
            pose,
            first,
            first.checked_sub(1),
            (n > 1).then_some(first + 1),
        );
        let truncated_end = self.end_truncated(
            cfg,
            pose,
            last,
            (last + 1 < BEAM_COUNT).then_some(last + 1),
            (n > 1).then(|| last - 1),
        );

        let dx = centroid[0] - pose.x_m;
        let dy = centroid[1] - pose.y_m;
        let range_m = dx.hypot(dy);
        let los = if range_m > 1e-9 {
            Vector2::new(dx / range_m, dy / range_m)
        } else {
            Vector2::new(pose.psi_rad.cos(), pose.psi_rad.sin())
        };
        let bearing_rad = wrap_pi(dy.atan2(dx) - pose.psi_rad);
        let cross = Vector2::new(-los[1], los[0]);
        let surface2 =
            cfg.surface_sigma_m.powi(2) + (cfg.surface_sigma_per_extent * extent_m).powi(2);
        let along2 = cfg.range_sigma_m.powi(2) / n as f64 + surface2;
        let across2 = (range_m * beam_step_rad()).powi(2) / 12.0 + surface2;
        let mut r: Matrix2<f64> =
            los * los.transpose() * along2 + cross * cross.transpose() * across2;
        if truncated_start || truncated_end {
            // A cut can move the centroid by up to an obstacle's size, in any direction.
            r += Matrix2::identity() * cfg.truncated_sigma_m.powi(2);
        }
        let (e0, r0) = self.end_measurement(cfg, pose, first, -1.0);
        let (e1, r1) = self.end_measurement(cfg, pose, last, 1.0);
        self.clusters[self.count] = Cluster {
            first_beam: first,
            last_beam: last,
            centroid,
            range_m,
            bearing_rad,
            nearest_range_m,
            extent_m,
            radius_m,
            truncated_start,
            truncated_end,
            covariance: mat(&r),
            ends: [e0, e1],
            end_covariance: [mat(&r0), mat(&r1)],
        };
        self.count += 1;
    }

    /// The end point of the surface at beam `end` and its covariance. The silhouette lies
    /// between this beam and the next one out: its bearing is this beam's moved half a beam
    /// outwards (`side` -1 for the port end, +1 for the starboard one), with
    /// `end_bearing_sigma_beams` arcs across the line of sight; its range is this return's, with
    /// `end_range_sigma_m` along the line of sight (the surface may run on behind it).
    fn end_measurement(
        &self,
        cfg: &TrackerConfig,
        pose: Pose,
        end: usize,
        side: f64,
    ) -> ([f64; 2], Matrix2<f64>) {
        let r = self.range_m[end];
        let a = pose.psi_rad + beam_bearing_rad(end) + side * 0.5 * beam_step_rad();
        let (sa, ca) = a.sin_cos();
        let los = Vector2::new(ca, sa);
        let cross = Vector2::new(-sa, ca);
        let arc = r * beam_step_rad();
        let e = [pose.x_m + r * ca, pose.y_m + r * sa];
        let surface2 = cfg.surface_sigma_m.powi(2);
        let along2 = cfg.range_sigma_m.powi(2) + cfg.end_range_sigma_m.powi(2) + surface2;
        let across2 = (cfg.end_bearing_sigma_beams * arc).powi(2) + surface2;
        let rm: Matrix2<f64> = cross * cross.transpose() * across2 + los * los.transpose() * along2;
        (e, rm)
    }
}

fn mat(r: &Matrix2<f64>) -> [[f64; 2]; 2] {
    [[r[(0, 0)], r[(0, 1)]], [r[(1, 0)], r[(1, 1)]]]
}

/// Distance along the unit ray from the pose position in direction `d` to the line through
/// `a` and `b`, if they meet ahead.
fn ray_line(pose: Pose, d: [f64; 2], a: [f64; 2], b: [f64; 2]) -> Option<f64> {
    let e = [b[0] - a[0], b[1] - a[1]];
    let den = d[0] * e[1] - d[1] * e[0];
    if den.abs() < 1e-12 {
        return None;
    }
    let ao = [a[0] - pose.x_m, a[1] - pose.y_m];
    let t = (ao[0] * e[1] - ao[1] * e[0]) / den;
    (t > 0.0).then_some(t)
}

/// Wraps an angle to `(-pi, pi]`.
pub(crate) fn wrap_pi(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let mut w = (a + PI).rem_euclid(TAU) - PI;
    if w <= -PI {
        w += TAU;
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan_with(beams: std::ops::RangeInclusive<usize>, r: f32) -> [f32; BEAM_COUNT] {
        let mut s = [MAX_RANGE_M; BEAM_COUNT];
        for i in beams {
            s[i] = r;
        }
        s
    }

    #[test]
    fn beam_points_follow_the_sonar_convention() {
        // Beam 0 is port-most: heading north, it points north-west (negative y).
        let mut seg = Segmentation::new();
        let cfg = TrackerConfig { min_cluster_beams: 1, ..Default::default() };
        let pose = Pose { x_m: 0.0, y_m: 0.0, psi_rad: 0.0 };
        seg.segment(&cfg, pose, &scan_with(0..=0, 50.0));
        let c = seg.clusters()[0];
        let b = beam_bearing_rad(0);
        assert!((c.centroid[0] - 50.0 * b.cos()).abs() < 1e-9);
        assert!((c.centroid[1] - 50.0 * b.sin()).abs() < 1e-9 && c.centroid[1] < 0.0);
        assert!(c.truncated_start && !c.truncated_end, "beam 0 is the swath edge");
    }

    #[test]
    fn a_single_return_on_the_edge_beam_is_kept_only_with_edge_min_cluster_beams_1() {
        let mut seg = Segmentation::new();
        let pose = Pose { x_m: 0.0, y_m: 0.0, psi_rad: 0.0 };
        let default = TrackerConfig::default();
        let edge = TrackerConfig { edge_min_cluster_beams: 1, ..Default::default() };
        for b in [0, BEAM_COUNT - 1] {
            seg.segment(&default, pose, &scan_with(b..=b, 50.0));
            assert_eq!((seg.clusters().len(), seg.counts().small_clusters), (0, 1), "beam {b}");
            seg.segment(&edge, pose, &scan_with(b..=b, 50.0));
            assert_eq!(seg.clusters().len(), 1, "beam {b}");
            let c = seg.clusters()[0];
            // Cut at the swath edge, its inner end is the silhouette: an end track's anchor.
            assert_eq!(c.single_uncut_end(), Some(usize::from(b == 0)), "beam {b}");
        }
        // Anywhere else a single return is still dropped, and two edge beams pass either way.
        seg.segment(&edge, pose, &scan_with(40..=40, 50.0));
        assert_eq!(seg.clusters().len(), 0);
        seg.segment(&default, pose, &scan_with(78..=79, 50.0));
        assert_eq!(seg.clusters().len(), 1);
    }

    #[test]
    fn a_single_missed_return_inside_a_surface_is_filled_in_and_a_real_opening_is_not() {
        let mut seg = Segmentation::new();
        let pose = Pose { x_m: 0.0, y_m: 0.0, psi_rad: 0.0 };
        let whole = scan_with(30..=49, 60.0);
        let mut missed = whole;
        missed[40] = MAX_RANGE_M;
        let on = TrackerConfig::default();
        seg.segment(&on, pose, &whole);
        let reference = seg.clusters()[0];
        seg.segment(&on, pose, &missed);
        assert_eq!(seg.clusters().len(), 1, "one surface, one cluster");
        let c = seg.clusters()[0];
        assert_eq!((c.first_beam, c.last_beam), (30, 49));
        assert!(
            (c.centroid[0] - reference.centroid[0]).hypot(c.centroid[1] - reference.centroid[1])
                < 1e-6
        );
        assert_eq!(seg.return_range_m(40), 60.0);
        let counts = seg.counts();
        assert_eq!((counts.bridged, counts.returns, counts.no_returns), (1, 19, 60));
        // Off: the same scan is two clusters.
        let off = TrackerConfig { bridge_missed_beams: 0, ..Default::default() };
        seg.segment(&off, pose, &missed);
        assert_eq!(seg.clusters().len(), 2);
        // Two missed beams are more than one: not filled in by default, filled in with 2.
        missed[41] = MAX_RANGE_M;
        seg.segment(&on, pose, &missed);
        assert_eq!((seg.clusters().len(), seg.counts().bridged), (2, 0));
        let two = TrackerConfig { bridge_missed_beams: 2, ..Default::default() };
        seg.segment(&two, pose, &missed);
        assert_eq!((seg.clusters().len(), seg.counts().bridged), (1, 2));
        // An opening between two obstacles at different ranges (60 and 75 m) stays open.
        let mut opening = scan_with(30..=39, 60.0);
        opening[41..=49].fill(75.0);
        seg.segment(&on, pose, &opening);
        assert_eq!((seg.clusters().len(), seg.counts().bridged), (2, 0));
        assert_eq!(seg.beam_kind(40), BeamKind::NoReturn);
    }

    #[test]
    fn an_arc_is_one_cluster_and_a_range_step_splits_it() {
        let mut seg = Segmentation::new();
        let cfg = TrackerConfig::default();
        let pose = Pose { x_m: 100.0, y_m: 400.0, psi_rad: 0.3 };
        let mut s = scan_with(30..=49, 60.0);
        seg.segment(&cfg, pose, &s);
        assert_eq!(seg.clusters().len(), 1);
        let c = seg.clusters()[0];
        assert_eq!((c.first_beam, c.last_beam, c.beams()), (30, 49, 20));
        assert!(!c.is_truncated());
        // The centroid of a symmetric arc lies on its bisector, inside the arc.
        assert!(c.bearing_rad.abs() < 1e-9 && c.range_m < 60.0 && c.range_m > 59.0);
        s[40..=49].fill(90.0);
        seg.segment(&cfg, pose, &s);
        let cl = seg.clusters();
        assert_eq!(cl.len(), 2);
        assert!(!cl[0].truncated_start && !cl[0].truncated_end, "the nearer part is whole");
        assert!(cl[1].truncated_start, "the farther part continues behind the nearer one");
    }

    #[test]
    fn bad_beams_are_counted_and_split_clusters() {
        let mut seg = Segmentation::new();
        let cfg = TrackerConfig::default();
        let pose = Pose { x_m: 0.0, y_m: 0.0, psi_rad: 0.0 };
        let mut s = scan_with(10..=30, 40.0);
        s[20] = f32::NAN;
        s[21] = f32::INFINITY;
        s[22] = -1.0;
        s[23] = 200.0;
        s[50] = 0.0;
        seg.segment(&cfg, pose, &s);
        let n = seg.counts();
        assert_eq!((n.rejected, n.too_close, n.returns), (4, 1, 17));
        let cl = seg.clusters();
        assert_eq!(cl.len(), 2);
        assert!(cl[0].truncated_end && cl[1].truncated_start);
        assert!(cl.iter().all(|c| c.centroid.iter().all(|v| v.is_finite())));
    }
}
