//! The expert on fixed maps: it reaches the target, keeps its clearance margin, and steers
//! smoothly (no bang-bang switching).

use std::path::Path;

use uuv_control::ControllerConfig;
use uuv_dynamics::VehicleParams;
use uuv_lab::expert::{Expert, ExpertConfig};
use uuv_lab::mission::{MissionResult, MissionSetup, Outcome, run_many, run_mission};
use uuv_sonar::fls::SonarConfig;
use uuv_sonar::scenario::{Scenario, learning_map};

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

fn base() -> MissionSetup {
    let vehicle = VehicleParams::load(&Path::new(ROOT).join(uuv_dynamics::DEFAULT_VEHICLE_PATH))
        .expect("vehicle preset");
    let control = ControllerConfig::load(&Path::new(ROOT).join(uuv_control::DEFAULT_CONTROL_PATH))
        .expect("controller config");
    MissionSetup {
        scenario: learning_map(0, 0),
        vehicle,
        control,
        sonar: SonarConfig::default(),
        sonar_seed: 0,
    }
}

fn check_smooth_success(name: &str, r: &MissionResult) {
    let m = r.metrics();
    assert_eq!(r.outcome, Outcome::Reached, "{name}: {m:?}");
    assert!(r.min_clearance_m > 2.0, "{name}: min clearance {}", r.min_clearance_m);
    assert!(r.path_length_m < 1150.0, "{name}: path {}", r.path_length_m);
    assert!(m.mean_abs_yaw_delta_deg < 4.0, "{name}: mean |yaw| {}", m.mean_abs_yaw_delta_deg);
    assert!(m.yaw_reversals_per_km < 15.0, "{name}: reversals/km {}", m.yaw_reversals_per_km);
    // No bang-bang: consecutive commands never jump from hard port to hard starboard.
    for w in r.steps.windows(2) {
        let (a, b) = (w[0].command.yaw_delta_rad, w[1].command.yaw_delta_rad);
        assert!(
            !(a.abs() > 0.5 && b.abs() > 0.5 && a.signum() != b.signum()),
            "{name}: bang-bang at t {}: {a} -> {b}",
            w[1].time_s
        );
    }
}

#[test]
fn expert_reaches_the_target_on_fixed_statistical_maps() {
    let base = base();
    // Evaluation seeds (uuv_lab::seeds): 30 and 80 obstacles, a few maps each.
    let maps: Vec<Scenario> = [(30, 0), (30, 1), (30, 2), (80, 0), (80, 1), (80, 2)]
        .iter()
        .map(|&(n, s)| learning_map(n, s))
        .collect();
    let results = run_many(&base, &maps, |_| {
        Box::new(Expert::new(ExpertConfig::default(), &base.vehicle, &base.control))
    });
    for (sc, r) in maps.iter().zip(&results) {
        check_smooth_success(&sc.name, r);
    }
    // Obstacles make it deviate: at 80 obstacles the path is longer than the 990 m straight line.
    assert!(results[3..].iter().any(|r| r.path_length_m > 995.0));
}

#[test]
fn expert_solves_the_designed_scenarios_including_moving_obstacles() {
    let base = base();
    for name in ["static-1", "static-2", "dynamic"] {
        let path = Path::new(ROOT).join("scenarios").join(format!("{name}.toml"));
        let scenario = Scenario::load(&path).expect("scenario");
        let setup = MissionSetup { scenario, ..base.clone() };
        let mut e = Expert::new(ExpertConfig::default(), &setup.vehicle, &setup.control);
        let r = run_mission(&setup, &mut e);
        check_smooth_success(name, &r);
    }
}

