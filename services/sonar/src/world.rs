//! The world at a time t: obstacle geometry in closed form, collision, map exit, target.
//!
//! Motion rule: each obstacle translates rigidly (no rotation) with its constant velocity;
//! its reference point is its area centroid. Per axis, the centroid moves on the interval
//! where the obstacle's axis-aligned bounding box lies inside the map, `[lo, hi]`, and
//! bounces elastically at its ends (the velocity component flips sign when the bounding box
//! touches a map edge). In closed form, with `L = hi - lo` and `u = p0 + v t - lo`,
//! `m = u mod 2L`, the position is `lo + m` for `m <= L` and `lo + 2L - m` otherwise, so
//! [`World::set_time`] is exact and stateless: any `t` can be set in any order.
//!
//! Vehicle rules: the vehicle is a circle of radius `hull_radius_m` around its position.
//! It collides when the circle touches or overlaps an obstacle (distance from the centre
//! to the polygon `<= hull_radius_m`, or the centre inside); it is out of the map when the
//! circle is not wholly inside the map rectangle (`x - r < 0`, `x + r > height`, likewise
//! for y); it reached the target when the centre is within the target radius.

use crate::geometry::{self, Point};
use crate::scenario::{MapSpec, Scenario};

/// Per-obstacle data; vertices live in [`World`]'s flat arrays.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Body {
    /// First vertex index in the flat arrays.
    pub first: usize,
    /// Number of vertices.
    pub len: usize,
    /// Centroid at time 0.
    pub center0: Point,
    /// Velocity at time 0.
    pub velocity: Point,
    /// Centroid interval per axis on which it bounces.
    pub lo: Point,
    /// See `lo`.
    pub hi: Point,
    /// Radius of the bounding circle about the centroid.
    pub radius: f64,
    /// Centroid at the current time.
    pub center: Point,
    /// Velocity at the current time (sign flips at reflections).
    pub current_velocity: Point,
}

/// Result of [`World::status`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Status {
    /// The hull circle touches or overlaps an obstacle.
    pub collision: bool,
    /// The hull circle is not wholly inside the map.
    pub out_of_map: bool,
    /// The centre is within the target radius.
    pub target_reached: bool,
    /// Smallest distance from the hull circle to an obstacle boundary, metres; negative
    /// (penetration depth) when colliding; `f64::INFINITY` with no obstacles.
    pub clearance_m: f64,
    /// Distance from the centre to the target centre, metres.
    pub target_distance_m: f64,
}

impl Status {
    /// Whether the mission ends here (collision, out of map, or target reached).
    pub fn is_terminal(&self) -> bool {
        self.collision || self.out_of_map || self.target_reached
    }

    /// The message form for the runtime.
    pub fn to_message(&self, cycle: u64, sim_time_s: f64) -> shared_types::WorldStatus {
        shared_types::WorldStatus {
            cycle,
            sim_time_s,
            clearance_m: self.clearance_m,
            target_distance_m: self.target_distance_m,
            collision: self.collision as u8,
            out_of_map: self.out_of_map as u8,
            target_reached: self.target_reached as u8,
            _pad: [0; 5],
        }
    }
}

/// The simulated world: the scenario's obstacles (explicit and generated) at the current time.
///
/// All storage is allocated in [`World::new`]; [`World::set_time`], [`World::status`] and
/// the sonar's scan never allocate.
#[derive(Debug, Clone)]
pub struct World {
    scenario: Scenario,
    bodies: Vec<Body>,
    /// Vertex offsets from the centroid, flat.
    local: Vec<Point>,
    /// Vertices at the current time, flat.
    verts: Vec<Point>,
    time_s: f64,
}

/// Position on `[lo, hi]` bouncing from `p0` with velocity `v` at time `t`, and the current
/// velocity sign.
fn reflect(p0: f64, v: f64, t: f64, lo: f64, hi: f64) -> (f64, f64) {
    if v == 0.0 {
        return (p0, 0.0);
    }
    let l = hi - lo;
    if l <= 0.0 {
        return (lo, 0.0);
    }
    let m = (p0 + v * t - lo).rem_euclid(2.0 * l);
    if m <= l { (lo + m, v) } else { (lo + 2.0 * l - m, -v) }
}

