//! The tracker: segmentation, association, track management and output, per scan.
//!
//! Per scan at time t: (1) segment the ranges into clusters; (2) predict every track to t;
//! (3) gate every (track, cluster) pair on the squared Mahalanobis distance of the
//! innovation; (4) assign greedily by increasing distance, confirmed tracks first, then
//! tentative ones (a global-nearest-neighbour approximation that is exact whenever gates do
//! not overlap, deterministic with ties going to the lower slot and beam); (5) update the
//! assigned tracks; (6) classify the others as missed (observable: inside the swath and range
//! limit, not occluded) or unobservable (coasting; a tentative track is dropped); (7) confirm,
//! delete; (8) start tentative tracks from clean clusters that fell in no track's gate;
//! (9) write the [`ObstacleTracks`]. Everything lives in fixed arrays sized at construction.

use nalgebra::{Matrix2, Vector2};
use shared_types::{BEAM_COUNT, MAX_RANGE_M, Pose, SWATH_DEG, beam_bearing_rad};

use crate::config::{ConfigError, TrackerConfig};
use crate::filter::CvFilter;
use crate::output::{MAX_TRACKS, ObstacleTracks, TrackEstimate, TrackStatus};
use crate::segment::{BeamKind, Cluster, Segmentation, beam_step_rad, wrap_pi};

/// Errors of [`Tracker::update`]; the tracker's state is unchanged after any of them.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum UpdateError {
    /// The scan time is NaN or infinite.
    #[error("tracker: scan time {time_s} s is not finite")]
    NonFiniteTime {
        /// The time given.
        time_s: f64,
    },
    /// The scan time is not after the previous scan's.
    #[error("tracker: scan time {time_s} s is not after the previous scan at {previous_s} s")]
    TimeNotIncreasing {
        /// The time given.
        time_s: f64,
        /// The previous accepted scan's time.
        previous_s: f64,
    },
    /// A pose component is NaN or infinite.
    #[error("tracker: pose (x {x_m}, y {y_m}, psi {psi_rad}) is not finite")]
    NonFinitePose {
        /// North position given.
        x_m: f64,
        /// East position given.
        y_m: f64,
        /// Heading given.
        psi_rad: f64,
    },
}

/// Counts of one scan's processing (see also [`crate::segment::BeamCounts`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ScanReport {
    /// Clusters associated with a track.
    pub associated: u32,
    /// Tracks observable but missed.
    pub missed: u32,
    /// Tracks not observable (outside the swath or range, or occluded).
    pub unobservable: u32,
    /// Tentative tracks started.
    pub started: u32,
    /// Tracks confirmed.
    pub confirmed: u32,
    /// Tracks re-anchored (their cluster's extent jumped).
    pub reanchored: u32,
    /// Tracks associated with a truncated cluster: kept alive, state not updated.
    pub held: u32,
    /// Tracks deleted.
    pub deleted: u32,
    /// Unexplained clean clusters that found no free slot.
    pub dropped_clusters: u32,
}

/// Which point of the body a track's position follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Anchor {
    /// The visible-surface centroid of its last clean (uncut) cluster.
    Centroid,
    /// The port (0) or starboard (1) end of the visible surface: the track started from, or
    /// re-anchored on, a cluster cut at its other end.
    End(usize),
}

/// How a (track, cluster) pair is used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PairUse {
    /// A clean cluster updates a centroid track with its centroid.
    Centroid,
    /// The cluster's end `k` (minus the track's offset to it) measures the track's point: a
    /// cluster cut at the other end, or a clean one for a track anchored on end `k` (which
    /// then moves to the centroid).
    End(usize),
    /// A cluster cut at one end whose uncut end `k` the track has no offset for: the position
    /// jumps to that end, the velocity is kept.
    Reanchor(usize),
    /// A cluster cut at both ends: the track is kept alive, its state untouched.
    Hold,
}

