//! Obstacle tracker update per scan, on the scans of a straight 8 kn run through a dynamic
//! map (60 rectangles, 30 moving at 8 kn).
//!
//! `cargo bench -p uuv-bench --bench tracker`. The moving-obstacles issue's target: tracker +
//! CNN decision time < 0.3 ms mean on one core. Each iteration resets the tracker and feeds
//! it the run's 60 scans in order; `tracker/update_per_scan` reports the time of one update
//! (the iteration's time divided by 60, through criterion's throughput of 60 elements).
//!
//! `decide/<model>` is the whole decision of `CnnPolicy` on the same 60 observations (reset,
//! then 60 `decide` calls, per decision through the same throughput): for
//! `models/static.safetensors` (static-trained) the paper's input, for
//! `models/default.safetensors` (the default: motion-aware, a link to
//! `motion-paper-scale.safetensors`) the tracker, the predicted scans and the 80 x 14 network:
//! the target's "tracker + CNN".

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use shared_types::{BEAM_COUNT, Pose};
use uuv_sonar::fls::{Sonar, SonarConfig};
use uuv_sonar::scenario::{EIGHT_KNOTS_MPS, dynamic_map};
use uuv_sonar::world::World;
use uuv_tracker::{Tracker, TrackerConfig};

const SCANS: usize = 60;

/// The scans of a straight run north at 8 kn from the map's start, one per second.
fn scans(seed: u64) -> Vec<(f64, Pose, [f32; BEAM_COUNT])> {
    let scenario = dynamic_map(60, 30, EIGHT_KNOTS_MPS, seed);
    let mut world = World::new(&scenario);
    let sonar = Sonar::new(SonarConfig::default(), 0);
    let (x0, y0) = (scenario.start.x_m, scenario.start.y_m);
    (0..SCANS)
        .map(|k| {
            let t = k as f64;
            world.set_time(t);
            let pose = Pose { x_m: x0 + EIGHT_KNOTS_MPS * t, y_m: y0, psi_rad: 0.0 };
            let mut r = [0.0f32; BEAM_COUNT];
            sonar.scan(&world, pose, k as u64, &mut r);
            (t, pose, r)
        })
        .collect()
}

fn update(c: &mut Criterion) {
    let mut g = c.benchmark_group("tracker");
    g.measurement_time(Duration::from_secs(4)).warm_up_time(Duration::from_secs(1));
    g.throughput(Throughput::Elements(SCANS as u64));
    let run = scans(3);
    let returns: usize = run.iter().map(|(_, _, r)| r.iter().filter(|&&x| x < 120.0).count()).sum();
    println!("{SCANS} scans, {:.1} returns per scan on average", returns as f64 / SCANS as f64);
    let mut tracker = Tracker::new(TrackerConfig::default()).expect("default config");
    g.bench_function("update_per_scan", |b| {
        b.iter(|| {
            tracker.reset();
            for (t, pose, r) in &run {
                let _ = black_box(tracker.update(*t, *pose, black_box(r)));
            }
        })
    });
    g.finish();
}

fn decide(c: &mut Criterion) {
    use uuv_inference::Model;
    use uuv_inference::policy::{CnnPolicy, Observation, Policy};
    let mut g = c.benchmark_group("decide");
    g.measurement_time(Duration::from_secs(4)).warm_up_time(Duration::from_secs(1));
    g.throughput(Throughput::Elements(SCANS as u64));
    let run = scans(3);
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for name in ["static", "default"] {
        let path = root.join(format!("models/{name}.safetensors"));
        let model = Model::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let mut policy = CnnPolicy::new(model).expect("policy input");
        g.bench_function(name, |b| {
            b.iter(|| {
                policy.reset();
                for (k, (t, pose, r)) in run.iter().enumerate() {
                    let obs = Observation {
                        cycle: k as u64,
                        time_s: *t,
                        pose: *pose,
                        speed_mps: EIGHT_KNOTS_MPS,
                        ranges_m: r,
                        target_x_m: 1100.0,
                        target_y_m: 400.0,
                    };
                    black_box(policy.decide(black_box(&obs)));
                }
            })
        });
    }
    g.finish();
}

criterion_group!(benches, update, decide);
criterion_main!(benches);
