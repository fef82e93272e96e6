//! Shared helpers of the tracker tests: scenarios from TOML, scans along straight-line poses.
#![allow(dead_code)]

use shared_types::{BEAM_COUNT, Pose};
use uuv_sonar::{Scenario, Sonar, SonarConfig, World};
use uuv_tracker::{ObstacleTracks, TrackEstimate, Tracker, TrackerConfig};

/// 8 knots, m/s.
pub const EIGHT_KNOTS: f64 = uuv_sonar::scenario::EIGHT_KNOTS_MPS;

/// A scenario on the default 800 x 1200 m map with the vehicle starting at (100, 400) and
/// the given `[[obstacles]]` TOML.
pub fn scenario(obstacles_toml: &str) -> Scenario {
    let text = format!(
        "name = \"tracker-test\"\n[start]\nx_m = 100.0\ny_m = 400.0\n[target]\nx_m = 1100.0\n\
         y_m = 400.0\n{obstacles_toml}"
    );
    Scenario::from_toml_str(&text, "tracker-test").expect("test scenario")
}

/// A rectangle obstacle table.
pub fn rect(center: [f64; 2], size: [f64; 2], rotation_deg: f64, velocity: [f64; 2]) -> String {
    format!(
        "[[obstacles]]\nshape = \"rectangle\"\ncenter = [{:?}, {:?}]\nsize = [{:?}, {:?}]\n\
         rotation_deg = {:?}\nvelocity = [{:?}, {:?}]\n",
        center[0], center[1], size[0], size[1], rotation_deg, velocity[0], velocity[1]
    )
}

/// Vehicle heading north from (100, 400) at `speed` m/s: pose at time t.
pub fn north_pose(speed: f64, t: f64) -> Pose {
    Pose { x_m: 100.0 + speed * t, y_m: 400.0, psi_rad: 0.0 }
}

/// Runs the tracker on noise-free scans at t = 0, 1, ..., scans - 1 with poses `pose(t)`,
/// calling `each(k, world, &set)` after every scan.
pub fn run(
    scenario: &Scenario,
    cfg: TrackerConfig,
    scans: usize,
    pose: impl Fn(f64) -> Pose,
    each: impl FnMut(usize, &World, &ObstacleTracks),
) -> Tracker {
    run_with_sonar(scenario, cfg, SonarConfig::default(), 0, scans, pose, each)
}

/// [`run`] through a sonar with `sonar`'s noise model (seeded with `seed`).
pub fn run_with_sonar(
    scenario: &Scenario,
    cfg: TrackerConfig,
    sonar: SonarConfig,
    seed: u64,
    scans: usize,
    pose: impl Fn(f64) -> Pose,
    mut each: impl FnMut(usize, &World, &ObstacleTracks),
) -> Tracker {
    let mut world = World::new(scenario);
    let sonar = Sonar::new(sonar, seed);
    let mut tracker = Tracker::new(cfg).expect("config");
    let mut ranges = [0.0f32; BEAM_COUNT];
    for k in 0..scans {
        let t = k as f64;
        world.set_time(t);
        let p = pose(t);
        sonar.scan(&world, p, k as u64, &mut ranges);
        let set = tracker.update(t, p, &ranges).expect("update");
        each(k, &world, set);
    }
    tracker
}

/// The track nearest to `p` (any status) within `max_m`.
pub fn nearest(set: &ObstacleTracks, p: [f64; 2], max_m: f64) -> Option<TrackEstimate> {
    set.tracks()
        .iter()
        .map(|t| (t, (t.x_m - p[0]).hypot(t.y_m - p[1])))
        .filter(|(_, d)| *d <= max_m)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(t, _)| *t)
}

/// Velocity error norm, m/s.
pub fn velocity_error(t: &TrackEstimate, truth: [f64; 2]) -> f64 {
    (t.vx_mps - truth[0]).hypot(t.vy_mps - truth[1])
}
