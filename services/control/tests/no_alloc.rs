//! `HeadingSpeedController::update` allocates nothing (a counting global allocator).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use uuv_control::{ControllerConfig, HeadingSpeedController, Setpoint};
use uuv_dynamics::{State, VehicleParams, integrate};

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
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn update_and_integrate_allocate_nothing() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/vehicles/npsauv.toml");
    let p = VehicleParams::load(std::path::Path::new(path)).unwrap();
    let mut c = HeadingSpeedController::new(&ControllerConfig::default(), &p);
    let sp = Setpoint { heading_rad: 1.0, speed_mps: 3.0 };
    let mut s = State { u: 4.0, ..State::default() };
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    for _ in 0..1000 {
        let t = c.update(&s, &sp);
        s = integrate(&p, &s, t, 0.1);
        let _ = c.fail_safe_setpoint(&s, Some(&sp), 2);
    }
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    assert_eq!(after - before, 0);
    assert!(s.psi > 0.9);
}
