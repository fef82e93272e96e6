//! Where collisions on dynamic maps come from: runs a policy on the dynamic statistical maps
//! (`uuv_sonar::scenario::dynamic_map`, 60 rectangles of which 30 move at 8 kn) and, for each
//! collision, prints the relative bearing of the obstacle that was hit and whether it was
//! inside the sonar swath (+-60 deg, 120 m) at any decision of the last 10 s.
//!
//! ```sh
//! cargo run --release -p uuv-lab --example collision_geometry -- POLICY MAPS [FIRST_MAP] [MODEL]
//! # POLICY: cnn | expert | expert-static (the expert blind to velocities)
//! cargo run --release -p uuv-lab --example collision_geometry -- cnn 300
//! ```

use anyhow::{Context, bail};
use uuv_control::ControllerConfig;
use uuv_dynamics::VehicleParams;
use uuv_inference::model::Model;
use uuv_inference::policy::CnnPolicy;
use uuv_lab::expert::{Expert, ExpertConfig};
use uuv_lab::mission::{MissionPolicy, MissionSetup, Outcome, SensorOnly, run_mission};
use uuv_sonar::fls::SonarConfig;
use uuv_sonar::geometry;
use uuv_sonar::scenario::{EIGHT_KNOTS_MPS, dynamic_map};
use uuv_sonar::world::World;

/// Relative bearing (degrees, in (-180, 180]) of `p` seen from `(x, y)` heading `psi`.
fn bearing_deg(x: f64, y: f64, psi: f64, p: [f64; 2]) -> f64 {
    let b = ((p[1] - y).atan2(p[0] - x) - psi).to_degrees();
    (b + 540.0).rem_euclid(360.0) - 180.0
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let policy = args.first().map(String::as_str).unwrap_or("cnn").to_string();
    let maps: u64 = args.get(1).map_or(Ok(100), |a| a.parse()).context("MAPS: an integer")?;
    let first: u64 = args.get(2).map_or(Ok(0), |a| a.parse()).context("FIRST_MAP: an integer")?;
    let model_path =
        args.get(3).cloned().unwrap_or(uuv_inference::model::DEFAULT_MODEL_PATH.into());
    let vehicle = VehicleParams::load(uuv_dynamics::DEFAULT_VEHICLE_PATH.as_ref())
        .context("loading the default vehicle (run from the repository root)")?;
    let control = ControllerConfig::load(uuv_control::DEFAULT_CONTROL_PATH.as_ref())
        .context("loading the default controller config")?;
    let model =
        Model::load(model_path.as_ref()).with_context(|| format!("loading {model_path}"))?;
    if !matches!(policy.as_str(), "cnn" | "expert" | "expert-static") {
        bail!("POLICY `{policy}`: expected cnn, expert or expert-static");
    }
    let (mut front, mut side, mut rear, mut unseen, mut moving_hits, mut collisions) =
        (0, 0, 0, 0, 0, 0);
    for seed in first..first + maps {
        let scenario = dynamic_map(60, 30, EIGHT_KNOTS_MPS, seed);
        let setup = MissionSetup {
            scenario: scenario.clone(),
            vehicle: vehicle.clone(),
            control: control.clone(),
            sonar: SonarConfig::default(),
            sonar_seed: 0,
        };
        let mut p: Box<dyn MissionPolicy> = match policy.as_str() {
            "cnn" => Box::new(SensorOnly(CnnPolicy::new(model.clone())?)),
            "expert" => Box::new(Expert::new(ExpertConfig::default(), &vehicle, &control)),
            _ => Box::new(Expert::new(
                ExpertConfig { assume_static: true, ..ExpertConfig::default() },
                &vehicle,
                &control,
            )),
        };
        let r = run_mission(&setup, p.as_mut());
        if r.outcome != Outcome::Collision {
            continue;
        }
        collisions += 1;
        let mut world = World::new(&scenario);
        world.set_time(r.duration_s);
        let s = r.final_state;
        let hit = (0..world.obstacle_count())
            .min_by(|&a, &b| {
                let d = |i| geometry::boundary_distance([s.x, s.y], world.obstacle_vertices(i));
                d(a).total_cmp(&d(b))
            })
            .context("a collision needs an obstacle")?;
        let brg = bearing_deg(s.x, s.y, s.psi, world.obstacle_centroid(hit));
        let moving = world.obstacle_velocity(hit) != [0.0, 0.0];
        moving_hits += usize::from(moving);
        let mut seen = false;
        for st in r.steps.iter().rev().take(10) {
            world.set_time(st.time_s);
            let (x, y, psi) = (st.state.x, st.state.y, st.state.psi);
            let d = geometry::boundary_distance([x, y], world.obstacle_vertices(hit));
            seen |= d < 120.0 && bearing_deg(x, y, psi, world.obstacle_centroid(hit)).abs() < 62.0;
        }
        unseen += usize::from(!seen);
        let kind = match brg.abs() {
            b if b < 60.0 => {
                front += 1;
                "front"
            }
            b if b < 120.0 => {
                side += 1;
                "side"
            }
            _ => {
                rear += 1;
                "rear"
            }
        };
        println!(
            "map seed {seed}: collision at {:.0} s with obstacle {hit} ({}) at bearing {brg:.0} deg ({kind}); in the swath during the last 10 s: {seen}",
            r.duration_s,
            if moving { "moving" } else { "static" }
        );
    }
    println!(
        "{policy}: {collisions} collisions on {maps} maps; {moving_hits} with moving obstacles; hit from the front (|bearing| < 60 deg) {front}, side {side}, rear {rear}; never in the swath during the last 10 s: {unseen}"
    );
    Ok(())
}