#[derive(Debug, Clone, Copy)]
struct Track {
    active: bool,
    id: u32,
    confirmed: bool,
    filter: CvFilter,
    born_s: f64,
    last_update_s: f64,
    hits: u32,
    misses: u32,
    /// One bit per observable scan, newest in bit 0: 1 = hit.
    history: u32,
    observed: u32,
    extent_m: f64,
    radius_m: f64,
    /// The largest extent of any cluster the track took, cut or not (a lower bound of the
    /// body's size): the loose gate of cut clusters (`reanchor_span_factor`).
    span_m: f64,
    /// Updated, held or missed this scan (false: not observable).
    observable: bool,
    /// Associated with a truncated cluster this scan (alive, state not updated).
    held: bool,
    /// The point of the body the position follows.
    anchor: Anchor,
    /// From the position's point to the port and starboard ends of the visible surface, as
    /// last measured (unknown for the far end of a track anchored on one end).
    offsets: [Option<[f64; 2]>; 2],
    /// World bearing from the sonar to the body when `offsets` were measured, radians: they
    /// hold while the same faces are visible, i.e. while the view turns little.
    offsets_view_rad: f64,
}

impl Track {
    const EMPTY: Track = Track {
        active: false,
        id: 0,
        confirmed: false,
        filter: CvFilter {
            state: nalgebra::Vector4::new(0.0, 0.0, 0.0, 0.0),
            covariance: nalgebra::Matrix4::new(
                0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            ),
        },
        born_s: 0.0,
        last_update_s: 0.0,
        hits: 0,
        misses: 0,
        history: 0,
        observed: 0,
        extent_m: 0.0,
        radius_m: 0.0,
        span_m: 0.0,
        observable: true,
        held: false,
        anchor: Anchor::Centroid,
        offsets: [None, None],
        offsets_view_rad: 0.0,
    };

    /// How cluster `c`, seen from `pose`, serves this track.
    fn pair_use(&self, cfg: &TrackerConfig, c: &Cluster, pose: Pose) -> PairUse {
        let offset_holds = |k: usize| {
            self.anchor == Anchor::End(k)
                || (self.offsets[k].is_some()
                    && wrap_pi(pose.psi_rad + c.bearing_rad - self.offsets_view_rad).abs()
                        <= cfg.max_offset_view_change_deg.to_radians())
        };
        match (c.single_uncut_end(), c.is_truncated(), self.anchor) {
            (_, false, Anchor::Centroid) => PairUse::Centroid,
            (_, false, Anchor::End(k)) => PairUse::End(k),
            (Some(k), _, _) if offset_holds(k) => PairUse::End(k),
            (Some(k), _, _) => PairUse::Reanchor(k),
            (None, _, _) => PairUse::Hold,
        }
    }

    /// The measurement of this track's point by cluster `c` used as `u`, and its covariance
    /// (for `Reanchor` and `Hold`, the cluster's centroid with its truncation error: gating
    /// only).
    fn measurement(
        &self,
        cfg: &TrackerConfig,
        c: &Cluster,
        u: PairUse,
    ) -> (Vector2<f64>, Matrix2<f64>) {
        match u {
            PairUse::Centroid => (cluster_z(c), pair_r(cfg, c, self.extent_m)),
            PairUse::End(k) => {
                let (e, r) = c.end(k);
                let o = self.offsets[k].unwrap_or([0.0, 0.0]);
                (e - Vector2::new(o[0], o[1]), r)
            }
            PairUse::Reanchor(_) | PairUse::Hold => (cluster_z(c), cluster_r(c)),
        }
    }
}

/// The offsets from the centroid of clean cluster `c` to its two ends.
fn centroid_offsets(c: &Cluster) -> [Option<[f64; 2]>; 2] {
    let o = |k: usize| Some([c.ends[k][0] - c.centroid[0], c.ends[k][1] - c.centroid[1]]);
    [o(0), o(1)]
}

fn cluster_r(c: &Cluster) -> Matrix2<f64> {
    let r = c.covariance;
    Matrix2::new(r[0][0], r[0][1], r[1][0], r[1][1])
}

