//! The space-time teacher (`planner = "spacetime"`, `config/expert/spacetime.toml`) on
//! constructed worlds: it yields to an obstacle crossing its corridor where the
//! constant-heading, constant-speed planner collides, it holds short of a dead end instead of
//! committing into it, it does not wait forever in front of static clutter it can pass (the
//! deadlock of the first version), and it is deterministic.

use std::path::Path;

use uuv_control::ControllerConfig;
use uuv_dynamics::VehicleParams;
use uuv_lab::expert::{Expert, ExpertConfig, Planner, SpacetimeConfig};
use uuv_lab::mission::{MissionResult, MissionSetup, Outcome, run_mission};
use uuv_sonar::fls::SonarConfig;
use uuv_sonar::scenario::{MapSpec, Obstacle, Scenario, StartSpec, TargetSpec};

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

fn setup(obstacles: Vec<Obstacle>, time_limit_s: f64) -> MissionSetup {
    let vehicle = VehicleParams::load(&Path::new(ROOT).join(uuv_dynamics::DEFAULT_VEHICLE_PATH))
        .expect("vehicle preset");
    let control = ControllerConfig::load(&Path::new(ROOT).join(uuv_control::DEFAULT_CONTROL_PATH))
        .expect("controller config");
    let scenario = Scenario {
        name: "constructed".into(),
        map: MapSpec::default(),
        start: StartSpec { x_m: 100.0, y_m: 400.0, heading_deg: 0.0, speed_mps: 4.115 },
        target: TargetSpec { x_m: 600.0, y_m: 400.0, radius_m: 10.0 },
        time_limit_s,
        obstacles,
        random: None,
    };
    MissionSetup { scenario, vehicle, control, sonar: SonarConfig::default(), sonar_seed: 0 }
}

/// A 24 m wide corridor along x from 150 to 500 m (walls 6 m thick at y 385 and 415).
fn corridor() -> Vec<Obstacle> {
    vec![
        Obstacle::rectangle([325.0, 382.0], [350.0, 6.0], 0.0),
        Obstacle::rectangle([325.0, 418.0], [350.0, 6.0], 0.0),
    ]
}

fn spacetime() -> ExpertConfig {
    ExpertConfig::load(&Path::new(ROOT).join("config/expert/spacetime.toml"))
        .expect("config/expert/spacetime.toml")
}

fn run(setup: &MissionSetup, cfg: ExpertConfig) -> MissionResult {
    let mut e = Expert::new(cfg, &setup.vehicle, &setup.control);
    run_mission(setup, &mut e)
}

/// A 30 x 20 m rectangle crossing the corridor westward at 4 m/s, at x 300 when the vehicle
/// would get there at cruise speed (about 48 s).
fn crossing_world() -> MissionSetup {
    let mut obstacles = corridor();
    obstacles.push(Obstacle::Rectangle {
        center: [300.0, 592.0],
        size: [30.0, 20.0],
        rotation_deg: 0.0,
        velocity: Some([0.0, -4.0]),
    });
    setup(obstacles, 400.0)
}

#[test]
fn the_shipped_config_selects_the_spacetime_planner_and_rejects_unknown_keys() {
    let cfg = spacetime();
    assert_eq!(cfg.planner, Planner::Spacetime);
    let bad = "planner = \"spacetime\"\n[spacetime]\nfirst_segment_seconds = 3.0\n";
    let err = toml::from_str::<ExpertConfig>(bad).expect_err("unknown key must be rejected");
    assert!(err.to_string().contains("first_segment_seconds"), "{err}");
}

/// The planner on exact knowledge of what it has seen (privileged perception): the test of
/// its space-time logic. With the tracker's estimates and the uncertainty sweep on
/// (`sigma_scale = 1`) it held at the corridor's mouth until the time limit: the walls'
/// velocity uncertainty, swept over 16 s, closed the corridor (docs/expert.md).
fn spacetime_on_exact_estimates() -> ExpertConfig {
    ExpertConfig { perception: uuv_lab::expert::Perception::Privileged, ..spacetime() }
}