impl World {
    /// Builds the world at time 0 from a (validated) scenario, expanding its `random` section.
    ///
    /// An unvalidated scenario never panics here, but its geometry may be meaningless.
    pub fn new(s: &Scenario) -> World {
        let obstacles = s.all_obstacles();
        let total: usize = obstacles.iter().map(|o| o.vertices().len()).sum();
        let mut bodies = Vec::with_capacity(obstacles.len());
        let mut local = Vec::with_capacity(total);
        let mut verts = Vec::with_capacity(total);
        let (h, w) = (s.map.height_m, s.map.width_m);
        for ob in &obstacles {
            let v = ob.vertices();
            let c = geometry::centroid(&v);
            let first = local.len();
            let (mut min, mut max) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
            let mut radius: f64 = 0.0;
            for p in &v {
                let d = geometry::sub(*p, c);
                for k in 0..2 {
                    min[k] = min[k].min(d[k]);
                    max[k] = max[k].max(d[k]);
                }
                radius = radius.max(geometry::norm(d));
                local.push(d);
                verts.push(*p);
            }
            let vel = ob.velocity();
            bodies.push(Body {
                first,
                len: v.len(),
                center0: c,
                velocity: vel,
                lo: [-min[0], -min[1]],
                hi: [h - max[0], w - max[1]],
                radius,
                center: c,
                current_velocity: vel,
            });
        }
        World { scenario: s.clone(), bodies, local, verts, time_s: 0.0 }
    }

    /// Moves every obstacle to time `t_s` (closed form; see the module docs).
    pub fn set_time(&mut self, t_s: f64) {
        self.time_s = t_s;
        for b in &mut self.bodies {
            if b.velocity == [0.0, 0.0] {
                continue;
            }
            let (x, vx) = reflect(b.center0[0], b.velocity[0], t_s, b.lo[0], b.hi[0]);
            let (y, vy) = reflect(b.center0[1], b.velocity[1], t_s, b.lo[1], b.hi[1]);
            b.center = [x, y];
            b.current_velocity = [vx, vy];
            for k in b.first..b.first + b.len {
                let d = self.local[k];
                self.verts[k] = [x + d[0], y + d[1]];
            }
        }
    }

    /// The current time, seconds.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// The scenario the world was built from.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The map size.
    pub fn map(&self) -> &MapSpec {
        &self.scenario.map
    }

    /// Number of obstacles (explicit and generated).
    pub fn obstacle_count(&self) -> usize {
        self.bodies.len()
    }

    /// Vertices of obstacle `i` at the current time. Panics if `i >= obstacle_count()`.
    pub fn obstacle_vertices(&self, i: usize) -> &[Point] {
        let b = &self.bodies[i];
        &self.verts[b.first..b.first + b.len]
    }

    /// Centroid of obstacle `i` at the current time. Panics if `i >= obstacle_count()`.
    pub fn obstacle_centroid(&self, i: usize) -> Point {
        self.bodies[i].center
    }

    /// Velocity of obstacle `i` at the current time (after reflections), m/s.
    /// Panics if `i >= obstacle_count()`.
    pub fn obstacle_velocity(&self, i: usize) -> Point {
        self.bodies[i].current_velocity
    }

    /// Radius of obstacle `i`'s bounding circle about its centroid, metres.
    /// Panics if `i >= obstacle_count()`.
    pub fn obstacle_bounding_radius(&self, i: usize) -> f64 {
        self.bodies[i].radius
    }

    pub(crate) fn bodies(&self) -> &[Body] {
        &self.bodies
    }

    pub(crate) fn verts_of(&self, b: &Body) -> &[Point] {
        &self.verts[b.first..b.first + b.len]
    }

