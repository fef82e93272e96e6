//! The speed-aware space-time planner of the expert (`planner = "spacetime"`; design and
//! measured figures: `docs/expert.md`, "The space-time planner").
//!
//! A plan is two segments: a first, commanded one (a heading setpoint from the expert's fan,
//! or the previous plan, at one of `first_speeds` of cruise, down to a stop) rolled out for
//! `first_segment_s` through the real controller and vehicle model, then a continuation (a
//! heading relative to the first, or straight at the target, at one of `second_speeds`) rolled
//! out to the horizon with a kinematic model bounded by the controller's turn-rate limit and
//! speed loop. Every sample is checked against the obstacles the expert knows, moved on by
//! their estimated velocities (reflected at the map edges like the world moves them) and
//! swept by their uncertainty: the clearance shrinks by `sigma_scale * max(sigma_v, floor) *
//! (age + tau)`, capped, where `sigma_v` is the velocity estimate's standard deviation and
//! `age` the time since the obstacle was last seen. A plan whose clearance drops below the
//! hard margin before `hard_horizon_s` is unsafe; unsafe plans are ranked by how late they
//! first break the margin (the latest-caught state first), so when no plan is safe the
//! vehicle takes the one that stays free longest. A plan is safe only with a continuation, so
//! the state the first segment commits to always has an escape (stop, turn or go on) that
//! the predicted obstacles do not catch within the hard horizon.

use serde::{Deserialize, Serialize};
use uuv_control::Setpoint;
use uuv_dynamics::State;
use uuv_sonar::geometry::{self, Point};

use super::{Ctx, Expert, wrap};

/// Settings of the space-time planner (the `[spacetime]` table of an expert config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SpacetimeConfig {
    /// Duration of the first, commanded segment, seconds.
    pub first_segment_s: f64,
    /// Speeds of the first segment, fractions of cruise speed (0: stop).
    pub first_speeds: Vec<f64>,
    /// Heading changes of the continuation relative to the first segment's setpoint, degrees
    /// (the bearing to the target, from where the first segment ends, is always tried too).
    pub second_yaws_deg: Vec<f64>,
    /// Speeds of the continuation, fractions of cruise speed (0: hold at rest, tried with
    /// the first heading only).
    pub second_speeds: Vec<f64>,
    /// Clearance checks of the continuation, every this many seconds.
    pub second_check_s: f64,
    /// A plan that breaks the hard margin before this time is unsafe; later breaks only cost
    /// (`w_late_violation` per metre inside the margin), seconds.
    pub hard_horizon_s: f64,
    /// Cost per metre a sample after `hard_horizon_s` is inside the hard margin.
    pub w_late_violation: f64,
    /// Smallest velocity standard deviation assumed for a known obstacle, m/s.
    pub velocity_sigma_floor_mps: f64,
    /// Velocity standard deviation of an obstacle seen without a velocity estimate yet, m/s.
    pub unknown_velocity_sigma_mps: f64,
    /// The uncertainty sweep: this many standard deviations of the velocity times the
    /// prediction time.
    pub sigma_scale: f64,
    /// The sweep never exceeds this, metres.
    pub max_inflation_m: f64,
    /// Only obstacles whose estimated speed is at least this are swept, m/s (0: every
    /// obstacle; the tracker gives static walls velocity sigmas of 0.3-1.4 m/s, and swept
    /// they close gaps).
    pub sweep_min_speed_mps: f64,
    /// Move the estimates on with reflections at the map edges (the world does).
    pub reflect_at_map_edges: bool,
    /// Weight of a decrease of the speed command against the previous one, per (m/s)^2.
    pub w_speed_change: f64,
    /// Weight of an increase of the speed command against the previous one, per (m/s)^2
    /// (a cost here holds a stopped vehicle at rest: the deadlock of docs/expert.md).
    pub w_speed_increase: f64,
    /// Cost of time lost to slowing: per second of the plan, times the shortfall of the
    /// surge speed below cruise as a fraction of cruise (1 for a second at rest). The soft
    /// clearance cost is a time integral, so without this a plan that waits in open water
    /// is cheaper than one that moves through clutter, every second anew (the deadlock).
    pub w_time: f64,
    /// The cost of time grows by this fraction of `w_time` per consecutive decision already
    /// spent below cruise (waiting gets dearer the longer it lasts).
    pub w_wait_growth: f64,
    /// Unseen space: weight of the exposure to an obstacle that could enter from space the
    /// scans have not shown free (outside the swath, beyond or behind the returns), per
    /// metre-second inside the hard margin of its reach (0: unseen space is empty).
    pub w_unseen: f64,
    /// Speed at which an unseen obstacle may come out of unseen space (the world's maximum),
    /// m/s.
    pub unseen_speed_mps: f64,
    /// The exposure counts over the first this many seconds of a plan (the braking window;
    /// over the whole horizon every plan is exposed), seconds.
    pub unseen_horizon_s: f64,
    /// Cell of the unseen-space grid, metres.
    pub unseen_cell_m: f64,
}

