//! The double-DQN baseline (`uuv_lab::drl`): a stopped-and-resumed run equals the
//! uninterrupted one bit for bit. A tiny network and short missions keep it to seconds.

use uuv_control::ControllerConfig;
use uuv_dynamics::VehicleParams;
use uuv_inference::engine::{ConvSpec, Pool};
use uuv_lab::drl::{self, DrlConfig, StopAt};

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
    assert_eq!(
        (resumed.episodes, resumed.decisions, resumed.updates),
        (4, whole.decisions, whole.updates)
    );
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
