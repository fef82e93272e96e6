//! Trainer: learning, determinism, checkpoint resume, error handling.

use uuv_inference::engine::NetworkConfig;
use uuv_inference::model::{CommandLimits, Model, Normalization};
use uuv_inference::train::{TrainError, TrainOptions, Trainer};

/// A learnable task: yaw = 0.5 * target bearing (clamped), speed = 1 + 3 * (newest scan's
/// minimum range / 120).
fn task(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut s = seed;
    let mut next = move || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((s >> 40) as f32) / (1u64 << 24) as f32
    };
    let (mut grid, mut side, mut y) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..n {
        let obstacle = 10.0 + 110.0 * next();
        let beam = (80.0 * next()) as usize;
        let mut g = vec![120.0f32; 800];
        for t in 0..10 {
            for b in beam.saturating_sub(4)..(beam + 4).min(80) {
                g[b * 10 + t] = obstacle + 2.0 * (9 - t) as f32;
            }
        }
        let bearing = 2.0 * next() - 1.0;
        let mut sd = vec![bearing, 1000.0 * next()];
        for _ in 0..10 {
            sd.extend_from_slice(&[0.2 * next() - 0.1, 4.0]);
        }
        grid.extend(g);
        side.extend(sd);
        y.push((0.5 * bearing).clamp(-0.78, 0.78));
        y.push(1.0 + 3.0 * obstacle / 120.0);
    }
    (grid, side, y)
}

fn trainer(threads: usize, seed: u64) -> Trainer {
    let config = NetworkConfig::default();
    let norm = Normalization::standard(&config, CommandLimits::default());
    Trainer::new(
        config,
        norm,
        TrainOptions { threads, learning_rate: 2e-3, ..Default::default() },
        seed,
    )
    .unwrap()
}

#[test]
fn training_reduces_the_test_mse() {
    let (g, s, y) = task(512, 1);
    let (tg, ts, ty) = task(128, 2);
    let mut tr = trainer(2, 3);
    let before = tr.evaluate(&tg, &ts, &ty, 128).unwrap();
    let batch = 64;
    for step in 0..120 {
        let k = step % (512 / batch);
        let r = k * batch..(k + 1) * batch;
        let loss = tr
            .train_step(
                &g[r.start * 800..r.end * 800],
                &s[r.start * 22..r.end * 22],
                &y[r.start * 2..r.end * 2],
                batch,
            )
            .unwrap();
        assert!(loss.is_finite());
    }
    let after = tr.evaluate(&tg, &ts, &ty, 128).unwrap();
    println!("test MSE (normalised) before {before:.4}, after 120 steps {after:.4}");
    assert!(after < 0.35 * before, "before {before}, after {after}");
    assert_eq!(tr.step(), 120);
    // The exported model predicts what the trainer predicts.
    let model = tr.to_model("unit test");
    let mut a = vec![0.0; 256];
    let mut b = vec![0.0; 256];
    tr.predict(&tg, &ts, 128, &mut a).unwrap();
    model.predict(&tg, &ts, 128, 1, &mut b);
    for (x, z) in a.iter().zip(&b) {
        assert!((x - z).abs() < 1e-5);
    }
}

#[test]
fn same_seed_same_data_gives_bit_identical_weights() {
    let (g, s, y) = task(96, 4);
    let run = |threads, seed| {
        let mut tr = trainer(threads, seed);
        let mut losses = Vec::new();
        for _ in 0..4 {
            losses.push(tr.train_step(&g, &s, &y, 96).unwrap());
        }
        (tr.params().to_vec(), losses)
    };
    let (p1, l1) = run(2, 9);
    let (p2, l2) = run(2, 9);
    assert_eq!(l1, l2);
    assert!(
        p1.iter().zip(&p2).all(|(a, b)| a.to_bits() == b.to_bits()),
        "same seed must be bit-identical"
    );
    let (p3, _) = run(2, 10);
    assert_ne!(p1, p3, "another seed gives other weights");
    // Another thread count only changes the gradient summation order.
    let (p4, l4) = run(1, 9);
    let max_diff = p1.iter().zip(&p4).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    println!("1 vs 2 threads: losses {l1:?} vs {l4:?}, max weight diff {max_diff:.2e}");
    assert!(max_diff < 1e-4);
}

#[test]
fn checkpoint_resume_continues_bit_identically() {
    let (g, s, y) = task(64, 5);
    let path = std::env::temp_dir().join(format!("uuv-ckpt-{}.safetensors", std::process::id()));
    let mut a = trainer(2, 11);
    for _ in 0..3 {
        a.train_step(&g, &s, &y, 64).unwrap();
    }
    a.save_checkpoint(&path, "test checkpoint").unwrap();
    let mut b = Trainer::load_checkpoint(&path, None).unwrap();
    assert_eq!(b.step(), 3);
    assert_eq!(b.params(), a.params());
    for _ in 0..3 {
        let la = a.train_step(&g, &s, &y, 64).unwrap();
        let lb = b.train_step(&g, &s, &y, 64).unwrap();
        assert_eq!(la.to_bits(), lb.to_bits());
    }
    assert!(a.params().iter().zip(b.params()).all(|(x, z)| x.to_bits() == z.to_bits()));
    // A checkpoint is also a loadable model.
    let m = Model::load(&path).unwrap();
    assert_eq!(m.provenance(), "test checkpoint");
    std::fs::remove_file(&path).ok();
}

#[test]
fn bad_batches_are_rejected() {
    let mut tr = trainer(1, 1);
    let (g, s, y) = task(4, 1);
    assert_eq!(tr.train_step(&g, &s, &y, 0).unwrap_err(), TrainError::Empty);
    assert!(matches!(
        tr.train_step(&g[..700], &s, &y, 4),
        Err(TrainError::BatchSize { field: "grid", expected: 3200, found: 700, .. })
    ));
    assert!(matches!(
        tr.train_step(&g, &s, &y[..7], 4),
        Err(TrainError::BatchSize { field: "y", .. })
    ));
    let mut bad_y = y.clone();
    bad_y[0] = f32::NAN;
    assert!(matches!(tr.train_step(&g, &s, &bad_y, 4), Err(TrainError::NonFiniteLoss { step: 0 })));
}