impl Default for SpacetimeConfig {
    fn default() -> Self {
        Self {
            first_segment_s: 6.0,
            first_speeds: vec![1.0, 0.5, 0.0],
            second_yaws_deg: vec![0.0, -30.0, 30.0, -60.0, 60.0, -90.0, 90.0],
            second_speeds: vec![1.0, 0.5, 0.0],
            second_check_s: 1.0,
            hard_horizon_s: 16.0,
            w_late_violation: 20.0,
            velocity_sigma_floor_mps: 0.2,
            unknown_velocity_sigma_mps: 1.0,
            sigma_scale: 1.0,
            max_inflation_m: 15.0,
            sweep_min_speed_mps: 0.0,
            reflect_at_map_edges: true,
            w_speed_change: 1.0,
            w_speed_increase: 0.0,
            w_time: 0.0,
            w_wait_growth: 0.0,
            w_unseen: 0.0,
            unseen_speed_mps: 4.115_555_555_555_556,
            unseen_horizon_s: 6.0,
            unseen_cell_m: 5.0,
        }
    }
}

/// Position on `[lo, hi]` after `t` seconds from `p0` at velocity `v`, bouncing at both ends,
/// and the velocity then (the world's reflection, `uuv_sonar::world`).
pub(super) fn reflect_axis(p0: f64, v: f64, t: f64, lo: f64, hi: f64) -> (f64, f64) {
    let l = hi - lo;
    if v == 0.0 || l.is_nan() || l <= 0.0 || !t.is_finite() {
        return (p0 + v * t, v);
    }
    let m = (p0.clamp(lo, hi) + v * t - lo).rem_euclid(2.0 * l);
    if m <= l { (lo + m, v) } else { (lo + 2.0 * l - m, -v) }
}

/// Where an obstacle the scans have not shown could be: a grid over the map holding each
/// cell's distance to the set of points that may be occupied by an unseen obstacle now. That
/// set starts as the whole map, grows at `unseen_speed_mps` between scans, and loses what
/// each scan shows free (every beam up to one cell short of its return, or its full range).
#[derive(Debug, Clone, Default)]
pub(super) struct UnseenField {
    cell: f64,
    nx: usize,
    ny: usize,
    dist: Vec<f32>,
    free: Vec<bool>,
    last_t: Option<f64>,
}

impl UnseenField {
    /// Forgets everything (a new mission).
    pub(super) fn reset(&mut self) {
        self.dist.clear();
        self.last_t = None;
    }

