//! What a collision could have been foreseen from: the physical-limit analysis of failed
//! missions (`docs/evaluation.md`, "What is physically possible").
//!
//! For a mission that ended in a collision, [`analyse_collision`] names the obstacle that was
//! hit (the one closest to the hull at contact), finds every decision at which a sonar beam
//! actually returned from it (the beam's recorded range equals the ray's distance to that
//! obstacle, so a hidden or out-of-swath obstacle does not count), and classifies it:
//!
//! - [`Foresight::Unseen`]: no beam returned from it at any decision before contact. No
//!   sonar-only policy on this trajectory had any evidence of it.
//! - [`Foresight::Late`]: it was seen, but an omniscient planner (the expert of
//!   [`oracle_config`]: every obstacle within 300 m at any bearing with its true velocity)
//!   taking over at the first decision that saw it still hits it. Seen too late to be avoided,
//!   whatever the policy does from then on.
//! - [`Foresight::Avoidable`]: seen, and the omniscient takeover at the first sighting does not
//!   hit it. A policy that read the sonar well enough could have avoided this obstacle.
//!
//! Missions are pure functions of their map and policy, so the takeover replays the failed
//! mission exactly up to the first sighting (a fresh policy from the same factory) and then
//! hands the vehicle to the oracle. Unseen + late is the share of collisions that no
//! sonar-only policy could have prevented *on that trajectory*; a different policy would have
//! looked elsewhere, so this bounds what better reading of the same evidence can gain, not
//! what different exploration could.

use serde::{Deserialize, Serialize};
use shared_types::{BEAM_COUNT, MAX_RANGE_M, PolicyKind, beam_bearing_rad};
use uuv_dynamics::State;
use uuv_inference::policy::{Command, Observation};
use uuv_sonar::geometry::{self, Point};
use uuv_sonar::world::World;

use crate::expert::{Expert, ExpertConfig};
use crate::mission::{MissionPolicy, MissionResult, MissionSetup, Outcome, run_mission};

/// A beam counts as a return from the obstacle when its recorded range is within this of the
/// ray's distance to the obstacle, metres (the noise-free sonar is exact to f32 rounding; with
/// the noise model's documented 0.5 m sigma, 2 m keeps 4 sigma).
pub const RETURN_TOLERANCE_M: f64 = 2.0;

/// How foreseeable the obstacle that ended a mission was (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Foresight {
    /// No beam returned from it before contact.
    Unseen,
    /// Seen, but the omniscient takeover at the first sighting still hits it.
    Late,
    /// Seen, and the omniscient takeover at the first sighting avoids it.
    Avoidable,
}

impl Foresight {
    /// Label used in tables.
    pub fn label(self) -> &'static str {
        match self {
            Foresight::Unseen => "never seen",
            Foresight::Late => "seen too late",
            Foresight::Avoidable => "avoidable",
        }
    }
}

/// The analysis of one collision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CollisionAnalysis {
    /// Index of the obstacle that was hit (in the scenario's order).
    pub obstacle: usize,
    /// Its speed, m/s (0 for a static obstacle).
    pub obstacle_speed_mps: f64,
    /// Relative bearing of its centroid from the vehicle at contact, degrees in (-180, 180].
    pub bearing_at_contact_deg: f64,
    /// Time of contact, seconds.
    pub contact_s: f64,
    /// Time of the first decision whose scan returned from it.
    pub first_seen_s: Option<f64>,
    /// Time of the last decision whose scan returned from it.
    #[serde(default)]
    pub last_seen_s: Option<f64>,
    /// Decisions whose scan returned from it.
    pub seen_decisions: usize,
    /// Contact time minus first sighting, seconds.
    pub warning_s: Option<f64>,
    /// How the omniscient takeover at the first sighting ended (`None` when never seen).
    pub oracle_outcome: Option<String>,
    /// The class.
    pub foresight: Foresight,
}

/// The omniscient planner of the takeover: the expert's defaults, seeing every obstacle
/// within 300 m at any bearing, with true velocities.
pub fn oracle_config() -> ExpertConfig {
    ExpertConfig {
        sensing_range_m: 300.0,
        sensing_half_angle_deg: 180.0,
        near_range_m: 300.0,
        ..ExpertConfig::default()
    }
}

/// The obstacle closest to the hull centre at `(x, y)` (at the world's current time).
fn closest_obstacle(world: &World, p: Point) -> Option<usize> {
    (0..world.obstacle_count()).filter(|&i| !world.obstacle_vertices(i).is_empty()).min_by(
        |&a, &b| {
            let d = |i| geometry::boundary_distance(p, world.obstacle_vertices(i));
            d(a).total_cmp(&d(b))
        },
    )
}

