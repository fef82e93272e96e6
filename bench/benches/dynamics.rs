//! One 1-s decision interval of the vehicle side of the cycle: 10 controller ticks at 10 Hz,
//! each followed by `integrate` over 0.1 s (10 RK4 substeps at 0.01 s) -- 100 RK4 steps.
//!
//! `cargo bench -p uuv-bench --bench dynamics`. The numpy peer took ~2.7 ms for the same
//! interval (`MEASURED.md`).

use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use uuv_control::{CONTROL_DT_S, ControllerConfig, HeadingSpeedController, Setpoint};
use uuv_dynamics::{State, Thrust, VehicleParams, integrate, rk4_step};

fn npsauv() -> VehicleParams {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/vehicles/npsauv.toml");
    VehicleParams::load(Path::new(path)).expect("default vehicle preset")
}

fn decision_interval(c: &mut Criterion) {
    let p = npsauv();
    let mut g = c.benchmark_group("dynamics");
    g.measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));

    // mid-turn at cruise: heading error, sway and yaw all non-zero
    let start = State { x: 300.0, y: 400.0, psi: 0.2, u: 4.1, v: -0.2, r: 0.1 };
    let sp = Setpoint { heading_rad: 0.9, speed_mps: 4.115 };
    let mut ctl = HeadingSpeedController::new(&ControllerConfig::default(), &p);
    g.bench_function("decision_interval_1s", |b| {
        b.iter(|| {
            let mut s = black_box(start);
            for _ in 0..10 {
                let t = ctl.update(&s, black_box(&sp));
                s = integrate(&p, &s, t, CONTROL_DT_S);
            }
            black_box(s)
        })
    });

    let t = Thrust { tau_u: 900.0, tau_r: 2000.0 };
    g.bench_function("rk4_step", |b| {
        b.iter(|| rk4_step(&p, black_box(&start), black_box(t), 0.01))
    });
    g.bench_function("controller_update", |b| {
        b.iter(|| ctl.update(black_box(&start), black_box(&sp)))
    });
    g.finish();
}

criterion_group!(benches, decision_interval);
criterion_main!(benches);
