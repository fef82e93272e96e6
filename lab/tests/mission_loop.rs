//! The mission loop: outcome detection, the decision cycle's bookkeeping, determinism.

use std::path::Path;

use shared_types::PolicyKind;
use uuv_control::ControllerConfig;
use uuv_dynamics::VehicleParams;
use uuv_inference::policy::{Command, Observation, StraightToTarget};
use uuv_lab::expert::{Expert, ExpertConfig};
use uuv_lab::mission::{
    MissionPolicy, MissionSetup, Outcome, SensorOnly, run_many, run_mission, run_mission_with_hook,
    write_trace_csv,
};
use uuv_sonar::fls::SonarConfig;
use uuv_sonar::scenario::{Obstacle, Scenario, learning_map};
use uuv_sonar::world::World;

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

fn setup(scenario: Scenario) -> MissionSetup {
    let vehicle = VehicleParams::load(&Path::new(ROOT).join(uuv_dynamics::DEFAULT_VEHICLE_PATH))
        .expect("vehicle preset");
    let control = ControllerConfig::load(&Path::new(ROOT).join(uuv_control::DEFAULT_CONTROL_PATH))
        .expect("controller config");
    MissionSetup { scenario, vehicle, control, sonar: SonarConfig::default(), sonar_seed: 7 }
}

/// Always the same command.
struct Constant(Command);
impl MissionPolicy for Constant {
    fn kind(&self) -> PolicyKind {
        PolicyKind::Classical
    }
    fn reset(&mut self) {}
    fn decide(&mut self, _obs: &Observation<'_>, _world: &World) -> Command {
        self.0
    }
}

const CRUISE: f64 = 4.115;

#[test]
fn straight_line_into_a_wall_collides_at_the_wall() {
    let mut sc = learning_map(0, 1);
    // A wall across the whole path, 290 m ahead of the start (x 390..410).
    sc.obstacles.push(Obstacle::rectangle([400.0, 400.0], [20.0, 600.0], 0.0));
    let s = setup(sc);
    let hull = s.vehicle.hull_radius_m;
    let r = run_mission(&s, &mut Constant(Command { yaw_delta_rad: 0.0, speed_mps: CRUISE }));
    assert_eq!(r.outcome, Outcome::Collision);
    // Detected at the 10 Hz tick where the hull touches: within one tick (~0.42 m) of x 390.
    let front = r.final_state.x + hull;
    assert!((390.0..390.5).contains(&front), "hull front at {front}");
    assert!(r.min_clearance_m <= 0.0);
    assert!((r.final_state.y - 400.0).abs() < 1e-6, "went straight: y {}", r.final_state.y);
    // The duration is a tick time, not a decision time.
    let ticks = r.duration_s * 10.0;
    assert!((ticks - ticks.round()).abs() < 1e-9);
    assert!((60.0..80.0).contains(&r.duration_s), "duration {}", r.duration_s);
    // The sonar saw the wall dead ahead on the last decision.
    let last = r.steps.last().unwrap();
    let ahead = last.ranges_m[39].min(last.ranges_m[40]) as f64;
    assert!((ahead - (390.0 - last.state.x)).abs() < 0.5, "range {ahead} at x {}", last.state.x);
}

#[test]
fn empty_map_straight_to_target_reaches_it() {
    let s = setup(learning_map(0, 3));
    let mut p = SensorOnly(StraightToTarget::new(CRUISE as f32, std::f32::consts::FRAC_PI_4));
    let r = run_mission(&s, &mut p);
    assert_eq!(r.outcome, Outcome::Reached);
    // 1000 m start-target distance minus the 10 m radius, flown straight.
    assert!((r.path_length_m - 990.0).abs() < 2.0, "path {}", r.path_length_m);
    assert!((r.duration_s - 990.0 / CRUISE).abs() < 3.0, "duration {}", r.duration_s);
    assert!(r.steps.iter().all(|st| st.ranges_m.iter().all(|&x| x == 120.0)));
    assert_eq!(r.steps.len() as f64, r.duration_s.ceil());
}

#[test]
fn spinning_policy_times_out_at_the_scenario_limit() {
    let mut sc = learning_map(0, 4);
    sc.time_limit_s = 40.0;
    let s = setup(sc);
    let r = run_mission(&s, &mut Constant(Command { yaw_delta_rad: 1.5, speed_mps: CRUISE }));
    assert_eq!(r.outcome, Outcome::Timeout);
    assert_eq!(r.steps.len(), 40);
    assert_eq!(r.duration_s, 40.0);
    // It turned: the heading went round more than half a turn.
    assert!((r.final_state.psi - r.steps[0].state.psi).abs() > std::f64::consts::PI);
    for (k, st) in r.steps.iter().enumerate() {
        assert_eq!(st.cycle, k as u64);
        assert_eq!(st.time_s, k as f64);
    }
}

