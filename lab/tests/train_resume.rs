//! Training driver: a run interrupted at a checkpoint and resumed ends bit-identical to an
//! uninterrupted run; the loss log and the outputs are written; bad settings are refused.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uuv_inference::Model;
use uuv_inference::engine::{ConvSpec, Pool};
use uuv_lab::train::{self, TrainConfig, TrainingData};

/// A tiny network so the test runs in seconds.
fn tiny_config(iterations: u64) -> TrainConfig {
    let mut cfg = TrainConfig {
        iterations,
        batch: 32,
        seed: 11,
        test_every: 10,
        test_samples: 64,
        checkpoint_every: 20,
        threads: 2,
        ..TrainConfig::default()
    };
    cfg.network.conv = vec![ConvSpec { out_channels: 2, pool: Pool::P2x2 }];
    cfg.network.dense_hidden = vec![8];
    cfg
}

/// Synthetic samples with a learnable rule: yaw = 0.4 * sin(bearing) - a push away from the
/// nearer side, speed = 2 + mean range / 60.
fn synthetic(n: usize, seed: u64) -> TrainingData {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (gl, sl) = (800, 22);
    let mut d = TrainingData {
        grid_len: gl,
        side_len: sl,
        outputs: 2,
        origin: "synthetic".into(),
        ..Default::default()
    };
    for _ in 0..n {
        let port: f32 = rng.random_range(20.0..120.0);
        let stbd: f32 = rng.random_range(20.0..120.0);
        for b in 0..80 {
            for _t in 0..10 {
                let base = if b < 40 { port } else { stbd };
                d.grid.push(base + rng.random_range(-5.0..5.0f32).min(120.0 - base));
            }
        }
        let bearing: f32 = rng.random_range(-1.5..1.5);
        d.side.push(bearing);
        d.side.push(rng.random_range(0.0..1200.0));
        for _ in 0..10 {
            d.side.push(rng.random_range(-0.3..0.3));
            d.side.push(rng.random_range(3.0..4.5));
        }
        d.y.push(0.4 * bearing.sin() + 0.004 * (stbd - port));
        d.y.push(2.0 + (port + stbd) / 120.0);
    }
    d
}

fn params(path: &Path) -> Vec<u32> {
    Model::load(path).unwrap().params().iter().map(|p| p.to_bits()).collect()
}

#[test]
fn resumed_run_is_bit_identical_to_an_uninterrupted_one() {
    let data = synthetic(400, 5);
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("straight"), dir.path().join("resumed"));
    let hidden = indicatif::ProgressBar::hidden();

    let full = train::train(&data, &tiny_config(60), &a, &hidden).unwrap();
    assert_eq!(full.iterations, 60);
    assert_eq!((full.train_samples, full.test_samples), (336, 64));

    // Interrupted after 40 iterations (its checkpoint), then resumed to the planned 60.
    let part = train::train_until(&data, &tiny_config(60), &b, 40, &hidden).unwrap();
    assert_eq!(part.iterations, 40);
    let resumed = train::resume(&data, &b, None, &hidden).unwrap();
    assert_eq!(resumed.iterations, 60);
    assert_eq!(
        params(&a.join(train::MODEL_FILE)),
        params(&b.join(train::MODEL_FILE)),
        "resumed weights differ from the uninterrupted run"
    );
    assert_eq!(full.final_test_mse.to_bits(), resumed.final_test_mse.to_bits());
    let la = train::read_loss_csv(&a.join(train::LOSS_CSV_FILE)).unwrap();
    let lb = train::read_loss_csv(&b.join(train::LOSS_CSV_FILE)).unwrap();
    assert_eq!(la.len(), 7); // iterations 0, 10, ..., 60
    let key = |r: &train::LossRow| (r.iteration, r.train_mse.to_bits(), r.test_mse.to_bits());
    assert_eq!(la.iter().map(key).collect::<Vec<_>>(), lb.iter().map(key).collect::<Vec<_>>());

    // A second fresh run with the same seed reproduces the first bit for bit.
    let a2 = dir.path().join("again");
    train::train(&data, &tiny_config(60), &a2, &hidden).unwrap();
    assert_eq!(params(&a.join(train::MODEL_FILE)), params(&a2.join(train::MODEL_FILE)));
    for f in train::OUTPUT_FILES {
        assert!(a.join(f).is_file(), "{f} missing");
    }
}

#[test]
fn test_mse_falls_on_a_learnable_rule() {
    let data = synthetic(600, 9);
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = tiny_config(200);
    cfg.test_every = 20;
    let s = train::train(&data, &cfg, dir.path(), &indicatif::ProgressBar::hidden()).unwrap();
    assert!(
        s.final_test_mse < 0.5 * s.initial_test_mse,
        "test MSE {} -> {}",
        s.initial_test_mse,
        s.final_test_mse
    );
    let m = Model::load(&dir.path().join(train::MODEL_FILE)).unwrap();
    // Normalisation fitted on the training split: the side range of the bearing lies inside
    // the generated one.
    let n = m.normalization();
    assert!(n.side_min[0] >= -1.5 && n.side_max[0] <= 1.5 && n.side_max[0] > 1.0);
    assert!(m.provenance().contains("\"iterations\":200"), "{}", m.provenance());
}

#[test]
fn bad_settings_and_data_are_refused_with_the_field_named() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("cfg.toml");
    std::fs::write(&p, "batch = 0\n").unwrap();
    let e = TrainConfig::load(&p).unwrap_err().to_string();
    assert!(e.contains("batch") && e.contains("cfg.toml"), "{e}");
    std::fs::write(&p, "batchsize = 10\n").unwrap();
    let e = TrainConfig::load(&p).unwrap_err().to_string();
    assert!(e.contains("batchsize"), "{e}");

    let mut data = synthetic(50, 1);
    data.y[7] = f32::NAN;
    let e = train::train(&data, &tiny_config(5), dir.path(), &indicatif::ProgressBar::hidden())
        .unwrap_err()
        .to_string();
    assert!(e.contains("label of sample 3 is not finite"), "{e}");
    let e =
        train::resume(&data, &dir.path().join("nothing"), None, &indicatif::ProgressBar::hidden())
            .unwrap_err()
            .to_string();
    assert!(e.contains("train-config.json"), "{e}");
}
