//! `Tracker::update` allocates nothing: checked with a counting global allocator.

use shared_types::alloc_count::{CountingAllocator, allocations};
use shared_types::{BEAM_COUNT, Pose};
use uuv_sonar::{Sonar, SonarConfig, World, dynamic_map};
use uuv_tracker::{Tracker, TrackerConfig};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn update_allocates_nothing() {
    let map = dynamic_map(80, 40, uuv_sonar::scenario::EIGHT_KNOTS_MPS, 3);
    let mut world = World::new(&map);
    let sonar = Sonar::new(
        SonarConfig {
            range_sigma_m: 0.3,
            dropout_probability: 0.05,
            false_return_probability: 0.0,
        },
        1,
    );
    let mut tracker = Tracker::new(TrackerConfig::default()).unwrap();
    let mut ranges = [0.0f32; BEAM_COUNT];
    let mut counted = 0;
    let mut tracks = 0;
    for k in 0..120u64 {
        let t = k as f64;
        world.set_time(t);
        let pose = Pose { x_m: 100.0 + 4.0 * t, y_m: 400.0, psi_rad: 0.02 * t };
        sonar.scan(&world, pose, k, &mut ranges);
        if k % 17 == 5 {
            ranges[k as usize % BEAM_COUNT] = f32::NAN;
        }
        let before = allocations();
        let set = tracker.update(t, pose, &ranges).unwrap();
        tracks += set.count;
        let _ = tracker.update(t, pose, &ranges); // the error path too
        counted += allocations() - before;
    }
    assert_eq!(counted, 0, "allocations in Tracker::update");
    assert!(tracks > 0, "the run tracked something");
}
