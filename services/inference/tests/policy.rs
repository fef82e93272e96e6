//! Policy input assembly and the policies' behaviour.

use shared_types::{BEAM_COUNT, PolicyKind, Pose, beam_bearing_rad};
use uuv_inference::engine::NetworkConfig;
use uuv_inference::model::Model;
use uuv_inference::policy::{
    CnnPolicy, GapFollower, GapFollowerConfig, Observation, Policy, PolicyError, StraightToTarget,
    classical_by_name,
};
use uuv_inference::policy_input::{GRID_LEN, PolicyHistory, SIDE_LEN, target_relative, wrap_angle};

fn scan(v: f32) -> [f32; BEAM_COUNT] {
    let mut s = [0.0; BEAM_COUNT];
    for (i, x) in s.iter_mut().enumerate() {
        *x = v + i as f32;
    }
    s
}

#[test]
fn history_pads_with_first_scan_and_orders_oldest_first() {
    let mut h = PolicyHistory::new(3.5);
    let (mut grid, mut side) = ([0.0; GRID_LEN], [0.0; SIDE_LEN]);
    h.push_scan(&scan(1000.0));
    h.features(0.25, 300.0, &mut grid, &mut side);
    for t in 0..10 {
        assert_eq!(grid[7 * 10 + t], 1007.0, "padding with the first scan");
    }
    assert_eq!(&side[..4], &[0.25, 300.0, 0.0, 3.5]);
    assert!(side[2..].chunks(2).all(|p| p == [0.0, 3.5]), "feedback starts at (0, initial speed)");
    for k in 1..=12 {
        h.push_scan(&scan(1000.0 * (k + 1) as f32));
        h.push_output(0.01 * k as f32, k as f32);
    }
    h.features(0.0, 0.0, &mut grid, &mut side);
    // 13 scans pushed: oldest kept is scan #4 (value 4000), newest #13.
    assert_eq!(grid[0], 4000.0);
    assert_eq!(grid[9], 13000.0);
    assert_eq!(grid[5 * 10 + 9], 13005.0);
    // 12 outputs: oldest kept is #3, newest #12
    assert_eq!(&side[2..4], &[0.03, 3.0]);
    assert_eq!(&side[20..22], &[0.12, 12.0]);
    h.reset(1.0);
    assert_eq!(h.scan_count(), 0);
}

#[test]
fn target_relative_bearing_is_clockwise_and_wrapped() {
    let p = Pose { x_m: 0.0, y_m: 0.0, psi_rad: 0.0 };
    let (b, d) = target_relative(p, 100.0, 100.0); // north-east
    assert!((b - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    assert!((d - 100.0 * 2f64.sqrt()).abs() < 1e-9);
    let p = Pose { x_m: 0.0, y_m: 0.0, psi_rad: 3.0 };
    let (b, _) = target_relative(p, -10.0, -1.0); // almost south-west-ish behind
    assert!(b.abs() <= std::f64::consts::PI);
    assert!((wrap_angle(3.5 * std::f64::consts::PI) + 0.5 * std::f64::consts::PI).abs() < 1e-12);
    assert_eq!(wrap_angle(std::f64::consts::PI), std::f64::consts::PI);
}

fn obs<'a>(ranges: &'a [f32; BEAM_COUNT], target: (f64, f64)) -> Observation<'a> {
    Observation {
        cycle: 0,
        time_s: 0.0,
        pose: Pose { x_m: 0.0, y_m: 400.0, psi_rad: 0.0 },
        speed_mps: 4.0,
        ranges_m: ranges,
        target_x_m: target.0,
        target_y_m: target.1,
    }
}