/// Whether any beam of a scan taken from `pose_state` returned from polygon `v`.
pub fn scan_returned_from(v: &[Point], state: &State, ranges_m: &[f32; BEAM_COUNT]) -> bool {
    let o = [state.x, state.y];
    let n = v.len();
    if n < 2 {
        return false;
    }
    (0..BEAM_COUNT).any(|i| {
        let a = state.psi + beam_bearing_rad(i);
        let dir = [a.cos(), a.sin()];
        let mut d = f64::INFINITY;
        for j in 0..n {
            if let Some(t) = geometry::ray_segment(o, dir, v[j], v[(j + 1) % n]) {
                d = d.min(t);
            }
        }
        d < MAX_RANGE_M as f64 && (ranges_m[i] as f64 - d).abs() <= RETURN_TOLERANCE_M
    })
}

/// Relative bearing (degrees, in (-180, 180]) of `p` from a vehicle state.
fn bearing_deg(s: &State, p: Point) -> f64 {
    geometry::wrap_pi((p[1] - s.y).atan2(p[0] - s.x) - s.psi).to_degrees()
}

/// A policy that drives as `first` until decision `at`, then hands over to `second`.
struct Takeover {
    first: Box<dyn MissionPolicy>,
    second: Expert,
    at: u64,
}

impl MissionPolicy for Takeover {
    fn kind(&self) -> PolicyKind {
        self.first.kind()
    }
    fn reset(&mut self) {
        self.first.reset();
        self.second.reset();
    }
    fn decide(&mut self, obs: &Observation<'_>, world: &World) -> Command {
        if obs.cycle < self.at {
            self.first.decide(obs, world)
        } else {
            self.second.decide(obs, world)
        }
    }
    fn observe_state(&mut self, state: &State) {
        self.first.observe_state(state);
        self.second.observe_state(state);
    }
}

/// Classifies the collision that ended `result` (see the module documentation); `None` when
/// the mission did not end in a collision. `policy_for` must build the policy that flew
/// `result` (fresh, as for the original mission): the takeover replays it.
pub fn analyse_collision(
    setup: &MissionSetup,
    result: &MissionResult,
    policy_for: &(dyn Fn() -> Box<dyn MissionPolicy> + Sync),
) -> Option<CollisionAnalysis> {
    if result.outcome != Outcome::Collision {
        return None;
    }
    let mut world = World::new(&setup.scenario);
    world.set_time(result.duration_s);
    let s = result.final_state;
    let hit = closest_obstacle(&world, [s.x, s.y])?;
    let velocity = world.obstacle_velocity(hit);
    let bearing_at_contact_deg = bearing_deg(&s, world.obstacle_centroid(hit));
    let mut first_seen: Option<(u64, f64)> = None;
    let mut last_seen_s = None;
    let mut seen_decisions = 0;
    for st in &result.steps {
        world.set_time(st.time_s);
        if scan_returned_from(world.obstacle_vertices(hit), &st.state, &st.ranges_m) {
            seen_decisions += 1;
            first_seen.get_or_insert((st.cycle, st.time_s));
            last_seen_s = Some(st.time_s);
        }
    }
    let (foresight, oracle_outcome) = match first_seen {
        None => (Foresight::Unseen, None),
        Some((cycle, _)) => {
            let mut takeover = Takeover {
                first: policy_for(),
                second: Expert::new(oracle_config(), &setup.vehicle, &setup.control),
                at: cycle,
            };
            let replay = run_mission(setup, &mut takeover);
            let hit_again = replay.outcome == Outcome::Collision && {
                let mut w = World::new(&setup.scenario);
                w.set_time(replay.duration_s);
                let f = replay.final_state;
                closest_obstacle(&w, [f.x, f.y]) == Some(hit)
            };
            let class = if hit_again { Foresight::Late } else { Foresight::Avoidable };
            (class, Some(replay.outcome.as_str().to_string()))
        }
    };
    Some(CollisionAnalysis {
        obstacle: hit,
        obstacle_speed_mps: velocity[0].hypot(velocity[1]),
        bearing_at_contact_deg,
        contact_s: result.duration_s,
        first_seen_s: first_seen.map(|(_, t)| t),
        last_seen_s,
        seen_decisions,
        warning_s: first_seen.map(|(_, t)| result.duration_s - t),
        oracle_outcome,
        foresight,
    })
}

