//! FLS scan and world status on the paper's learning maps.
//!
//! `cargo bench -p uuv-bench --bench sonar`. The target: a 30-obstacle scan at least
//! 30x faster than the numpy version (~366 us), i.e. <= ~12 us on one core.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use shared_types::{BEAM_COUNT, Pose};
use uuv_sonar::fls::{Sonar, SonarConfig};
use uuv_sonar::scenario::learning_map;
use uuv_sonar::world::World;

const SEED: u64 = 11;

fn poses() -> [(&'static str, Pose); 2] {
    [
        ("start", Pose { x_m: 100.0, y_m: 400.0, psi_rad: 0.0 }),
        ("mid", Pose { x_m: 600.0, y_m: 400.0, psi_rad: 0.3 }),
    ]
}

fn scan(c: &mut Criterion) {
    let mut g = c.benchmark_group("fls_scan");
    g.measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    let clean = Sonar::new(SonarConfig::default(), 0);
    let noisy = Sonar::new(
        SonarConfig {
            range_sigma_m: 0.5,
            dropout_probability: 0.02,
            false_return_probability: 0.0,
        },
        0,
    );
    for count in [30usize, 80] {
        let world = World::new(&learning_map(count, SEED));
        for (name, pose) in poses() {
            let mut out = [0.0f32; BEAM_COUNT];
            g.bench_function(format!("{count}_obstacles/{name}"), |b| {
                b.iter(|| clean.scan(black_box(&world), black_box(pose), 0, &mut out))
            });
        }
        let mut out = [0.0f32; BEAM_COUNT];
        let pose = poses()[1].1;
        g.bench_function(format!("{count}_obstacles/mid_noisy"), |b| {
            let mut k = 0u64;
            b.iter(|| {
                k += 1;
                noisy.scan(black_box(&world), black_box(pose), k, &mut out)
            })
        });
    }
    g.finish();
}

fn world(c: &mut Criterion) {
    let mut g = c.benchmark_group("world");
    g.measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    for count in [30usize, 80] {
        let mut w = World::new(&learning_map(count, SEED));
        g.bench_function(format!("{count}_obstacles/status_mid"), |b| {
            b.iter(|| w.status(black_box(600.0), black_box(400.0), black_box(2.7)))
        });
        g.bench_function(format!("{count}_obstacles/set_time_all_static"), |b| {
            b.iter(|| w.set_time(black_box(12.0)))
        });
    }
    let mut dynamic = learning_map(30, SEED);
    for (k, ob) in dynamic.obstacles.iter_mut().enumerate() {
        if let uuv_sonar::scenario::Obstacle::Rectangle { velocity, .. } = ob {
            let a = k as f64;
            *velocity = Some([4.1156 * a.cos(), 4.1156 * a.sin()]);
        }
    }
    let mut w = World::new(&dynamic);
    let mut t = 0.0;
    g.bench_function("30_moving/set_time", |b| {
        b.iter(|| {
            t += 0.1;
            w.set_time(black_box(t))
        })
    });
    g.finish();
}

criterion_group!(benches, scan, world);
criterion_main!(benches);