    /// Takes one scan from `pose` at time `t`.
    pub(super) fn update(
        &mut self,
        t: f64,
        pose: (Point, f64),
        ranges: &[f32; shared_types::BEAM_COUNT],
        map: [f64; 2],
        st: &SpacetimeConfig,
    ) {
        let cell = st.unseen_cell_m.max(0.5);
        let (nx, ny) =
            ((map[0] / cell).ceil().max(1.0) as usize, (map[1] / cell).ceil().max(1.0) as usize);
        if self.dist.len() != nx * ny || self.cell != cell {
            *self = UnseenField {
                cell,
                nx,
                ny,
                dist: vec![0.0; nx * ny],
                free: vec![false; nx * ny],
                last_t: None,
            };
        }
        let dt = self.last_t.map_or(0.0, |l| (t - l).max(0.0));
        self.last_t = Some(t);
        let grow = (st.unseen_speed_mps.max(0.0) * dt) as f32;
        self.free.iter_mut().for_each(|f| *f = false);
        let (o, psi) = pose;
        for (i, &r) in ranges.iter().enumerate() {
            let a = psi + shared_types::beam_bearing_rad(i);
            let dir = [a.cos(), a.sin()];
            let r = f64::from(r).clamp(0.0, f64::from(shared_types::MAX_RANGE_M));
            let reach = if r >= f64::from(shared_types::MAX_RANGE_M) { r } else { r - cell };
            let mut d = 0.0;
            while d <= reach {
                if let Some(k) = self.index([o[0] + dir[0] * d, o[1] + dir[1] * d]) {
                    self.free[k] = true;
                }
                d += 0.5 * cell;
            }
        }
        for k in 0..self.dist.len() {
            let possibly = self.dist[k] - grow <= 0.0 && !self.free[k];
            self.dist[k] = if possibly { 0.0 } else { f32::INFINITY };
        }
        // Two-pass chamfer distance (8 neighbours).
        let (c, dg) = (cell as f32, (cell * std::f64::consts::SQRT_2) as f32);
        let (nx, ny) = (self.nx, self.ny);
        for i in 0..nx {
            for j in 0..ny {
                let mut v = self.dist[i * ny + j];
                if i > 0 {
                    v = v.min(self.dist[(i - 1) * ny + j] + c);
                    if j > 0 {
                        v = v.min(self.dist[(i - 1) * ny + j - 1] + dg);
                    }
                    if j + 1 < ny {
                        v = v.min(self.dist[(i - 1) * ny + j + 1] + dg);
                    }
                }
                if j > 0 {
                    v = v.min(self.dist[i * ny + j - 1] + c);
                }
                self.dist[i * ny + j] = v;
            }
        }
        for i in (0..nx).rev() {
            for j in (0..ny).rev() {
                let mut v = self.dist[i * ny + j];
                if i + 1 < nx {
                    v = v.min(self.dist[(i + 1) * ny + j] + c);
                    if j > 0 {
                        v = v.min(self.dist[(i + 1) * ny + j - 1] + dg);
                    }
                    if j + 1 < ny {
                        v = v.min(self.dist[(i + 1) * ny + j + 1] + dg);
                    }
                }
                if j + 1 < ny {
                    v = v.min(self.dist[i * ny + j + 1] + c);
                }
                self.dist[i * ny + j] = v;
            }
        }
    }

    fn index(&self, p: Point) -> Option<usize> {
        if !(p[0] >= 0.0 && p[1] >= 0.0) {
            return None;
        }
        let (i, j) = ((p[0] / self.cell) as usize, (p[1] / self.cell) as usize);
        (i < self.nx && j < self.ny).then_some(i * self.ny + j)
    }

    /// Distance from `p` to space an unseen obstacle may occupy now, metres (infinite
    /// before the first scan or off the map).
    pub(super) fn distance(&self, p: Point) -> f64 {
        self.index(p).map_or(f64::INFINITY, |k| f64::from(self.dist[k]))
    }
}

/// One scored plan.
#[derive(Debug, Clone, Copy)]
struct Plan {
    heading: f64,
    speed: f64,
    cost: f64,
    /// Time the plan first breaks the hard margin before the hard horizon (infinite: safe).
    violation_s: f64,
}

impl Plan {
    fn better_than(&self, other: &Plan) -> bool {
        if self.violation_s != other.violation_s {
            return self.violation_s > other.violation_s;
        }
        self.cost < other.cost
    }
}

