//! The forward-looking-sonar model (DESIGN.md "Sonar (FLS) contract").
//!
//! Beam `i` leaves the sonar head, which sits at the pose position (the vehicle's centre),
//! along relative bearing [`shared_types::beam_bearing_rad`]`(i)` from the heading. Its
//! range is the exact distance (f64 ray/segment intersection, then rounded to f32) to the
//! first obstacle boundary it crosses, exactly [`MAX_RANGE_M`] when none is within 120 m,
//! and 0 on every beam when the head is inside (or on the boundary of) an obstacle. Map edges
//! are not obstacles: the sea does not end at the map border, and leaving the map is a
//! mission outcome judged by [`crate::world::World::status`], not something the sonar sees.
//!
//! Speed: obstacles whose bounding circle is beyond 120 m or whose angular interval misses
//! the swath are skipped; each remaining edge is intersected only with the beams inside its
//! own angular interval. A scan allocates nothing.
//!
//! Noise (off by default) is stateless per cycle: the generator is `ChaCha8Rng` seeded with
//! `seed` on stream `cycle`, so cycle k gives the same noise in any process and in any order.
//! Every beam draws one uniform (dropout) and one standard normal (range) in beam order,
//! whether it has a return or not. A return is dropped (reads 120 m) with probability
//! `dropout_probability`, else gets Gaussian noise of `range_sigma_m` and is clamped to
//! `[0, 120]`; a no-return is never changed, and an inside-obstacle scan stays all zero.
//! With `false_return_probability` q > 0 every beam then draws two more uniforms (u, v) from
//! a second generator (seed `seed ^ 0x66616c7365`, stream `cycle`): with probability q it
//! reads a false return (clutter, a fish, multipath) at `v` times its reading, i.e. uniformly
//! between the head and the first surface (or 120 m). The first generator's draws do not
//! depend on q, so adding false returns keeps the other noise exactly.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use shared_types::{BEAM_COUNT, BEAM_SPACING_DEG, MAX_RANGE_M, Pose, SWATH_DEG, beam_bearing_rad};

use crate::geometry::{self, Point};
use crate::world::World;

/// Errors of sonar configuration.
#[derive(Debug, thiserror::Error)]
pub enum SonarError {
    /// A configuration value is out of range.
    #[error("sonar config: field `{field}`: {reason}")]
    Invalid {
        /// The field name.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
}

/// Sonar noise settings. The default is noise-free.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SonarConfig {
    /// Standard deviation of the Gaussian range noise, metres (0 = off).
    pub range_sigma_m: f64,
    /// Probability that a return is lost (reads 120 m), in `[0, 1]` (0 = off).
    pub dropout_probability: f64,
    /// Probability that a beam reads a false return nearer than what it sees, in `[0, 1]`
    /// (0 = off; see the module docs).
    pub false_return_probability: f64,
}

impl SonarConfig {
    /// Checks that sigma is finite and >= 0 and the probability in `[0, 1]`.
    pub fn validate(&self) -> Result<(), SonarError> {
        if !(self.range_sigma_m.is_finite() && self.range_sigma_m >= 0.0) {
            return Err(SonarError::Invalid {
                field: "range_sigma_m",
                reason: format!("must be finite and >= 0, got {}", self.range_sigma_m),
            });
        }
        if !(0.0..=1.0).contains(&self.dropout_probability) {
            return Err(SonarError::Invalid {
                field: "dropout_probability",
                reason: format!("must be in [0, 1], got {}", self.dropout_probability),
            });
        }
        if !(0.0..=1.0).contains(&self.false_return_probability) {
            return Err(SonarError::Invalid {
                field: "false_return_probability",
                reason: format!("must be in [0, 1], got {}", self.false_return_probability),
            });
        }
        Ok(())
    }

    fn noisy(&self) -> bool {
        self.range_sigma_m > 0.0
            || self.dropout_probability > 0.0
            || self.false_return_probability > 0.0
    }
}

/// The FLS model: beam geometry, noise settings and seed.
#[derive(Debug, Clone)]
pub struct Sonar {
    cfg: SonarConfig,
    seed: u64,
    /// `(cos, sin)` of each beam's relative bearing.
    beam_cs: [[f64; 2]; BEAM_COUNT],
}

const MAX_RANGE: f64 = MAX_RANGE_M as f64;

impl Sonar {
    /// A sonar with the given noise settings and noise seed. Out-of-range settings are
    /// sanitised (non-finite or negative sigma -> 0, probability clamped to `[0, 1]`, NaN -> 0);
    /// call [`SonarConfig::validate`] first to report them instead.
    pub fn new(cfg: SonarConfig, seed: u64) -> Self {
        let sigma = if cfg.range_sigma_m.is_finite() && cfg.range_sigma_m > 0.0 {
            cfg.range_sigma_m
        } else {
            0.0
        };
        let probability = |p: f64| if p.is_nan() { 0.0 } else { p.clamp(0.0, 1.0) };
        let p = probability(cfg.dropout_probability);
        let q = probability(cfg.false_return_probability);
        let mut beam_cs = [[0.0; 2]; BEAM_COUNT];
        for (i, cs) in beam_cs.iter_mut().enumerate() {
            let (s, c) = beam_bearing_rad(i).sin_cos();
            *cs = [c, s];
        }
        let cfg = SonarConfig {
            range_sigma_m: sigma,
            dropout_probability: p,
            false_return_probability: q,
        };
        Sonar { cfg, seed, beam_cs }
    }

