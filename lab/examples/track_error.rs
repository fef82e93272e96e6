//! What a sonar-bounded teacher believed about the obstacle that hit it: runs the expert with
//! an expert configuration on dynamic maps (`uuv_sonar::scenario::dynamic_map`, 60 rectangles
//! of which 30 move) and, for each collision, prints the decisions of the last `WINDOW`
//! seconds: the command (speed), the hit obstacle's relative bearing and range, and the
//! expert's estimate nearest to it (`Expert::planned_obstacles`: centroid and velocity as
//! planned with) against the truth, or `none` when no estimate was within 40 m.
//!
//! ```sh
//! cargo run --release -p uuv-lab --example track_error -- CONFIG SPEED_MPS MAP [MAP..]
//! cargo run --release -p uuv-lab --example track_error -- config/expert/spacetime.toml 4.12 1030
//! ```
//! Use validation or learning map seeds (e.g. 1000..), not the evaluation maps 0..300.

use anyhow::{Context, bail};
use shared_types::PolicyKind;
use uuv_control::ControllerConfig;
use uuv_dynamics::{State, VehicleParams};
use uuv_inference::policy::{Command, Observation};
use uuv_lab::expert::{Expert, ExpertConfig};
use uuv_lab::mission::{MissionPolicy, MissionSetup, Outcome, run_mission};
use uuv_sonar::fls::SonarConfig;
use uuv_sonar::geometry::{self, Point};
use uuv_sonar::scenario::dynamic_map;
use uuv_sonar::world::World;

const WINDOW_S: f64 = 40.0;

/// One decision as the expert saw it.
struct Row {
    time_s: f64,
    pose: [f64; 3],
    command: Command,
    estimates: Vec<(Point, Point)>,
    /// The tracker's tracks (a twin of the expert's, fed the same scans): id, position,
    /// velocity, hits, status code, time since update.
    tracks: Vec<(u32, Point, Point, u32, u32, f64)>,
    /// The scan's clusters: centroid, beams, cut at the port end, cut at the starboard end.
    clusters: Vec<(Point, usize, bool, bool)>,
}

/// The expert, recording what it planned with at every decision.
struct Recording {
    expert: Expert,
    tracker: uuv_tracker::Tracker,
    rows: Vec<Row>,
}

impl MissionPolicy for Recording {
    fn kind(&self) -> PolicyKind {
        self.expert.kind()
    }
    fn reset(&mut self) {
        self.expert.reset();
        self.rows.clear();
    }
    fn observe_state(&mut self, state: &State) {
        self.expert.observe_state(state);
    }
    fn decide(&mut self, obs: &Observation<'_>, world: &World) -> Command {
        let command = self.expert.decide(obs, world);
        let _ = self.tracker.update(obs.time_s, obs.pose, obs.ranges_m);
        let tracks = self
            .tracker
            .tracks()
            .tracks()
            .iter()
            .map(|t| (t.id, t.position(), t.velocity(), t.hits, t.status, t.time_since_update_s))
            .collect();
        let clusters = self
            .tracker
            .segmentation()
            .clusters()
            .iter()
            .map(|c| (c.centroid, c.beams(), c.truncated_start, c.truncated_end))
            .collect();
        self.rows.push(Row {
            time_s: obs.time_s,
            pose: [obs.pose.x_m, obs.pose.y_m, obs.pose.psi_rad],
            command,
            estimates: self.expert.planned_obstacles().collect(),
            tracks,
            clusters,
        });
        command
    }
}

fn bearing_deg(pose: [f64; 3], p: Point) -> f64 {
    let b = ((p[1] - pose[1]).atan2(p[0] - pose[0]) - pose[2]).to_degrees();
    (b + 540.0).rem_euclid(360.0) - 180.0
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 3 {
        bail!("usage: track_error CONFIG SPEED_MPS MAP [MAP..]");
    }
    let cfg =
        ExpertConfig::load(args[0].as_ref()).with_context(|| format!("loading {}", args[0]))?;
    let speed: f64 = args[1].parse().context("SPEED_MPS: a number")?;
    let vehicle = VehicleParams::load(uuv_dynamics::DEFAULT_VEHICLE_PATH.as_ref())
        .context("loading the default vehicle (run from the repository root)")?;
    let control = ControllerConfig::load(uuv_control::DEFAULT_CONTROL_PATH.as_ref())
        .context("loading the default controller config")?;
    for a in &args[2..] {
        let map: u64 = a.parse().with_context(|| format!("MAP {a}: an integer"))?;
        let setup = MissionSetup {
            scenario: dynamic_map(60, 30, speed, map),
            vehicle: vehicle.clone(),
            control: control.clone(),
            sonar: SonarConfig::default(),
            sonar_seed: 0,
        };
        let mut p = Recording {
            expert: Expert::new(cfg.clone(), &setup.vehicle, &setup.control),
            tracker: uuv_tracker::Tracker::new(cfg.tracker.clone())?,
            rows: Vec::new(),
        };
        let r = run_mission(&setup, &mut p);
        println!("map {map}: {} after {:.0} s", r.outcome.as_str(), r.duration_s);
        if r.outcome != Outcome::Collision {
            continue;
        }
        let mut world = World::new(&setup.scenario);
        world.set_time(r.duration_s);
        let f = [r.final_state.x, r.final_state.y];
        let hit = (0..world.obstacle_count())
            .min_by(|&i, &j| {
                let d = |k| geometry::norm(geometry::sub(world.obstacle_centroid(k), f));
                d(i).total_cmp(&d(j))
            })
            .context("a collision with no obstacle")?;
        let v = world.obstacle_velocity(hit);
        println!(
            "  obstacle #{hit}, velocity ({:.2}, {:.2}) m/s; t, speed cmd, bearing, range, \
             estimate error (m), estimated velocity",
            v[0], v[1]
        );
        for row in p.rows.iter().filter(|r0| r0.time_s >= r.duration_s - WINDOW_S) {
            world.set_time(row.time_s);
            let c = world.obstacle_centroid(hit);
            let rel = geometry::sub(c, [row.pose[0], row.pose[1]]);
            let near = row
                .estimates
                .iter()
                .map(|&(e, ev)| (geometry::norm(geometry::sub(e, c)), ev))
                .filter(|(d, _)| *d < 40.0)
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let est = match near {
                Some((d, ev)) => format!("{d:5.1} m  v ({:5.2}, {:5.2})", ev[0], ev[1]),
                None => "none".into(),
            };
            println!(
                "  {:5.0} s  {:4.2} m/s  {:5.0} deg  {:5.0} m  {est}",
                row.time_s,
                row.command.speed_mps,
                bearing_deg(row.pose, c),
                geometry::norm(rel)
            );
            let verts = world.obstacle_vertices(hit);
            for &(q, beams, cut0, cut1) in &row.clusters {
                let d = geometry::boundary_distance(q, verts);
                if d < 15.0 || geometry::point_in_polygon(q, verts) {
                    println!(
                        "           cluster at {d:4.1} m from it: {beams} beams, cut port \
                         {cut0} starboard {cut1}"
                    );
                }
            }
            for &(id, q, tv, hits, status, since) in &row.tracks {
                let d = geometry::boundary_distance(q, verts);
                if d < 15.0 || geometry::point_in_polygon(q, verts) {
                    println!(
                        "           track {id} at {d:4.1} m from it: v ({:5.2}, {:5.2}) hits \
                         {hits} status {status} updated {since:.0} s ago",
                        tv[0], tv[1]
                    );
                }
            }
        }
    }
    Ok(())
}
