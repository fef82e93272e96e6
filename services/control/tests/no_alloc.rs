//! `HeadingSpeedController::update` allocates nothing (a counting global allocator).

use shared_types::alloc_count::{CountingAllocator, allocations};
use uuv_control::{ControllerConfig, HeadingSpeedController, Setpoint};
use uuv_dynamics::{State, VehicleParams, integrate};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn update_and_integrate_allocate_nothing() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/vehicles/npsauv.toml");
    let p = VehicleParams::load(std::path::Path::new(path)).unwrap();
    let mut c = HeadingSpeedController::new(&ControllerConfig::default(), &p);
    let sp = Setpoint { heading_rad: 1.0, speed_mps: 3.0 };
    let mut s = State { u: 4.0, ..State::default() };
    let before = allocations();
    for _ in 0..1000 {
        let t = c.update(&s, &sp);
        s = integrate(&p, &s, t, 0.1);
        let _ = c.fail_safe_setpoint(&s, Some(&sp), 2);
    }
    let after = allocations();
    assert_eq!(after - before, 0);
    assert!(s.psi > 0.9);
}