/// What a rollout accumulated up to some point.
#[derive(Debug, Clone, Copy)]
struct Acc {
    soft: f64,
    unseen: f64,
    late: f64,
    /// Seconds lost to slowing (integral of the surge shortfall below cruise over cruise).
    slow: f64,
    violation_s: f64,
    reached_at: Option<f64>,
}

impl Expert {
    /// The space-time plan for this decision: (heading setpoint, speed command).
    pub(super) fn plan_spacetime(&mut self, s0: &State, ctx: &Ctx, cruise: f64) -> (f64, f64) {
        let st = self.cfg.spacetime.clone();
        let n = self.cfg.yaw_candidates_deg.len();
        let mut best: Option<Plan> = None;
        let mut keep: Option<Plan> = None;
        for &frac in &st.first_speeds {
            let speed = cruise * frac.max(0.0);
            for c in 0..=n {
                let heading = if c < n {
                    s0.psi + self.cfg.yaw_candidates_deg[c].to_radians()
                } else {
                    match self.prev_heading {
                        Some(h) => s0.psi + wrap(h - s0.psi),
                        None => continue,
                    }
                };
                let plan = self.score_plan(s0, heading, speed, ctx, cruise, &st);
                let is_prev = c == n && self.prev_speed.is_some_and(|p| (p - speed).abs() < 1e-9);
                if is_prev {
                    keep = Some(plan);
                }
                if best.as_ref().is_none_or(|b| plan.better_than(b)) {
                    best = Some(plan);
                }
            }
        }
        let Some(mut chosen) = best else { return (s0.psi, cruise) };
        if let Some(k) = keep
            && k.violation_s == chosen.violation_s
            && k.cost <= chosen.cost + self.cfg.hysteresis
        {
            chosen = k;
        }
        (chosen.heading, chosen.speed)
    }

