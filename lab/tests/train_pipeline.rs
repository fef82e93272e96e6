//! The learning pipeline at CI scale (seconds): an expert round on a few learning maps, a
//! DAgger round driven by the first student, training of a small network, and an evaluation on
//! evaluation maps where the trained CNN must beat the straight-to-target policy. Seeded end to
//! end; no timing assertions.

use std::path::Path;

use uuv_control::ControllerConfig;
use uuv_dynamics::VehicleParams;
use uuv_inference::Model;
use uuv_inference::engine::{ConvSpec, Pool};
use uuv_inference::policy::{CnnPolicy, StraightToTarget};
use uuv_lab::dataset::{GenerateEnv, RoundConfig, generate_round};
use uuv_lab::eval::{self, EndReason};
use uuv_lab::mission::{MissionPolicy, MissionSetup, SensorOnly};
use uuv_lab::train::{self, TrainConfig};
use uuv_sonar::fls::SonarConfig;

fn repo() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn env() -> GenerateEnv {
    GenerateEnv {
        vehicle: VehicleParams::load(&repo().join(uuv_dynamics::DEFAULT_VEHICLE_PATH)).unwrap(),
        control: ControllerConfig::load(&repo().join(uuv_control::DEFAULT_CONTROL_PATH)).unwrap(),
        sonar: SonarConfig::default(),
        progress: false,
    }
}

fn small_config(iterations: u64) -> TrainConfig {
    let mut cfg = TrainConfig {
        iterations,
        batch: 128,
        seed: 3,
        test_every: 20,
        test_samples: 400,
        checkpoint_every: 1000,
        learning_rate: 2e-3,
        ..TrainConfig::default()
    };
    cfg.network.conv = vec![
        ConvSpec { out_channels: 4, pool: Pool::P2x2 },
        ConvSpec { out_channels: 8, pool: Pool::P2x2 },
    ];
    cfg.network.dense_hidden = vec![64];
    cfg
}

/// Successes, collisions and mean closest approach of a policy on the first `maps`
/// 30-obstacle evaluation maps.
fn score(
    policy_for: &(dyn Fn() -> Box<dyn MissionPolicy> + Sync),
    maps: usize,
) -> (usize, usize, f64) {
    let e = env();
    let cases = eval::statistical_cases(&[30], maps, 0, &[]).unwrap();
    let base = MissionSetup {
        scenario: cases[0].scenario.clone(),
        vehicle: e.vehicle,
        control: e.control,
        sonar: SonarConfig::default(),
        sonar_seed: 0,
    };
    let runs =
        eval::run_cases(&base, &cases, policy_for, false, false, &indicatif::ProgressBar::hidden());
    let ok = runs.iter().filter(|r| r.record.outcome == EndReason::Reached).count();
    let hit = runs.iter().filter(|r| r.record.outcome == EndReason::Collision).count();
    let clr = runs.iter().map(|r| r.record.min_clearance_m).sum::<f64>() / runs.len() as f64;
    (ok, hit, clr)
}

#[test]
fn small_dagger_dataset_and_training_beat_the_straight_line_policy() {
    let e = env();
    let dir = tempfile::tempdir().unwrap();
    let data_dir = dir.path().join("data");
    // Round 0: the expert drives.
    let r0 = RoundConfig {
        samples: 4000,
        obstacles: 30,
        seed: 5,
        chunk_episodes: 8,
        ..Default::default()
    };
    let entry = generate_round(&data_dir, &r0, &e).unwrap();
    assert_eq!(entry.samples, 4000);
    let data = train::load_dataset_dir(&data_dir).unwrap();
    let s0 = train::train(
        &data,
        &small_config(200),
        &dir.path().join("t0"),
        &indicatif::ProgressBar::hidden(),
    )
    .unwrap();
    // Round 1: the first student drives half the decisions, the expert labels every state.
    let r1 = RoundConfig { samples: 2000, beta: 0.5, model: Some(s0.model.clone()), ..r0.clone() };
    let entry = generate_round(&data_dir, &r1, &e).unwrap();
    assert_eq!((entry.round, entry.driver.as_str()), (1, "student"));
    let data = train::load_dataset_dir(&data_dir).unwrap();

    let out = dir.path().join("t1");
    let s =
        train::train(&data, &small_config(1500), &out, &indicatif::ProgressBar::hidden()).unwrap();
    assert!(
        s.final_test_mse < 0.6 * s.initial_test_mse,
        "test MSE did not fall enough: {} -> {}",
        s.initial_test_mse,
        s.final_test_mse
    );
    let rows = train::read_loss_csv(&out.join(train::LOSS_CSV_FILE)).unwrap();
    assert_eq!(rows.len() as u64, s.iterations / 20 + 1);

    let model = Model::load(&s.model).unwrap();
    let cnn = move || {
        Box::new(SensorOnly(CnnPolicy::new(model.clone()).unwrap())) as Box<dyn MissionPolicy>
    };
    let cruise = e.vehicle.cruise_speed_mps as f32;
    let straight = move || {
        Box::new(SensorOnly(StraightToTarget::new(cruise, std::f32::consts::FRAC_PI_4)))
            as Box<dyn MissionPolicy>
    };
    let maps = 12;
    let (cnn_ok, cnn_hit, cnn_clr) = score(&cnn, maps);
    let (line_ok, line_hit, line_clr) = score(&straight, maps);
    eprintln!(
        "CNN: {cnn_ok}/{maps} reached, {cnn_hit} collisions, mean closest approach {cnn_clr:.1} m; \
         straight line: {line_ok}/{maps}, {line_hit}, {line_clr:.1} m"
    );
    // At this scale (8000 + 4000 samples, a 12k-parameter network) the student has learned to
    // keep clear of obstacles but not yet to home onto the 10 m target circle reliably (the
    // shipped model, trained on 320k samples, does): the assertion is on avoidance.
    assert!(
        cnn_hit < line_hit && cnn_clr > line_clr + 2.0,
        "trained CNN: {cnn_hit} collisions, clearance {cnn_clr:.1} m; straight line: \
         {line_hit}, {line_clr:.1} m"
    );
}