#[test]
fn it_yields_to_an_obstacle_crossing_its_corridor_where_the_constant_plan_collides() {
    let world = crossing_world();
    // The same teacher with one constant heading and speed held over the horizon.
    let constant =
        ExpertConfig { planner: Planner::Fan, speed_fractions: vec![1.0], ..spacetime() };
    let fan = run(
        &world,
        ExpertConfig { perception: uuv_lab::expert::Perception::Privileged, ..constant },
    );
    assert_eq!(fan.outcome, Outcome::Collision, "the constant plan must be caught");

    let r = run(&world, spacetime_on_exact_estimates());
    assert_eq!(r.outcome, Outcome::Reached, "min clearance {}", r.min_clearance_m);
    // It slowed down for the crosser (well below cruise) and then went on.
    let slowest = r.steps.iter().map(|s| s.state.u).fold(f64::INFINITY, f64::min);
    assert!(slowest < 2.0, "slowest surge {slowest}");
    assert!(r.steps.iter().any(|s| s.command.speed_mps < 2.0));
}

#[test]
fn it_holds_short_of_a_dead_end_instead_of_committing_into_it() {
    // The corridor closed at x 400: driving on at cruise is clear for the first segment but
    // has no continuation that avoids the end wall; the teacher comes to rest in front of it.
    let mut obstacles = corridor();
    obstacles.push(Obstacle::rectangle([403.0, 400.0], [6.0, 40.0], 0.0));
    let world = setup(obstacles, 150.0);
    let r = run(&world, spacetime());
    assert_ne!(r.outcome, Outcome::Collision, "min clearance {}", r.min_clearance_m);
    assert!(r.min_clearance_m > 0.0, "min clearance {}", r.min_clearance_m);
    let last = r.steps.last().expect("steps");
    assert!(last.state.u.abs() < 0.5, "still moving at {} m/s", last.state.u);
    assert!(last.state.x < 400.0);
}

/// Two 24 m squares leaving a 20 m gap across the straight line to the target, in open water.
fn gap_world() -> MissionSetup {
    setup(
        vec![
            Obstacle::rectangle([270.0, 378.0], [24.0, 24.0], 0.0),
            Obstacle::rectangle([270.0, 422.0], [24.0, 24.0], 0.0),
        ],
        200.0,
    )
}

#[test]
fn it_does_not_wait_forever_in_front_of_static_clutter() {
    let world = gap_world();
    let shipped = spacetime();
    // The planner as first shipped: no cost of time and restarting charged like slowing. The
    // soft clearance cost is a time integral, so stopping in open water short of the gap
    // scored cheaper than every plan through or round it, decision after decision: it came
    // to rest about 60 m short and stayed there (static Table 1: 99.0 / 93.7 / 83.0 %, every
    // miss a timeout).
    let first = ExpertConfig {
        spacetime: SpacetimeConfig {
            w_time: 0.0,
            w_wait_growth: 0.0,
            w_speed_increase: shipped.spacetime.w_speed_change,
            ..shipped.spacetime.clone()
        },
        ..shipped.clone()
    };
    let r = run(&world, first);
    assert_eq!(r.outcome, Outcome::Timeout, "min clearance {}", r.min_clearance_m);
    let last = r.steps.last().expect("steps");
    assert!(last.state.u.abs() < 0.1 && last.state.x < 250.0, "{:?}", last.state);

    let r = run(&world, shipped);
    assert_eq!(r.outcome, Outcome::Reached, "min clearance {}", r.min_clearance_m);
    assert!(r.min_clearance_m > 0.0);
    // Nothing moves: it never slowed to wait.
    let slowest = r.steps.iter().map(|s| s.state.u).fold(f64::INFINITY, f64::min);
    assert!(slowest > 0.5, "slowest surge {slowest}");
}

#[test]
fn it_is_deterministic() {
    let world = crossing_world();
    let a = run(&world, spacetime());
    let b = run(&world, spacetime());
    assert!(a.same_trajectory(&b));
}
