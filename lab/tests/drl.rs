//! The double-DQN baseline (`uuv_lab::drl`): a tiny training run learns an easy task better
//! than a random policy, and a stopped-and-resumed run equals the uninterrupted one bit for
//! bit. Tiny networks and short missions keep these to a few seconds.

use uuv_control::ControllerConfig;
use uuv_dynamics::VehicleParams;
use uuv_inference::engine::{ConvSpec, Pool};
use uuv_lab::drl::{self, DqnAgent, DrlConfig, StopAt};
use uuv_sonar::scenario::{Scenario, learning_map};

fn vehicle() -> VehicleParams {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    VehicleParams::load(&root.join("config/vehicles/npsauv.toml")).expect("vehicle")
}

/// A small Q-network and short schedule.
fn tiny(cfg: DrlConfig) -> DrlConfig {
    DrlConfig {
        conv: vec![ConvSpec { out_channels: 2, pool: Pool::P2x2 }],
        dense_hidden: vec![16],
        batch: 16,
        learning_starts: 64,
        replay_capacity: 4000,
        ..cfg
    }
}

/// The easy task: no obstacles, the target 150 m away and 90 deg to starboard of the start
/// heading; 90 s to get there.
fn easy(heading_deg: f64) -> Scenario {
    let mut s = learning_map(0, 1_000_000);
    s.target.x_m = s.start.x_m;
    s.target.y_m = s.start.y_m + 150.0;
    s.target.radius_m = 15.0;
    s.start.heading_deg = heading_deg;
    s.time_limit_s = 90.0;
    s
}

#[test]
fn a_short_training_run_beats_the_random_policy_on_an_easy_task() {
    let cfg = tiny(DrlConfig {
        seed: 3,
        learning_rate: 2e-3,
        gamma: 0.9,
        train_every: 1,
        target_sync_updates: 100,
        epsilon_start: 1.0,
        epsilon_end: 0.05,
        epsilon_decay_decisions: 1500,
        ..DrlConfig::default()
    });
    let headings = [0.0, 20.0, -20.0, 40.0, 60.0, -40.0];
    let tests: Vec<Scenario> = headings.iter().map(|&h| easy(h)).collect();
    // The random policy: epsilon = 1 throughout, no learning (learning_starts unreachable).
    let random_cfg = DrlConfig {
        epsilon_end: 1.0,
        learning_starts: 4000,
        replay_capacity: 4000,
        ..cfg.clone()
    };
    let mut random = DqnAgent::new(random_cfg, vehicle(), ControllerConfig::default()).unwrap();
    let mut random_reached = 0;
    for s in tests.iter().cycle().take(30) {
        random_reached += (random.run_episode_on(s.clone()).unwrap().outcome == "reached") as u32;
    }
    let mut agent = DqnAgent::new(cfg, vehicle(), ControllerConfig::default()).unwrap();
    for s in tests.iter().cycle().take(60) {
        agent.run_episode_on(s.clone()).unwrap();
    }
    assert!(agent.updates() > 1000, "{} updates", agent.updates());
    let greedy = agent.validate_on(0, &tests);
    let random_rate = random_reached as f64 / 30.0;
    println!("random {random_rate:.2}, trained greedy {:.2}", greedy.success_rate);
    assert!(
        greedy.success_rate >= 5.0 / 6.0 && greedy.success_rate > random_rate + 0.3,
        "trained greedy {greedy:?} vs random {random_rate}"
    );
}

#[test]
fn resumed_training_equals_the_uninterrupted_run() {
    let cfg = tiny(DrlConfig {
        episodes: 4,
        seed: 5,
        obstacles: 30,
        time_limit_s: 25.0,
        learning_starts: 32,
        train_every: 1,
        target_sync_updates: 10,
        epsilon_decay_decisions: 60,
        validate_every: 2,
        validate_maps: 1,
        checkpoint_every: 1,
        ..DrlConfig::default()
    });
    let bar = indicatif::ProgressBar::hidden();
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let v = vehicle();
    let c = ControllerConfig::default();
    let whole = drl::train(&cfg, &v, &c, a.path(), StopAt::default(), &bar).unwrap();
    let stop = StopAt { episodes: Some(2), wall_s: None };
    let part = drl::train(&cfg, &v, &c, b.path(), stop, &bar).unwrap();
    assert_eq!(part.episodes, 2);
    let resumed = drl::resume(&v, &c, b.path(), None, StopAt::default(), &bar).unwrap();
    assert_eq!((resumed.episodes, resumed.decisions, resumed.updates), (4, whole.decisions, whole.updates));
    assert!(whole.updates > 20, "the run must learn across the checkpoint: {whole:?}");
    let load = |d: &std::path::Path| {
        uuv_inference::model::Model::load(&d.join("model.safetensors")).unwrap().params().to_vec()
    };
    let (pa, pb) = (load(a.path()), load(b.path()));
    assert!(pa.iter().zip(&pb).all(|(x, y)| x.to_bits() == y.to_bits()), "weights differ");
    let csv = |d: &std::path::Path| {
        let t = std::fs::read_to_string(d.join("training.csv")).unwrap();
        // Everything but the wall-clock column.
        t.lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect::<Vec<_>>()
    };
    assert_eq!(csv(a.path()), csv(b.path()));
    assert_eq!(csv(a.path()).len(), 5);
    let val = std::fs::read_to_string(a.path().join("validation.csv")).unwrap();
    assert_eq!(val, std::fs::read_to_string(b.path().join("validation.csv")).unwrap());
    assert!(a.path().join("training.png").exists());
}