    /// Rolls the first segment out and scores it with its best continuation.
    fn score_plan(
        &self,
        s0: &State,
        heading: f64,
        speed: f64,
        ctx: &Ctx,
        cruise: f64,
        st: &SpacetimeConfig,
    ) -> Plan {
        let cfg = &self.cfg;
        let sp = Setpoint { heading_rad: heading, speed_mps: speed };
        let mut ctrl = self.controller.clone();
        ctrl.reset();
        let mut s = *s0;
        let horizon = cfg.horizon_s.max(0.1);
        let t1 = st.first_segment_s.clamp(0.1, horizon);
        let ticks = (t1 * 10.0).round().max(1.0) as u32;
        let every = cfg.check_every_ticks.max(1);
        let dt_check = every as f64 * 0.1;
        let mut acc = Acc {
            soft: 0.0,
            unseen: 0.0,
            late: 0.0,
            slow: 0.0,
            violation_s: f64::INFINITY,
            reached_at: None,
        };
        let shortfall =
            |u: f64| if cruise > 0.0 { (1.0 - u / cruise).clamp(0.0, 1.0) } else { 0.0 };
        for tick in 1..=ticks {
            let thrust = ctrl.update(&s, &sp);
            s = uuv_dynamics::integrate(&self.rollout_vehicle, &s, thrust, 0.1);
            acc.slow += shortfall(s.u) * 0.1;
            if tick % every != 0 && tick != ticks {
                continue;
            }
            let tau = tick as f64 * 0.1;
            if self.sample(&mut acc, [s.x, s.y], tau, dt_check, ctx, st) {
                break;
            }
        }
        // Terms of the commanded segment.
        let mut base = 0.0;
        if let Some(h) = self.prev_heading {
            let d = wrap(heading - h);
            base += cfg.w_change * d * d;
        }
        let y = wrap(heading - s0.psi);
        base += cfg.w_yaw * y * y;
        if let Some(p) = self.prev_speed {
            let d = speed - p;
            let w = if d < 0.0 { st.w_speed_change } else { st.w_speed_increase };
            base += w * d * d;
        }
        if acc.reached_at.is_some() || acc.violation_s.is_finite() {
            // Reached or already unsafe within the first segment: no continuation needed.
            let cost = base + self.terminal_cost(&acc, &s, horizon, speed, ctx);
            return Plan { heading, speed, cost, violation_s: acc.violation_s };
        }
        let t1 = ticks as f64 * 0.1;
        let rate = self.controller.turn_rate_limit(s.u.max(0.0));
        let gain = self.controller.config().heading_gain_per_s;
        let speed_gain = self.controller.config().speed_gain_per_s;
        let to_target = geometry::sub(ctx.target, [s.x, s.y]);
        let target_heading = s.psi + wrap(to_target[1].atan2(to_target[0]) - s.psi);
        let mut best: Option<(f64, f64)> = None; // (violation_s, cost)
        let options = st.second_yaws_deg.len() + 1;
        for &frac in &st.second_speeds {
            let u2 = cruise * frac.max(0.0);
            for o in 0..options {
                // Held at rest the vehicle cannot turn: one continuation is enough.
                if u2 == 0.0 && o > 0 {
                    break;
                }
                let h2 = if o < st.second_yaws_deg.len() {
                    heading + st.second_yaws_deg[o].to_radians()
                } else {
                    target_heading
                };
                let mut a = acc;
                let mut k = s;
                let step = st.second_check_s.max(0.1);
                let sub = (step / 0.25).ceil().max(1.0) as u32;
                let mut tau = t1;
                while tau < horizon - 1e-9 {
                    let dt = step.min(horizon - tau);
                    let hs = dt / sub as f64;
                    for _ in 0..sub {
                        let r = (gain * wrap(h2 - k.psi)).clamp(-rate, rate);
                        k.psi += r * hs;
                        k.u += speed_gain * (u2 - k.u) * hs;
                        k.x += k.u * k.psi.cos() * hs;
                        k.y += k.u * k.psi.sin() * hs;
                        a.slow += shortfall(k.u) * hs;
                    }
                    tau += dt;
                    if self.sample(&mut a, [k.x, k.y], tau, dt, ctx, st) {
                        break;
                    }
                }
                let cost = base + self.terminal_cost(&a, &k, horizon, u2, ctx);
                let cand = (a.violation_s, cost);
                let better = match best {
                    None => true,
                    Some(b) => cand.0 > b.0 || (cand.0 == b.0 && cand.1 < b.1),
                };
                if better {
                    best = Some(cand);
                }
            }
        }
        let (violation_s, cost) = best.unwrap_or((acc.violation_s, base));
        Plan { heading, speed, cost, violation_s }
    }

    /// Checks one sample of a rollout; true when the rollout should stop (target reached, or
    /// unsafe).
    fn sample(
        &self,
        acc: &mut Acc,
        p: Point,
        tau: f64,
        dt: f64,
        ctx: &Ctx,
        st: &SpacetimeConfig,
    ) -> bool {
        let cfg = &self.cfg;
        let c = self.swept_clearance(p, tau, ctx.map, st);
        if c < cfg.soft_clearance_m {
            let e = cfg.soft_clearance_m - c;
            acc.soft += e * e * dt;
        }
        if c < cfg.hard_margin_m {
            if tau <= st.hard_horizon_s {
                acc.violation_s = tau;
                return true;
            }
            acc.late += (cfg.hard_margin_m - c) * dt;
        }
        if st.w_unseen > 0.0
            && tau <= st.unseen_horizon_s
            && let Some(field) = self.unseen.as_ref()
        {
            let reach = field.distance(p) - st.unseen_speed_mps * tau - self.hull_radius_m;
            if reach < cfg.hard_margin_m {
                acc.unseen += (cfg.hard_margin_m - reach) * dt;
            }
        }
        if geometry::norm(geometry::sub(p, ctx.target)) <= ctx.target_radius {
            acc.reached_at = Some(tau);
            return true;
        }
        false
    }

