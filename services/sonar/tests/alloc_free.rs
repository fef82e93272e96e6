//! The per-cycle calls (`World::set_time`, `World::status`, `Sonar::scan`, noisy or not)
//! allocate nothing: checked with a counting global allocator.

use shared_types::alloc_count::{CountingAllocator, allocations};
use shared_types::{BEAM_COUNT, Pose};
use uuv_sonar::fls::{Sonar, SonarConfig};
use uuv_sonar::scenario::{Obstacle, learning_map};
use uuv_sonar::world::World;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn cycle_path_allocates_nothing() {
    let mut s = learning_map(80, 5);
    for ob in s.obstacles.iter_mut().step_by(2) {
        if let Obstacle::Rectangle { velocity, .. } = ob {
            *velocity = Some([3.0, -2.5]);
        }
    }
    let mut world = World::new(&s);
    let clean = Sonar::new(SonarConfig::default(), 1);
    let noisy = Sonar::new(
        SonarConfig {
            range_sigma_m: 0.5,
            dropout_probability: 0.05,
            false_return_probability: 0.0,
        },
        1,
    );
    let mut out = [0.0f32; BEAM_COUNT];
    let before = allocations();
    let mut hits = 0usize;
    for k in 0..200u64 {
        world.set_time(k as f64 * 0.5);
        let x = 100.0 + 5.0 * k as f64;
        let st = world.status(x, 400.0, 2.5);
        hits += st.collision as usize;
        let pose = Pose { x_m: x, y_m: 400.0, psi_rad: 0.01 * k as f64 };
        clean.scan(&world, pose, k, &mut out);
        noisy.scan(&world, pose, k, &mut out);
    }
    let after = allocations();
    assert_eq!(after - before, 0, "allocations on the cycle path");
    assert!(hits < 200);
}