    /// Signed distance from `p` to the nearest obstacle boundary (negative inside one);
    /// `f64::INFINITY` with no obstacles. Allocates nothing.
    pub fn signed_distance(&self, x_m: f64, y_m: f64) -> f64 {
        let p = [x_m, y_m];
        let mut best = f64::INFINITY;
        for b in &self.bodies {
            let dc = geometry::norm(geometry::sub(p, b.center));
            if dc - b.radius > best {
                continue;
            }
            let v = self.verts_of(b);
            let d = geometry::boundary_distance(p, v);
            let sd = if dc <= b.radius && geometry::point_in_polygon(p, v) { -d } else { d };
            best = best.min(sd);
        }
        best
    }

    /// Collision, map exit, target and clearance for a vehicle circle at `(x_m, y_m)` of
    /// radius `hull_radius_m` at the current time. Allocates nothing.
    pub fn status(&self, x_m: f64, y_m: f64, hull_radius_m: f64) -> Status {
        let r = hull_radius_m;
        let sd = self.signed_distance(x_m, y_m);
        let clearance = sd - r;
        let (h, w) = (self.scenario.map.height_m, self.scenario.map.width_m);
        let finite = x_m.is_finite() && y_m.is_finite();
        let out_of_map = !finite || x_m - r < 0.0 || x_m + r > h || y_m - r < 0.0 || y_m + r > w;
        let t = &self.scenario.target;
        let td = (x_m - t.x_m).hypot(y_m - t.y_m);
        Status {
            collision: !finite || clearance <= 0.0,
            out_of_map,
            target_reached: td <= t.radius_m,
            clearance_m: clearance,
            target_distance_m: td,
        }
    }