#[test]
fn cnn_policy_sanitises_clamps_and_feeds_back() {
    let model = Model::random(NetworkConfig::default(), 8).unwrap();
    let (ylo, yhi) = model.output_range(0);
    let mut p = CnnPolicy::new(model).unwrap();
    assert_eq!(p.kind(), PolicyKind::Cnn);
    let mut r = [120.0f32; BEAM_COUNT];
    r[0] = f32::NAN;
    r[1] = -3.0;
    r[2] = 500.0;
    r[3] = f32::INFINITY;
    let c = p.decide(&obs(&r, (1000.0, 400.0)));
    assert_eq!(p.rejected_inputs(), 4);
    assert!(c.yaw_delta_rad >= ylo as f64 && c.yaw_delta_rad <= yhi as f64);
    // feedback: the history's newest output is the command just given
    let (mut grid, mut side) = ([0.0; GRID_LEN], [0.0; SIDE_LEN]);
    p.history().features(0.0, 0.0, &mut grid, &mut side);
    assert_eq!(side[20] as f64, c.yaw_delta_rad);
    assert_eq!(side[21] as f64, c.speed_mps);
    assert_eq!(&side[2..4], &[0.0, 4.0], "older feedback = (0, first observed speed)");
    // sanitised values in the grid: NaN -> 120 (no previous scan), -3 -> 0, 500 -> 120
    assert_eq!(grid[0], 120.0);
    assert_eq!(grid[10], 0.0);
    assert_eq!(grid[20], 120.0);
    // decisions are deterministic and reset restores the initial state
    p.reset();
    let c2 = p.decide(&obs(&r, (1000.0, 400.0)));
    assert_eq!(c, c2);
    // a model with another input layout is refused
    let other =
        Model::random(NetworkConfig { input_width: 5, ..NetworkConfig::default() }, 1).unwrap();
    assert!(matches!(CnnPolicy::new(other), Err(PolicyError::ModelShape(_))));
}

#[test]
fn straight_to_target_turns_towards_the_target_within_limits() {
    let mut p = StraightToTarget::new(4.0, 0.5);
    let r = [120.0f32; BEAM_COUNT];
    let c = p.decide(&obs(&r, (100.0, 500.0))); // 45 deg to starboard
    assert_eq!(c.yaw_delta_rad, 0.5);
    assert_eq!(c.speed_mps, 4.0);
    let c = p.decide(&obs(&r, (100.0, 390.0)));
    assert!((c.yaw_delta_rad - (-10.0f64).atan2(100.0)).abs() < 1e-12);
}

#[test]
fn gap_follower_goes_straight_when_clear_and_around_a_blocking_obstacle() {
    let mut p = GapFollower::new(GapFollowerConfig::default());
    let clear = [120.0f32; BEAM_COUNT];
    let c = p.decide(&obs(&clear, (1000.0, 400.0)));
    assert!(c.yaw_delta_rad.abs() < 1e-9, "{c:?}");
    assert_eq!(c.speed_mps, 4.1f32 as f64);
    // obstacle dead ahead, beams 30..=49 at 30 m: must steer outside the blocked sector
    let mut blocked = clear;
    for b in &mut blocked[30..50] {
        *b = 30.0;
    }
    let c = p.decide(&obs(&blocked, (1000.0, 400.0)));
    let margin = beam_bearing_rad(50 + 4) - 1e-9;
    assert!(c.yaw_delta_rad.abs() >= margin.min(std::f64::consts::FRAC_PI_4) - 1e-6, "{c:?}");
    // obstacle on the starboard half: turn to port
    let mut stbd = clear;
    for b in &mut stbd[36..80] {
        *b = 20.0;
    }
    let c = p.decide(&obs(&stbd, (1000.0, 400.0)));
    assert!(c.yaw_delta_rad < 0.0, "{c:?}");
    assert_eq!(c.speed_mps, 2.0, "slows down with an obstacle close ahead");
    // everything blocked: hard turn, slow
    let c = p.decide(&obs(&[5.0; BEAM_COUNT], (1000.0, 400.0)));
    assert_eq!(c.yaw_delta_rad.abs(), std::f64::consts::FRAC_PI_4 as f32 as f64);
    // NaN beams count as rejected (and as obstacles)
    let mut nan = clear;
    nan[40] = f32::NAN;
    p.decide(&obs(&nan, (1000.0, 400.0)));
    assert_eq!(p.rejected_inputs(), 1);
}

#[test]
fn classical_policies_by_name() {
    let v = uuv_dynamics::VehicleParams::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../..")
            .join(uuv_dynamics::DEFAULT_VEHICLE_PATH),
    )
    .unwrap();
    for name in ["straight", "gap", "vfh", "apf"] {
        let p = classical_by_name(name, &v, 4.0, None).unwrap();
        assert_eq!(p.kind(), PolicyKind::Classical, "{name}");
    }
    let e = classical_by_name("dwa", &v, 4.0, None).err().unwrap();
    assert!(e.to_string().contains("dwa") && e.to_string().contains("vfh"));
    let e = classical_by_name("gap", &v, 4.0, Some(std::path::Path::new("x.toml"))).err().unwrap();
    assert_eq!(e, PolicyError::ParamsNotTaken("gap".into()));
}