/// The measurement covariance of cluster `c` for a track whose last extent was `extent_m`.
fn pair_r(cfg: &TrackerConfig, c: &Cluster, extent_m: f64) -> Matrix2<f64> {
    let change = (c.extent_m - extent_m).abs() * cfg.extent_change_sigma_per_m;
    cluster_r(c) + Matrix2::identity() * change * change
}

fn cluster_z(c: &Cluster) -> Vector2<f64> {
    Vector2::new(c.centroid[0], c.centroid[1])
}

/// The obstacle tracker. Build it once ([`Tracker::new`]); [`Tracker::update`] allocates
/// nothing and never panics on any input.
#[derive(Debug, Clone)]
pub struct Tracker {
    cfg: TrackerConfig,
    seg: Segmentation,
    tracks: [Track; MAX_TRACKS],
    /// Gated squared Mahalanobis distance per (track slot, cluster); infinity outside the gate.
    cost: [[f64; BEAM_COUNT]; MAX_TRACKS],
    /// How each gated (track slot, cluster) pair is used.
    uses: [[PairUse; BEAM_COUNT]; MAX_TRACKS],
    /// Cluster assigned to each slot this scan.
    assigned: [Option<usize>; MAX_TRACKS],
    /// Cluster used by a track this scan.
    used: [bool; BEAM_COUNT],
    /// Cluster inside some track's gate this scan.
    gated: [bool; BEAM_COUNT],
    next_id: u32,
    last_time_s: Option<f64>,
    out: ObstacleTracks,
    report: ScanReport,
}