    /// The sonar slot's check of a control-tick state (k, j > 0): the world moved to that
    /// tick's time, the status at the state as a message, and whether the message must wake
    /// the supervisor (the end of the cycle, or a terminal status); the others are published
    /// quietly. One rule for `uuv-sonar` and every process in its slot. Allocates nothing.
    pub fn tick_status(
        &mut self,
        state: &shared_types::VehicleState,
        hull_radius_m: f64,
    ) -> (shared_types::WorldStatus, bool) {
        let t = shared_types::ipc::tick_time_s(state.cycle, state.tick);
        self.set_time(t);
        let status = self.status(state.x_m, state.y_m, hull_radius_m);
        let end_of_cycle = state.tick >= shared_types::CONTROL_TICKS_PER_DECISION;
        (status.to_message(state.cycle, t), end_of_cycle || status.is_terminal())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{Obstacle, StartSpec, TargetSpec};
    use shared_types::CONTROL_TICKS_PER_DECISION;

    fn scenario(obstacles: Vec<Obstacle>) -> Scenario {
        Scenario {
            name: "w".into(),
            map: MapSpec::default(),
            start: StartSpec { x_m: 100.0, y_m: 400.0, heading_deg: 0.0, speed_mps: 4.0 },
            target: TargetSpec { x_m: 1100.0, y_m: 400.0, radius_m: 10.0 },
            time_limit_s: 600.0,
            obstacles,
            random: None,
        }
    }

    #[test]
    fn a_tick_status_moves_the_world_and_wakes_only_at_the_end_or_on_a_terminal_status() {
        // A 20 m square moving east at 10 m/s from (300, 380): at t = 3.5 s it spans y 405..425.
        let ob = Obstacle::Rectangle {
            center: [300.0, 380.0],
            size: [20.0, 20.0],
            rotation_deg: 0.0,
            velocity: Some([0.0, 10.0]),
        };
        let mut w = World::new(&scenario(vec![ob]));
        let state = |tick: u32, x: f64, y: f64| shared_types::VehicleState {
            cycle: 3,
            tick,
            x_m: x,
            y_m: y,
            ..Default::default()
        };
        let (m, wake) = w.tick_status(&state(5, 100.0, 400.0), 1.0);
        assert!(!wake && m.collision == 0, "open water mid-cycle is quiet: {m:?}");
        assert_eq!((m.cycle, m.sim_time_s), (3, 3.5));
        assert_eq!(w.obstacle_centroid(0), [300.0, 415.0], "the world is at the tick's time");
        let (m, wake) = w.tick_status(&state(5, 300.0, 415.0), 1.0);
        assert!(wake && m.collision == 1, "a collision wakes the supervisor mid-cycle");
        let (m, wake) = w.tick_status(&state(CONTROL_TICKS_PER_DECISION, 100.0, 400.0), 1.0);
        assert!(wake && m.collision == 0 && m.sim_time_s == 4.0, "the end of the cycle: {m:?}");
    }

    #[test]
    fn reflection_is_closed_form_and_bounces_the_bounding_box() {
        // 20 m square centred at y 700 moving east at 10 m/s: the box touches y = 800 when
        // the centre is at 790, i.e. after 9 s; at 12 s it is back at 790 - 30 = 760.
        let ob = Obstacle::Rectangle {
            center: [600.0, 700.0],
            size: [20.0, 20.0],
            rotation_deg: 0.0,
            velocity: Some([0.0, 10.0]),
        };
        let mut w = World::new(&scenario(vec![ob]));
        w.set_time(12.0);
        let c = w.obstacle_centroid(0);
        assert!((c[0] - 600.0).abs() < 1e-9 && (c[1] - 760.0).abs() < 1e-9, "{c:?}");
        assert_eq!(w.obstacle_velocity(0), [0.0, -10.0]);
        // Bounce off y = 0 as well: the centre range is [10, 790] (length 780), period 156 s.
        w.set_time(12.0 + 156.0);
        assert!((w.obstacle_centroid(0)[1] - 760.0).abs() < 1e-9);
        w.set_time(9.0 + 78.0); // centre reached y = 10 (box touches y = 0)
        assert!((w.obstacle_centroid(0)[1] - 10.0).abs() < 1e-9);
        // Stateless: going back in time gives the start.
        w.set_time(0.0);
        assert_eq!(w.obstacle_centroid(0), [600.0, 700.0]);
        let v = w.obstacle_vertices(0);
        assert!(v.iter().all(|p| (p[1] - 700.0).abs() == 10.0));
    }

    #[test]
    fn status_collision_clearance_exit_and_target() {
        let w = World::new(&scenario(vec![Obstacle::rectangle([500.0, 400.0], [20.0, 40.0], 0.0)]));
        // South face at x = 490.
        let s = w.status(480.0, 400.0, 3.0);
        assert!(!s.collision && !s.out_of_map && !s.target_reached);
        assert!((s.clearance_m - 7.0).abs() < 1e-12);
        assert!(w.status(487.0, 400.0, 3.0).collision, "touching counts");
        let inside = w.status(500.0, 400.0, 3.0);
        assert!(inside.collision && (inside.clearance_m + 13.0).abs() < 1e-12);
        // Corner distance: corner (490, 380), point (480, 370): sqrt(200).
        let s = w.status(480.0, 370.0, 0.0);
        assert!((s.clearance_m - 200f64.sqrt()).abs() < 1e-12);
        assert!(w.status(2.0, 400.0, 3.0).out_of_map);
        assert!(!w.status(3.0, 400.0, 3.0).out_of_map);
        assert!(w.status(600.0, 798.0, 3.0).out_of_map);
        let t = w.status(1100.0, 410.0, 3.0);
        assert!(t.target_reached && t.target_distance_m == 10.0);
        assert!(!w.status(1100.0, 410.1, 3.0).target_reached);
        assert!(w.status(f64::NAN, 0.0, 1.0).out_of_map);
        let empty = World::new(&scenario(vec![]));
        assert_eq!(empty.status(600.0, 400.0, 1.0).clearance_m, f64::INFINITY);
    }

    #[test]
    fn concave_notch_is_free_space() {
        // U-shape opening south: notch x in [500, 540], y in [380, 420].
        let u = Obstacle::Polygon {
            vertices: vec![
                [500.0, 360.0],
                [560.0, 360.0],
                [560.0, 440.0],
                [500.0, 440.0],
                [500.0, 420.0],
                [540.0, 420.0],
                [540.0, 380.0],
                [500.0, 380.0],
            ],
            velocity: None,
        };
        let w = World::new(&scenario(vec![u]));
        let s = w.status(520.0, 400.0, 5.0);
        assert!(!s.collision);
        assert!((s.clearance_m - 15.0).abs() < 1e-12);
        assert!(w.status(550.0, 400.0, 0.0).collision);
    }
}