#[test]
fn expert_turns_away_from_a_wall_ahead_and_comes_back() {
    let base = base();
    let mut sc = learning_map(0, 0);
    // A 200 m wall across the straight line, 300 m ahead; passable on both sides.
    sc.obstacles.push(uuv_sonar::scenario::Obstacle::rectangle([400.0, 400.0], [20.0, 200.0], 0.0));
    let setup = MissionSetup { scenario: sc, ..base };
    let mut e = Expert::new(ExpertConfig::default(), &setup.vehicle, &setup.control);
    let r = run_mission(&setup, &mut e);
    check_smooth_success("wall", &r);
    // It went round the wall's end (|y - 400| > 100 + hull near x = 400).
    let near: Vec<_> = r.steps.iter().filter(|s| (s.state.x - 400.0).abs() < 15.0).collect();
    assert!(!near.is_empty());
    assert!(near.iter().all(|s| (s.state.y - 400.0).abs() > 102.65), "passed through the wall?");
    // ...and the turn started while the wall was still beyond 60 m (the sonar sees 120 m).
    let first_turn = r.steps.iter().find(|s| s.command.yaw_delta_rad.abs() > 0.02).unwrap();
    assert!(first_turn.state.x < 330.0, "first turn at x {}", first_turn.state.x);
}

#[test]
fn expert_config_round_trips_through_toml_and_rejects_unknown_keys() {
    let cfg = ExpertConfig::default();
    let text = toml::to_string(&cfg).unwrap();
    let back: ExpertConfig = toml::from_str(&text).unwrap();
    assert_eq!(back, cfg);
    let partial: ExpertConfig = toml::from_str("horizon_s = 12.0").unwrap();
    assert_eq!(partial.horizon_s, 12.0);
    assert_eq!(partial.yaw_candidates_deg, cfg.yaw_candidates_deg);
    assert!(toml::from_str::<ExpertConfig>("horizon = 12.0").is_err());
    // From a file: the error names the file and the key.
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let f = dir.join("expert_bad_key.toml");
    std::fs::write(&f, "assume_static = true\nhorizon = 12.0\n").unwrap();
    let e = ExpertConfig::load(&f).unwrap_err().to_string();
    assert!(e.contains("expert_bad_key.toml") && e.contains("horizon"), "{e}");
    let e = ExpertConfig::load(&dir.join("no_such_expert.toml")).unwrap_err().to_string();
    assert!(e.contains("no_such_expert.toml"), "{e}");
    let ok = dir.join("expert_ok.toml");
    std::fs::write(&ok, "assume_static = true\n").unwrap();
    assert!(ExpertConfig::load_or_default(Some(&ok)).unwrap().assume_static);
    assert_eq!(ExpertConfig::load_or_default(None).unwrap(), cfg);
    // The tracked perception's tracker: a `[tracker]` table of the tracker's keys, checked
    // by the tracker's own rules, the error naming the table and the key.
    let t = dir.join("expert_tracker.toml");
    std::fs::write(&t, "perception = \"tracked\"\n[tracker]\nedge_min_cluster_beams = 1\n")
        .unwrap();
    let loaded = ExpertConfig::load(&t).unwrap();
    assert_eq!(loaded.tracker.edge_min_cluster_beams, 1);
    assert_eq!(loaded.tracker.gate_chi2, cfg.tracker.gate_chi2, "other keys keep their defaults");
    std::fs::write(&t, "[tracker]\nedge_min_cluster_beams = 5\n").unwrap();
    let e = ExpertConfig::load(&t).unwrap_err().to_string();
    assert!(e.contains("[tracker]") && e.contains("edge_min_cluster_beams"), "{e}");
    std::fs::write(&t, "[tracker]\nedge_beams = 1\n").unwrap();
    let e = ExpertConfig::load(&t).unwrap_err().to_string();
    assert!(e.contains("edge_beams"), "{e}");
}

#[test]
fn velocity_knowledge_is_what_saves_the_expert_on_a_dynamic_map() {
    // The ablation behind docs/evaluation.md's dynamic study: the same planner, blind to the
    // obstacles' velocities, is caught by the moving ones where the full expert is not.
    let mut setup = base();
    setup.scenario = Scenario::load(&Path::new(ROOT).join("scenarios/dynamic.toml")).unwrap();
    let full = run_mission(
        &setup,
        &mut Expert::new(ExpertConfig::default(), &setup.vehicle, &setup.control),
    );
    assert_eq!(full.outcome, Outcome::Reached);
    let blind_cfg = ExpertConfig { assume_static: true, ..ExpertConfig::default() };
    let blind = run_mission(&setup, &mut Expert::new(blind_cfg, &setup.vehicle, &setup.control));
    assert_eq!(blind.outcome, Outcome::Collision, "{:?}", blind.metrics());
}
