//! `Tracker::update` allocates nothing: checked with a counting global allocator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use shared_types::{BEAM_COUNT, Pose};
use uuv_sonar::{Sonar, SonarConfig, World, dynamic_map};
use uuv_tracker::{Tracker, TrackerConfig};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator unchanged; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
    let mut allocations = 0;
    let mut tracks = 0;
    for k in 0..120u64 {
        let t = k as f64;
        world.set_time(t);
        let pose = Pose { x_m: 100.0 + 4.0 * t, y_m: 400.0, psi_rad: 0.02 * t };
        sonar.scan(&world, pose, k, &mut ranges);
        if k % 17 == 5 {
            ranges[k as usize % BEAM_COUNT] = f32::NAN;
        }
        let before = ALLOCATIONS.load(Ordering::SeqCst);
        let set = tracker.update(t, pose, &ranges).unwrap();
        tracks += set.count;
        let _ = tracker.update(t, pose, &ranges); // the error path too
        allocations += ALLOCATIONS.load(Ordering::SeqCst) - before;
    }
    assert_eq!(allocations, 0, "allocations in Tracker::update");
    assert!(tracks > 0, "the run tracked something");
}