#[test]
fn heading_east_leaves_the_map_at_its_edge() {
    let mut sc = learning_map(0, 5);
    sc.start.heading_deg = 90.0;
    let s = setup(sc);
    let hull = s.vehicle.hull_radius_m;
    let r = run_mission(&s, &mut Constant(Command { yaw_delta_rad: 0.0, speed_mps: CRUISE }));
    assert_eq!(r.outcome, Outcome::OutOfMap);
    let edge = r.final_state.y + hull;
    assert!((800.0..800.5).contains(&edge), "hull edge at y {edge}");
}

#[test]
fn non_finite_command_is_replaced_by_the_fail_safe() {
    let mut sc = learning_map(0, 6);
    sc.time_limit_s = 5.0;
    let s = setup(sc);
    let r = run_mission(&s, &mut Constant(Command { yaw_delta_rad: f64::NAN, speed_mps: CRUISE }));
    assert_eq!(r.outcome, Outcome::Timeout);
    for st in &r.steps {
        assert!(st.command.yaw_delta_rad.is_finite() && st.command.speed_mps.is_finite());
        assert!(st.command.speed_mps < CRUISE, "fail-safe slows down: {}", st.command.speed_mps);
    }
}

#[test]
fn same_inputs_give_bit_identical_traces() {
    let s = setup(learning_map(30, 1_000_017));
    let mk = || Expert::new(ExpertConfig::default(), &s.vehicle, &s.control);
    let a = run_mission(&s, &mut mk());
    let b = run_mission(&s, &mut mk());
    // A reused policy is reset by the loop.
    let mut reused = mk();
    let _ = run_mission(&setup(learning_map(30, 1_000_018)), &mut reused);
    let c = run_mission(&s, &mut reused);
    assert!(a.steps.len() > 100);
    assert!(a.same_trajectory(&b), "two runs differ");
    assert!(a.same_trajectory(&c), "a reused, reset policy differs");
    // Parallel runs give the same results as sequential ones.
    let maps = vec![s.scenario.clone(), learning_map(30, 1_000_018)];
    let par = run_many(&s, &maps, |_| Box::new(mk()));
    assert!(par[0].same_trajectory(&a));
    // And the comparison does notice a difference.
    let mut d = a.clone();
    d.steps[50].state.x += 1e-12;
    assert!(!a.same_trajectory(&d));
}

#[test]
fn hook_sees_every_decision_with_the_executed_command() {
    let s = setup(learning_map(30, 1_000_021));
    let mut seen = Vec::new();
    let mut e = Expert::new(ExpertConfig::default(), &s.vehicle, &s.control);
    let r = run_mission_with_hook(&s, &mut e, &mut |ctx| {
        assert_eq!(ctx.world.time_s(), ctx.obs.time_s);
        assert_eq!((ctx.state.x, ctx.state.y), (ctx.obs.pose.x_m, ctx.obs.pose.y_m));
        seen.push((ctx.obs.cycle, ctx.command, ctx.status.clearance_m));
    });
    assert_eq!(seen.len(), r.steps.len());
    for (st, (cycle, cmd, clear)) in r.steps.iter().zip(&seen) {
        assert_eq!(st.cycle, *cycle);
        assert_eq!(st.command, *cmd);
        assert_eq!(st.clearance_m, *clear);
    }
}

#[test]
fn trace_csv_has_one_row_per_decision() {
    let mut sc = learning_map(0, 8);
    sc.time_limit_s = 12.0;
    let s = setup(sc);
    let r = run_mission(&s, &mut Constant(Command { yaw_delta_rad: 0.1, speed_mps: CRUISE }));
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("trace.csv");
    write_trace_csv(&r, &p).unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], uuv_lab::mission::TRACE_CSV_HEADER);
    assert_eq!(lines.len(), 1 + 12);
    let cols: Vec<&str> = lines[3].split(',').collect();
    assert_eq!(cols.len(), lines[0].split(',').count());
    assert_eq!(cols[0], "2");
    let yaw: f64 = cols[8].parse().unwrap();
    assert_eq!(yaw, 0.1);
    let x: f64 = cols[2].parse().unwrap();
    assert_eq!(x, r.steps[2].state.x, "full precision round trip");
}