/// Collisions of a group by [`Foresight`] class.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ForesightCounts {
    /// Collisions analysed.
    pub analysed: usize,
    /// Of them, with an obstacle no beam had returned from.
    pub unseen: usize,
    /// Seen, but too late for the omniscient takeover.
    pub late: usize,
    /// Seen, and avoidable by the omniscient takeover.
    pub avoidable: usize,
    /// Collisions with a moving obstacle.
    pub moving: usize,
}

impl ForesightCounts {
    /// Counts a list of analyses.
    pub fn of<'a>(analyses: impl IntoIterator<Item = &'a CollisionAnalysis>) -> Self {
        let mut c = ForesightCounts::default();
        for a in analyses {
            c.analysed += 1;
            c.moving += usize::from(a.obstacle_speed_mps > 0.0);
            match a.foresight {
                Foresight::Unseen => c.unseen += 1,
                Foresight::Late => c.late += 1,
                Foresight::Avoidable => c.avoidable += 1,
            }
        }
        c
    }

    /// Collisions that no sonar-only policy could have prevented on the flown trajectory.
    pub fn unforeseeable(&self) -> usize {
        self.unseen + self.late
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use uuv_sonar::fls::Sonar;

    fn rect(cx: f64, cy: f64, half: f64) -> Vec<Point> {
        vec![
            [cx - half, cy - half],
            [cx + half, cy - half],
            [cx + half, cy + half],
            [cx - half, cy + half],
        ]
    }

    #[test]
    fn a_return_counts_only_when_the_beam_range_matches_the_obstacle() {
        let s = State { x: 0.0, y: 0.0, psi: 0.0, u: 2.0, v: 0.0, r: 0.0 };
        let ahead = rect(50.0, 0.0, 5.0);
        let mut ranges = [MAX_RANGE_M; BEAM_COUNT];
        assert!(!scan_returned_from(&ahead, &s, &ranges), "nothing returned: not seen");
        ranges[39] = 45.0; // the front face of the square, 45 m ahead
        assert!(scan_returned_from(&ahead, &s, &ranges));
        ranges[39] = 30.0; // something closer hides it
        assert!(!scan_returned_from(&ahead, &s, &ranges));
        let behind = rect(-50.0, 0.0, 5.0);
        ranges[39] = 45.0;
        assert!(!scan_returned_from(&behind, &s, &ranges), "behind the vehicle: outside the swath");
    }

    #[test]
    fn the_real_sonar_scan_returns_from_an_obstacle_in_the_swath() {
        let text = r#"
            name = "one block"
            [map]
            height_m = 400.0
            width_m = 400.0
            [start]
            x_m = 50.0
            y_m = 200.0
            heading_deg = 0.0
            speed_mps = 2.0
            [target]
            x_m = 350.0
            y_m = 200.0
            radius_m = 10.0
            [[obstacles]]
            shape = "rectangle"
            center = [150.0, 200.0]
            size = [20.0, 20.0]
        "#;
        let scenario = uuv_sonar::scenario::Scenario::from_toml_str(text, "test").unwrap();
        let world = World::new(&scenario);
        let sonar = Sonar::new(Default::default(), 0);
        let s = State { x: 50.0, y: 200.0, psi: 0.0, u: 2.0, v: 0.0, r: 0.0 };
        let mut ranges = [0.0f32; BEAM_COUNT];
        sonar.scan(&world, crate::mission::pose_of(&s), 0, &mut ranges);
        assert!(scan_returned_from(world.obstacle_vertices(0), &s, &ranges));
        let turned = State { psi: std::f64::consts::PI, ..s };
        sonar.scan(&world, crate::mission::pose_of(&turned), 0, &mut ranges);
        assert!(!scan_returned_from(world.obstacle_vertices(0), &turned, &ranges));
    }

    #[test]
    fn counts_add_up() {
        let a = |f, v| CollisionAnalysis {
            obstacle: 0,
            obstacle_speed_mps: v,
            bearing_at_contact_deg: 0.0,
            contact_s: 10.0,
            first_seen_s: None,
            last_seen_s: None,
            seen_decisions: 0,
            warning_s: None,
            oracle_outcome: None,
            foresight: f,
        };
        let list = [
            a(Foresight::Unseen, 4.0),
            a(Foresight::Late, 4.0),
            a(Foresight::Avoidable, 0.0),
            a(Foresight::Unseen, 0.0),
        ];
        let c = ForesightCounts::of(&list);
        assert_eq!((c.analysed, c.unseen, c.late, c.avoidable, c.moving), (4, 2, 1, 1, 2));
        assert_eq!(c.unforeseeable(), 3);
    }
}
