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

/// The vehicle preset of the missions (`config/vehicles/npsauv.toml`).
pub fn mission_vehicle() -> uuv_dynamics::VehicleParams {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(uuv_dynamics::DEFAULT_VEHICLE_PATH);
    uuv_dynamics::VehicleParams::load(&path).expect("mission vehicle preset")
}

/// One decision of [`fly`]: the scan's index, the vehicle state it was taken from, the world
/// at that time, the scan and the tracker after it.
pub struct Decision<'a> {
    /// Scan index (time `k` s).
    pub k: usize,
    /// The vehicle state the scan was taken from.
    pub state: uuv_dynamics::State,
    /// The world at the scan's time.
    pub world: &'a World,
    /// The scan.
    pub ranges: &'a [f32; BEAM_COUNT],
    /// The tracker after the scan.
    pub tracker: &'a Tracker,
}

/// Flies the mission vehicle as the lab's missions do (`lab/src/mission.rs`): it starts at
/// (100, 400) heading north at 8 kn; at each 1 Hz decision the world moves to the decision
/// time, the project's sonar scans from the vehicle's pose, the tracker takes the scan, and
/// `heading_deg(k, state)` gives the heading setpoint (8 kn) that the 10 Hz controller flies
/// through the 3-DOF dynamics until the next decision. `each` sees every decision.
pub fn fly(
    scenario: &Scenario,
    cfg: TrackerConfig,
    scans: usize,
    heading_deg: impl Fn(usize, &uuv_dynamics::State) -> f64,
    mut each: impl FnMut(&Decision<'_>),
) -> Tracker {
    use shared_types::{CONTROL_RATE_HZ, CONTROL_TICKS_PER_DECISION, DECISION_PERIOD_S};
    let vehicle = mission_vehicle();
    let mut controller = uuv_control::HeadingSpeedController::new(
        &uuv_control::ControllerConfig::default(),
        &vehicle,
    );
    let mut state = uuv_dynamics::State::at_start(100.0, 400.0, 0.0, EIGHT_KNOTS);
    let mut world = World::new(scenario);
    let sonar = Sonar::new(SonarConfig::default(), 0);
    let mut tracker = Tracker::new(cfg).expect("config");
    let mut ranges = [0.0f32; BEAM_COUNT];
    let tick_dt = 1.0 / CONTROL_RATE_HZ;
    for k in 0..scans {
        let t = k as f64 * DECISION_PERIOD_S;
        world.set_time(t);
        let pose = Pose { x_m: state.x, y_m: state.y, psi_rad: state.psi };
        sonar.scan(&world, pose, k as u64, &mut ranges);
        tracker.update(t, pose, &ranges).expect("update");
        each(&Decision { k, state, world: &world, ranges: &ranges, tracker: &tracker });
        let setpoint = uuv_control::Setpoint {
            heading_rad: heading_deg(k, &state).to_radians(),
            speed_mps: EIGHT_KNOTS,
        };
        for _ in 0..CONTROL_TICKS_PER_DECISION {
            let thrust = controller.update(&state, &setpoint);
            state = uuv_dynamics::integrate(&vehicle, &state, thrust, tick_dt);
        }
    }
    tracker
}

/// Beams of `ranges` (taken from `pose` in `world`) that returned from obstacle `i`: the
/// project's sonar cast into a world holding obstacle `i` alone gives the same range.
pub fn beams_on_obstacle(
    scenario: &Scenario,
    i: usize,
    time_s: f64,
    pose: Pose,
    ranges: &[f32; BEAM_COUNT],
) -> Vec<usize> {
    let mut alone = scenario.clone();
    let keep = alone.all_obstacles()[i].clone();
    alone.obstacles = vec![keep];
    alone.random = None;
    let mut world = World::new(&alone);
    world.set_time(time_s);
    let mut own = [0.0f32; BEAM_COUNT];
    Sonar::new(SonarConfig::default(), 0).scan(&world, pose, 0, &mut own);
    (0..BEAM_COUNT)
        .filter(|&b| own[b] < shared_types::MAX_RANGE_M && (own[b] - ranges[b]).abs() < 1e-3)
        .collect()
}

/// The shipped setting for tracks that hold at the swath edge and through occlusion
/// (`services/tracker/robust.toml`).
pub fn robust() -> TrackerConfig {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("robust.toml");
    TrackerConfig::load(&path).expect("robust.toml")
}