impl Tracker {
    /// A tracker with a validated configuration.
    pub fn new(cfg: TrackerConfig) -> Result<Self, ConfigError> {
        cfg.validate("(in code)")?;
        Ok(Tracker {
            cfg,
            seg: Segmentation::new(),
            tracks: [Track::EMPTY; MAX_TRACKS],
            cost: [[f64::INFINITY; BEAM_COUNT]; MAX_TRACKS],
            uses: [[PairUse::Hold; BEAM_COUNT]; MAX_TRACKS],
            assigned: [None; MAX_TRACKS],
            used: [false; BEAM_COUNT],
            gated: [false; BEAM_COUNT],
            next_id: 1,
            last_time_s: None,
            out: ObstacleTracks::default(),
            report: ScanReport::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TrackerConfig {
        &self.cfg
    }

    /// The tracks after the last accepted scan.
    pub fn tracks(&self) -> &ObstacleTracks {
        &self.out
    }

    /// The last accepted scan's segmentation (clusters, per-beam classification).
    pub fn segmentation(&self) -> &Segmentation {
        &self.seg
    }

    /// The velocity `[vx, vy]` (m/s, world frame) of the track that cluster `cluster` of the
    /// last accepted scan (an index into [`Segmentation::clusters`]) was associated with, once
    /// that track has at least `min_hits` hits; `None` for a cluster no such track took (it
    /// started a track, was dropped, or its track is too young to have a velocity).
    pub fn cluster_velocity(&self, cluster: usize, min_hits: u32) -> Option<[f64; 2]> {
        (0..MAX_TRACKS).find_map(|j| {
            let t = &self.tracks[j];
            (t.active && self.assigned[j] == Some(cluster) && t.hits >= min_hits)
                .then(|| [t.filter.state[2], t.filter.state[3]])
        })
    }

    /// Counts of the last accepted scan's processing.
    pub fn report(&self) -> ScanReport {
        self.report
    }

    /// Forgets every track and the time (ids keep increasing: they are unique over the run).
    pub fn reset(&mut self) {
        self.tracks = [Track::EMPTY; MAX_TRACKS];
        self.last_time_s = None;
        self.out = ObstacleTracks::default();
        self.report = ScanReport::default();
    }

    /// Processes one scan `ranges` (beam 0 port-most, metres, 120 = no return) taken at time
    /// `time_s` from `pose`, and returns the tracks. Bad beams (NaN, infinite, negative, above
    /// 120 m) are counted and ignored; a non-finite or non-increasing time or a non-finite
    /// pose is an error and leaves the tracker unchanged. Allocates nothing.
    pub fn update(
        &mut self,
        time_s: f64,
        pose: Pose,
        ranges: &[f32; BEAM_COUNT],
    ) -> Result<&ObstacleTracks, UpdateError> {
        if !time_s.is_finite() {
            return Err(UpdateError::NonFiniteTime { time_s });
        }
        if let Some(previous_s) = self.last_time_s
            && time_s <= previous_s
        {
            return Err(UpdateError::TimeNotIncreasing { time_s, previous_s });
        }
        if !(pose.x_m.is_finite() && pose.y_m.is_finite() && pose.psi_rad.is_finite()) {
            return Err(UpdateError::NonFinitePose {
                x_m: pose.x_m,
                y_m: pose.y_m,
                psi_rad: pose.psi_rad,
            });
        }
        let dt = self.last_time_s.map_or(0.0, |p| time_s - p);
        self.last_time_s = Some(time_s);
        self.report = ScanReport::default();
        self.seg.segment(&self.cfg, pose, ranges);

        for t in self.tracks.iter_mut().filter(|t| t.active) {
            t.filter.predict(dt, self.cfg.acceleration_psd_m2ps3);
        }
        self.gate(pose, time_s, dt);
        self.assign();
        self.apply(time_s, pose);
        self.start_tracks(time_s, pose);
        self.write_output(time_s, pose);
        Ok(&self.out)
    }

    fn gate(&mut self, pose: Pose, time_s: f64, dt: f64) {
        let n = self.seg.clusters().len();
        self.used[..].fill(false);
        self.gated[..].fill(false);
        self.assigned = [None; MAX_TRACKS];
        for (j, t) in self.tracks.iter().enumerate() {
            self.cost[j].fill(f64::INFINITY);
            if !t.active {
                continue;
            }
            for (m, c) in self.seg.clusters().iter().enumerate().take(n) {
                // Besides the statistical gate, the predicted reference point may move at most
                // within the body (half the larger extent) plus a slack: a coasting track's
                // grown covariance must not reach a neighbouring obstacle. The slack grows
                // with the time the track went unobserved (`coast_gate_sigmas`), and a cut
                // cluster taken through its centroid (the loose gate) may lie up to the
                // track's span away (`reanchor_span_factor`): another part of the body.
                let half = 0.5 * c.extent_m.max(t.extent_m);
                let unobserved_s = (time_s - t.last_update_s - dt).max(0.0);
                let pv = &t.filter.covariance;
                let sigma_v = pv[(2, 2)].max(pv[(3, 3)]).max(0.0).sqrt();
                let slack = self.cfg.association_slack_m
                    + self.cfg.coast_gate_sigmas * sigma_v * unobserved_s;
                let loose_half = half.max(self.cfg.reanchor_span_factor * t.span_m);
                let gate = |z: Vector2<f64>, r: &Matrix2<f64>, loose: bool| {
                    let max_jump = if loose { loose_half } else { half } + slack;
                    let jump = (z[0] - t.filter.state[0]).hypot(z[1] - t.filter.state[1]);
                    if jump > max_jump {
                        return None;
                    }
                    t.filter.mahalanobis2(z, r).filter(|d2| *d2 <= self.cfg.gate_chi2)
                };
                let mut u = t.pair_use(&self.cfg, c, pose);
                let mut d2 = match u {
                    PairUse::Centroid => gate(cluster_z(c), &cluster_r(c), false),
                    PairUse::End(_) => {
                        let (z, r) = t.measurement(&self.cfg, c, u);
                        gate(z, &r, false)
                    }
                    PairUse::Reanchor(_) | PairUse::Hold => {
                        let (z, r) = t.measurement(&self.cfg, c, u);
                        gate(z, &r, true)
                    }
                };
                // An end that does not fit the track's offset to it belongs to another set of
                // visible faces (the view changed while the body was hidden or cut): if the
                // cluster is near enough for a cut one, the track re-anchors on that end.
                if d2.is_none()
                    && let PairUse::End(k) = u
                    && c.single_uncut_end() == Some(k)
                {
                    d2 = gate(cluster_z(c), &cluster_r(c), true);
                    u = PairUse::Reanchor(k);
                }
                if let Some(d2) = d2 {
                    self.cost[j][m] = d2;
                    self.uses[j][m] = u;
                    self.gated[m] = true;
                }
            }
        }
    }

    fn assign(&mut self) {
        let n = self.seg.clusters().len();
        for confirmed_pass in [true, false] {
            loop {
                let mut best: Option<(usize, usize, f64)> = None;
                for j in 0..MAX_TRACKS {
                    let t = &self.tracks[j];
                    if !t.active || t.confirmed != confirmed_pass || self.assigned[j].is_some() {
                        continue;
                    }
                    for m in 0..n {
                        let d2 = self.cost[j][m];
                        if !self.used[m] && d2 < best.map_or(f64::INFINITY, |b| b.2) {
                            best = Some((j, m, d2));
                        }
                    }
                }
                let Some((j, m, _)) = best else { break };
                self.assigned[j] = Some(m);
                self.used[m] = true;
            }
        }
    }

    /// Whether a track at world `p` (radius `radius_m`) would be seen by this scan, i.e. is
    /// inside the swath and range limit and not hidden behind nearer returns.
    ///
    /// `span`: for a track following end 0 (port) or 1 (starboard) of a cut body, that end
    /// and the span the body has shown (`occlusion_over_span`): the beams tested run from
    /// the end over the span towards the other end's side, not only the radius around it.
    fn observable(
        &self,
        pose: Pose,
        p: [f64; 2],
        radius_m: f64,
        span: Option<(usize, f64)>,
    ) -> bool {
        let (dx, dy) = (p[0] - pose.x_m, p[1] - pose.y_m);
        let rho = dx.hypot(dy);
        let bearing = wrap_pi(dy.atan2(dx) - pose.psi_rad);
        let half_swath = (SWATH_DEG / 2.0 - self.cfg.swath_margin_deg).to_radians();
        let max_range = f64::from(MAX_RANGE_M) - self.cfg.range_margin_m;
        if !(bearing.abs() <= half_swath && rho <= max_range && rho > self.cfg.min_range_m) {
            return false;
        }
        // Beams across the track's angular extent (at least the nearest one).
        let half = radius_m.atan2(rho);
        let (mut below, mut above) = (half, half);
        match span {
            Some((0, s)) => above = above.max(s.atan2(rho)),
            Some((_, s)) => below = below.max(s.atan2(rho)),
            None => {}
        }
        let (first, step) = (beam_bearing_rad(0), beam_step_rad());
        let nearest = ((bearing - first) / step).round().clamp(0.0, (BEAM_COUNT - 1) as f64);
        let lo = ((bearing - below - first) / step).ceil().clamp(0.0, (BEAM_COUNT - 1) as f64);
        let hi = ((bearing + above - first) / step).floor().clamp(0.0, (BEAM_COUNT - 1) as f64);
        let (lo, hi) = if lo <= hi {
            (lo as usize, hi as usize)
        } else {
            (nearest as usize, nearest as usize)
        };
        let threshold = rho - radius_m - self.cfg.occlusion_margin_m;
        let mut occluding = 0usize;
        for i in lo..=hi {
            let hidden = match self.seg.beam_kind(i) {
                BeamKind::Invalid | BeamKind::TooClose => true,
                BeamKind::Return => self.seg.return_range_m(i) < threshold,
                BeamKind::NoReturn => false,
            };
            occluding += hidden as usize;
        }
        (occluding as f64) < self.cfg.occlusion_fraction * (hi + 1 - lo) as f64
    }

    fn apply(&mut self, time_s: f64, pose: Pose) {
        let window_mask = if self.cfg.confirm_window >= 32 {
            u32::MAX
        } else {
            (1u32 << self.cfg.confirm_window) - 1
        };
        for j in 0..MAX_TRACKS {
            if !self.tracks[j].active {
                continue;
            }
            let mut t = self.tracks[j];
            let mut updated = false;
            t.held = false;
            if let Some(m) = self.assigned[j] {
                let c = self.seg.clusters()[m];
                let u = self.uses[j][m];
                let done = match u {
                    PairUse::Hold => {
                        // Cut at both ends: its centroid slides as the cuts move, so it keeps
                        // the track alive without touching its state.
                        self.report.held += 1;
                        t.held = true;
                        true
                    }
                    PairUse::Centroid => {
                        let r = pair_r(&self.cfg, &c, t.extent_m);
                        // Both ends of a cluster are quantised to a beam: allow two arcs.
                        let threshold = self
                            .cfg
                            .reanchor_extent_change_m
                            .max(2.0 * c.range_m * beam_step_rad());
                        let reanchor = (c.extent_m - t.extent_m).abs() > threshold;
                        if reanchor {
                            t.filter.reanchor(cluster_z(&c), &r);
                            self.report.reanchored += 1;
                        }
                        reanchor || t.filter.update(cluster_z(&c), &r)
                    }
                    PairUse::End(k) => {
                        let (z, r) = t.measurement(&self.cfg, &c, u);
                        let ok = t.filter.update(z, &r);
                        if ok && !c.is_truncated() {
                            // Anchored on end k and now seen whole: move to the centroid.
                            let (e, _) = c.end(k);
                            t.filter.state[0] += c.centroid[0] - e[0];
                            t.filter.state[1] += c.centroid[1] - e[1];
                            t.anchor = Anchor::Centroid;
                        }
                        ok
                    }
                    PairUse::Reanchor(k) => {
                        let (e, r) = c.end(k);
                        t.filter.reanchor(e, &r);
                        t.anchor = Anchor::End(k);
                        t.offsets = [None, None];
                        t.offsets[k] = Some([0.0, 0.0]);
                        self.report.reanchored += 1;
                        true
                    }
                };
                if done {
                    updated = true;
                    t.hits = t.hits.saturating_add(1);
                    t.misses = 0;
                    t.history = (t.history << 1) | 1;
                    t.observed = t.observed.saturating_add(1);
                    t.observable = true;
                    if u != PairUse::Hold {
                        self.report.associated += 1;
                        t.last_update_s = time_s;
                    }
                    if !c.is_truncated() {
                        t.offsets = centroid_offsets(&c);
                        t.offsets_view_rad = pose.psi_rad + c.bearing_rad;
                    }
                    // A centroid track keeps the extent of its last whole view; an end track
                    // takes the visible part's.
                    if !c.is_truncated() || t.anchor != Anchor::Centroid {
                        t.extent_m = c.extent_m;
                        t.radius_m = c.radius_m;
                    }
                    t.span_m = t.span_m.max(c.extent_m);
                }
            }
            if !updated {
                let p = [t.filter.state[0], t.filter.state[1]];
                let span = match t.anchor {
                    Anchor::End(k) if self.cfg.occlusion_over_span => Some((k, t.span_m)),
                    _ => None,
                };
                if self.observable(pose, p, t.radius_m, span) {
                    self.report.missed += 1;
                    t.misses = t.misses.saturating_add(1);
                    t.history <<= 1;
                    t.observed = t.observed.saturating_add(1);
                    t.observable = true;
                } else {
                    self.report.unobservable += 1;
                    t.observable = false;
                }
            }
            let mut delete =
                !t.filter.is_finite() || time_s - t.last_update_s > self.cfg.max_coast_s;
            if !t.confirmed {
                let enough_hits = (t.history & window_mask).count_ones() >= self.cfg.confirm_hits;
                let p = &t.filter.covariance;
                let sigma_v = p[(2, 2)].max(p[(3, 3)]).sqrt();
                if enough_hits && sigma_v <= self.cfg.confirm_velocity_sigma_mps {
                    t.confirmed = true;
                    self.report.confirmed += 1;
                } else if (!t.observable && time_s - t.last_update_s > self.cfg.tentative_coast_s)
                    || (t.observed >= self.cfg.confirm_window && !enough_hits)
                {
                    // Not observable: deleted at once by default (`tentative_coast_s` = 0),
                    // else it coasts for that long.
                    delete = true;
                }
            } else if t.misses >= self.cfg.delete_misses {
                delete = true;
            }
            if delete {
                self.report.deleted += 1;
                t = Track::EMPTY;
            }
            self.tracks[j] = t;
        }
    }

    fn start_tracks(&mut self, time_s: f64, pose: Pose) {
        let n = self.seg.clusters().len();
        for m in 0..n {
            let c = self.seg.clusters()[m];
            // A clean cluster starts a centroid track, one cut at one end a track on its
            // uncut end; one cut at both ends starts none.
            let anchor = match (c.is_truncated(), c.single_uncut_end()) {
                (false, _) => Anchor::Centroid,
                (true, Some(k)) => Anchor::End(k),
                (true, None) => continue,
            };
            if self.used[m] || self.gated[m] {
                continue;
            }
            let Some(j) = self.tracks.iter().position(|t| !t.active) else {
                self.report.dropped_clusters += 1;
                continue;
            };
            let id = self.next_id;
            self.next_id = self.next_id.checked_add(1).unwrap_or(1);
            let (z, r, offsets) = match anchor {
                Anchor::Centroid => (cluster_z(&c), cluster_r(&c), centroid_offsets(&c)),
                Anchor::End(k) => {
                    let (e, r) = c.end(k);
                    let mut offsets = [None, None];
                    offsets[k] = Some([0.0, 0.0]);
                    (e, r, offsets)
                }
            };
            let filter = CvFilter::new(z, &r, self.cfg.initial_velocity_sigma_mps);
            let confirmed = self.cfg.confirm_hits <= 1
                && self.cfg.initial_velocity_sigma_mps <= self.cfg.confirm_velocity_sigma_mps;
            self.tracks[j] = Track {
                active: true,
                id,
                confirmed,
                filter,
                born_s: time_s,
                last_update_s: time_s,
                hits: 1,
                misses: 0,
                history: 1,
                observed: 1,
                extent_m: c.extent_m,
                radius_m: c.radius_m,
                span_m: c.extent_m,
                observable: true,
                held: false,
                anchor,
                offsets,
                offsets_view_rad: pose.psi_rad + c.bearing_rad,
            };
            self.report.started += 1;
            self.report.confirmed += confirmed as u32;
        }
    }

    fn write_output(&mut self, time_s: f64, pose: Pose) {
        let counts = self.seg.counts();
        let out = &mut self.out;
        out.scan = out.scan.saturating_add(1);
        out.time_s = time_s;
        out.pose = pose;
        out.rejected_beams = counts.rejected;
        out.rejected_beams_total = out.rejected_beams_total.saturating_add(counts.rejected.into());
        out.clusters = counts.clusters;
        out.dropped_clusters = self.report.dropped_clusters;
        out.tracks = [TrackEstimate::default(); MAX_TRACKS];
        let mut count = 0usize;
        for t in self.tracks.iter().filter(|t| t.active) {
            let status = match (t.confirmed, t.observable && !t.held) {
                (false, _) => TrackStatus::Tentative,
                (true, true) => TrackStatus::Confirmed,
                (true, false) => TrackStatus::Coasting,
            };
            let s = t.filter.state;
            let p = t.filter.covariance;
            let mut covariance = [[0.0; 4]; 4];
            for (r, row) in covariance.iter_mut().enumerate() {
                for (c, v) in row.iter_mut().enumerate() {
                    *v = p[(r, c)];
                }
            }
            out.tracks[count] = TrackEstimate {
                id: t.id,
                status: status as u32,
                x_m: s[0],
                y_m: s[1],
                vx_mps: s[2],
                vy_mps: s[3],
                covariance,
                age_s: time_s - t.born_s,
                time_since_update_s: time_s - t.last_update_s,
                hits: t.hits,
                misses: t.misses,
                extent_m: t.extent_m,
                radius_m: t.radius_m,
            };
            count += 1;
        }
        // Insertion sort by id (at most 32 entries, no allocation).
        for i in 1..count {
            let mut k = i;
            while k > 0 && out.tracks[k - 1].id > out.tracks[k].id {
                out.tracks.swap(k - 1, k);
                k -= 1;
            }
        }
        out.count = count as u32;
    }
}