    /// Progress and look-ahead terms at the end of a plan (as the fan planner scores them).
    fn terminal_cost(&self, acc: &Acc, s: &State, horizon: f64, speed: f64, ctx: &Ctx) -> f64 {
        let cfg = &self.cfg;
        let st = &self.cfg.spacetime;
        let wait = 1.0 + st.w_wait_growth.max(0.0) * f64::from(self.slow_decisions);
        let mut cost = cfg.w_clearance * acc.soft
            + st.w_late_violation * acc.late
            + st.w_unseen * acc.unseen
            + st.w_time * wait * acc.slow;
        let p = [s.x, s.y];
        if let Some(t) = acc.reached_at {
            cost -= cfg.w_distance * speed * (horizon - t);
            return cost;
        }
        let to_target = geometry::sub(ctx.target, p);
        let dist = geometry::norm(to_target);
        cost += cfg.w_distance * dist;
        let bearing = wrap(to_target[1].atan2(to_target[0]) - s.psi);
        cost += cfg.w_heading * bearing.abs();
        let free = self.free_distance(p, s.psi, horizon, cfg.lookahead_m.min(dist));
        cost += cfg.w_lookahead * (cfg.lookahead_m.min(dist) - free).max(0.0);
        cost
    }

    /// Clearance of the hull at `p`, `tau` seconds ahead, to the known obstacles moved on by
    /// their velocities (reflected at the map edges) and swept by their uncertainty, and to
    /// the map edges.
    fn swept_clearance(&self, p: Point, tau: f64, map: [f64; 2], st: &SpacetimeConfig) -> f64 {
        let cap = self.cfg.soft_clearance_m.max(self.cfg.hard_margin_m) + self.hull_radius_m + 1.0;
        let mut c = p[0].min(map[0] - p[0]).min(p[1]).min(map[1] - p[1]).min(cap);
        for t in &self.tracked {
            let moving = t.velocity != [0.0, 0.0];
            let swept = geometry::norm(t.velocity) >= st.sweep_min_speed_mps;
            let sigma = if swept && (moving || t.sigma_v > 0.0) {
                t.sigma_v.max(st.velocity_sigma_floor_mps)
            } else {
                0.0
            };
            let sweep = (st.sigma_scale * sigma * (t.age_s + tau)).clamp(0.0, st.max_inflation_m);
            let centre = if !moving {
                t.center
            } else if st.reflect_at_map_edges {
                [
                    reflect_axis(t.center[0], t.velocity[0], tau, t.lo[0], t.hi[0]).0,
                    reflect_axis(t.center[1], t.velocity[1], tau, t.lo[1], t.hi[1]).0,
                ]
            } else {
                [t.center[0] + t.velocity[0] * tau, t.center[1] + t.velocity[1] * tau]
            };
            let q = [p[0] - (centre[0] - t.center[0]), p[1] - (centre[1] - t.center[1])];
            let dc = geometry::norm(geometry::sub(q, t.center));
            if dc - t.radius - sweep >= c {
                continue;
            }
            let v = &self.verts[t.start..t.end];
            let d = geometry::boundary_distance(q, v);
            let inside = dc <= t.radius && geometry::point_in_polygon(q, v);
            c = c.min(if inside { -d } else { d } - sweep);
        }
        c - self.hull_radius_m
    }
}

#[cfg(test)]
mod tests {
    use super::reflect_axis;

    #[test]
    fn reflection_matches_the_world() {
        // Centre range [10, 90], from 80 at +4 m/s: 10 m to the wall, then back.
        let (p, v) = reflect_axis(80.0, 4.0, 5.0, 10.0, 90.0);
        assert!((p - 80.0).abs() < 1e-9 && v == -4.0, "{p} {v}");
        let (p, v) = reflect_axis(80.0, 4.0, 1.0, 10.0, 90.0);
        assert!((p - 84.0).abs() < 1e-9 && v == 4.0);
        // Static or degenerate: unchanged.
        assert_eq!(reflect_axis(5.0, 0.0, 3.0, 0.0, 10.0), (5.0, 0.0));
    }
}