    /// The (sanitised) noise settings.
    pub fn config(&self) -> &SonarConfig {
        &self.cfg
    }

    /// Scans `world` at its current time from `pose` for decision `cycle` into `out`
    /// (beam 0 port-most). A non-finite pose reads all zeros, like a head inside an
    /// obstacle. Allocates nothing.
    pub fn scan(&self, world: &World, pose: Pose, cycle: u64, out: &mut [f32; BEAM_COUNT]) {
        if !self.scan_exact(world, pose, out) {
            return;
        }
        if self.cfg.noisy() {
            self.add_noise(cycle, out);
        }
    }

    /// Noise-free scan; returns false (all zeros written) when the head is inside an obstacle.
    fn scan_exact(&self, world: &World, pose: Pose, out: &mut [f32; BEAM_COUNT]) -> bool {
        if !(pose.x_m.is_finite() && pose.y_m.is_finite() && pose.psi_rad.is_finite()) {
            out.fill(0.0);
            return false;
        }
        let o: Point = [pose.x_m, pose.y_m];
        let psi = pose.psi_rad;
        let (sp, cp) = psi.sin_cos();
        let mut dirs = [[0.0f64; 2]; BEAM_COUNT];
        for (d, [cb, sb]) in dirs.iter_mut().zip(self.beam_cs) {
            *d = [cp * cb - sp * sb, sp * cb + cp * sb];
        }
        let mut range = [MAX_RANGE; BEAM_COUNT];

        let first = beam_bearing_rad(0);
        let step = BEAM_SPACING_DEG.to_radians();
        let half_swath = (SWATH_DEG / 2.0).to_radians();
        const EPS: f64 = 1e-9;
        let rel_angle = |p: Point| geometry::wrap_pi((p[1] - o[1]).atan2(p[0] - o[0]) - psi);

        for b in world.bodies() {
            let dc = geometry::sub(b.center, o);
            let d = geometry::norm(dc);
            if d - b.radius >= MAX_RANGE {
                continue;
            }
            let verts = world.verts_of(b);
            if d <= b.radius {
                if geometry::point_in_polygon(o, verts) {
                    out.fill(0.0);
                    return false;
                }
            } else {
                // Angular cull on the bounding circle.
                let bearing = geometry::wrap_pi(dc[1].atan2(dc[0]) - psi);
                let half = (b.radius / d).asin();
                if bearing.abs() - half > half_swath {
                    continue;
                }
            }
            let n = verts.len();
            if n < 2 {
                continue;
            }
            let mut a = verts[n - 1];
            let mut ang_a = rel_angle(a);
            for &v in verts {
                let ang_v = rel_angle(v);
                let delta = geometry::wrap_pi(ang_v - ang_a);
                let lo = ang_a + delta.min(0.0);
                let hi = ang_a + delta.max(0.0);
                // The interval is shorter than pi: at most one 2-pi shift can meet the swath.
                let shift = if hi > std::f64::consts::PI {
                    -std::f64::consts::TAU
                } else if lo < -std::f64::consts::PI {
                    std::f64::consts::TAU
                } else {
                    0.0
                };
                for s in [0.0, shift] {
                    let (lo, hi) = (lo + s, hi + s);
                    if hi < -half_swath - EPS || lo > half_swath + EPS {
                        continue;
                    }
                    let i0 = ((lo - EPS - first) / step).ceil().max(0.0) as usize;
                    let i1 = ((hi + EPS - first) / step).floor();
                    if i1 < 0.0 {
                        continue;
                    }
                    let i1 = (i1 as usize).min(BEAM_COUNT - 1);
                    for i in i0..=i1 {
                        if let Some(t) = geometry::ray_segment(o, dirs[i], a, v)
                            && t < range[i]
                        {
                            range[i] = t;
                        }
                    }
                    if shift == 0.0 {
                        break;
                    }
                }
                a = v;
                ang_a = ang_v;
            }
        }
        for (o, r) in out.iter_mut().zip(range) {
            *o = if r >= MAX_RANGE { MAX_RANGE_M } else { (r as f32).min(MAX_RANGE_M) };
        }
        true
    }

    fn add_noise(&self, cycle: u64, out: &mut [f32; BEAM_COUNT]) {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(cycle);
        let sigma = self.cfg.range_sigma_m;
        let p = self.cfg.dropout_probability;
        let q = self.cfg.false_return_probability;
        // False returns draw from their own stream ("false" in ASCII), so enabling them
        // leaves the range noise and the dropouts of every beam as they were.
        let mut clutter = ChaCha8Rng::seed_from_u64(self.seed ^ 0x66_616c_7365);
        clutter.set_stream(cycle);
        for r in out.iter_mut() {
            let u: f64 = rng.random();
            let z: f64 = rng.sample(StandardNormal);
            if *r < MAX_RANGE_M {
                *r = if u < p {
                    MAX_RANGE_M
                } else {
                    ((*r as f64 + sigma * z) as f32).clamp(0.0, MAX_RANGE_M)
                };
            }
            if q > 0.0 {
                let (uf, v): (f64, f64) = (clutter.random(), clutter.random());
                if uf < q {
                    *r = (v * f64::from(*r)) as f32;
                }
            }
        }
    }
}
